"""Contact-triggered phase gate (paper §"Contact-Triggered Phase Gating").

Phase I (g = 0) tracks the frozen policy's pose chunk; Phase II (g = 1) regulates ``F_ref`` with the
stiffness implied by ``Φ_K``. ``ContactGate`` decides which phase we are in from the wrist wrench and
blends between them without a step in commanded torque:

    detection signal   r_k = ‖diag(w) · f_k‖                     f_k: force part of the wrench
    low-pass           y_k = y_{k-1} + α (r_k − y_{k-1}),   α = 1 − exp(−period / τ)   (α = 1 if τ = 0)
    hysteresis         candidate "on"  while out of contact:  y_k > force_on
                       candidate "off" while in contact:      y_k < force_off
    debounce           the flag flips once the candidate has held at every update over the last
                       ``debounce_on`` (``debounce_off``) seconds, ends included; any miss restarts it
    ramp               s_k = s_{k-1} moved toward the flag c_k by at most period / ramp_time
    gate               g_k = smoothstep(s_k) = 3 s_k² − 2 s_k³

Slope bound: smoothstep has |dg/ds| = 6 s (1 − s) ≤ 1.5, so for every update
``|Δg| ≤ 1.5 · |Δs| ≤ 1.5 · period / ramp_time`` (0.0075 per update at the defaults, attained
only at s = 1/2). g is C¹ in s and stays in [0, 1] because s does.
"""

import dataclasses
import math

import numpy as np
from numba import njit
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

# Layout of the single discrete-state group (one vector so one update writes it atomically).
FILTERED_FORCE = 0  # y: low-pass filtered detection signal [N]
IN_CONTACT = 1  # c: debounced contact flag, exactly 0.0 or 1.0
DEBOUNCE_TIMER = 2  # n·period: how long the pending flip's candidate condition has held [s]
RAMP_PHASE = 3  # s ∈ [0, 1]: ramp phase, g = smoothstep(s)
NONFINITE_COUNT = 4  # updates that read a non-finite wrench (``on_nonfinite_wrench: hold``)
FIRST_NONFINITE_TIME = 5  # time of the first of them [s]; −1 if none
STATE_SIZE = 6
# With arming (``ContactGate(arming=True)``), three more entries: the last grasp status seen
# (0/1, −1 before the first), when it last changed [s], and 1.0 if the last update was held off.
LAST_HELD, HELD_CHANGED_AT, HELD_OFF = 6, 7, 8
ARMED_STATE_SIZE = 9
NONFINITE_MODES = ("raise", "hold")

WRENCH_SIZE = 6  # Drake spatial-force order [τ(3); f(3)]
FORCE = slice(3, 6)


@njit(cache=True)
def smoothstep(s: float) -> float:
    """3s² − 2s³ on [0, 1]: C¹, zero slope at both ends, max slope 1.5 at s = 0.5."""
    return s * s * (3.0 - 2.0 * s)


