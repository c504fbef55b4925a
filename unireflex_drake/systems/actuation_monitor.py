"""An observer of the joint torques an arm's plant receives, at every plant step: how many
steps carried a non-finite torque, and the largest torque and torque rate relative to the
Panda's limits (``controllers.safety``). It changes nothing; a fault campaign reads it to check,
step by step rather than at the rollout's sampling, that no torque the controllers send breaks
those limits (``faults.monitor_actuation``).

.. pydrake_system::

    name: actuation_monitor
    input_ports:
    - torque
    output_ports:
    - monitor

``torque`` (7,): what the plant's actuation input receives. ``monitor`` (MONITOR_SIZE,):
[steps, non-finite steps, max_i |τ_i| / τ_max_i, max_i |τ_i(k) − τ_i(k−1)| / (dt · τ̇_max),
first time a limit was exceeded (−1: never)], the two ratios over every finite step (1.0 is at
the limit; a small tolerance belongs to the reader).
"""

import numpy as np
from pydrake.systems.framework import LeafSystem

STEPS, NONFINITE, TORQUE_RATIO, RATE_RATIO, FIRST_EXCESS = range(5)
MONITOR_SIZE = 5
EXCESS_TOLERANCE = 1e-6  # relative: a torque exactly at its clamp is within the limit


class ActuationMonitor(LeafSystem):
    """Observes one arm's torque command at the plant period (module docstring)."""

    def __init__(self, torque_limit, torque_rate: float, period: float,
                 name: str = "actuation_monitor"):
        super().__init__()
        self.set_name(name)
        self._limit = np.asarray(torque_limit, float)
        if self._limit.shape != (7,) or not (self._limit > 0).all():
            raise ValueError(f"torque_limit = {torque_limit!r}; expected 7 limits > 0 [N m]")
        if not (torque_rate > 0 and period > 0):
            raise ValueError(f"torque_rate = {torque_rate!r}, period = {period!r}; expected > 0")
        self._max_step = float(torque_rate) * float(period)  # [N m] per step
        self._in = self.DeclareVectorInputPort("torque", 7)
        initial = np.zeros(MONITOR_SIZE)
        initial[FIRST_EXCESS] = -1.0
        self._stats = self.DeclareDiscreteState(initial)
        self._previous = self.DeclareDiscreteState(np.full(7, np.nan))  # NaN: no step yet
        self.DeclareVectorOutputPort(
            "monitor", MONITOR_SIZE,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._stats).value()),
            {self.discrete_state_ticket(self._stats)})
        # Unrestricted, like the plant's step and the VIC's supervisor: all three read the same
        # pre-step Context, so this sees the torque the plant's step at this tick applies (a
        # discrete update would run after them, on a torque other updates may still change).
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._observe)

    def _observe(self, context, state):
        tau = np.asarray(self._in.Eval(context), float)
        stats = context.get_discrete_state(self._stats).value().copy()
        previous = context.get_discrete_state(self._previous).value()
        stats[STEPS] += 1
        if not np.isfinite(tau).all():
            stats[NONFINITE] += 1
            excess = True
        else:
            torque = float(np.max(np.abs(tau) / self._limit))
            rate = (float(np.max(np.abs(tau - previous))) / self._max_step
                    if np.isfinite(previous).all() else 0.0)
            stats[TORQUE_RATIO] = max(stats[TORQUE_RATIO], torque)
            stats[RATE_RATIO] = max(stats[RATE_RATIO], rate)
            excess = max(torque, rate) > 1.0 + EXCESS_TOLERANCE
        if excess and stats[FIRST_EXCESS] < 0:
            stats[FIRST_EXCESS] = context.get_time()
        state.get_mutable_discrete_state(self._stats).SetFromVector(stats)
        state.get_mutable_discrete_state(self._previous).SetFromVector(tau)
