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
    controller runs the Phase I law (g = 0) — it never outputs a non-finite torque. A non-finite
    ``state`` or ``pose_target`` raises RuntimeError naming the port.

    The law is computed in the output port (no state, no added delay). A scratch context of
    the control plant is overwritten at every evaluation before it is read: results depend on
    the Context only.

    .. pydrake_system::

        name: VariableImpedanceController
        input_ports:
        - state
        - pose_target
        - x_reflex
        - F_ref
        - Phi_K
        - gate
        output_ports:
        - torque
        - stiffness
    """

    def __init__(self, control_plant: MultibodyPlant, tcp_frame: Frame, params: VicParams,
                 q_nominal: np.ndarray, name: str = "vic"):
        super().__init__()
        self.set_name(name)
        if control_plant.num_positions() != 7 or control_plant.num_velocities() != 7:
            raise ValueError(f"the control plant must have 7 positions and velocities, got "
                             f"{control_plant.num_positions()} and {control_plant.num_velocities()}")
        self._plant, self._tcp, self._params = control_plant, tcp_frame, params
        self._scratch = control_plant.CreateDefaultContext()
        self._origin, self._world = np.zeros(3), control_plant.world_frame()
        self._q_nominal = np.asarray(q_nominal, float).reshape(7)
        self._tau_max = TORQUE_LIMIT * params.torque_limit_scale
        self._k_base = [float(k) for k in params.k_base]
        self._k_rot = [float(k) for k in params.k_rotational]
        self._state = self.DeclareVectorInputPort("state", 14)
        self._pose_target = self.DeclareVectorInputPort("pose_target", POSE_DIM)
        self._x_reflex = self.DeclareVectorInputPort("x_reflex", POSE_DIM)
        self._F_ref = self.DeclareVectorInputPort("F_ref", 3)
        self._Phi_K = self.DeclareVectorInputPort("Phi_K", 3)
        self._gate = self.DeclareVectorInputPort("gate", 1)
        self.DeclareVectorOutputPort("torque", 7, self._calc_torque)
        self.DeclareVectorOutputPort(
            "stiffness", 6, self._calc_stiffness_output,
            {self._Phi_K.ticket(), self._gate.ticket(), self._x_reflex.ticket(),
             self._F_ref.ticket()})

    # --- the law, split so tests and the stiffness port reuse each piece ---
    # It runs at every plant step for each arm, so it is written for few numpy/pydrake calls:
    # each costs ~1-3 µs hot but 3-4x that right after a plant step (the SAP solve has evicted
    # their code and data from the 2 MB L2), which is the state every call here meets. Scalars
    # and 3-vectors are Python floats, and the Phase I path skips the reflex ports. Measured per
    # call: ~130 → ~90 µs hot, ~375 → ~240 µs right after a plant step (inputs included).
    def _gate_and_reflex(self, context):
        """(g, x_reflex, F_ref, Φ_K) with the safe hold applied. g = 0 (or a safe hold) gives
        (0, None, None, None): the Phase I law reads none of the reflex outputs, so they are not
        evaluated then."""
        g = self._gate.Eval(context)[0]
        if not g > 0.0:  # g <= 0 or NaN
            return 0.0, None, None, None
        x_reflex, F_ref, Phi_K = (self._x_reflex.Eval(context), self._F_ref.Eval(context),
                                  self._Phi_K.Eval(context))
        if not (math.isfinite(g) and np.isfinite(x_reflex).all() and np.isfinite(F_ref).all()
                and np.isfinite(Phi_K).all()):
            return 0.0, None, None, None
        return min(g, 1.0), x_reflex, F_ref, Phi_K

    def stiffness(self, g: float, Phi_K: np.ndarray | None) -> np.ndarray:
        """(6,) diagonal of K(t): [rotational (3); translational (3)]. Φ_K may be None if g = 0."""
        p = self._params
        lower, upper = p.k_bounds
        phi = (0.0, 0.0, 0.0) if g == 0.0 else np.asarray(Phi_K, float).tolist()
        k_phase2 = [p.k_min + (p.k_max - p.k_min) * min(max(f, 0.0), 1.0) for f in phi]
        k_trans = [min(max((1.0 - g) * k1 + g * k2, lower), upper)
                   for k1, k2 in zip(self._k_base, k_phase2)]
        return np.array(self._k_rot + k_trans)

    def _calc_stiffness_output(self, context, output):
        g, _, _, Phi_K = self._gate_and_reflex(context)
        output.SetFromVector(self.stiffness(g, Phi_K))

    def _raise_non_finite(self, context, x, target):
        for port, value in ((self._state, x), (self._pose_target, target)):
            if not np.isfinite(value).all():
                raise RuntimeError(f"{self.get_name()}: input port '{port.get_name()}' is not "
                                   f"finite at t={context.get_time():.4f}: {value.tolist()}")

    def _calc_torque(self, context, output):
        x = self._state.Eval(context)
        target = self._pose_target.Eval(context)
        if not (np.isfinite(x).all() and np.isfinite(target).all()):
            self._raise_non_finite(context, x, target)
        g, x_reflex, F_ref, Phi_K = self._gate_and_reflex(context)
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
            error = (1.0 - g) * error + g * pose_error(x_reflex, X)
        k = self.stiffness(g, Phi_K)
        F = k * error - critical_damping(k, Lambda_inv, p.damping_ratio) @ (J @ v)
        if g > 0.0:
            f0, f1, f2 = F_ref.tolist()
            norm = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
            scale = g * min(1.0, p.force_limit / norm) if norm > 0.0 else 0.0  # ‖F_ref‖ clamp
            F[3:] += [scale * f0, scale * f1, scale * f2]

        # Null-space posture: (I − Jᵀ J̄ᵀ) τ_posture with J̄ = M⁻¹JᵀΛ, J̄ᵀτ = Λ J M⁻¹ τ.
        tau = J.T @ (F - inv(Lambda_inv) @ (J @ (M_inv @ tau_posture))) + tau_posture
        tau -= plant.CalcGravityGeneralizedForces(ctx)
        if p.coriolis_compensation:
            tau += plant.CalcBiasTerm(ctx)
        output.SetFromVector(np.minimum(np.maximum(tau, -self._tau_max), self._tau_max))
