"""Safety limits of one arm's controller and the safe stop they trigger (scenario values).

The defaults are the Franka Emika Panda's published limits ("Robot and interface
specifications" of the Franka Control Interface; the same numbers as libfranka's
``franka/rate_limiting.h``: ``kMaxTorqueRate``, ``kMaxTranslationalVelocity``,
``kMaxRotationalVelocity``):

| limit | default | source | checked on | enforced by |
|---|---|---|---|---|
| ``joint_torque`` | 87, 87, 87, 87, 12, 12, 12 N m | Panda τ_max | the law's torque beyond it for > ``saturation_window`` | clamp |
| ``torque_rate`` | 1000 N m/s per joint | Panda τ̇_max | the rate limiter lagging the command by > ``saturation_window`` | rate limiter (libfranka ``limitRate``) |
| ``cartesian_force`` | 100 N | none published (*) | ‖measured wrist force‖ for > ``measurement_window`` (non-finite: at once); ‖F_ref‖ | — (a measurement) |
| ``ee_velocity`` | 1.7 m/s, 2.5 rad/s | Panda ṗ_max, ω_max | ‖v‖, ‖ω‖ of the TCP (J v) for > ``measurement_window`` | — (a measurement) |
| ``stiffness`` | 3000 N/m, 300 N m/rad | libfranka ``Robot::setCartesianImpedance`` ranges | the requested diagonal K | clamp |
| ``damping`` | 350 N s/m, 25 N m s/rad | none published (**) | the diagonal of D = 2ζ√(KΛ) | D scaled down |
| ``reflex_output`` | — | — | non-finite x_reflex/F_ref/Φ_K, Φ_K ∉ [0, 1], ‖F_ref‖ > cartesian_force (g > 0 only) | Phase I law |

(*) The Panda publishes no Cartesian force limit; its collision reflex thresholds are set per
application (``Robot::setCollisionBehavior``). 100 N is above every task's contact force here
(the wipe band, the insertion) and well below what the arm's torques can exert.
(**) No published value: the critical damping 2√(k m) of the stiffness limits with a 10 kg
translational and 0.5 kg m² rotational apparent inertia, rounded up.

Safe stop (latched for the rest of the episode, as libfranka's reflexes until recovery): the
controller switches its target to the TCP pose at the trip and its gate's ``inhibit`` input
ramps g to 0 (slope-bounded), so it ends on the Phase I law — base impedance, holding pose.
The record is (limit, time, value, threshold, index): ``VariableImpedanceController``'s
``safety_status`` port, decoded by ``decode_status``.
"""


import math
from dataclasses import dataclass, field

from ..models.panda import TORQUE_LIMIT

# Trip codes: 0 = none, i + 1 = LIMITS[i].
LIMITS = ("joint_torque", "torque_rate", "cartesian_force", "ee_velocity", "stiffness", "damping",
          "reflex_output")
CODE = {name: i + 1 for i, name in enumerate(LIMITS)}
STATUS_SIZE = 6  # [tripped, code, time, value, threshold, index]


def _finite(name: str, value, low: float = 0.0, strict: bool = True) -> float:
    ok_type = isinstance(value, (int, float)) and not isinstance(value, bool)
    x = float(value) if ok_type else math.nan
    if not (math.isfinite(x) and (x > low if strict else x >= low)):
        raise ValueError(f"controllers.safety.{name} = {value!r}; expected a finite number "
                         f"{'>' if strict else '>='} {low:g}")
    return x


def _finite_list(name: str, value, n: int, what: str) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ValueError(f"controllers.safety.{name} = {value!r}; expected {n} values ({what})")
    return [_finite(f"{name}[{i}]", v) for i, v in enumerate(value)]


@dataclass
class SafetyLimits:
    """Per-arm limits of the VIC and its safe stop (defaults: the Panda's; see module docstring)."""

    # Check the limits and latch the safe stop; false: the VIC's plain clamps only (no state).
    enabled: bool = True
    # |τ_i| bound per joint [N m]: the output is clamped to it.
    joint_torque: list[float] = field(default_factory=lambda: TORQUE_LIMIT.tolist())
    # |τ̇_i| bound [N m/s]: the output torque's rate is limited to it at every step.
    torque_rate: float = 1000.0
    # The torque clamp saturating at every step for longer than this, or the rate limiter
    # lagging the command by more than this (torque_rate · window N m), trips the stop [s]: a
    # brief excess (a new chunk's step in the target) is absorbed.
    saturation_window: float = 0.05
    # ‖wrist force‖ bound [N] (a non-finite reading trips too); also bounds ‖F_ref‖.
    cartesian_force: float = 100.0
    # TCP [translational m/s, rotational rad/s] speed bound.
    ee_velocity: list[float] = field(default_factory=lambda: [1.7, 2.5])
    # The measured wrist force or TCP speed must exceed its bound at every step for longer
    # than this to trip the stop (a non-finite force trips at once) [s]. A grasp closing on its
    # tool reads a ~5 ms impulse of up to ~600 N at the wrist (the weld constraint taking up
    # the ≤ 1 cm grasp error: an artifact of the grasp model, not a contact), and a chunk
    # switch can spin the hand past 2.5 rad/s for a few ms; neither is a collision.
    measurement_window: float = 0.02
    # Diagonal stiffness bound [translational N/m, rotational N m/rad].
    stiffness: list[float] = field(default_factory=lambda: [3000.0, 300.0])
    # Diagonal damping bound [translational N s/m, rotational N m s/rad].
    damping: list[float] = field(default_factory=lambda: [350.0, 25.0])

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise ValueError(f"controllers.safety.enabled = {self.enabled!r}; expected true/false")
        self.joint_torque = _finite_list("joint_torque", self.joint_torque, 7, "N m per joint, > 0")
        self.torque_rate = _finite("torque_rate", self.torque_rate)
        self.saturation_window = _finite("saturation_window", self.saturation_window, strict=False)
        self.cartesian_force = _finite("cartesian_force", self.cartesian_force)
        self.measurement_window = _finite("measurement_window", self.measurement_window, strict=False)
        self.ee_velocity = _finite_list("ee_velocity", self.ee_velocity, 2, "[m/s, rad/s], > 0")
        self.stiffness = _finite_list("stiffness", self.stiffness, 2, "[N/m, N m/rad], > 0")
        self.damping = _finite_list("damping", self.damping, 2, "[N s/m, N m s/rad], > 0")


@dataclass(frozen=True)
class TripRecord:
    """What the safety status port says, decoded."""

    limit: str  # one of LIMITS
    time: float  # [s]
    value: float  # the offending value (NaN for a non-finite reading)
    threshold: float
    index: int  # joint or axis index where it applies, else -1

    def as_dict(self) -> dict:
        return {"limit": self.limit, "time": self.time, "value": self.value,
                "threshold": self.threshold, "index": self.index}


def decode_status(status) -> TripRecord | None:
    """The TripRecord of a (STATUS_SIZE,) ``safety_status`` vector; None if not tripped."""
    tripped, code, time, value, threshold, index = (float(x) for x in status)
    if tripped < 0.5:
        return None
    return TripRecord(LIMITS[int(code) - 1], time, value, threshold, int(index))
