"""Dynamic disturbances (paper Table 3): an external push on one of a task's objects, starting at
a random time in Phase II — pressing the curved board, tilting the note's support, knocking the
chip box. It is physics (an externally applied spatial force on the plant), so it acts the same
on a teleoperated demonstration and on a policy rollout.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import BasicVector, LeafSystem

TRIGGERS = ("contact", "time")


@dataclass
class DisturbanceConfig:
    """A push of `force` and `torque` (world frame, about `point` in the object's frame) on
    `body`, scaled by a profile that rises smoothly over `rise_time`, holds for `hold_time` and
    falls over `rise_time`.

    Onset: `trigger` "contact" — `delay` [s] after the force on the task's first contact pair
    first exceeds `trigger_force` (the start of Phase II, whatever the policy's speed); or
    "time" — at `delay` [s] of simulated time. `delay` is [min, max], drawn per episode."""

    enabled: bool = False
    body: str = ""
    force: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    torque: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    point: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    trigger: str = "contact"
    trigger_force: float = 1.0
    delay: list[float] = field(default_factory=lambda: [0.5, 1.5])
    rise_time: float = 0.2
    hold_time: float = 0.5
    # Period of the onset detector [s].
    period: float = 0.005

    def __post_init__(self):
        if self.trigger not in TRIGGERS:
            raise ValueError(f"disturbance.trigger must be one of {TRIGGERS}, got {self.trigger!r}")
        for name in ("force", "torque", "point"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"disturbance.{name} must be 3 finite numbers, got {getattr(self, name)}")
        lo, hi = self.delay
        if not 0 <= lo <= hi:
            raise ValueError(f"disturbance.delay must be [min, max] with 0 <= min <= max, got {self.delay}")
        if not (self.rise_time > 0 and self.hold_time >= 0 and self.period > 0
                and self.trigger_force >= 0):
            raise ValueError(f"disturbance needs rise_time > 0, hold_time >= 0, period > 0 and "
                             f"trigger_force >= 0; got {self.rise_time}, {self.hold_time}, "
                             f"{self.period}, {self.trigger_force}")
        if self.enabled and not self.body:
            raise ValueError("disturbance.enabled needs disturbance.body (an object of the task)")


def push_profile(t_since_onset: float, rise_time: float, hold_time: float) -> float:
    """The push's scale in [0, 1], `t_since_onset` after its onset: a smooth (cosine) rise, a
    hold, a smooth fall; 0 before the onset and after the fall."""
    t = float(t_since_onset)
    if t <= 0.0 or t >= 2 * rise_time + hold_time:
        return 0.0
    if t < rise_time:
        return 0.5 - 0.5 * np.cos(np.pi * t / rise_time)
    if t <= rise_time + hold_time:
        return 1.0
    return 0.5 + 0.5 * np.cos(np.pi * (t - rise_time - hold_time) / rise_time)


class ExternalPush(LeafSystem):
    """The disturbance as a system.

    .. pydrake_system::

        name: ExternalPush
        input_ports:
        - trigger_signal
        - spatial_forces_in (optional)
        output_ports:
        - spatial_forces
        - scale

    ``trigger_signal`` (3): the force on the task's first contact pair (unused by the "time"
    trigger). ``spatial_forces_in``: other applied forces (e.g. an adhesive), passed through
    ahead of the push. ``scale`` (1): the profile now (0 = no push). State: the onset time
    (+inf until triggered), latched by a periodic update; `delay` (drawn by the caller) is a
    constant of the episode.
    """

    def __init__(self, body_index, config: DisturbanceConfig, delay: float,
                 name: str = "disturbance"):
        super().__init__()
        self.set_name(name)
        config.__post_init__()
        self._cfg, self._body, self._delay = config, body_index, float(delay)
        self._signal = self.DeclareVectorInputPort("trigger_signal", 3)
        self._forces_in = self.DeclareAbstractInputPort(
            "spatial_forces_in", AbstractValue.Make([ExternallyAppliedSpatialForce()]))
        onset = self._delay if config.trigger == "time" else np.inf
        self._onset = self.DeclareDiscreteState(BasicVector([onset]))
        if config.trigger == "contact":
            self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._detect)
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_forces)
        self.DeclareVectorOutputPort("scale", 1, lambda c, out: out.SetAtIndex(0, self.scale(c)))

    def onset(self, context) -> float:
        """The time the push starts (+inf while not yet triggered)."""
        return float(context.get_discrete_state(self._onset).value()[0])

    def scale(self, context) -> float:
        return push_profile(context.get_time() - self.onset(context), self._cfg.rise_time,
                            self._cfg.hold_time)

    def _detect(self, context, discrete_state):
        if np.isfinite(self.onset(context)):
            return
        if np.linalg.norm(self._signal.Eval(context)) > self._cfg.trigger_force:
            discrete_state.set_value(self._onset, [context.get_time() + self._delay])

    def _calc_forces(self, context, output):
        forces = list(self._forces_in.Eval(context)) if self._forces_in.HasValue(context) else []
        push = ExternallyAppliedSpatialForce()
        push.body_index, push.p_BoBq_B = self._body, np.asarray(self._cfg.point, float)
        s = self.scale(context)
        push.F_Bq_W = SpatialForce(s * np.asarray(self._cfg.torque, float),
                                   s * np.asarray(self._cfg.force, float))
        output.set_value(forces + [push])
