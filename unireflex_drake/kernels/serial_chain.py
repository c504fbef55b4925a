"""Rigid-body kinematics and dynamics of a serial arm of revolute joints (compiled).

``serial_chain(plant, tool)`` reads a finalized ``MultibodyPlant`` once — its revolute joints
from the world to `tool`'s body, the fixed transforms between them and every body's inertia,
bodies welded together lumped into one link — into a ``SerialChain`` of float64 arrays. The
compiled functions then give, for positions q and velocities v (n,):

- ``tool_pose``: the tool frame's pose (R, p) in the world; ``tool_kinematics`` adds its
  Jacobian;
- ``arm_dynamics``: the tool's pose, its Jacobian J (6, n) (``[ω; v]`` of the tool origin =
  J v), the mass matrix M(q) (composite rigid bodies), the generalized gravity force τ_g(q)
  (Drake's ``CalcGravityGeneralizedForces`` sign) and, if asked, C(q, v)v (recursive
  Newton–Euler with q̈ = 0 and no gravity: Drake's ``CalcBiasTerm``).

The compiled functions take the chain ``packed()`` into one vector (one argument to pass: a
tuple of eleven arrays costs ~2 µs to hand to compiled code, one vector ~0.2 µs).

``tests/test_kernels.py`` checks all of them against the plant to 1e-9 (the arm with its hand
and a payload). Everything is in the world frame; a link frame is its first body's frame.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .layout import Layout

# One joint's block of the packed chain, then the tail after the last joint.
JOINT = Layout(joint_R=9, joint_p=3, axis=3, child_R=9, child_p=3, mass=1, com=3, inertia=9)
TAIL = Layout(tool_R=9, tool_p=3, gravity=3)
_JR, _JP, _AX = JOINT.offset("joint_R"), JOINT.offset("joint_p"), JOINT.offset("axis")
_CR, _CP, _MASS = JOINT.offset("child_R"), JOINT.offset("child_p"), JOINT.offset("mass")
_COM, _INERTIA = JOINT.offset("com"), JOINT.offset("inertia")
_TR, _TP, _G = TAIL.offset("tool_R"), TAIL.offset("tool_p"), TAIL.offset("gravity")
_JS, _TAIL_SIZE = JOINT.size, TAIL.size


class SerialChain(NamedTuple):
    """n revolute joints; link i is the body joint i moves (and the bodies welded to it)."""

    joint_R: np.ndarray  # (n, 3, 3) rotation of joint i's parent frame F_i in link i−1 (world for i = 0)
    joint_p: np.ndarray  # (n, 3) its origin in link i−1
    axis: np.ndarray  # (n, 3) joint i's axis in F_i (unit)
    child_R: np.ndarray  # (n, 3, 3) rotation of link i's frame in joint i's child frame M_i
    child_p: np.ndarray  # (n, 3) its origin in M_i
    mass: np.ndarray  # (n,) link mass [kg]
    com: np.ndarray  # (n, 3) centre of mass in the link frame [m]
    inertia: np.ndarray  # (n, 3, 3) rotational inertia about the centre of mass, link frame [kg m²]
    tool_R: np.ndarray  # (3, 3) rotation of the tool frame in link n−1
    tool_p: np.ndarray  # (3,) its origin in link n−1
    gravity: np.ndarray  # (3,) gravity acceleration, world [m/s²]

    @property
    def num_joints(self) -> int:
        return len(self.mass)

    def packed(self) -> np.ndarray:
        """(JOINT.size·n + TAIL.size,) the chain as the compiled functions take it."""
        per_joint = [np.concatenate([np.ravel(getattr(self, name)[i]) if name != "mass" else
                                     [self.mass[i]] for name in JOINT.names()])
                     for i in range(self.num_joints)]
        tail = [np.ravel(getattr(self, name)) for name in TAIL.names()]
        return np.ascontiguousarray(np.concatenate(per_joint + tail), dtype=np.float64)


def serial_chain(plant, tool_frame) -> SerialChain:
    """The SerialChain of a finalized `plant` from the world to `tool_frame` (a Frame).

    Raises ValueError if the path holds a joint that is neither revolute nor a weld, or if a
    joint branches off the chain (its bodies' inertia would be missing)."""
    from pydrake.multibody.tree import RevoluteJoint, WeldJoint

    context = plant.CreateDefaultContext()
    joint_of_child = {plant.get_joint(j).child_body().index(): plant.get_joint(j)
                      for j in plant.GetJointIndices()}
    path, body = [], tool_frame.body()
    while body.index() != plant.world_body().index():
        joint = joint_of_child.get(body.index())
        if joint is None or not isinstance(joint, (RevoluteJoint, WeldJoint)):
            raise ValueError(f"serial_chain: body {body.name()!r} is not attached by a revolute "
                             f"or weld joint (got {type(joint).__name__})")
        path.append(joint)
        body = joint.parent_body()
    revolute = [j for j in reversed(path) if isinstance(j, RevoluteJoint)]
    links = [j.child_body() for j in revolute]
    carried = {b.index() for link in links for b in plant.GetBodiesWeldedTo(link)}
    branches = [plant.get_joint(j).name() for j in plant.GetJointIndices()
                if plant.get_joint(j).parent_body().index() in carried
                and plant.get_joint(j).child_body().index() not in carried]
    if branches:
        raise ValueError(f"serial_chain: joints {branches} branch off the chain (their bodies' "
                         f"inertia would be missing)")

    def transform(frame_a, frame_b):
        X = plant.CalcRelativeTransform(context, frame_a, frame_b)
        return X.rotation().matrix(), X.translation()

    n = len(revolute)
    arrays = {k: np.zeros(s) for k, s in (("joint_R", (n, 3, 3)), ("joint_p", (n, 3)),
                                           ("axis", (n, 3)), ("child_R", (n, 3, 3)),
                                           ("child_p", (n, 3)), ("mass", (n,)), ("com", (n, 3)),
                                           ("inertia", (n, 3, 3)))}
    previous = plant.world_frame()
    for i, (joint, link) in enumerate(zip(revolute, links)):
        arrays["joint_R"][i], arrays["joint_p"][i] = transform(previous, joint.frame_on_parent())
        arrays["axis"][i] = joint.revolute_axis()
        arrays["child_R"][i], arrays["child_p"][i] = transform(joint.frame_on_child(),
                                                              link.body_frame())
        arrays["mass"][i], arrays["com"][i], arrays["inertia"][i] = _lumped_inertia(
            plant, context, link)
        previous = link.body_frame()
    tool_R, tool_p = transform(previous, tool_frame)
    return SerialChain(**arrays, tool_R=tool_R, tool_p=tool_p,
                       gravity=np.asarray(plant.gravity_field().gravity_vector(), float))


def _lumped_inertia(plant, context, link) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, com (3,), inertia about the com (3, 3)) of `link` and every body welded to it,
    in the link's frame."""
    parts = []
    for body in plant.GetBodiesWeldedTo(link):
        M = body.CalcSpatialInertiaInBodyFrame(context)  # about Bo, in B
        X = plant.CalcRelativeTransform(context, link.body_frame(), body.body_frame())
        R = X.rotation().matrix()
        m, c_B = M.get_mass(), M.get_com()
        I_cm_B = M.Shift(c_B).CalcRotationalInertia().CopyToFullMatrix3()
        parts.append((m, X.translation() + R @ c_B, R @ I_cm_B @ R.T))
    mass = sum(m for m, _, _ in parts)
    com = sum(m * c for m, c, _ in parts) / mass if mass > 0 else np.zeros(3)
    inertia = np.zeros((3, 3))
    for m, c, I in parts:  # parallel axis theorem: I + m(|d|²1 − d dᵀ)
        d = c - com
        inertia += I + m * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, com, inertia


