"""Cartesian variable impedance control of one arm, gated between Phase I and Phase II."""


import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Demultiplexer, Multiplexer

from ..kernels import impedance_law, supervisor
from ..kernels.impedance_law import LAW, critical_damping  # noqa: F401 (critical_damping: API)
from ..kernels.serial_chain import serial_chain
from ..kernels.supervisor import COMMAND, LIMITS, SUPERVISOR, TRIP
from ..models.panda import TORQUE_LIMIT
from ..pose import POSE_DIM, rotation_from_6d
from .energy_tank import EnergyTankConfig
from .safety_limits import SafetyLimits


@dataclass
class VicParams:
    """Gains and limits of the variable impedance controller (per arm)."""

    # Phase I translational stiffness (x, y, z) [N/m] and rotational stiffness [N m/rad].
    k_base: list[float] = field(default_factory=lambda: [800.0, 800.0, 800.0])
    k_rotational: list[float] = field(default_factory=lambda: [40.0, 40.0, 40.0])
    # Phase II translational stiffness range: K = k_min + (k_max − k_min)·Φ_K per axis [N/m].
    k_min: float = 150.0
    k_max: float = 1500.0
    # Hard bounds every translational stiffness is clamped to [N/m].
    k_bounds: list[float] = field(default_factory=lambda: [0.0, 3000.0])
    # Damping ratio ζ of D(t) = 2ζ√(KΛ) (double diagonalisation).
    damping_ratio: float = 1.0
    # ‖F_ref‖ is clamped to this [N].
    force_limit: float = 40.0
    # g·F_ref may lead the reaction it presses against (the ``contact_force`` input) by at most
    # this per world axis [N] (``kernels.impedance_law.contact_bounded_force``); inf: unbounded.
    reflex_force_margin: float = 2.0
    # Joint torques are clamped to ± this fraction of the Panda's torque limits.
    torque_limit_scale: float = 1.0
    # Null-space posture stiffness [N m/rad] and damping [N m s/rad].
    nullspace_stiffness: float = 10.0
    nullspace_damping: float = 2.0
    # Add the Coriolis/centrifugal term C(q, v)·v to the gravity compensation.
    coriolis_compensation: bool = True

    def base_phi(self) -> list[float]:
        """The Φ_K that gives k_base: k_min + (k_max − k_min)·Φ = k_base (zeros if k_max = k_min)."""
        span = self.k_max - self.k_min
        return [(k - self.k_min) / span if span > 0 else 0.0 for k in self.k_base]

    def __post_init__(self):
        pairs = {"k_min/k_max": (self.k_min, self.k_max),
                 "nullspace gains": (self.nullspace_stiffness, self.nullspace_damping)}
        checks = [
            (len(self.k_base) == 3 and min(self.k_base) >= 0, "k_base", "3 values >= 0"),
            (len(self.k_rotational) == 3 and min(self.k_rotational) >= 0, "k_rotational",
             "3 values >= 0"),
            (0 <= self.k_min <= self.k_max, "k_min/k_max", "0 <= k_min <= k_max"),
            (len(self.k_bounds) == 2 and 0 <= self.k_bounds[0] <= self.k_bounds[1], "k_bounds",
             "[lower, upper] with 0 <= lower <= upper"),
            (self.damping_ratio >= 0, "damping_ratio", ">= 0"),
            (self.force_limit >= 0, "force_limit", ">= 0 N"),
            (self.reflex_force_margin >= 0, "reflex_force_margin", ">= 0 N (inf: unbounded)"),
            (0 < self.torque_limit_scale <= 1, "torque_limit_scale", "in (0, 1]"),
            (self.nullspace_stiffness >= 0 and self.nullspace_damping >= 0, "nullspace gains",
             ">= 0"),
        ]
        for ok, name, expected in checks:
            if not ok:
                raise ValueError(f"vic.{name} must be {expected}, got "
                                 f"{pairs[name] if name in pairs else getattr(self, name)}")


