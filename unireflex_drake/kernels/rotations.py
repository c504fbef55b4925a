"""Rotation kernels on the 9-number pose ``[p (3), r6d (6)]`` of ``pose.py`` (compiled).

Each returns a status beside its result: 0 = valid, ``ZERO_FIRST_COLUMN`` or
``PARALLEL_COLUMNS`` for a degenerate 6-D rotation (the Python wrappers in ``pose.py`` raise
then, naming the value); results with a non-zero status are not meaningful.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .small_linalg import matmul_t, t_matmul

VALID, ZERO_FIRST_COLUMN, PARALLEL_COLUMNS = 0, 1, 2


@njit(cache=True)
def gram_schmidt(r6d):
    """(R (3, 3), status): the rotation whose first two columns are r6d's halves made
    orthonormal (Zhou et al. 2019); the third is their cross product."""
    R = np.zeros((3, 3))
    a0, a1, a2, b0, b1, b2 = r6d[0], r6d[1], r6d[2], r6d[3], r6d[4], r6d[5]
    na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if not na > 1e-9:
        return R, ZERO_FIRST_COLUMN
    x0, x1, x2 = a0 / na, a1 / na, a2 / na
    d = x0 * b0 + x1 * b1 + x2 * b2
    b0, b1, b2 = b0 - x0 * d, b1 - x1 * d, b2 - x2 * d
    nb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    if not nb > 1e-9:
        return R, PARALLEL_COLUMNS
    y0, y1, y2 = b0 / nb, b1 / nb, b2 / nb
    R[0, 0], R[1, 0], R[2, 0] = x0, x1, x2
    R[0, 1], R[1, 1], R[2, 1] = y0, y1, y2
    R[0, 2], R[1, 2], R[2, 2] = x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0
    return R, VALID


@njit(cache=True)
def axis_angle(R):
    """(3,) axis-angle vector θ·u of a rotation matrix whose angle is below π."""
    angle = math.acos(min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0))))
    # (R − Rᵀ)/2 = sin(θ)·[u]×; below 1e-6 rad, sin(θ)·u ≈ θ·u.
    scale = 0.5 if angle < 1e-6 else 0.5 * angle / math.sin(angle)
    out = np.empty(3)
    out[0] = scale * (R[2, 1] - R[1, 2])
    out[1] = scale * (R[0, 2] - R[2, 0])
    out[2] = scale * (R[1, 0] - R[0, 1])
    return out


@njit(cache=True)
def pose_error(pose, R, p):
    """((6,) [rotation error; position error] in the world frame that takes the pose (R, p)
    to the target `pose` (9,), status of the target's rotation)."""
    Rt, status = gram_schmidt(pose[3:9])
    error = np.zeros(6)
    if status != VALID:
        return error, status
    error[:3] = axis_angle(matmul_t(Rt, R))
    for i in range(3):
        error[3 + i] = pose[i] - p[i]
    return error, VALID


@njit(cache=True)
def interpolate_pose(a, b, s, out):
    """Writes into `out` (9,) the pose the fraction s of the way from pose a to pose b — the
    position on the line, the rotation R_a·exp(s·log(R_aᵀR_b)); rotations within 1e-6 rad of a
    half turn apart (no unique geodesic) keep a's — and returns the status."""
    Ra, status = gram_schmidt(a[3:9])
    if status != VALID:
        return status
    Rb, status = gram_schmidt(b[3:9])
    if status != VALID:
        return status
    w = axis_angle(t_matmul(Ra, Rb))
    angle = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    if angle < 1e-12 or angle > math.pi - 1e-6:
        c, sn, u0, u1, u2, k = 1.0, 0.0, 0.0, 0.0, 0.0, 0.0
    else:
        u0, u1, u2 = w[0] / angle, w[1] / angle, w[2] / angle
        c, sn = math.cos(s * angle), math.sin(s * angle)
        k = 1.0 - c
    # The first two columns of exp(s·ω) by Rodrigues' formula, then R_a times each.
    e = np.empty((3, 2))
    e[0, 0], e[1, 0], e[2, 0] = c + k * u0 * u0, k * u0 * u1 + sn * u2, k * u0 * u2 - sn * u1
    e[0, 1], e[1, 1], e[2, 1] = k * u0 * u1 - sn * u2, c + k * u1 * u1, k * u1 * u2 + sn * u0
    for i in range(3):
        out[i] = a[i] + s * (b[i] - a[i])
        out[3 + i] = Ra[i, 0] * e[0, 0] + Ra[i, 1] * e[1, 0] + Ra[i, 2] * e[2, 0]
        out[6 + i] = Ra[i, 0] * e[0, 1] + Ra[i, 1] * e[1, 1] + Ra[i, 2] * e[2, 1]
    return VALID