@njit(cache=True)
def _num_joints(chain) -> int:
    return (chain.shape[0] - _TAIL_SIZE) // _JS


@njit(cache=True)
def _mul33(A, B, out):
    """out = A B for 3×3 (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def _rotate_about(RF, u, angle, R, out):
    """out = RF · Rot(u, angle) (Rodrigues; u a unit axis; R: 3×3 scratch)."""
    c, s = math.cos(angle), math.sin(angle)
    k = 1.0 - c
    R[0, 0], R[0, 1], R[0, 2] = c + k * u[0] * u[0], k * u[0] * u[1] - s * u[2], k * u[0] * u[2] + s * u[1]
    R[1, 0], R[1, 1], R[1, 2] = k * u[0] * u[1] + s * u[2], c + k * u[1] * u[1], k * u[1] * u[2] - s * u[0]
    R[2, 0], R[2, 1], R[2, 2] = k * u[0] * u[2] - s * u[1], k * u[1] * u[2] + s * u[0], c + k * u[2] * u[2]
    _mul33(RF, R, out)


@njit(cache=True)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True)
def _forward(chain, q, link_R, z, o, com):
    """Fills each link's rotation link_R (n, 3, 3), joint axis z and origin o (n, 3) and link
    centre of mass com (n, 3) at q; returns the tool's (R (3, 3), p (3,)), world frame."""
    n = q.shape[0]
    R, p = np.eye(3), np.zeros(3)
    RF, RM, scratch = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    for i in range(n):
        b = i * _JS
        _mul33(R, chain[b + _JR:b + _JR + 9].reshape(3, 3), RF)
        for r in range(3):
            o[i, r] = p[r] + R[r, 0] * chain[b + _JP] + R[r, 1] * chain[b + _JP + 1] + R[r, 2] * chain[b + _JP + 2]
            z[i, r] = RF[r, 0] * chain[b + _AX] + RF[r, 1] * chain[b + _AX + 1] + RF[r, 2] * chain[b + _AX + 2]
        _rotate_about(RF, chain[b + _AX:b + _AX + 3], q[i], scratch, RM)
        _mul33(RM, chain[b + _CR:b + _CR + 9].reshape(3, 3), R)
        for r in range(3):
            p[r] = o[i, r] + RM[r, 0] * chain[b + _CP] + RM[r, 1] * chain[b + _CP + 1] + RM[r, 2] * chain[b + _CP + 2]
        for r in range(3):
            com[i, r] = p[r] + R[r, 0] * chain[b + _COM] + R[r, 1] * chain[b + _COM + 1] + R[r, 2] * chain[b + _COM + 2]
        link_R[i] = R
    t = n * _JS
    tool_R = np.empty((3, 3))
    _mul33(R, chain[t + _TR:t + _TR + 9].reshape(3, 3), tool_R)
    tool_p = np.empty(3)
    for r in range(3):
        tool_p[r] = p[r] + R[r, 0] * chain[t + _TP] + R[r, 1] * chain[t + _TP + 1] + R[r, 2] * chain[t + _TP + 2]
    return tool_R, tool_p