class ImpedanceLaw(LeafSystem):
    """The law and supervisor of ``VariableImpedanceController`` (see there), as one leaf.

    .. pydrake_system::

        name: ImpedanceLaw
        input_ports:
        - state
        - pose_target
        - x_reflex
        - F_ref
        - Phi_K
        - gate
        - contact_force
        - wrench (supervised)
        output_ports:
        - command
        - safe_stop (supervised)
        - trip (supervised)
        - tank_energy (supervised)

    ``command`` (layout ``COMMAND``) is the law at every evaluation (the compiled
    ``kernels.impedance_law.command``); the supervised leaf's periodic unrestricted update runs
    ``kernels.supervisor.update`` on it. ``safe_stop`` and ``trip`` are state output ports.
    """

    def __init__(self, control_plant: MultibodyPlant, tcp_frame: Frame, params: VicParams,
                 q_nominal: np.ndarray, name: str = "vic", *, safety: SafetyLimits | None = None,
                 tank: EnergyTankConfig | None = None, period: float | None = None):
        super().__init__()
        self.set_name("law")
        self._label = name  # the controller's name, in error messages
        if control_plant.num_positions() != 7 or control_plant.num_velocities() != 7:
            raise ValueError(f"the control plant must have 7 positions and velocities, got "
                             f"{control_plant.num_positions()} and {control_plant.num_velocities()}")
        self._safety = safety if safety is not None and safety.enabled else None
        self._tank = tank if tank is not None and tank.enabled else None
        self._supervised = self._safety is not None or self._tank is not None
        if self._supervised and not (period is not None and math.isfinite(period) and period > 0):
            raise ValueError(f"{name}: a supervised VIC (safety limits or an energy tank) needs "
                             f"period = the plant step > 0 s, got {period!r}")
        self._chain = serial_chain(control_plant, tcp_frame).packed()
        self._law, self._limits = self._gains(params, np.asarray(q_nominal, float).reshape(7),
                                              period)
        self._params = params
        self._state = self.DeclareVectorInputPort("state", 14)
        self._pose_target = self.DeclareVectorInputPort("pose_target", POSE_DIM)
        self._x_reflex = self.DeclareVectorInputPort("x_reflex", POSE_DIM)
        self._F_ref = self.DeclareVectorInputPort("F_ref", 3)
        self._Phi_K = self.DeclareVectorInputPort("Phi_K", 3)
        self._gate = self.DeclareVectorInputPort("gate", 1)
        self._contact_force = self.DeclareVectorInputPort("contact_force", 3)
        self._bounded = math.isfinite(params.reflex_force_margin)
        inputs = {port.ticket() for port in (self._state, self._pose_target, self._x_reflex,
                                             self._F_ref, self._Phi_K, self._gate,
                                             self._contact_force)}
        if not self._supervised:
            self._unsupervised = np.zeros(SUPERVISOR.size)
            self._command = self.DeclareVectorOutputPort("command", COMMAND.size,
                                                         self._calc_command, inputs)
        else:
            self._wrench = self.DeclareVectorInputPort("wrench", 6)
            initial = np.zeros(SUPERVISOR.size)
            initial[SUPERVISOR.k] = self._law[LAW.k_base]  # bounded at construction
            initial[SUPERVISOR.energy] = self._tank.initial_energy if self._tank is not None else 0.0
            self._s = self.DeclareDiscreteState(initial)
            self._tripped = self.DeclareDiscreteState(1)
            self._trip = self.DeclareDiscreteState(TRIP.size)
            state = {self.discrete_state_ticket(i) for i in (self._s, self._tripped)}
            self._command = self.DeclareVectorOutputPort("command", COMMAND.size,
                                                         self._calc_command, inputs | state)
        if not self._supervised:
            return
        self.DeclareStateOutputPort("safe_stop", self._tripped)
        self.DeclareStateOutputPort("trip", self._trip)
        self.DeclareVectorOutputPort(
            "tank_energy", 1, lambda c, o: o.SetAtIndex(
                0, c.get_discrete_state(self._s).GetAtIndex(SUPERVISOR.at("energy"))),
            {self.discrete_state_ticket(self._s)})
        # An unrestricted update, like the station's plant (sampled output ports): all of them
        # are computed from the same pre-step Context, so this one sees the state and torque of
        # the step the plant takes at this tick (and reuses the cached law), where a discrete
        # update would already see the plant's next state.
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _gains(self, p: VicParams, q_nominal: np.ndarray, period) -> tuple[np.ndarray, np.ndarray]:
        """The LAW and LIMITS vectors of the compiled law and supervisor."""
        tau_max = TORQUE_LIMIT * p.torque_limit_scale
        lower, upper = p.k_bounds
        k_rot = [float(k) for k in p.k_rotational]
        damping_bound = [math.inf] * 6
        s = self._safety
        if s is not None:
            tau_max = np.minimum(tau_max, s.joint_torque)
            upper = min(upper, s.stiffness[0])
            k_rot = [min(k, s.stiffness[1]) for k in k_rot]
            damping_bound = [s.damping[1]] * 3 + [s.damping[0]] * 3
        lower = min(lower, upper)
        law = np.zeros(LAW.size)
        law[LAW.k_base] = [min(max(float(k), lower), upper) for k in p.k_base]
        law[LAW.k_rotational] = k_rot
        law[LAW.k_rotational_request] = p.k_rotational
        values = dict(k_min=p.k_min, k_max=p.k_max, k_lower=lower, k_upper=upper,
                      damping_ratio=p.damping_ratio, force_limit=p.force_limit,
                      nullspace_stiffness=p.nullspace_stiffness,
                      nullspace_damping=p.nullspace_damping,
                      coriolis=float(p.coriolis_compensation), safety=float(s is not None),
                      tank=float(self._tank is not None),
                      tank_min_energy=self._tank.min_energy if self._tank is not None else 0.0,
                      reflex_force_bound=s.cartesian_force if s is not None else math.inf,
                      rate_step=s.torque_rate * period if s is not None else math.inf,
                      period=period or 0.0, force_margin=p.reflex_force_margin)
        for name, value in values.items():
            law[LAW.at(name)] = value
        law[LAW.q_nominal] = q_nominal
        law[LAW.tau_bound] = tau_max
        law[LAW.damping_bound] = damping_bound
        limits = np.zeros(LIMITS.size)
        for name in ("safety", "tank", "period"):
            limits[LIMITS.at(name)] = law[LAW.at(name)]
        limits[LIMITS.tau_bound] = tau_max
        if self._tank is not None:
            limits[LIMITS.at("max_energy")] = self._tank.max_energy
        if s is not None:
            limits[LIMITS.joint_torque] = s.joint_torque
            for name in ("torque_rate", "saturation_window", "cartesian_force", "measurement_window"):
                limits[LIMITS.at(name)] = getattr(s, name)
            limits[LIMITS.ee_velocity] = s.ee_velocity
            limits[LIMITS.stiffness] = s.stiffness
            limits[LIMITS.damping] = s.damping
        return law, limits

    @property
    def supervised(self) -> bool:
        return self._supervised

    def stiffness(self, g: float, Phi_K: np.ndarray | None) -> np.ndarray:
        """(6,) diagonal of K(t) without the tank: [rotational (3); translational (3)], bounded.
        Φ_K may be None if g = 0."""
        g = float(g)
        phi = np.zeros(3) if Phi_K is None else np.asarray(Phi_K, float)
        k = impedance_law.stiffness_request(self._law, g, phi)
        lower, upper = self._law[LAW.at("k_lower")], self._law[LAW.at("k_upper")]
        return np.concatenate([self._law[LAW.k_rotational], np.clip(k, lower, upper)])

    _NO_REFLEX = (np.zeros(POSE_DIM), np.zeros(3), np.zeros(3))
    _NO_FORCE = np.zeros(3)

    def _calc_command(self, context, output):
        x = self._state.Eval(context)
        target = self._pose_target.Eval(context)
        g = self._gate.Eval(context)[0]
        # The Phase I law reads none of the reflex outputs, so they are not evaluated then.
        x_reflex, F_ref, Phi_K = ((self._x_reflex.Eval(context), self._F_ref.Eval(context),
                                   self._Phi_K.Eval(context)) if g > 0.0 else self._NO_REFLEX)
        contact = self._NO_FORCE
        if g > 0.0 and self._bounded:
            if not self._contact_force.HasValue(context):
                raise RuntimeError(
                    f"{self._label}: input port 'contact_force' is not connected; with "
                    f"vic.reflex_force_margin = {self._params.reflex_force_margin} N the Phase II "
                    f"force is bounded by it (wire the gate's contact_force, or set the margin "
                    f"to inf)")
            contact = self._contact_force.Eval(context)
        if self._supervised:
            s = context.get_discrete_state(self._s).get_value()
            tripped = context.get_discrete_state(self._tripped).GetAtIndex(0) > 0.5
        else:
            s, tripped = self._unsupervised, False
        status = impedance_law.command(self._chain, self._law, x, target, g, x_reflex, F_ref,
                                       Phi_K, contact, s, tripped, output.get_mutable_value())
        if status != impedance_law.OK:
            self._raise(context, status, x, target)

    def _raise(self, context, status, x, target):
        if status == impedance_law.DEGENERATE_TARGET:
            rotation_from_6d(target[3:])  # raises ValueError naming the rotation
        port, value = ((self._state, x) if status == impedance_law.NON_FINITE_STATE
                       else (self._pose_target, target))
        raise RuntimeError(f"{self._label}: input port '{port.get_name()}' is not "
                           f"finite at t={context.get_time():.4f}: {value.tolist()}")

    def _update(self, context, state):
        wrench = self._wrench.Eval(context)
        if supervisor.update(self._limits, context.get_discrete_state(self._s).get_value(),
                             context.get_discrete_state(self._tripped).get_value(),
                             self._command.Eval(context), wrench, context.get_time(),
                             state.get_mutable_discrete_state(self._s).get_mutable_value(),
                             state.get_mutable_discrete_state(self._trip).get_mutable_value()):
            state.get_mutable_discrete_state(self._tripped).SetAtIndex(0, 1.0)


