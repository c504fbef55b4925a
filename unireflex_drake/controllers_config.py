"""Rates, gains and limits of the four UniReflex blocks, as one scenario section."""


import math
from dataclasses import dataclass, field
from typing import Optional

from .systems.chunk_policy import ACTION_CLOCKS, INTERPOLATIONS
from .systems.contact_gate import ContactGateParams
from .systems.energy_tank import EnergyTankConfig
from .systems.safety_limits import SafetyLimits
from .systems.variable_impedance_controller import VicParams


DEFAULT_EXECUTE_STEPS = 8


@dataclass
class ChunkPolicyConfig:
    """Timing of the slow policy (DESIGN §2)."""

    # Period of one action of the chunk [s] (10 Hz).
    action_period: float = 0.1
    # Actions executed before the next chunk is sampled (T_exec ≤ T_slow); unset: the
    # backbone's own ``execute_steps`` (the world-action model runs its whole, long chunk), or
    # DEFAULT_EXECUTE_STEPS for a backbone that declares none.
    execute_steps: Optional[int] = None
    # Inference latency L: a chunk sampled at t takes effect at t + L [s].
    latency: float = 0.1
    # How the pose targets go from one action to the next: "linear" runs through the chunk's
    # waypoints (slerp for the rotation), as the demonstrations' master moved; "hold" steps to
    # each action at its start (a zero-order hold).
    interpolation: str = "linear"
    # Which time action j of a chunk is applied at (systems.chunk_policy.ChunkPolicy):
    # "activation": j action periods after the chunk takes effect (each chunk starts L behind);
    # "sample": j action periods after the observation it was sampled from, as in training (the
    # L/action_period stale actions are skipped at activation).
    action_clock: str = "sample"
    # After a chunk takes effect, the pose targets cross-fade from the previous chunk's to the
    # new one's over this time [s] (0: they switch at once; below the chunk period).
    blend_time: float = 0.3

    def __post_init__(self):
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"controllers.policy.interpolation = {self.interpolation!r}; "
                             f"expected one of {INTERPOLATIONS}")
        if self.action_clock not in ACTION_CLOCKS:
            raise ValueError(f"controllers.policy.action_clock = {self.action_clock!r}; "
                             f"expected one of {ACTION_CLOCKS}")
        if not self.action_period > 0 or self.latency < 0 or (
                self.execute_steps is not None and self.execute_steps < 1):
            raise ValueError(
                f"controllers.policy needs action_period > 0, execute_steps >= 1 (or unset), "
                f"latency >= 0; got {self.action_period}, {self.execute_steps}, {self.latency}")
        if not (math.isfinite(self.blend_time) and self.blend_time >= 0):
            raise ValueError(f"controllers.policy.blend_time = {self.blend_time} s must be finite "
                             "and >= 0 (and below the chunk period: checked when the diagram is "
                             "built, where the backbone's execute_steps is known)")

    def resolved_execute_steps(self, backbone=None) -> int:
        """execute_steps, else the backbone's, else DEFAULT_EXECUTE_STEPS."""
        if self.execute_steps is not None:
            return int(self.execute_steps)
        return int(getattr(backbone, "execute_steps", DEFAULT_EXECUTE_STEPS))

    @property
    def chunk_period(self) -> float:
        """The chunk period P = T_exec·action_period (with the default T_exec if unset: the
        shortest a shipped backbone uses, so the latency check below is the strictest)."""
        return self.action_period * self.resolved_execute_steps()


@dataclass
class ReflexConfig:
    """The fast reflex network and its rate."""

    # Period of one GRU step [s] (100 Hz).
    period: float = 0.01
    # GRU hidden width.
    hidden_dim: int = 256

    def __post_init__(self):
        if not self.period > 0 or self.hidden_dim < 1:
            raise ValueError(f"controllers.reflex needs period > 0 and hidden_dim >= 1, got "
                             f"{self.period}, {self.hidden_dim}")


# The ablations of paper Table 2 (``controllers.ablation``; diagram._add_reflex wires each):
ABLATIONS = {
    "none": "full UniReflex",
    "fixed_stiffness": "Φ_K replaced by the base stiffness (no stiffness modulation)",
    "isotropic": "Φ_K = 1 on every axis (a fixed, isotropic Phase II stiffness k_max)",
    "wrench_only": "F_ref only: the chunk's target and the base stiffness (no Δx, no Φ_K)",
    "no_force": "F_ref = 0: Φ_K and Δx only",
    "chunk_target": "the chunk's pose target in Phase II (no Δx)",
    "ungated": "g = 1 throughout: the reflex's outputs act without the contact gate",
    "delta_x_force": "force by position: the target moved by F_ref / k_base, base stiffness, no F_ref",
    "manual": "a hand-set per-task schedule: the task's target force along its contact axis on "
              "the contact arm once its gate is on, base stiffness, the chunk's target (held at "
              "the hand along the push on an insertion, TeleopScript.hold_axis_at_hand)",
}


@dataclass
class ControllersConfig:
    """Everything the diagram's controllers are built from."""

    # Which reflex outputs reach the VICs (ABLATIONS); "none" is the full method.
    ablation: str = "none"
    policy: ChunkPolicyConfig = field(default_factory=ChunkPolicyConfig)
    reflex: ReflexConfig = field(default_factory=ReflexConfig)
    # The contact gates: open on *sustained* contact of the load-compensated wrist force
    # (3 N for 50 ms; release below 1.5 N for 100 ms, through a 10 ms filter). In the 80
    # demonstrations per task that force is ≤ 1.5 N (p95) in free motion and 4.6–19 N (p5–p95)
    # while wiping, for the wiping arm and the arm holding the board alike. In a diagram a
    # dead wrist sensor must not stop the episode: the gate holds (the safety limits stop the
    # arm).
    gate: ContactGateParams = field(default_factory=lambda: ContactGateParams(
        force_on=3.0, force_off=1.5, debounce_on=0.05, debounce_off=0.1,
        filter_time_constant=0.01, on_nonfinite_wrench="hold"))
    vic: VicParams = field(default_factory=VicParams)
    # Safety limits and safe stop of each VIC (defaults: the Franka Panda's published limits).
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    # Energy tank guarding the VIC's stiffness changes (passivity; off for the ablation).
    energy_tank: EnergyTankConfig = field(default_factory=EnergyTankConfig)

    def __post_init__(self):
        if self.ablation not in ABLATIONS:
            raise ValueError(f"controllers.ablation = {self.ablation!r}; expected one of "
                             f"{sorted(ABLATIONS)}")
        for part in (self.policy, self.reflex, self.gate, self.vic, self.safety,
                     self.energy_tank):
            part.__post_init__()

    def check_against(self, station) -> None:
        """Every period must be a whole number of plant steps, and the latency below a chunk."""
        step = station.time_step
        periods = {"controllers.policy.action_period": self.policy.action_period,
                   "controllers.policy.latency": self.policy.latency,
                   "controllers.reflex.period": self.reflex.period,
                   "controllers.gate.period": self.gate.period}
        for name, value in periods.items():
            ratio = value / step
            if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
                raise ValueError(f"{name} = {value} s is not a multiple of the plant step "
                                 f"station.time_step = {step} s")
        if self.policy.latency >= self.policy.chunk_period:
            raise ValueError(f"controllers.policy.latency = {self.policy.latency} s must be below "
                             f"the chunk period {self.policy.chunk_period} s")