@njit(cache=True)
def tool_pose(chain, q):
    """(R (3, 3), p (3,)) of the tool frame in the world at positions q (n,)."""
    n = _num_joints(chain)
    return _forward(chain, q, np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3)),
                    np.empty((n, 3)))


@njit(cache=True)
def _jacobian(z, o, tool_p):
    """(6, n): column i is [z_i; z_i × (p_tool − o_i)] (revolute joints)."""
    n = z.shape[0]
    J = np.empty((6, n))
    for i in range(n):
        J[0, i], J[1, i], J[2, i] = z[i, 0], z[i, 1], z[i, 2]
        J[3, i], J[4, i], J[5, i] = _cross(z[i, 0], z[i, 1], z[i, 2], tool_p[0] - o[i, 0],
                                           tool_p[1] - o[i, 1], tool_p[2] - o[i, 2])
    return J


@njit(cache=True)
def tool_kinematics(chain, q):
    """(R (3, 3), p (3,), J (6, n)): the tool frame's pose and Jacobian (``[ω; v]`` of its
    origin = J v) at positions q, world frame."""
    n = q.shape[0]
    link_R, z, o, com = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    R, p = _forward(chain, q, link_R, z, o, com)
    return R, p, _jacobian(z, o, p)


@njit(cache=True)
def _world_inertia(chain, b, R, tmp, out):
    """out = R I Rᵀ: link b's inertia about its centre of mass in the world frame (tmp: 3×3
    scratch)."""
    I = chain[b * _JS + _INERTIA:b * _JS + _INERTIA + 9].reshape(3, 3)
    _mul33(R, I, tmp)
    for i in range(3):
        for j in range(3):
            out[i, j] = tmp[i, 0] * R[j, 0] + tmp[i, 1] * R[j, 1] + tmp[i, 2] * R[j, 2]


