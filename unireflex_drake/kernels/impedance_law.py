"""The variable impedance law of one arm, compiled (``VariableImpedanceController`` calls it).

    τ = Jᵀ(K(t)·x̃ + D(t)·ẋ̃ + g·F̂_ref) + (I − Jᵀ J̄ᵀ) τ_posture − τ_g(q) [+ C(q, v)v]

with x̃ the error to the target blended by g (the chunk's pose in Phase I, x_reflex in Phase II),
K(t) = diag(k_rotational, clip((1 − g)·k_base + g·(k_min + (k_max − k_min)·Φ_K))) (paid from the
energy tank, ``kernels/energy_tank.py``), D = 2ζ√(KΛ) with Λ = (J M⁻¹ Jᵀ)⁻¹ (``critical_damping``),
ẋ̃ = −J v, F̂_ref = F_ref with ‖F_ref‖ ≤ force_limit, then bounded by the contact it presses on
(``contact_bounded_force``), τ_posture = k_n (q_nominal − q) − d_n v projected into the
dynamically consistent null space (J̄ = M⁻¹JᵀΛ). ``command`` then hands the torque to the
supervisor's clamp and rate limiter (``kernels/supervisor.py``).

Every input is a float64 vector; the gains are one ``LAW`` vector (``law_parameters``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .energy_tank import guarded_stiffness
from .layout import Layout
from .rotations import VALID, pose_error
from .serial_chain import arm_dynamics
from .small_linalg import spd_inverse, symmetric_eigen
from .supervisor import COMMAND, SUPERVISOR, limit_torque

# The gains and bounds of one arm's law (built by VariableImpedanceController).
LAW = Layout(k_base=3, k_rotational=3, k_rotational_request=3, k_min=1, k_max=1, k_lower=1,
             k_upper=1, damping_ratio=1, force_limit=1, nullspace_stiffness=1,
             nullspace_damping=1, coriolis=1, q_nominal=7, tau_bound=7, damping_bound=6,
             safety=1, tank=1, tank_min_energy=1, reflex_force_bound=1, rate_step=1, period=1,
             force_margin=1)
# What ``command`` reports beside the command.
OK, NON_FINITE_STATE, NON_FINITE_TARGET, DEGENERATE_TARGET = 0, 1, 2, 3

_KB, _KR, _KRR = LAW.offset("k_base"), LAW.offset("k_rotational"), LAW.offset("k_rotational_request")
_KMIN, _KMAX, _KLO, _KHI = LAW.offset("k_min"), LAW.offset("k_max"), LAW.offset("k_lower"), LAW.offset("k_upper")
_ZETA, _FLIM = LAW.offset("damping_ratio"), LAW.offset("force_limit")
_NSK, _NSD = LAW.offset("nullspace_stiffness"), LAW.offset("nullspace_damping")
_COR, _QN, _DB, _TB = LAW.offset("coriolis"), LAW.offset("q_nominal"), LAW.offset("damping_bound"), LAW.offset("tau_bound")
_SAFE, _TANK, _TMIN = LAW.offset("safety"), LAW.offset("tank"), LAW.offset("tank_min_energy")
_RFB, _RATE, _PER = LAW.offset("reflex_force_bound"), LAW.offset("rate_step"), LAW.offset("period")
_MARGIN = LAW.offset("force_margin")
_C_TAU_REQUEST, _C_K_REQUEST, _C_K, _C_D_REQUEST = (COMMAND.offset(n) for n in ("tau_request", "k_request", "k", "d_request"))
_C_SPEED, _C_OMEGA, _C_POSE, _C_TANK_COST = (COMMAND.offset(n) for n in ("speed", "omega", "pose", "tank_cost"))
_C_DISSIPATED, _C_REFLEX_FAULT, _C_REFLEX_VALUE = (COMMAND.offset(n) for n in ("dissipated", "reflex_fault", "reflex_value"))
_C_REFLEX_LIMIT, _C_BACKLOG, _C_TAU = (COMMAND.offset(n) for n in ("reflex_limit", "backlog", "tau"))
_S_HOLD, _S_ENERGY, _S_K = SUPERVISOR.offset("hold"), SUPERVISOR.offset("energy"), SUPERVISOR.offset("k")


@njit(cache=True)
def critical_damping(k, Lambda_inv, zeta):
    """D = 2ζ·√(KΛ): the SPD matrix with D Λ⁻¹ D = 4ζ² K, for diagonal K = diag(k) ≥ 0.

    The damping of the double diagonalisation of Albu-Schäffer et al. ("Cartesian impedance
    control of redundant robots: recent results with the DLR-light-weight-arms", ICRA 2003) —
    every mode of the mass-spring system (Λ, K) gets damping ratio ζ — without inverting Λ:
    with S = √K and S Λ⁻¹ S = V C Vᵀ, D = 2ζ S V C^(-1/2) Vᵀ S (stiffnesses below 1e-9 are
    floored there; their damping tends to 0 with them)."""
    n = k.shape[0]
    s = np.empty(n)
    for i in range(n):
        s[i] = math.sqrt(max(k[i], 1e-9))
    A = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            A[i, j] = s[i] * Lambda_inv[i, j] * s[j]
    c, V = symmetric_eigen(A)
    D = np.zeros((n, n))
    for m in range(n):
        w = 2.0 * zeta / math.sqrt(c[m])
        for i in range(n):
            a = s[i] * V[i, m] * w
            for j in range(n):
                D[i, j] += a * s[j] * V[j, m]
    return D


@njit(cache=True)
def stiffness_request(law, g, Phi_K):
    """(3,) translational diag K before the bounds: (1 − g)·k_base + g·(k_min + (k_max −
    k_min)·clip(Φ_K, 0, 1)) (k_base at g = 0, Φ_K unread)."""
    k = np.empty(3)
    for i in range(3):
        if g == 0.0:
            k[i] = law[_KB + i]
        else:
            phi = min(max(Phi_K[i], 0.0), 1.0)
            k[i] = (1.0 - g) * law[_KB + i] + g * (law[_KMIN] + (law[_KMAX] - law[_KMIN]) * phi)
    return k


@njit(cache=True)
def contact_bounded_force(F, contact_force, margin, out):
    """Writes into `out` (3,) the force command F (3, on the environment) bounded per world
    axis by the reaction it presses against: within [min(0, r) − margin, max(0, r) + margin]
    for r = −contact_force, the force the hand already exerts (``contact_force``: what the
    environment exerts on the hand, the held load taken out).

    Why (the closed-loop review's findings 3–4 and the Flip trace): a force reference is only
    tracked against a reaction. Where none pushes back — free motion, a contact just lost — the
    excess accelerates the arm; where two arms press on one object (a held stop, a held board),
    the arm whose F_ref exceeds the other's push moves the object (F_ref 28 N against a 20 N
    push walked Flip's stop 2.3 cm into the box). Bounded, the force can lead the reaction by
    `margin` (so it still builds up a press, one margin ahead of what the surface returns) but
    never run away from it; the spring K·x̃ stays the only term that acts without contact."""
    for i in range(3):
        r = -contact_force[i]
        out[i] = min(max(F[i], min(0.0, r) - margin), max(0.0, r) + margin)


@njit(cache=True)
def _all_finite(x):
    for value in x:
        if not math.isfinite(value):
            return False
    return True


@njit(cache=True)
def command(chain, law, x, target, gate, x_reflex, F_ref, Phi_K, contact_force, supervisor,
            tripped, out):
    """Writes the command (COMMAND.size,) into `out` and returns a status, for the arm state
    x = [q; v] (14,), the chunk's pose `target` (9,), the gate g (a float), the reflex's
    x_reflex (9,), F_ref (3,), Φ_K (3,), the contact force on the hand (3,; read only with a
    finite ``force_margin``), the supervisor's state (SUPERVISOR.size,) and whether
    its safe stop has tripped. (Writing into a caller's buffer, e.g. the output port's own,
    returns no array: boxing one costs more than the law's arithmetic.)

    Safe hold: a gate that is not > 0, or reflex outputs or a gate that are not all finite, give
    the Phase I law (g = 0; the latter flagged as a reflex fault); an x_reflex whose rotation is
    degenerate is not used (the chunk's target error stays), a tripped safe stop holds the pose
    latched at the trip. A non-finite state or target, or a degenerate target rotation, returns
    that status (the command is then not meaningful: the caller raises)."""
    out[:] = 0.0
    if not _all_finite(x):
        return NON_FINITE_STATE
    if not _all_finite(target):
        return NON_FINITE_TARGET
    n = 7
    q, v = x[:n], x[n:]
    g = gate
    non_finite = False
    if not g > 0.0:  # g <= 0 or NaN
        non_finite = not g <= 0.0
        g = 0.0
    elif not (math.isfinite(g) and _all_finite(x_reflex) and _all_finite(F_ref)
              and _all_finite(Phi_K) and _all_finite(contact_force)):
        non_finite, g = True, 0.0
    else:
        g = min(g, 1.0)
    goal, reflex_pose = np.empty(9), np.empty(9)  # local copies (the inputs may be read-only)
    goal[:] = supervisor[_S_HOLD:_S_HOLD + 9] if tripped else target  # safe stop: hold the pose
    reflex_pose[:] = goal if tripped else x_reflex  # latched at the trip
    supervised = law[_SAFE] > 0.5 or law[_TANK] > 0.5

    R, p, J, M, tau_g, bias = arm_dynamics(chain, q, v, law[_COR] > 0.5)
    tau_posture = np.empty(n)
    for i in range(n):
        tau_posture[i] = law[_NSK] * (law[_QN + i] - q[i]) - law[_NSD] * v[i]
    M_inv, _ = spd_inverse(M)
    JMinv = np.zeros((6, n))  # J M⁻¹
    for r in range(6):
        for c in range(n):
            s = 0.0
            for k in range(n):
                s += J[r, k] * M_inv[k, c]
            JMinv[r, c] = s
    Lambda_inv = np.empty((6, 6))  # J M⁻¹ Jᵀ
    for r in range(6):
        for c in range(6):
            s = 0.0
            for k in range(n):
                s += JMinv[r, k] * J[c, k]
            Lambda_inv[r, c] = s

    error, status = pose_error(goal, R, p)  # x̃ [rotation; position]
    if status != VALID:
        return DEGENERATE_TARGET
    if g > 0.0:
        reflex_error, status = pose_error(reflex_pose, R, p)
        if status == VALID:  # a degenerate x_reflex (the reflex before its first step): unused
            for i in range(6):
                error[i] = (1.0 - g) * error[i] + g * reflex_error[i]
    k_request = stiffness_request(law, g, Phi_K)
    k_trans = np.empty(3)
    for i in range(3):
        k_trans[i] = min(max(k_request[i], law[_KLO]), law[_KHI])
    cost = 0.0
    if law[_TANK] > 0.5:
        k_trans, cost = guarded_stiffness(supervisor[_S_ENERGY], supervisor[_S_K:_S_K + 3],
                                          k_trans, error[3:], law[_TMIN])
    k = np.empty(6)
    k[:3] = law[_KR:_KR + 3]
    k[3:] = k_trans
    D = critical_damping(k, Lambda_inv, law[_ZETA])
    xdot = np.zeros(6)  # TCP twist [ω; v] = J v
    for r in range(6):
        for c in range(n):
            xdot[r] += J[r, c] * v[c]
    d_request = np.empty(6)
    for i in range(6):
        d_request[i] = D[i, i]
    if law[_SAFE] > 0.5:
        scale = 1.0
        for i in range(6):
            if d_request[i] > law[_DB + i]:
                scale = min(scale, law[_DB + i] / d_request[i])
        if scale < 1.0:
            for i in range(6):
                for j in range(6):
                    D[i, j] *= scale
    F = np.empty(6)
    for i in range(6):
        s = k[i] * error[i]
        for j in range(6):
            s -= D[i, j] * xdot[j]
        F[i] = s
    fault, fault_value, fault_limit = 0.0, 0.0, 0.0
    if non_finite:
        fault, fault_value, fault_limit = 1.0, math.nan, math.nan
    if g > 0.0:
        norm = math.sqrt(F_ref[0] * F_ref[0] + F_ref[1] * F_ref[1] + F_ref[2] * F_ref[2])
        scale = g * min(1.0, law[_FLIM] / norm) if norm > 0.0 else 0.0  # ‖F_ref‖ clamp
        F_hat = np.empty(3)
        for i in range(3):
            F_hat[i] = scale * F_ref[i]
        if math.isfinite(law[_MARGIN]):
            contact_bounded_force(F_hat, contact_force, g * law[_MARGIN], F_hat)
        for i in range(3):
            F[3 + i] += F_hat[i]
        if law[_SAFE] > 0.5:
            worst = Phi_K[0]
            for i in range(1, 3):
                if abs(Phi_K[i] - 0.5) > abs(worst - 0.5):
                    worst = Phi_K[i]
            if abs(worst - 0.5) > 0.5 + 1e-9:
                fault, fault_value, fault_limit = 1.0, worst, 1.0
            elif norm > law[_RFB]:
                fault, fault_value, fault_limit = 1.0, norm, law[_RFB]

    # Null-space posture: (I − Jᵀ J̄ᵀ) τ_posture with J̄ᵀτ = Λ J M⁻¹ τ.
    Lambda, _ = spd_inverse(Lambda_inv)
    y = np.zeros(6)  # J M⁻¹ τ_posture
    for r in range(6):
        for c in range(n):
            y[r] += JMinv[r, c] * tau_posture[c]
    wrench = F.copy()
    for r in range(6):
        for c in range(6):
            wrench[r] -= Lambda[r, c] * y[c]
    tau = out[_C_TAU_REQUEST:_C_TAU_REQUEST + n]
    for c in range(n):
        s = tau_posture[c] - tau_g[c] + bias[c]
        for r in range(6):
            s += J[r, c] * wrench[r]
        tau[c] = s
    if supervised:
        out[_C_K_REQUEST:_C_K_REQUEST + 3] = law[_KRR:_KRR + 3]
        out[_C_K_REQUEST + 3:_C_K_REQUEST + 6] = k_request
        out[_C_K:_C_K + 6] = k
        out[_C_D_REQUEST:_C_D_REQUEST + 6] = d_request
        out[_C_SPEED] = math.sqrt(xdot[3] ** 2 + xdot[4] ** 2 + xdot[5] ** 2)
        out[_C_OMEGA] = math.sqrt(xdot[0] ** 2 + xdot[1] ** 2 + xdot[2] ** 2)
        pose = out[_C_POSE:_C_POSE + 9]
        for i in range(3):
            pose[i], pose[3 + i], pose[6 + i] = p[i], R[i, 0], R[i, 1]
        out[_C_TANK_COST] = cost
        if law[_TANK] > 0.5:
            s = 0.0
            for i in range(6):
                for j in range(6):
                    s += xdot[i] * D[i, j] * xdot[j]
            out[_C_DISSIPATED] = law[_PER] * s
        out[_C_REFLEX_FAULT] = fault
        out[_C_REFLEX_VALUE] = fault_value
        out[_C_REFLEX_LIMIT] = fault_limit
    else:
        out[_C_K:_C_K + 6] = k
    out[_C_BACKLOG] = limit_torque(law[_TB:_TB + n], law[_RATE], law[_SAFE] > 0.5, tau,
                                   supervisor, out[_C_TAU:_C_TAU + n])
    return OK
