"""When an arm's contact gate may switch at all: not while a wrist reading cannot be a contact."""

from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from .contact_gate import ContactGateParams

_CLOSED, _CHANGED_AT = 0, 1  # the discrete state: last gripper command (0/1), time it changed


class GateArming(LeafSystem):
    """The ``inhibit`` input of one arm's ContactGate: 1 while the gate must stay (or go) off.

    .. pydrake_system::

        name: gate_arming
        input_ports:
        - gripper_target
        - safe_stop (optional)
        output_ports:
        - inhibit

    ``inhibit`` = 1 before ``arm_after`` (start-up), within ``grasp_settle`` of a change of the
    gripper command (above / below 0.5; the arm closing a grasp on, or releasing, its tool), or
    while ``safe_stop`` > 0.5 (the VIC's latched safe stop: gate to 0); else 0. A wrist sensor
    reads these as forces — the hand's inertia while the arm accelerates, the grasp's impulse —
    and a gate that took them for contact would hand a free arm to the reflex. A periodic
    update at ``params.period`` records the command and when it last changed (the first command
    seen is the starting state, not a change); the output reads that state, the time and
    ``safe_stop`` (unconnected: 0).
    """

    def __init__(self, params: ContactGateParams, name: str = "gate_arming"):
        super().__init__()
        params.__post_init__()
        self.set_name(name)
        self._arm_after, self._settle = params.arm_after, params.grasp_settle
        self._gripper = self.DeclareVectorInputPort("gripper_target", 1)
        self._safe_stop = self.DeclareVectorInputPort("safe_stop", 1)
        self._state = self.DeclareDiscreteState([-1.0, -float("inf")])  # −1: no command seen yet
        self.DeclarePeriodicDiscreteUpdateEvent(params.period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "inhibit", 1, self._calc_inhibit,
            {self.time_ticket(), self.discrete_state_ticket(self._state), self._safe_stop.ticket()})

    def _update(self, context: Context, state: DiscreteValues) -> None:
        closed = float(self._gripper.Eval(context)[0] > 0.5)
        last, changed_at = context.get_discrete_state(self._state).value()
        if last < 0.0:  # the first command is the starting grasp state, not a change
            state.set_value(self._state, [closed, changed_at])
        elif closed != last:
            state.set_value(self._state, [closed, context.get_time()])

    def _calc_inhibit(self, context: Context, output: BasicVector) -> None:
        t = context.get_time()
        changed_at = context.get_discrete_state(self._state).GetAtIndex(_CHANGED_AT)
        stop = self._safe_stop.HasValue(context) and self._safe_stop.Eval(context)[0] > 0.5
        output.SetAtIndex(0, float(stop or t < self._arm_after or t - changed_at < self._settle))
