"""The operator's force feedback: a person at a haptic master feels the contact and presses
deeper or eases off until the force is the one they mean.

The scripted master alone is open loop in force: it pushes the TCP a scripted depth into the
surface (``Segment.depth_profile``, the operator's intent), so the force a demonstration exerts
is whatever that depth gives against the surface's and the holding arm's compliance, and a push
on the object changes it unanswered. With feedback on, the contact arm's master is moved a
further depth δ along −``contact_axis`` (into the contact), integrated from the force error
while the contact is engaged:

    δ ← clip(δ + T·gain·(F* − F_n), −max_depth, max_depth),   F_n = (f − w_held) · contact_axis

with F* the task's target force, f the wrist force and w_held the weight of what the hand holds;
outside the contact segments, or before the first contact in them, δ relaxes to 0 over
``release_time``. Moved into joint space by the translational Jacobian at the master's
configuration (damped least squares), δ is part of the master the labels are taken from
(x_m, hence Δx and F_intent), as a human's correction would be.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem

# Damping of the least-squares inverse of the TCP's translational Jacobian [m].
_DLS_DAMPING = 1e-3


@dataclass
class ForceFeedbackConfig:
    """`gain` [m/(N·s)]: how fast the operator's depth follows the force error (0: off, the
    open-loop script; ≈ 0.015 closes the loop at ≈ 4 Hz against the ≈ 1.8 kN/m of the wipes);
    `max_depth` [m]: the largest correction either way; `release_time` [s]: how fast it relaxes
    out of contact; `period` [s]: the operator's update period."""

    gain: float = 0.0
    max_depth: float = 0.03
    release_time: float = 0.1
    period: float = 0.005

    def __post_init__(self):
        if not (self.gain >= 0 and self.max_depth > 0 and self.release_time > 0 and self.period > 0):
            raise ValueError(f"teleop.force_feedback needs gain >= 0, max_depth > 0, release_time > 0 "
                             f"and period > 0; got {self.gain}, {self.max_depth}, "
                             f"{self.release_time}, {self.period}")

    @property
    def enabled(self) -> bool:
        return self.gain > 0


class ForceFeedbackMaster(LeafSystem):
    """The contact arm's master with the operator's force correction (module docstring).

    .. pydrake_system::

        name: ForceFeedbackMaster
        input_ports:
        - master_state
        - wrench
        output_ports:
        - desired_state
        - depth

    ``master_state`` (14): the scripted master [q; v]. ``wrench`` (6): the arm's wrist wrench
    [τ; f], world frame. ``desired_state`` (14): [q + δq; v], δq = J_v⁺·(−axis·δ).
    ``depth`` (1): δ [m]. State (discrete, updated every `period`): δ, whether the contact
    has been engaged in the current window, and δq (7), J_v⁺ taken at the update. `windows`: the (start, end) times [s] of the
    contact segments; `threshold` [N]: the force on the wrist that engages the contact.
    """

    def __init__(self, config: ForceFeedbackConfig, control_plant, tcp, contact_axis, goal_force: float,
                 held_weight, windows, threshold: float):
        super().__init__()
        config.__post_init__()
        axis = np.asarray(contact_axis, float)
        if axis.shape != (3,) or not np.isclose(np.linalg.norm(axis), 1.0):
            raise ValueError(f"contact_axis must be a unit 3-vector, got {contact_axis}")
        if not (np.isfinite(goal_force) and goal_force > 0):
            raise ValueError(f"goal_force must be > 0 N, got {goal_force}")
        self._cfg, self._axis, self._goal = config, axis, float(goal_force)
        self._held = np.asarray(held_weight, float).reshape(3)
        self._windows = [(float(a), float(b)) for a, b in windows]
        self._threshold = float(threshold)
        # A scratch context for the Jacobian: positions are set before every use, nothing is
        # carried between calls.
        self._plant, self._tcp = control_plant, tcp
        self._plant_context = control_plant.CreateDefaultContext()
        self._master = self.DeclareVectorInputPort("master_state", 14)
        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        self._state = self.DeclareDiscreteState(BasicVector(np.zeros(9)))  # δ, engaged, δq (7)
        self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._update)
        self.DeclareVectorOutputPort("desired_state", 14, self._calc_desired,
                                     prerequisites_of_calc={self.xd_ticket(), self._master.ticket()})
        self.DeclareVectorOutputPort("depth", 1, lambda c, out: out.SetAtIndex(0, self.depth(c)),
                                     prerequisites_of_calc={self.xd_ticket()})

    def depth(self, context) -> float:
        return float(context.get_discrete_state(self._state).value()[0])

    def normal_force(self, context) -> float:
        """F_n [N]: the wrist force along the contact axis, the held weight taken out."""
        return float((self._wrench.Eval(context)[3:] - self._held) @ self._axis)

    def _in_window(self, t: float) -> bool:
        return any(a <= t < b for a, b in self._windows)

    def _update(self, context, discrete_state):
        delta, engaged = context.get_discrete_state(self._state).value()[:2]
        T, cfg = self._cfg.period, self._cfg
        if not self._in_window(context.get_time()):
            delta, engaged = delta * max(0.0, 1.0 - T / cfg.release_time), 0.0
        else:
            force = self.normal_force(context)
            engaged = 1.0 if engaged or force > self._threshold else 0.0
            if engaged:
                delta = float(np.clip(delta + T * cfg.gain * (self._goal - force), -cfg.max_depth,
                                      cfg.max_depth))
            else:
                delta *= max(0.0, 1.0 - T / cfg.release_time)
        dq = np.zeros(7)
        if delta != 0.0:  # the joint offset, at the master's configuration now
            self._plant.SetPositions(self._plant_context, self._master.Eval(context)[:7])
            world = self._plant.world_frame()
            J = self._plant.CalcJacobianTranslationalVelocity(
                self._plant_context, JacobianWrtVariable.kQDot, self._tcp, np.zeros(3), world, world)
            dq = J.T @ np.linalg.solve(J @ J.T + _DLS_DAMPING ** 2 * np.eye(3), -self._axis * delta)
        discrete_state.set_value(self._state, np.concatenate([[delta, engaged], dq]))

    def _calc_desired(self, context, output):
        x = self._master.Eval(context)
        dq = context.get_discrete_state(self._state).value()[2:]
        output.SetFromVector(np.concatenate([x[:7] + dq, x[7:]]))
