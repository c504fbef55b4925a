"""Parameters of the scripted teleoperation master and of the labels."""


from dataclasses import dataclass, field

from .force_feedback import ForceFeedbackConfig

LABEL_MODES = ("diagonal", "outer")


@dataclass
class TeleopConfig:
    """The master's script (Wipe (Incline)) and the label settings."""

    # Master depth below the board surface during the wipe: the force intent [m].
    press_depth: float = 0.007
    # Relative modulation of that depth over each pass (a human presses unevenly).
    press_depth_variation: float = 0.4
    # Height of the lift (Phase I) and clearance before the approach along the normal [m].
    lift_height: float = 0.15
    approach_clearance: float = 0.05
    # Length of one wiping pass along the board's x axis [m] (a little past the strip's
    # ends, as a person would) and number of passes.
    stroke_length: float = 0.18
    passes: int = 3
    # Segment durations [s]: settle, reach the handle, dwell (grasp in the middle), lift,
    # transfer above the board, approach into contact, one pass, retreat.
    durations: dict[str, float] = field(default_factory=lambda: {
        "settle": 0.3, "reach": 1.0, "grasp": 0.4, "lift": 0.8, "transfer": 1.5,
        "approach": 1.0, "pass": 1.2, "retreat": 0.6})
    # Master IK sampling period and the fast logging period [s].
    sample_period: float = 0.005
    log_period: float = 0.01
    # K_label = diag(|n|) + εI ("diagonal", paper Eq. 3) or n nᵀ + εI ("outer").
    label_mode: str = "diagonal"
    label_epsilon: float = 0.05
    # Normal contact force that marks the start of Phase II [N].
    contact_threshold: float = 1.0
    # The operator's force feedback on the contact arm's master (off by default: the script's
    # depth alone, open loop in force).
    force_feedback: ForceFeedbackConfig = field(default_factory=ForceFeedbackConfig)

    def __post_init__(self):
        required = {"settle", "reach", "grasp", "lift", "transfer", "approach", "pass", "retreat"}
        if set(self.durations) != required or min(self.durations.values()) <= 0:
            raise ValueError(f"teleop.durations must give a positive duration for exactly "
                             f"{sorted(required)}, got {self.durations}")
        if self.label_mode not in LABEL_MODES:
            raise ValueError(f"teleop.label_mode must be one of {LABEL_MODES}, got "
                             f"{self.label_mode!r}")
        if not self.label_epsilon > 0:
            raise ValueError(f"teleop.label_epsilon must be > 0, got {self.label_epsilon}")
        if self.press_depth < 0 or not 0 <= self.press_depth_variation < 1 or self.passes < 1:
            raise ValueError(f"teleop needs press_depth >= 0, 0 <= press_depth_variation < 1, "
                             f"passes >= 1; got {self.press_depth}, {self.press_depth_variation}, "
                             f"{self.passes}")
        self.force_feedback.__post_init__()
        if not 0 < self.sample_period <= self.log_period:
            raise ValueError(f"teleop needs 0 < sample_period <= log_period, got "
                             f"{self.sample_period}, {self.log_period}")
