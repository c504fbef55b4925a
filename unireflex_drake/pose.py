"""The pose vector every port and network in this package uses, and its conversions.

A pose is 9 numbers ``[p_x, p_y, p_z, r6d(6)]``: the position in the world frame and the
continuous 6-D rotation representation (Zhou et al. 2019, used by diffusion_policy), i.e. the
first two *columns* of the rotation matrix R_WT stacked ``[R[:,0], R[:,1]]``. Any 6-vector whose
two halves are not parallel maps back to a rotation by Gram-Schmidt, so a network output is
always a valid pose target.

Six-dimensional wrenches, twists and Jacobian rows follow Drake's spatial-vector order:
rotational part first, ``[τ (or ω); f (or v)]``.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from .kernels import rotations

POSE_DIM = 9
POSITION = slice(0, 3)
ROTATION_6D = slice(3, 9)


def pose_from_transform(X_WT: RigidTransform) -> np.ndarray:
    """(9,) pose vector of a RigidTransform."""
    R = X_WT.rotation().matrix()
    return np.concatenate([X_WT.translation(), R[:, 0], R[:, 1]])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors (np.cross costs ~20 µs of axis handling; this ~1 µs)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


# The rotation helpers run at every control step (1 kHz per arm): they are the compiled
# kernels of ``kernels/rotations.py`` (~1 µs a call), which report a degenerate 6-D rotation by
# a status that these wrappers turn into a ValueError naming the value.
_DEGENERATE = {rotations.ZERO_FIRST_COLUMN: "has a zero first column",
               rotations.PARALLEL_COLUMNS: "has parallel columns"}


def _raise_degenerate(status: int, r6d) -> None:
    raise ValueError(f"6-D rotation {np.asarray(r6d).tolist()} {_DEGENERATE[status]}")


def _as_pose(pose) -> np.ndarray:
    return np.asarray(pose, dtype=np.float64)


def interpolate_pose(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """(9,) pose the fraction s ∈ [0, 1] of the way from pose `a` to pose `b`: the position on
    the line, the rotation on the geodesic (slerp, R_a·exp(s·log(R_aᵀ R_b))), so s = 0 gives a's
    rotation re-orthonormalised and s = 1 b's. Rotations within 1e-6 rad of half a turn apart
    (no unique geodesic) keep a's. Raises ValueError on a degenerate 6-D rotation."""
    a, b = _as_pose(a), _as_pose(b)
    pose = np.empty(POSE_DIM)
    status = rotations.interpolate_pose(a, b, float(s), pose)
    if status != rotations.VALID:
        bad = a if rotations.gram_schmidt(a[ROTATION_6D])[1] != rotations.VALID else b
        _raise_degenerate(status, bad[ROTATION_6D])
    return pose


def rotation_from_6d(r6d: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix from a 6-D rotation by Gram-Schmidt; raises on degenerate input."""
    R, status = rotations.gram_schmidt(np.asarray(r6d, dtype=np.float64)[:6])
    if status != rotations.VALID:
        _raise_degenerate(status, r6d)
    return R


def transform_from_pose(pose: np.ndarray) -> RigidTransform:
    """RigidTransform of a (9,) pose vector (the rotation re-orthonormalised)."""
    pose = np.asarray(pose, float)
    if pose.shape != (POSE_DIM,):
        raise ValueError(f"a pose has shape ({POSE_DIM},), got {pose.shape}")
    return RigidTransform(RotationMatrix(rotation_from_6d(pose[ROTATION_6D])), pose[POSITION])


def rotation_error(R_desired: np.ndarray, R_actual: np.ndarray) -> np.ndarray:
    """(3,) axis-angle vector (world frame) of R_desired · R_actualᵀ: the rotation that takes the
    actual orientation to the desired one. Exact for any angle below π."""
    return rotations.axis_angle(np.asarray(R_desired, float) @ np.asarray(R_actual, float).T)


def pose_error(pose: np.ndarray, X_WA: np.ndarray) -> np.ndarray:
    """(6,) ``[rotation error; position error]`` (world frame) that takes the actual pose X_WA,
    a 3×4 ``[R | p]`` matrix (``RigidTransform.GetAsMatrix34()``), to the target pose vector
    `pose` (9,): the same as ``rotation_error`` of ``rotation_from_6d`` and a difference."""
    pose, X = _as_pose(pose), np.asarray(X_WA, dtype=np.float64)
    error, status = rotations.pose_error(pose, np.ascontiguousarray(X[:, :3]),
                                         np.ascontiguousarray(X[:, 3]))
    if status != rotations.VALID:
        _raise_degenerate(status, pose[ROTATION_6D])
    return error
