"""Inverse kinematics of one arm's tool centre point by damped least squares (numpy + Drake)."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable

from .pose import rotation_error


def tcp_pose_error(plant: MultibodyPlant, context, tcp: Frame, X_WT: RigidTransform) -> np.ndarray:
    """(6,) [rotation error; position error] of the TCP w.r.t. the target X_WT, world frame."""
    X = tcp.CalcPoseInWorld(context)
    return np.concatenate([rotation_error(X_WT.rotation().matrix(), X.rotation().matrix()),
                           X_WT.translation() - X.translation()])


def solve_tcp_ik(plant: MultibodyPlant, context, tcp: Frame, X_WT: RigidTransform,
                 q_seed: np.ndarray, q_posture: np.ndarray | None = None, tol: float = 1e-10,
                 max_iterations: int = 200, rcond: float = 1e-4) -> np.ndarray:
    """Joint positions that put `tcp` at X_WT, starting from `q_seed`; the redundancy is spent
    pulling toward `q_posture` in the Jacobian's null space. Joint limits are respected by
    clamping, and a joint held at a limit is frozen while the step pushes it there (an active
    set), so the other joints take over; singular directions (relative singular value below `rcond`) are not moved
    along. Raises RuntimeError (with the residual) when it does not converge."""
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    q = np.clip(np.asarray(q_seed, float).copy(), lower, upper)
    q_posture = q if q_posture is None else np.asarray(q_posture, float)
    world = plant.world_frame()
    err = np.inf
    for _ in range(max_iterations):
        plant.SetPositions(context, q)
        e = tcp_pose_error(plant, context, tcp, X_WT)
        err = np.linalg.norm(e)
        if err < tol:
            return q
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kQDot, tcp,
                                              np.zeros(3), world, world)
        free = np.ones(len(q), bool)
        for _ in range(len(q)):  # active set: a joint at a limit that the step pushes on is frozen
            J_free = J * free
            J_pinv = np.linalg.pinv(J_free, rcond=rcond)
            null = np.diag(free.astype(float)) - J_pinv @ J_free
            step = J_pinv @ e + 0.1 * null @ (q_posture - q)
            blocked = free & (((q <= lower) & (step < 0)) | ((q >= upper) & (step > 0)))
            if not blocked.any():
                break
            free &= ~blocked
        q = np.clip(q + step, lower, upper)
    raise RuntimeError(f"TCP inverse kinematics did not converge: residual {err:.3g} > {tol:g} "
                       f"for target p={X_WT.translation().tolist()}")


def solve_tcp_ik_from_starts(plant: MultibodyPlant, context, tcp: Frame, X_WT: RigidTransform,
                             q_seed: np.ndarray, q_posture: np.ndarray | None = None,
                             starts: int = 8, seed: int = 0, **kwargs) -> np.ndarray:
    """``solve_tcp_ik`` from `q_seed`, then (if it does not converge: damped least squares is
    local, and a wrist can wind the wrong way) from up to `starts` − 1 joint configurations drawn
    uniformly within the limits (seeded: the same call gives the same answer). Raises
    RuntimeError with the best residual when none converges: the pose is out of reach."""
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    rng = np.random.default_rng(seed)
    errors = []
    for k in range(starts):
        start = q_seed if k == 0 else rng.uniform(lower, upper)
        try:
            return solve_tcp_ik(plant, context, tcp, X_WT, start, q_posture, **kwargs)
        except RuntimeError as error:
            errors.append(str(error).split("residual ")[1].split(" ")[0])
    raise RuntimeError(f"TCP inverse kinematics did not converge from {starts} starts (best "
                       f"residual {min(errors, key=float)}) for target "
                       f"p={X_WT.translation().round(4).tolist()}")
