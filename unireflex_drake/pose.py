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

import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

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


def rotation_from_6d(r6d: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix from a 6-D rotation by Gram-Schmidt; raises on degenerate input."""
    a, b = np.asarray(r6d[:3], float), np.asarray(r6d[3:6], float)
    na = math.sqrt(a @ a)
    if not na > 1e-9:
        raise ValueError(f"6-D rotation {np.asarray(r6d).tolist()} has a zero first column")
    x = a / na
    b = b - x * (x @ b)
    nb = math.sqrt(b @ b)
    if not nb > 1e-9:
        raise ValueError(f"6-D rotation {np.asarray(r6d).tolist()} has parallel columns")
    y = b / nb
    R = np.empty((3, 3))
    R[:, 0], R[:, 1], R[:, 2] = x, y, cross(x, y)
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
    R_err = R_desired @ R_actual.T
    cos = min(1.0, max(-1.0, 0.5 * (R_err[0, 0] + R_err[1, 1] + R_err[2, 2] - 1.0)))
    angle = math.acos(cos)
    axis_sin = 0.5 * np.array([R_err[2, 1] - R_err[1, 2], R_err[0, 2] - R_err[2, 0],
                               R_err[1, 0] - R_err[0, 1]])
    if angle < 1e-6:
        return axis_sin  # sin(θ)·axis ≈ θ·axis
    return axis_sin * (angle / math.sin(angle))
