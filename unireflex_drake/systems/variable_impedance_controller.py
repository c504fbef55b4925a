"""Cartesian variable impedance control of one arm, gated between Phase I and Phase II."""


import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import inv
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable
from pydrake.systems.framework import LeafSystem

from ..models.panda import TORQUE_LIMIT
from ..pose import POSE_DIM, pose_error
from .energy_tank import EnergyTankConfig, guarded_stiffness, tank_update
from .safety_limits import CODE, STATUS_SIZE, SafetyLimits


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
    # Joint torques are clamped to ± this fraction of the Panda's torque limits.
    torque_limit_scale: float = 1.0
    # Null-space posture stiffness [N m/rad] and damping [N m s/rad].
    nullspace_stiffness: float = 10.0
    nullspace_damping: float = 2.0
    # Add the Coriolis/centrifugal term C(q, v)·v to the gravity compensation.
    coriolis_compensation: bool = True

    def __post_init__(self):
        checks = [
            (len(self.k_base) == 3 and min(self.k_base) >= 0, "k_base", "3 values >= 0"),
            (len(self.k_rotational) == 3 and min(self.k_rotational) >= 0, "k_rotational",
             "3 values >= 0"),
            (0 <= self.k_min <= self.k_max, "k_min/k_max", "0 <= k_min <= k_max"),
            (len(self.k_bounds) == 2 and 0 <= self.k_bounds[0] <= self.k_bounds[1], "k_bounds",
             "[lower, upper] with 0 <= lower <= upper"),
            (self.damping_ratio >= 0, "damping_ratio", ">= 0"),
            (self.force_limit >= 0, "force_limit", ">= 0 N"),
            (0 < self.torque_limit_scale <= 1, "torque_limit_scale", "in (0, 1]"),
            (self.nullspace_stiffness >= 0 and self.nullspace_damping >= 0, "nullspace gains",
             ">= 0"),
        ]
        for ok, name, expected in checks:
            if not ok:
                raise ValueError(f"vic.{name} must be {expected}, got "
                                 f"{getattr(self, name, (self.k_min, self.k_max))}")


def critical_damping(k: np.ndarray, Lambda_inv: np.ndarray, zeta: float) -> np.ndarray:
    """D = 2ζ·√(KΛ): the SPD matrix with D Λ⁻¹ D = 4ζ² K, for diagonal K = diag(k) ≥ 0.

    This is the damping of the double diagonalisation of Albu-Schäffer et al. ("Cartesian
    impedance control of redundant robots: recent results with the DLR-light-weight-arms",
    ICRA 2003) — every mode of the mass-spring system (Λ, K) gets damping ratio ζ — computed
    without inverting Λ: with S = √K and S Λ⁻¹ S = V C Vᵀ, D = 2ζ S V C^(-1/2) Vᵀ S.
    (Stiffnesses below 1e-9 are floored there; their damping tends to 0 with them.)"""
    sqrt_k = np.sqrt(np.maximum(k, 1e-9))
    c, V = np.linalg.eigh(sqrt_k[:, None] * Lambda_inv * sqrt_k[None, :])
    W = sqrt_k[:, None] * V  # S V
    return (W * (2.0 * zeta / np.sqrt(c))) @ W.T


# Layout of the supervisor's discrete state (one vector, so one update writes it atomically).
S_PRIMED = 0  # 1.0 once the first update has run (the rate limiter then has a previous torque)
S_TAU = slice(1, 8)  # torque output at the last update [N m]
S_FORCE_TIME = 8  # how long ‖wrist force‖ has exceeded its bound at every update [s]
S_CLAMP_TIME = 28  # how long the torque clamp has saturated at every update without a break [s]
S_STATUS = slice(9, 9 + STATUS_SIZE)  # [tripped, code, time, value, threshold, index]
S_TRIPPED = 9
S_HOLD = slice(15, 24)  # the TCP pose latched at the trip: the safe stop's target
S_K = slice(24, 27)  # translational stiffness of the last step (the tank's k⁻) [N/m]
S_ENERGY = 27  # tank energy [J]
S_SPEED_TIME = 29  # how long a TCP speed has exceeded its bound at every update [s]
STATE_SIZE = 30