@dataclasses.dataclass
class ContactGateParams:
    """Parameters of :class:`ContactGate`; validated on construction and again by the gate
    (``yaml_load_typed`` assigns fields after construction)."""

    # Update period of the gate [s]; the plant runs at 1 kHz by default (DESIGN §2).
    period: float = 0.001
    # Weights (w_x, w_y, w_z) on the world-frame force components; detection signal = ‖diag(w)·f‖.
    # Use e.g. (0, 0, 1) to detect contact only along the task-relevant (surface-normal) axis.
    axis_weights: list[float] = dataclasses.field(default_factory=lambda: [1.0, 1.0, 1.0])
    # Detection signal above which contact becomes a candidate [N].
    force_on: float = 5.0
    # Detection signal below which release becomes a candidate [N]; 0 < force_off < force_on.
    force_off: float = 2.5
    # The signal must stay above force_on this long before contact is declared [s]; 0 = at once.
    debounce_on: float = 0.02
    # The signal must stay below force_off this long before release is declared [s]; 0 = at once.
    debounce_off: float = 0.05
    # Time for g to ramp 0 → 1 (and 1 → 0) [s]; at least one period so g never steps.
    ramp_time: float = 0.2
    # Time constant of the first-order low-pass on the detection signal [s]; 0 = no filter.
    filter_time_constant: float = 0.005
    # A non-finite wrench: "raise" (RuntimeError naming the port, value and time) or "hold"
    # (keep the state, count it: a dead sensor must not stop a parallel evaluation).
    on_nonfinite_wrench: str = "raise"
    # Arming (``ContactGate(arming=True)``, as the diagram builds it): the gate is held off for
    # the first `arm_after` s (start-up transients: the arm accelerating to its first chunk, held
    # objects settling in their grasps) and for `grasp_settle` s after each change of the arm's
    # grasp status (the grasp closing on, or letting go of, its tool) — wrist readings there are
    # the arm's own inertia and the grasp, never a task contact [s].
    arm_after: float = 1.0
    grasp_settle: float = 0.3

    def __post_init__(self):
        for name in ("period", "force_on", "force_off", "debounce_on", "debounce_off", "ramp_time",
                     "filter_time_constant", "arm_after", "grasp_settle"):
            setattr(self, name, _as_finite_float(name, getattr(self, name)))
        self.axis_weights = list(_as_weights(self.axis_weights))
        if self.on_nonfinite_wrench not in NONFINITE_MODES:
            raise ValueError(f"ContactGateParams.on_nonfinite_wrench={self.on_nonfinite_wrench!r}"
                             f" must be one of {NONFINITE_MODES}")
        if not self.period > 0.0:
            raise ValueError(f"ContactGateParams.period={self.period!r} must be > 0 s")
        if not self.force_on > 0.0:
            raise ValueError(f"ContactGateParams.force_on={self.force_on!r} must be > 0 N")
        if not 0.0 < self.force_off < self.force_on:
            raise ValueError(
                f"ContactGateParams.force_off={self.force_off!r} must lie in (0, force_on) ="
                f" (0, {self.force_on!r}) N so that the hysteresis band is non-empty")
        for name in ("debounce_on", "debounce_off", "filter_time_constant", "arm_after", "grasp_settle"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"ContactGateParams.{name}={getattr(self, name)!r} must be >= 0 s")
        if not self.ramp_time >= self.period:
            raise ValueError(
                f"ContactGateParams.ramp_time={self.ramp_time!r} must be >= period={self.period!r} s"
                " (a shorter ramp would step g in one update)")

    @property
    def max_gate_step(self) -> float:
        """Bound on |Δg| per update: 1.5 · period / ramp_time."""
        return 1.5 * self.period / self.ramp_time


def _as_finite_float(name: str, value) -> float:
    if isinstance(value, bool):
        raise ValueError(f"ContactGateParams.{name}={value!r} must be a finite number, not a bool")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"ContactGateParams.{name}={value!r} must be a finite number") from None
    if not math.isfinite(x):
        raise ValueError(f"ContactGateParams.{name}={value!r} must be a finite number")
    return x


def _as_weights(value) -> tuple[float, float, float]:
    expected = f"ContactGateParams.axis_weights={value!r} must be 3 finite weights >= 0, not all zero"
    try:
        w = tuple(float(v) for v in value if not isinstance(v, bool))
    except (TypeError, ValueError):
        raise ValueError(expected) from None
    if len(w) != 3 or not all(math.isfinite(x) and x >= 0.0 for x in w) or max(w) <= 0.0:
        raise ValueError(expected)
    return w


