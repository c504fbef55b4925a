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


# The rotation helpers run at every control step (1 kHz per arm): they do their arithmetic on
# Python floats taken with one .tolist(): ~2 µs per call, where numpy ops on 3-vectors cost
# 6-10 µs.
def _gram_schmidt(r6d) -> tuple[tuple, tuple, tuple]:
    """Columns (x, y, x × y) of the rotation of a 6-D rotation, as float triples."""
    a0, a1, a2, b0, b1, b2 = np.asarray(r6d[:6], float).tolist()
    na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if not na > 1e-9:
        raise ValueError(f"6-D rotation {np.asarray(r6d).tolist()} has a zero first column")
    x0, x1, x2 = a0 / na, a1 / na, a2 / na
    d = x0 * b0 + x1 * b1 + x2 * b2
    b0, b1, b2 = b0 - x0 * d, b1 - x1 * d, b2 - x2 * d
    nb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    if not nb > 1e-9:
        raise ValueError(f"6-D rotation {np.asarray(r6d).tolist()} has parallel columns")
    y0, y1, y2 = b0 / nb, b1 / nb, b2 / nb
    return (x0, x1, x2), (y0, y1, y2), (x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0)


def _axis_angle(R) -> list[float]:
    """Axis-angle vector of a rotation matrix given as 3 rows of floats (angle below π)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    angle = math.acos(min(1.0, max(-1.0, 0.5 * (r00 + r11 + r22 - 1.0))))
    # (R − Rᵀ)/2 = sin(θ)·[axis]×; below 1e-6 rad, sin(θ)·axis ≈ θ·axis.
    scale = 0.5 if angle < 1e-6 else 0.5 * angle / math.sin(angle)
    return [scale * (r21 - r12), scale * (r02 - r20), scale * (r10 - r01)]


def interpolate_pose(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """(9,) pose the fraction s ∈ [0, 1] of the way from pose `a` to pose `b`: the position on
    the line, the rotation on the geodesic (slerp, R_a·exp(s·log(R_aᵀ R_b))), so s = 0 gives a's
    rotation re-orthonormalised and s = 1 b's. Rotations within 1e-6 rad of half a turn apart
    (no unique geodesic) keep a's. Raises ValueError on a degenerate 6-D rotation."""
    xa, ya, za = _gram_schmidt(a[ROTATION_6D])
    Ra_T_Rb = [[u[0] * v[0] + u[1] * v[1] + u[2] * v[2] for v in _gram_schmidt(b[ROTATION_6D])]
               for u in (xa, ya, za)]  # (R_aᵀ R_b)_ij = column i of R_a · column j of R_b
    w0, w1, w2 = _axis_angle(Ra_T_Rb)
    angle = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    s = float(s)
    if angle < 1e-12 or angle > math.pi - 1e-6:
        c, sn, u0, u1, u2, k = 1.0, 0.0, 0.0, 0.0, 0.0, 0.0
    else:
        u0, u1, u2 = w0 / angle, w1 / angle, w2 / angle
        c, sn = math.cos(s * angle), math.sin(s * angle)
        k = 1.0 - c
    # The first two columns of exp(s·ω) by Rodrigues' formula, then R_a times each.
    e_x = (c + k * u0 * u0, k * u0 * u1 + sn * u2, k * u0 * u2 - sn * u1)
    e_y = (k * u0 * u1 - sn * u2, c + k * u1 * u1, k * u1 * u2 + sn * u0)
    pa, pb = np.asarray(a[POSITION], float).tolist(), np.asarray(b[POSITION], float).tolist()
    return np.array([pa[i] + s * (pb[i] - pa[i]) for i in range(3)]
                    + [xa[i] * e[0] + ya[i] * e[1] + za[i] * e[2] for e in (e_x, e_y) for i in range(3)])


def rotation_from_6d(r6d: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix from a 6-D rotation by Gram-Schmidt; raises on degenerate input."""
    return np.array(_gram_schmidt(r6d)).T


def transform_from_pose(pose: np.ndarray) -> RigidTransform:
    """RigidTransform of a (9,) pose vector (the rotation re-orthonormalised)."""
    pose = np.asarray(pose, float)
    if pose.shape != (POSE_DIM,):
        raise ValueError(f"a pose has shape ({POSE_DIM},), got {pose.shape}")
    return RigidTransform(RotationMatrix(rotation_from_6d(pose[ROTATION_6D])), pose[POSITION])


def rotation_error(R_desired: np.ndarray, R_actual: np.ndarray) -> np.ndarray:
    """(3,) axis-angle vector (world frame) of R_desired · R_actualᵀ: the rotation that takes the
    actual orientation to the desired one. Exact for any angle below π."""
    return np.array(_axis_angle((R_desired @ R_actual.T).tolist()))


def pose_error(pose: np.ndarray, X_WA: np.ndarray) -> np.ndarray:
    """(6,) ``[rotation error; position error]`` (world frame) that takes the actual pose X_WA,
    a 3×4 ``[R | p]`` matrix (``RigidTransform.GetAsMatrix34()``), to the target pose vector
    `pose` (9,): the same as ``rotation_error`` of ``rotation_from_6d`` and a difference."""
    x, y, z = _gram_schmidt(pose[ROTATION_6D])
    A = X_WA.tolist()  # rows [R_i0, R_i1, R_i2, p_i]
    R_err = [[xi * a[0] + yi * a[1] + zi * a[2] for a in A] for xi, yi, zi in zip(x, y, z)]
    p0, p1, p2 = np.asarray(pose[POSITION], float).tolist()
    return np.array(_axis_angle(R_err) + [p0 - A[0][3], p1 - A[1][3], p2 - A[2][3]])