# Layout of the ``command`` port: the law's requests, which the supervisor checks.
C_TAU = slice(0, 7)  # τ of the law before any clamp [N m]
C_K_REQUEST = slice(7, 13)  # requested diag K [rotational (3); translational (3)], before bounds
C_K = slice(13, 19)  # applied diag K (bounds, tank)
C_D = slice(19, 25)  # diag of D = 2ζ√(KΛ) before the damping bound
C_SPEED, C_OMEGA = 25, 26  # TCP translational [m/s] and rotational [rad/s] speed
C_POSE = slice(27, 36)  # TCP pose (9)
C_TANK_COST, C_DISSIPATED = 36, 37  # this step's stiffness energy cost and damping loss [J]
C_REFLEX, C_REFLEX_VALUE, C_REFLEX_LIMIT = 38, 39, 40  # reflex output fault: flag, value, bound
C_BACKLOG = 41  # max |clamped τ − output τ|: how far the rate limiter lags the command [N m]
C_OUT = slice(42, 49)  # the torque output: clamped, rate limited [N m]
COMMAND_SIZE = 49


class VariableImpedanceController(LeafSystem):
    """τ = Jᵀ(K(t)·x̃ + D(t)·ẋ̃ + g·F_ref) − τ_g(q) + C(q,v)v + τ_null, for one arm.

    x̃ (6, ``[rotation; position]``, world frame) is the error to the target blended by the gate
    g ∈ [0, 1]: the chunk's ``pose_target`` in Phase I (g = 0), the reflex's ``x_reflex`` in
    Phase II (g = 1). The translational stiffness blends ``k_base`` and
    ``k_min + (k_max − k_min)·Φ_K`` by g, then is clamped to ``k_bounds``; the rotational
    stiffness is ``k_rotational``. D = 2ζ√(KΛ) with Λ = (J M⁻¹ Jᵀ)⁻¹ (see ``critical_damping``);
    ẋ̃ = −J v (targets are held, not moving). F_ref (3, world frame, force on the environment)
    is clamped to ``force_limit``. τ_null pulls to ``q_nominal`` in the dynamically consistent
    null space; torques are clamped to the Panda's limits.

    Safe hold: if ``x_reflex``, ``F_ref``, ``Phi_K`` or ``gate`` are not all finite, the
    controller runs the Phase I law (g = 0) — it never outputs a non-finite torque. An
    ``x_reflex`` whose rotation is degenerate (e.g. the reflex's all-zero output before its
    first update) is replaced by ``pose_target``. A non-finite ``state`` or ``pose_target``
    raises RuntimeError naming the port.

    Supervised (``safety`` and/or ``tank`` given, with the plant step as ``period``): a
    periodic update at ``period`` keeps a state — the torque rate limiter's previous output,
    the safe stop's latch (``safety_limits.py``: which limit, when, the value), the hold pose,
    and the energy tank (``energy_tank.py``). Extra ports: ``wrench`` in (the wrist wrench the
    Cartesian force limit checks; optional), ``safe_stop`` (1, 1.0 once tripped: wire it to the
    gate's ``inhibit``), ``safety_status`` (6, ``safety_limits.decode_status``),
    ``tank_energy`` (1) and ``command`` (the law's requests: layout ``C_*``). A trip at update
    t takes effect from t on (the plant step at t has already used the pre-trip torque).

    The law is computed in an output port (no added delay). A scratch context of the control
    plant is overwritten at every evaluation before it is read: results depend on the Context
    only.

    .. pydrake_system::

        name: VariableImpedanceController
        input_ports:
        - state
        - pose_target
        - x_reflex
        - F_ref
        - Phi_K
        - gate
        - wrench (supervised)
        output_ports:
        - torque
        - stiffness
        - command (supervised)
        - safe_stop (supervised)
        - safety_status (supervised)
        - tank_energy (supervised)
    """

    def __init__(self, control_plant: MultibodyPlant, tcp_frame: Frame, params: VicParams,
                 q_nominal: np.ndarray, name: str = "vic", *, safety: SafetyLimits | None = None,
                 tank: EnergyTankConfig | None = None, period: float | None = None):
        super().__init__()
        self.set_name(name)
        if control_plant.num_positions() != 7 or control_plant.num_velocities() != 7:
            raise ValueError(f"the control plant must have 7 positions and velocities, got "
                             f"{control_plant.num_positions()} and {control_plant.num_velocities()}")
        self._safety = safety if safety is not None and safety.enabled else None
        self._tank = tank if tank is not None and tank.enabled else None
        self._supervised = self._safety is not None or self._tank is not None
        if self._supervised and not (period is not None and math.isfinite(period) and period > 0):
            raise ValueError(f"{name}: a supervised VIC (safety limits or an energy tank) needs "
                             f"period = the plant step > 0 s, got {period!r}")
        self._plant, self._tcp, self._params = control_plant, tcp_frame, params
        self._scratch = control_plant.CreateDefaultContext()
        self._origin, self._world = np.zeros(3), control_plant.world_frame()
        self._q_nominal = np.asarray(q_nominal, float).reshape(7)
        self._tau_max = TORQUE_LIMIT * params.torque_limit_scale
        lower, upper = params.k_bounds
        k_rot = [float(k) for k in params.k_rotational]
        if self._safety is not None:
            s = self._safety
            self._tau_max = np.minimum(self._tau_max, s.joint_torque)
            upper = min(upper, s.stiffness[0])
            k_rot = [min(k, s.stiffness[1]) for k in k_rot]
            self._rate_step = s.torque_rate * period
            self._damping_bound = [s.damping[1]] * 3 + [s.damping[0]] * 3
        self._tau_bound = self._tau_max.tolist()
        self._k_bounds = (min(lower, upper), upper)
        self._k_base = [float(k) for k in params.k_base]
        self._k_rot_request = [float(k) for k in params.k_rotational]
        self._k_rot = k_rot
        self._period = period
        self._state = self.DeclareVectorInputPort("state", 14)
        self._pose_target = self.DeclareVectorInputPort("pose_target", POSE_DIM)
        self._x_reflex = self.DeclareVectorInputPort("x_reflex", POSE_DIM)
        self._F_ref = self.DeclareVectorInputPort("F_ref", 3)
        self._Phi_K = self.DeclareVectorInputPort("Phi_K", 3)
        self._gate = self.DeclareVectorInputPort("gate", 1)
        if not self._supervised:
            self.DeclareVectorOutputPort("torque", 7, self._calc_torque)
            self.DeclareVectorOutputPort(
                "stiffness", 6, self._calc_stiffness_output,
                {self._Phi_K.ticket(), self._gate.ticket(), self._x_reflex.ticket(),
                 self._F_ref.ticket()})
            return
        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        initial = np.zeros(STATE_SIZE)
        initial[S_K] = [min(max(k, self._k_bounds[0]), self._k_bounds[1]) for k in self._k_base]
        initial[S_ENERGY] = self._tank.initial_energy if self._tank is not None else 0.0
        self._s = self.DeclareDiscreteState(initial)
        state_ticket = {self.discrete_state_ticket(self._s)}
        inputs = {port.ticket() for port in (self._state, self._pose_target, self._x_reflex,
                                             self._F_ref, self._Phi_K, self._gate)}
        self._command = self.DeclareVectorOutputPort("command", COMMAND_SIZE, self._calc_command,
                                                     inputs | state_ticket)
        self._torque = self.DeclareVectorOutputPort(
            "torque", 7, lambda c, o: o.SetFromVector(self._command.Eval(c)[C_OUT]))
        self.DeclareVectorOutputPort(
            "stiffness", 6, lambda c, o: o.SetFromVector(self._command.Eval(c)[C_K]))
        self.DeclareVectorOutputPort(
            "safe_stop", 1, lambda c, o: o.SetAtIndex(
                0, c.get_discrete_state(self._s).GetAtIndex(S_TRIPPED)), state_ticket)
        self.DeclareVectorOutputPort(
            "safety_status", STATUS_SIZE, lambda c, o: o.SetFromVector(
                c.get_discrete_state(self._s).value()[S_STATUS]), state_ticket)
        self.DeclareVectorOutputPort(
            "tank_energy", 1, lambda c, o: o.SetAtIndex(
                0, c.get_discrete_state(self._s).GetAtIndex(S_ENERGY)), state_ticket)
        # An unrestricted update, like the station's plant (sampled output ports): all of them
        # are computed from the same pre-step Context, so this one sees the state and torque of
        # the step the plant takes at this tick (and reuses the cached law), where a discrete
        # update would already see the plant's next state.
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    @property
    def supervised(self) -> bool:
        return self._supervised

    # --- the law, split so tests and the stiffness port reuse each piece ---
    # It runs at every plant step for each arm, so it is written for few numpy/pydrake calls:
    # each costs ~1-3 µs hot but 3-4x that right after a plant step (the SAP solve has evicted
    # their code and data from the 2 MB L2), which is the state every call here meets. Scalars
    # and 3-vectors are Python floats, and the Phase I path skips the reflex ports. Measured per
    # call: ~130 → ~90 µs hot, ~375 → ~240 µs right after a plant step (inputs included).
    def _gate_and_reflex(self, context):
        """(g, x_reflex, F_ref, Φ_K, non_finite) with the safe hold applied. g = 0 (or a safe
        hold) gives (0, None, None, None, ·): the Phase I law reads none of the reflex outputs,
        so they are not evaluated then. non_finite: the reflex outputs were not finite."""
        g = self._gate.Eval(context)[0]
        if not g > 0.0:  # g <= 0 or NaN
            return 0.0, None, None, None, not g <= 0.0
        x_reflex, F_ref, Phi_K = (self._x_reflex.Eval(context), self._F_ref.Eval(context),
                                  self._Phi_K.Eval(context))
        if not (math.isfinite(g) and np.isfinite(x_reflex).all() and np.isfinite(F_ref).all()
                and np.isfinite(Phi_K).all()):
            return 0.0, None, None, None, True
        return min(g, 1.0), x_reflex, F_ref, Phi_K, False

    def _stiffness_request(self, g: float, Phi_K) -> list[float]:
        """Translational diag K(t) before the bounds: blend of k_base and k_min + (k_max−k_min)Φ_K."""
        p = self._params
        if g == 0.0:
            return list(self._k_base)
        return [(1.0 - g) * k1 + g * (p.k_min + (p.k_max - p.k_min) * min(max(f, 0.0), 1.0))
                for k1, f in zip(self._k_base, np.asarray(Phi_K, float).tolist())]

    def stiffness(self, g: float, Phi_K: np.ndarray | None) -> np.ndarray:
        """(6,) diagonal of K(t) without the tank: [rotational (3); translational (3)], bounded.
        Φ_K may be None if g = 0."""
        lower, upper = self._k_bounds
        return np.array(self._k_rot + [min(max(k, lower), upper)
                                       for k in self._stiffness_request(g, Phi_K)])

    def _calc_stiffness_output(self, context, output):
        g, _, _, Phi_K, _ = self._gate_and_reflex(context)
        output.SetFromVector(self.stiffness(g, Phi_K))

    def _raise_non_finite(self, context, x, target):
        for port, value in ((self._state, x), (self._pose_target, target)):
            if not np.isfinite(value).all():
                raise RuntimeError(f"{self.get_name()}: input port '{port.get_name()}' is not "
                                   f"finite at t={context.get_time():.4f}: {value.tolist()}")

    def _law(self, context):
        """(τ (7,) before the torque clamp, the command port's entries after C_TAU or None)."""
        x = self._state.Eval(context)
        target = self._pose_target.Eval(context)
        if not (np.isfinite(x).all() and np.isfinite(target).all()):
            self._raise_non_finite(context, x, target)
        g, x_reflex, F_ref, Phi_K, non_finite = self._gate_and_reflex(context)
        supervised, s = self._supervised, None
        if supervised:
            s = context.get_discrete_state(self._s).get_value()
            if s[S_TRIPPED] > 0.5:  # safe stop: hold the pose latched at the trip
                target = s[S_HOLD]
                if g > 0.0:
                    x_reflex = target
        plant, ctx, p = self._plant, self._scratch, self._params
        plant.SetPositionsAndVelocities(ctx, x)
        q, v, world = x[:7], x[7:], self._world
        X = self._tcp.CalcPoseInWorld(ctx).GetAsMatrix34()  # [R | p] of the TCP, world frame
        J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, self._tcp,
                                              self._origin, world, world)  # (6, 7) [ω; v]
        tau_posture = p.nullspace_stiffness * (self._q_nominal - q) - p.nullspace_damping * v
        # Drake's (Eigen's) inverse: ~3 µs per call, where np.linalg.inv/solve cost ~8 µs hot
        # and ~33 µs right after a plant step (LAPACK code no longer in cache); ~12 µs there.
        M_inv = inv(plant.CalcMassMatrix(ctx))  # (7, 7)
        Lambda_inv = J @ M_inv @ J.T  # (J M⁻¹ Jᵀ) = Λ⁻¹, (6, 6)

        error = pose_error(target, X)  # x̃ (6,) [rotation; position]
        if g > 0.0:
            try:
                error = (1.0 - g) * error + g * pose_error(x_reflex, X)
            except ValueError:  # degenerate rotation (the reflex before its first step): no x_reflex
                pass
        lower, upper = self._k_bounds
        k_request = self._stiffness_request(g, Phi_K)
        k_trans = [min(max(k, lower), upper) for k in k_request]
        cost = 0.0
        if self._tank is not None:
            k_trans, cost = guarded_stiffness(s[S_ENERGY], s[S_K].tolist(), k_trans,
                                              error[3:].tolist(), self._tank.min_energy)
        k = np.array(self._k_rot + k_trans)
        D = critical_damping(k, Lambda_inv, p.damping_ratio)
        xdot = J @ v  # (6,) TCP twist [ω; v]
        if supervised:
            d_request = D.diagonal().tolist()
            if self._safety is not None:
                scale = min([1.0] + [b / d for b, d in zip(self._damping_bound, d_request)
                                     if d > b])
                if scale < 1.0:
                    D = D * scale
        F = k * error - D @ xdot
        reflex_fault = [1.0, math.nan, math.nan] if non_finite else [0.0, 0.0, 0.0]
        if g > 0.0:
            f0, f1, f2 = F_ref.tolist()
            norm = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
            scale = g * min(1.0, p.force_limit / norm) if norm > 0.0 else 0.0  # ‖F_ref‖ clamp
            F[3:] += [scale * f0, scale * f1, scale * f2]
            if self._safety is not None:
                phi = Phi_K.tolist()
                worst = max(phi, key=lambda f: abs(f - 0.5))
                if abs(worst - 0.5) > 0.5 + 1e-9:
                    reflex_fault = [1.0, worst, 1.0]
                elif norm > self._safety.cartesian_force:
                    reflex_fault = [1.0, norm, self._safety.cartesian_force]

        # Null-space posture: (I − Jᵀ J̄ᵀ) τ_posture with J̄ = M⁻¹JᵀΛ, J̄ᵀτ = Λ J M⁻¹ τ.
        tau = J.T @ (F - inv(Lambda_inv) @ (J @ (M_inv @ tau_posture))) + tau_posture
        tau -= plant.CalcGravityGeneralizedForces(ctx)
        if p.coriolis_compensation:
            tau += plant.CalcBiasTerm(ctx)
        if not supervised:
            return tau, None
        w0, w1, w2, v0, v1, v2 = xdot.tolist()
        XT = X.T.tolist()  # rows: R[:, 0], R[:, 1], R[:, 2], p
        dissipated = self._period * float(xdot @ D @ xdot) if self._tank is not None else 0.0
        extras = (self._k_rot_request + k_request + self._k_rot + k_trans + d_request
                  + [math.sqrt(v0 * v0 + v1 * v1 + v2 * v2), math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)]
                  + XT[3] + XT[0] + XT[1]
                  + [cost, dissipated] + reflex_fault)
        return tau, extras

    def _calc_torque(self, context, output):
        tau, _ = self._law(context)
        output.SetFromVector(np.minimum(np.maximum(tau, -self._tau_max), self._tau_max))

    # --- supervised: command, rate-limited torque, the safe stop's checks ------------------------
    # Python floats and one .tolist() per vector here too: the three pieces below cost ~8 µs per
    # step together (numpy on 7-vectors: ~2 µs an op right after a plant step).
    def _calc_command(self, context, output):
        tau, extras = self._law(context)
        tau = tau.tolist()
        out = [min(max(t, -b), b) for t, b in zip(tau, self._tau_bound)]
        backlog = 0.0
        if self._safety is not None:
            s = context.get_discrete_state(self._s).get_value()
            if s[S_PRIMED] > 0.5:  # rate limit against the last output (libfranka's limitRate)
                d, clamped = self._rate_step, out
                out = [min(max(t, p - d), p + d) for t, p in zip(clamped, s[S_TAU].tolist())]
                backlog = max(abs(a - b) for a, b in zip(out, clamped))
        output.SetFromVector(np.array(tau + extras + [backlog] + out))

    def _wrist_force(self, context) -> float:
        """‖measured wrist force‖ [N] (0 with the wrench port unconnected; NaN if non-finite)."""
        if not self._wrench.HasValue(context):
            return 0.0
        f0, f1, f2 = self._wrench.Eval(context)[3:].tolist()
        return math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)

    def _first_violation(self, c: list, s: list, norm: float):
        """(limit, value, threshold, index) of the first limit exceeded, or None (`c`: the
        command, `s`: the state, as lists; `norm`: ‖wrist force‖)."""
        limits = self._safety
        if c[C_REFLEX] > 0.5:
            return "reflex_output", c[C_REFLEX_VALUE], c[C_REFLEX_LIMIT], -1
        if not math.isfinite(norm) or s[S_FORCE_TIME] > limits.measurement_window + 1e-9 * self._period:
            return "cartesian_force", norm, limits.cartesian_force, -1
        window = limits.saturation_window + 1e-9 * self._period
        if s[S_CLAMP_TIME] > window:
            ratios = [abs(t) / b for t, b in zip(c[C_TAU], limits.joint_torque)]
            i = max(range(7), key=ratios.__getitem__)
            return "joint_torque", abs(c[C_TAU][i]), limits.joint_torque[i], i
        if c[C_BACKLOG] > limits.torque_rate * window:
            clamped = [min(max(t, -b), b) for t, b in zip(c[C_TAU], self._tau_bound)]
            rates = [abs(a - b) / self._period for a, b in zip(clamped, s[S_TAU])]
            i = max(range(7), key=rates.__getitem__)
            return "torque_rate", rates[i], limits.torque_rate, i
        if s[S_SPEED_TIME] > limits.measurement_window + 1e-9 * self._period:
            for i, (speed, bound) in enumerate(((c[C_SPEED], limits.ee_velocity[0]),
                                                (c[C_OMEGA], limits.ee_velocity[1]))):
                if speed > bound:
                    return "ee_velocity", speed, bound, i
        for name, values, (trans, rot) in (("stiffness", c[C_K_REQUEST], limits.stiffness),
                                           ("damping", c[C_D], limits.damping)):
            for i, value in enumerate(values):
                bound = rot if i < 3 else trans
                if value > bound:
                    return name, value, bound, i
        return None

    def _update(self, context, state):
        s = context.get_discrete_state(self._s).value().tolist()
        c = self._command.Eval(context).tolist()
        if self._safety is not None:
            limits, dt = self._safety, self._period
            over = any(abs(t) > b for t, b in zip(c[C_TAU], limits.joint_torque))
            s[S_CLAMP_TIME] = s[S_CLAMP_TIME] + dt if over else 0.0
            norm = self._wrist_force(context)
            s[S_FORCE_TIME] = s[S_FORCE_TIME] + dt if norm > limits.cartesian_force else 0.0
            over = c[C_SPEED] > limits.ee_velocity[0] or c[C_OMEGA] > limits.ee_velocity[1]
            s[S_SPEED_TIME] = s[S_SPEED_TIME] + dt if over else 0.0
            if s[S_TRIPPED] < 0.5:
                trip = self._first_violation(c, s, norm)
                if trip is not None:
                    limit, value, threshold, index = trip
                    s[S_STATUS] = [1.0, CODE[limit], context.get_time(), value, threshold, index]
                    s[S_HOLD] = c[C_POSE]
        if self._tank is not None:
            s[S_ENERGY] = tank_update(s[S_ENERGY], c[C_TANK_COST], c[C_DISSIPATED],
                                      self._tank.max_energy)
            s[S_K] = c[C_K][3:]
        s[S_PRIMED] = 1.0
        s[S_TAU] = c[C_OUT]
        state.get_mutable_discrete_state(self._s).SetFromVector(s)