@njit(cache=True)
def arm_dynamics(chain, q, v, with_bias):
    """(tool_R (3, 3), tool_p (3,), J (6, n), M (n, n), τ_g (n,), C(q, v)v (n,); zeros unless
    `with_bias`) of the packed `chain` at q, v.

    M by composite rigid bodies: with m, c and I_c (about c) of links i..n−1 moving together,
    M_ji = z_j · (I_c z_i + (c − o_j) × m z_i × (c − o_i)) for j ≤ i; τ_g,i = z_i · ((c − o_i) ×
    m g). C(q, v)v by Newton–Euler: forward ω_i = ω_{i−1} + z_i v_i, α_i = α_{i−1} + ω_{i−1} ×
    z_i v_i, the joint origin's a_i = a_{i−1} + α_{i−1} × r + ω_{i−1} × (ω_{i−1} × r) (r = o_i −
    o_{i−1}), the com's a_c = a_i + α_i × d + ω_i × (ω_i × d) (d = c_i − o_i); backward f_i =
    m_i a_c + f_{i+1}, n_i = I α_i + ω_i × Iω_i + d × m_i a_c + n_{i+1} + (o_{i+1} − o_i) ×
    f_{i+1} about o_i; τ_i = z_i · n_i."""
    n = q.shape[0]
    link_R, z, o, com = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    tool_R, tool_p = _forward(chain, q, link_R, z, o, com)
    J = _jacobian(z, o, tool_p)
    t = n * _JS
    g0, g1, g2 = chain[t + _G], chain[t + _G + 1], chain[t + _G + 2]
    # Composite bodies, tip to base: mass, first moment, inertia about the world origin.
    I_link = np.empty((n, 3, 3))
    M, tau_g = np.zeros((n, n)), np.zeros(n)
    m_c, s0, s1, s2 = 0.0, 0.0, 0.0, 0.0
    I_O, tmp = np.zeros((3, 3)), np.empty((3, 3))
    for i in range(n - 1, -1, -1):
        m = chain[i * _JS + _MASS]
        _world_inertia(chain, i, link_R[i], tmp, I_link[i])
        c0, c1, c2 = com[i, 0], com[i, 1], com[i, 2]
        cc = c0 * c0 + c1 * c1 + c2 * c2
        for r in range(3):
            for k in range(3):
                I_O[r, k] += I_link[i, r, k] - m * com[i, r] * com[i, k]
            I_O[r, r] += m * cc
        m_c += m
        s0, s1, s2 = s0 + m * c0, s1 + m * c1, s2 + m * c2
        if m_c <= 0.0:
            continue
        x0, x1, x2 = s0 / m_c, s1 / m_c, s2 / m_c  # the composite's centre of mass
        xx = x0 * x0 + x1 * x1 + x2 * x2
        zi0, zi1, zi2 = z[i, 0], z[i, 1], z[i, 2]
        xz = x0 * zi0 + x1 * zi1 + x2 * zi2
        # L = I_c z_i with I_c = I_O − m_c(|x|² 1 − x xᵀ)
        L0 = I_O[0, 0] * zi0 + I_O[0, 1] * zi1 + I_O[0, 2] * zi2 - m_c * (xx * zi0 - x0 * xz)
        L1 = I_O[1, 0] * zi0 + I_O[1, 1] * zi1 + I_O[1, 2] * zi2 - m_c * (xx * zi1 - x1 * xz)
        L2 = I_O[2, 0] * zi0 + I_O[2, 1] * zi1 + I_O[2, 2] * zi2 - m_c * (xx * zi2 - x2 * xz)
        h0, h1, h2 = _cross(zi0, zi1, zi2, x0 - o[i, 0], x1 - o[i, 1], x2 - o[i, 2])
        h0, h1, h2 = m_c * h0, m_c * h1, m_c * h2  # the composite's momentum at unit q̇_i
        for j in range(i + 1):
            e0, e1, e2 = _cross(x0 - o[j, 0], x1 - o[j, 1], x2 - o[j, 2], h0, h1, h2)
            Mji = z[j, 0] * (L0 + e0) + z[j, 1] * (L1 + e1) + z[j, 2] * (L2 + e2)
            M[j, i] = Mji
            M[i, j] = Mji
        w0, w1, w2 = _cross(x0 - o[i, 0], x1 - o[i, 1], x2 - o[i, 2], m_c * g0, m_c * g1, m_c * g2)
        tau_g[i] = zi0 * w0 + zi1 * w1 + zi2 * w2
    bias = np.zeros(n)
    if with_bias:
        _bias(chain, I_link, z, o, com, v, bias)
    return tool_R, tool_p, J, M, tau_g, bias