class ContactGate(LeafSystem):
    """Contact detection from the wrist wrench (hysteresis + debounce) and a slope-bounded gate.

    .. pydrake_system::

        name: contact_gate
        input_ports:
        - wrench
        - inhibit (optional)
        - held (arming only)
        output_ports:
        - gate
        - in_contact
        - filtered_force
        - contact_force
        - held_off (arming only)

    - ``wrench`` (6): wrist wrench in the world frame, Drake spatial-force order [τ(3); f(3)], tool
      gravity already removed. Only the force part is used.
    - ``inhibit`` (1, optional): above 0.5 the contact flag is forced off (no debounce) and s
      ramps to 0 at the usual bounded slope — the safe stop's "gate to 0". Unconnected: 0.
    - ``held`` (1, with ``arming=True``): 1 while the arm's grasp is closed (the station's
      ``{arm}.grasp_status``; see Arming).
    - ``gate`` (1): g ∈ [0, 1]; 0 = Phase I (pose tracking), 1 = Phase II (force regulation). A
      state output port (no Python call to read it).
    - ``in_contact`` (1): debounced contact flag, 0.0 or 1.0.
    - ``filtered_force`` (1): the low-pass filtered detection signal y [N].
    - ``contact_force`` (3): the force the environment exerts on the hand, world frame [N], the
      held load taken out, through the same low-pass as y (a state output port) — what the
      VIC bounds the Phase II force by (``VicParams.reflex_force_margin``).
    - ``held_off`` (1, with ``arming=True``): 1.0 if the last update was inhibited (the
      ``inhibit`` input or arming), else 0.0.

    A periodic discrete update at ``params.period`` (offset 0) reads ``wrench`` and advances the
    state (filtered force, contact flag, debounce timer, ramp phase s, and g = smoothstep(s) in a
    group of its own); the outputs only read the state, so there is no direct feedthrough and a
    contact seen at update k shows at the outputs from time k·period on. The algorithm and the
    bound |Δg| ≤ 1.5·period/ramp_time per update are in the module docstring. At the default
    parameters a step in force above ``force_on`` is declared contact ``debounce_on`` (+ the
    filter's crossing time) later, and g reaches 1 a further ``ramp_time − period`` after that
    (s already moves in the update that declares contact).

    Load setting (``held_weight``, with arming): while ``held``, the weight of what the hand holds
    (world frame [N], m·g of the object it grasps) is taken out of the force first, as a
    robot's load setting does — without it the gate read a held 1 kg support as 10.8 N of
    contact and sat open for whole episodes with no contact at all.

    Arming (``arming=True``, as the diagram builds it): the update at t also counts as inhibited
    while t < ``params.arm_after`` (start-up) or within ``params.grasp_settle`` of a change of
    ``held`` (above / below 0.5) seen at an earlier update — a wrist sensor reads the hand's
    inertia while the arm accelerates, and the grasp's impulse as it closes on (or lets go of)
    its object, as forces; a gate that took them for contact would hand a free arm to the
    reflex. The grasp status marks the moment the grasp closes, which the gripper command only
    precedes (by as long as the hand takes to reach the grasp pose). The first status seen is
    the starting grasp state, not a change.

    A non-finite wrench raises RuntimeError naming the port, the values and the time, or with
    ``on_nonfinite_wrench: hold`` leaves the state as it was (the inhibit ramp still runs) and
    counts the sample (state entries NONFINITE_COUNT and FIRST_NONFINITE_TIME).

    The station's ``wrench`` reads +m_hand·g (≈ 7.16 N up) until the plant's first step (its
    sampled reaction forces are zero before that). The gate never sees it in a diagram: the
    plant steps in an unrestricted update, before the discrete updates of the same tick, so
    the gate's first update at t = 0 already reads the first step's wrench (tested).
    """

    def __init__(self, params: ContactGateParams | None = None, *, name: str = "contact_gate",
                 arming: bool = False, held_weight=(0.0, 0.0, 0.0)):
        super().__init__()
        self._params = params if params is not None else ContactGateParams()
        if not isinstance(self._params, ContactGateParams):
            raise TypeError(f"params must be a ContactGateParams, got {type(self._params).__name__}")
        self._params.__post_init__()  # re-validate: fields may have been set after construction
        p = self._params  # only constants live on self, never state
        self._weights = tuple(p.axis_weights)
        self._alpha = 1.0 if p.filter_time_constant == 0.0 else -math.expm1(
            -p.period / p.filter_time_constant)
        self._ramp_step = p.period / p.ramp_time
        self._constants = np.array([p.period, p.force_on, p.force_off, p.debounce_on,
                                    p.debounce_off, self._alpha, self._ramp_step, p.arm_after,
                                    p.grasp_settle])  # _gate_step's, in its order
        self._arming = bool(arming)
        self._held_weight = tuple(float(w) for w in held_weight)
        if len(self._held_weight) != 3 or not all(map(math.isfinite, self._held_weight)):
            raise ValueError(f"held_weight must be 3 finite numbers [N], got {held_weight!r}")
        if any(self._held_weight) and not self._arming:
            raise ValueError("held_weight needs arming=True (the held status comes with it)")
        self.set_name(name)

        self._wrench = self.DeclareVectorInputPort("wrench", WRENCH_SIZE)
        self._inhibit = self.DeclareVectorInputPort("inhibit", 1)
        if self._arming:
            self._held = self.DeclareVectorInputPort("held", 1)
        initial = np.zeros(ARMED_STATE_SIZE if self._arming else STATE_SIZE)  # free, g = 0
        initial[FIRST_NONFINITE_TIME] = -1.0
        if self._arming:
            initial[LAST_HELD], initial[HELD_CHANGED_AT] = -1.0, -math.inf
        self._state_index = self.DeclareDiscreteState(initial)
        self._gate_index = self.DeclareDiscreteState(1)  # g = smoothstep(s)
        self._force_index = self.DeclareDiscreteState(3)  # low-passed contact force [N]
        self.DeclarePeriodicDiscreteUpdateEvent(p.period, 0.0, self._update)
        state_ticket = {self.discrete_state_ticket(self._state_index)}
        self.DeclareStateOutputPort("gate", self._gate_index)
        self.DeclareStateOutputPort("contact_force", self._force_index)
        self.DeclareVectorOutputPort("in_contact", 1, self._calc_in_contact,
                                     prerequisites_of_calc=state_ticket)
        self.DeclareVectorOutputPort("filtered_force", 1, self._calc_filtered_force,
                                     prerequisites_of_calc=state_ticket)
        if self._arming:
            self.DeclareVectorOutputPort(
                "held_off", 1, lambda c, o: o.SetAtIndex(0, self._state(c)[HELD_OFF]),
                prerequisites_of_calc=state_ticket)

    @property
    def params(self) -> ContactGateParams:
        return self._params

    # --- discrete update ------------------------------------------------------------------------
    # At 1 kHz per arm, right after a plant step: the detection signal r = ‖diag(w)·f‖ is
    # Python's math.hypot (bit-identical to before), the state machine the compiled
    # ``_gate_step``, reading and writing the state's buffers in place.
    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        inhibit = self._inhibit.HasValue(context) and self._inhibit.Eval(context)[0] > 0.5
        held = self._held.Eval(context)[0] if self._arming else 0.0
        wrench = self._wrench.Eval(context)
        finite, fx, fy, fz, r = _detection_signal(wrench.tolist(), held, self._held_weight,
                                                  self._weights)
        if finite:
            force = discrete_state.get_mutable_vector(self._force_index).get_mutable_value()
            a = self._alpha
            force[0] += a * (fx - force[0])
            force[1] += a * (fy - force[1])
            force[2] += a * (fz - force[2])
        else:
            self._on_nonfinite_wrench(context, wrench)  # raises unless "hold"
        g = _gate_step(self._constants, context.get_discrete_state(self._state_index).get_value(),
                       r, finite, inhibit, held, context.get_time(), self._arming,
                       discrete_state.get_mutable_vector(self._state_index).get_mutable_value())
        if g >= 0.0:
            discrete_state.get_mutable_vector(self._gate_index).SetAtIndex(0, g)

    def _on_nonfinite_wrench(self, context: Context, wrench: np.ndarray) -> None:
        if self._params.on_nonfinite_wrench == "hold":
            return
        raise RuntimeError(
            f"{self.get_name()}: input port 'wrench' has non-finite values {wrench.tolist()}"
            f" at t={context.get_time():.6f} s")

    # --- outputs (read the state only) ----------------------------------------------------------
    def _state(self, context: Context) -> np.ndarray:
        return context.get_discrete_state(self._state_index).get_value()

    def _calc_in_contact(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, self._state(context)[IN_CONTACT])

    def _calc_filtered_force(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, self._state(context)[FILTERED_FORCE])


