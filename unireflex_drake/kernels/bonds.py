"""The adhesive's bonds between two free bodies, compiled (``tasks/adhesion.py`` calls them).

A free body's state is Drake's quaternion floating joint's: x = [q_w, q_x, q_y, q_z, p (3),
ω_WB (3), v_WBo (3)] (positions, then velocities, both in the world frame), and its generalized
force is the spatial force on it about its origin, world frame, in that velocity order:
[τ_Bo (3); f (3)].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def quaternion_rotation(q):
    """(3, 3) R of a quaternion [w, x, y, z] (normalised first)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return R


@njit(cache=True)
def bond_forces(points_A, anchors_B, x_A, x_B, stiffness, damping, damage, f, r_A):
    """Writes into f (M, 3) each bond's force on body A (world; zero once broken: damage ≥ 1),
    f_i = −k d_i − c ḋ_i for the separation d_i of point i of A (`points_A`, in A) from its
    anchor on B (`anchors_B`, in B), and into r_A (M, 3) the point from A's origin (world)."""
    R_A, R_B = quaternion_rotation(x_A[:4]), quaternion_rotation(x_B[:4])
    ra, rb = np.empty(3), np.empty(3)
    wa, wb = x_A[7:10], x_B[7:10]
    for i in range(points_A.shape[0]):
        for j in range(3):
            ra[j] = R_A[j, 0] * points_A[i, 0] + R_A[j, 1] * points_A[i, 1] + R_A[j, 2] * points_A[i, 2]
            rb[j] = R_B[j, 0] * anchors_B[i, 0] + R_B[j, 1] * anchors_B[i, 1] + R_B[j, 2] * anchors_B[i, 2]
        intact = damage[i] < 1.0
        for j in range(3):
            r_A[i, j] = ra[j]
        for j in range(3):
            k, l = (j + 1) % 3, (j + 2) % 3
            d = (x_A[4 + j] + ra[j]) - (x_B[4 + j] + rb[j])
            v = (x_A[10 + j] + wa[k] * ra[l] - wa[l] * ra[k]) - (x_B[10 + j] + wb[k] * rb[l] - wb[l] * rb[k])
            f[i, j] = (-stiffness * d - damping * v) if intact else 0.0


@njit(cache=True)
def body_wrenches(f, r_A, p_A, p_B, out):
    """Writes into out (2, 6) the bonds' spatial forces [τ (3); f (3)] about each body's origin,
    world frame: Σ f_i at the points on A, and −Σ f_i at the same points on B (an
    action–reaction pair along one line: no net moment)."""
    out[:, :] = 0.0
    for i in range(f.shape[0]):
        rb = r_A[i] + p_A - p_B  # the bond point from B's origin
        for j in range(3):
            k, l = (j + 1) % 3, (j + 2) % 3
            out[0, j] += r_A[i, k] * f[i, l] - r_A[i, l] * f[i, k]
            out[0, 3 + j] += f[i, j]
            out[1, j] -= rb[k] * f[i, l] - rb[l] * f[i, k]
            out[1, 3 + j] -= f[i, j]


@njit(cache=True)
def damage_step(f, damage, period, yield_force, yield_time, out):
    """Writes into out (M,) each bond's damage after one period under its force f (M, 3):
    D + period·max(‖f‖ − f_yield, 0)/(f_yield·τ_yield); returns Σ‖f‖, the intact bonds' total
    force [N]."""
    total = 0.0
    for i in range(f.shape[0]):
        magnitude = math.sqrt(f[i, 0] * f[i, 0] + f[i, 1] * f[i, 1] + f[i, 2] * f[i, 2])
        total += magnitude
        out[i] = damage[i] + period * max(magnitude - yield_force, 0.0) / (yield_force * yield_time)
    return total