@njit(cache=True)
def _bias(chain, I_link, z, o, com, v, out):
    """out = C(q, v)v (``arm_dynamics``'s Newton–Euler pass; I_link: world inertias)."""
    n = v.shape[0]
    w0 = w1 = w2 = al0 = al1 = al2 = a0 = a1 = a2 = 0.0
    F, N = np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        r0, r1, r2 = (o[i, 0] - o[i - 1, 0], o[i, 1] - o[i - 1, 1], o[i, 2] - o[i - 1, 2]) \
            if i > 0 else (0.0, 0.0, 0.0)
        t0, t1, t2 = _cross(al0, al1, al2, r0, r1, r2)
        u0, u1, u2 = _cross(w0, w1, w2, r0, r1, r2)
        u0, u1, u2 = _cross(w0, w1, w2, u0, u1, u2)
        a0, a1, a2 = a0 + t0 + u0, a1 + t1 + u1, a2 + t2 + u2
        zv0, zv1, zv2 = z[i, 0] * v[i], z[i, 1] * v[i], z[i, 2] * v[i]
        t0, t1, t2 = _cross(w0, w1, w2, zv0, zv1, zv2)
        al0, al1, al2 = al0 + t0, al1 + t1, al2 + t2
        w0, w1, w2 = w0 + zv0, w1 + zv1, w2 + zv2
        d0, d1, d2 = com[i, 0] - o[i, 0], com[i, 1] - o[i, 1], com[i, 2] - o[i, 2]
        t0, t1, t2 = _cross(al0, al1, al2, d0, d1, d2)
        u0, u1, u2 = _cross(w0, w1, w2, d0, d1, d2)
        u0, u1, u2 = _cross(w0, w1, w2, u0, u1, u2)
        m = chain[i * _JS + _MASS]
        F[i, 0], F[i, 1], F[i, 2] = m * (a0 + t0 + u0), m * (a1 + t1 + u1), m * (a2 + t2 + u2)
        I = I_link[i]
        Iw0 = I[0, 0] * w0 + I[0, 1] * w1 + I[0, 2] * w2
        Iw1 = I[1, 0] * w0 + I[1, 1] * w1 + I[1, 2] * w2
        Iw2 = I[2, 0] * w0 + I[2, 1] * w1 + I[2, 2] * w2
        c0, c1, c2 = _cross(w0, w1, w2, Iw0, Iw1, Iw2)
        N[i, 0] = I[0, 0] * al0 + I[0, 1] * al1 + I[0, 2] * al2 + c0
        N[i, 1] = I[1, 0] * al0 + I[1, 1] * al1 + I[1, 2] * al2 + c1
        N[i, 2] = I[2, 0] * al0 + I[2, 1] * al1 + I[2, 2] * al2 + c2
    f0 = f1 = f2 = m0 = m1 = m2 = 0.0  # from link i+1 on link i; moment about o_{i+1}
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            t0, t1, t2 = _cross(o[i + 1, 0] - o[i, 0], o[i + 1, 1] - o[i, 1], o[i + 1, 2] - o[i, 2],
                                f0, f1, f2)
            m0, m1, m2 = m0 + t0, m1 + t1, m2 + t2  # now about o_i
        f0, f1, f2 = f0 + F[i, 0], f1 + F[i, 1], f2 + F[i, 2]
        t0, t1, t2 = _cross(com[i, 0] - o[i, 0], com[i, 1] - o[i, 1], com[i, 2] - o[i, 2],
                            F[i, 0], F[i, 1], F[i, 2])
        m0, m1, m2 = m0 + N[i, 0] + t0, m1 + N[i, 1] + t1, m2 + N[i, 2] + t2
        out[i] = z[i, 0] * m0 + z[i, 1] * m1 + z[i, 2] * m2