@njit(cache=True)
def _gate_step(constants, x, r, finite, inhibit, held, t, arming, out):
    """One update (module docstring): writes the next state into `out` (x's layout) from the
    state `x`, the detection signal r (unused if not `finite`), the inhibit input and, with
    `arming`, the grasp status `held` at time t; returns g = smoothstep(s), or −1 where a
    non-finite sample is held (the state kept, counted; g unchanged). `constants`: (period,
    force_on, force_off, debounce_on, debounce_off, α, ramp step, arm_after, grasp_settle)."""
    period, force_on, force_off, debounce_on, debounce_off = constants[:5]
    alpha, ramp_step, arm_after, grasp_settle = constants[5:9]
    out[:] = x
    y, c, timer, s, bad, first_bad = x[0], x[1], x[2], x[3], x[4], x[5]
    if arming:  # held off at start-up and within the settle time of a grasp change seen before
        held_off = t < arm_after or t - x[HELD_CHANGED_AT] < grasp_settle
        h = 1.0 if held > 0.5 else 0.0
        if x[LAST_HELD] < 0.0:  # the first status is the starting grasp state, not a change
            out[LAST_HELD] = h
        elif h != x[LAST_HELD]:
            out[LAST_HELD], out[HELD_CHANGED_AT] = h, t
        inhibit = held_off or inhibit
        out[HELD_OFF] = 1.0 if inhibit else 0.0
    if not finite:
        bad, first_bad = bad + 1.0, first_bad if bad > 0.0 else t
    else:
        y = y + alpha * (r - y)  # low-pass
        # Hysteresis + debounce. timer = n·period for n consecutive updates meeting the
        # candidate condition; flip once those n updates span debounce: (n − 1)·period ≥ debounce.
        if c == 0.0:
            candidate, debounce = y > force_on, debounce_on
        else:
            candidate, debounce = y < force_off, debounce_off
        timer = timer + period if candidate else 0.0
        if candidate and timer - period >= debounce - 1e-9 * period:
            c, timer = 1.0 - c, 0.0
    if inhibit:
        c, timer = 0.0, 0.0
    elif not finite:  # hold
        out[0], out[1], out[2], out[3], out[4], out[5] = y, c, timer, s, bad, first_bad
        return -1.0
    # Ramp s toward the (new) flag; snap when within one step so s hits 0/1 exactly.
    delta = c - s
    if abs(delta) <= ramp_step * (1.0 + 1e-9):
        s = c
    else:
        s = s + math.copysign(ramp_step, delta)
    out[0], out[1], out[2], out[3], out[4], out[5] = y, c, timer, s, bad, first_bad
    return smoothstep(s)