class VariableImpedanceController(Diagram):
    """τ = Jᵀ(K(t)·x̃ + D(t)·ẋ̃ + g·F_ref) − τ_g(q) + C(q,v)v + τ_null, for one arm.

    x̃ (6, ``[rotation; position]``, world frame) is the error to the target blended by the gate
    g ∈ [0, 1]: the chunk's ``pose_target`` in Phase I (g = 0), the reflex's ``x_reflex`` in
    Phase II (g = 1). The translational stiffness blends ``k_base`` and
    ``k_min + (k_max − k_min)·Φ_K`` by g, then is clamped to ``k_bounds``; the rotational
    stiffness is ``k_rotational``. D = 2ζ√(KΛ) with Λ = (J M⁻¹ Jᵀ)⁻¹ (see ``critical_damping``);
    ẋ̃ = −J v (targets are held, not moving). F_ref (3, world frame, force on the environment)
    is clamped to ``force_limit``, then bounded by the ``contact_force`` input (3, world frame:
    what the environment exerts on the hand, the held load taken out — the gate's
    ``contact_force``): it may lead that reaction by ``reflex_force_margin`` per axis, never
    push into free space (``kernels.impedance_law.contact_bounded_force``). τ_null pulls to ``q_nominal`` in the dynamically consistent
    null space; torques are clamped to the Panda's limits. The law is the compiled
    ``kernels.impedance_law.command``, on the arm's kinematics and dynamics read once from
    `control_plant` (``kernels.serial_chain``): no call into a plant Context at run time.

    Safe hold: if ``x_reflex``, ``F_ref``, ``Phi_K`` or ``gate`` are not all finite, the
    controller runs the Phase I law (g = 0) — it never outputs a non-finite torque. An
    ``x_reflex`` whose rotation is degenerate (e.g. the reflex's all-zero output before its
    first update) is replaced by ``pose_target``. A non-finite ``state`` or ``pose_target``
    raises RuntimeError naming the port; a degenerate ``pose_target`` rotation ValueError.

    Supervised (``safety`` and/or ``tank`` given, with the plant step as ``period``): a
    periodic update at ``period`` runs the supervisor (``kernels.supervisor``): the torque rate
    limiter's previous output, the limits' timers, the safe stop's latch (``safety_limits.py``:
    which limit, when, the value), the hold pose, and the energy tank (``energy_tank.py``) —
    the leaf's state groups ``supervisor`` (layout ``SUPERVISOR``), ``tripped`` (1) and
    ``trip`` (``TRIP``). Extra ports: ``wrench`` in (the wrist wrench the Cartesian force limit
    checks; required: connect zeros where no sensor is modelled), ``safe_stop`` (1, 1.0 once
    tripped: wire it to the gate's ``inhibit``), ``safety_status`` (6,
    ``safety_limits.decode_status``), ``tank_energy`` (1). A trip at update t takes effect from
    t on (the plant step at t has already used the pre-trip torque).

    A diagram of one leaf, ``law`` (``ImpedanceLaw``: the law computed in its ``command``
    output port, no added delay, and the supervisor's update), and C++ slices of its outputs:
    ``torque`` and ``stiffness`` are fields of ``command`` (layout ``COMMAND``), so the plant's
    pull of the torque at every step costs no Python call.

    .. pydrake_system::

        name: VariableImpedanceController
        input_ports:
        - state
        - pose_target
        - x_reflex
        - F_ref
        - Phi_K
        - gate
        - contact_force
        - wrench (supervised)
        output_ports:
        - torque
        - stiffness
        - command
        - safe_stop (supervised)
        - safety_status (supervised)
        - tank_energy (supervised)
    """

    def __init__(self, control_plant: MultibodyPlant, tcp_frame: Frame, params: VicParams,
                 q_nominal: np.ndarray, name: str = "vic", *, safety: SafetyLimits | None = None,
                 tank: EnergyTankConfig | None = None, period: float | None = None):
        super().__init__()
        builder = DiagramBuilder()
        self.law = builder.AddNamedSystem("law", ImpedanceLaw(
            control_plant, tcp_frame, params, q_nominal, name, safety=safety, tank=tank,
            period=period))
        for i in range(self.law.num_input_ports()):
            port = self.law.get_input_port(i)
            builder.ExportInput(port, port.get_name())
        fields = builder.AddNamedSystem("command_fields", Demultiplexer(
            [getattr(COMMAND, name).stop - getattr(COMMAND, name).start for name in COMMAND.names()]))
        builder.Connect(self.law.GetOutputPort("command"), fields.get_input_port())
        names = COMMAND.names()
        builder.ExportOutput(fields.get_output_port(names.index("tau")), "torque")
        builder.ExportOutput(fields.get_output_port(names.index("k")), "stiffness")
        builder.ExportOutput(self.law.GetOutputPort("command"), "command")
        if self.law.supervised:
            builder.ExportOutput(self.law.GetOutputPort("safe_stop"), "safe_stop")
            status = builder.AddNamedSystem("safety_status", Multiplexer([1, TRIP.size]))
            builder.Connect(self.law.GetOutputPort("safe_stop"), status.get_input_port(0))
            builder.Connect(self.law.GetOutputPort("trip"), status.get_input_port(1))
            builder.ExportOutput(status.get_output_port(), "safety_status")
            builder.ExportOutput(self.law.GetOutputPort("tank_energy"), "tank_energy")
        builder.BuildInto(self)
        self.set_name(name)

    @property
    def supervised(self) -> bool:
        return self.law.supervised

    def stiffness(self, g: float, Phi_K: np.ndarray | None) -> np.ndarray:
        """(6,) diagonal of K(t) without the tank (``ImpedanceLaw.stiffness``)."""
        return self.law.stiffness(g, Phi_K)