def _detection_signal(w, held, held_weight, weights):
    """(finite, fx, fy, fz, r) of a wrench `w` (6, a list): the force with the held load taken
    out while `held` (the load setting: what the hand holds weighs on the sensor) and the
    detection signal r = ‖diag(weights)·f‖ (Python's math.hypot; NaN where `w` is not finite)."""
    _, _, _, fx, fy, fz = w
    if not (math.isfinite(w[0]) and math.isfinite(w[1]) and math.isfinite(w[2])
            and math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
        return False, fx, fy, fz, math.nan
    if held > 0.5:
        fx, fy, fz = fx - held_weight[0], fy - held_weight[1], fz - held_weight[2]
    return True, fx, fy, fz, math.hypot(weights[0] * fx, weights[1] * fy, weights[2] * fz)


def gate_trajectory(params: ContactGateParams, wrench: np.ndarray, held: np.ndarray,
                    held_weight=(0.0, 0.0, 0.0), t0: float = 0.0) -> np.ndarray:
    """(N,) g of an armed gate run offline over a logged `wrench` (N, 6) and grasp status
    `held` (N,) sampled every ``params.period`` from `t0` — what the gate would have said
    during a recorded demonstration (Stage II's ``{arm}.gate`` feedback), by the same update."""
    gate = ContactGate(params, arming=True, held_weight=held_weight)
    x = gate.CreateDefaultContext().get_discrete_state(0).get_value().copy()
    out, g = np.empty(len(wrench)), 0.0
    for k, (w, h) in enumerate(zip(np.asarray(wrench, float), np.asarray(held, float))):
        finite, _, _, _, r = _detection_signal(w.tolist(), h, gate._held_weight, gate._weights)
        nxt = np.empty_like(x)
        value = _gate_step(gate._constants, x, r, finite, False, float(h), t0 + k * params.period,
                           True, nxt)
        g = value if value >= 0.0 else g
        out[k], x = g, nxt
    return out
