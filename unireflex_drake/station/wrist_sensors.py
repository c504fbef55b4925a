"""The wrist force/torque sensors of both arms, read from the plant's joint reaction forces."""

from __future__ import annotations

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.systems.framework import LeafSystem

from ..kernels.serial_chain import tool_pose

GRAVITY = np.array([0.0, 0.0, -9.81])
ARMS = ("left", "right")
WRENCHES = ("wrench", "wrench_raw")  # per arm, in this order, in the ``wrenches`` port


class WristSensors(LeafSystem):
    """Each arm's wrist F/T sensor: the weld between link 7 and the hand.

    The weld's reaction force F (applied by the flange on the hand, at the hand origin = flange
    point, hand frame) gives the raw reading ``wrench_raw = −F`` in the world frame — the wrench
    the hand (tool, grasped object and contacts) exerts on the sensor, i.e. contact wrench +
    tool weight in a static press. ``wrench`` removes the hand's own weight, as a
    bias-compensated F/T sensor does; a held object's weight stays in it. Both about the flange
    point, Drake order ``[τ(3); f(3)]``.

    .. pydrake_system::

        name: WristSensors
        input_ports:
        - left.state
        - right.state
        - reaction_forces
        output_ports:
        - wrenches

    ``wrenches`` (24) = [left wrench, left wrench_raw, right wrench, right wrench_raw] (6 each);
    the station splits it into ``{arm}.wrench`` and ``{arm}.wrench_raw``. One system for both
    arms: the plant's ``reaction_forces`` port is one list of every joint's reaction, which
    costs ~15–25 µs to hand to Python at each read, so it is read once per step for both (the
    hand's rotation comes from the arm's state, by its `chains`: ``kernels.serial_chain``, to
    its TCP, whose frame has the hand's orientation).
    """

    def __init__(self, chains: dict, wrist_joint_indices: dict, hand_mass: float, p_HCom,
                 name: str = "wrist_sensors"):
        super().__init__()
        self.set_name(name)
        self._chains = np.ascontiguousarray(np.stack([chains[arm] for arm in ARMS]), dtype=np.float64)
        self._wrists = [int(wrist_joint_indices[arm]) for arm in ARMS]
        self._hand_weight = hand_mass * GRAVITY
        self._p_HCom = np.asarray(p_HCom, float)
        self._states = [self.DeclareVectorInputPort(f"{arm}.state", 14) for arm in ARMS]
        self._reactions = self.DeclareAbstractInputPort(
            "reaction_forces", AbstractValue.Make([SpatialForce()]))
        self.DeclareVectorOutputPort(
            "wrenches", 12 * len(ARMS), self._calc,
            {self._reactions.ticket()} | {port.ticket() for port in self._states})

    def _calc(self, context, output):
        reactions = self._reactions.Eval(context)
        (left, right), (wl, wr) = self._states, self._wrists
        _wrenches(self._chains, left.Eval(context), right.Eval(context),
                  reactions[wl].get_coeffs(), reactions[wr].get_coeffs(), self._p_HCom,
                  self._hand_weight, output.get_mutable_value())


@njit(cache=True)
def _wrench(R_WH, F_H, p_HCom, hand_weight, out):
    """out (12,) = [wrench, wrench_raw] of one wrist: −F in the world frame, and that less the
    hand's weight (its moment about the flange point, then its force)."""
    for r in range(3):
        out[6 + r] = -(R_WH[r, 0] * F_H[0] + R_WH[r, 1] * F_H[1] + R_WH[r, 2] * F_H[2])
        out[9 + r] = -(R_WH[r, 0] * F_H[3] + R_WH[r, 1] * F_H[4] + R_WH[r, 2] * F_H[5])
    c = np.empty(3)
    for r in range(3):
        c[r] = R_WH[r, 0] * p_HCom[0] + R_WH[r, 1] * p_HCom[1] + R_WH[r, 2] * p_HCom[2]
    w = hand_weight
    out[0] = out[6] - (c[1] * w[2] - c[2] * w[1])
    out[1] = out[7] - (c[2] * w[0] - c[0] * w[2])
    out[2] = out[8] - (c[0] * w[1] - c[1] * w[0])
    for r in range(3):
        out[3 + r] = out[9 + r] - w[r]


@njit(cache=True)
def _wrenches(chains, left_state, right_state, F_left, F_right, p_HCom, hand_weight, out):
    """Writes both arms' [wrench, wrench_raw] into `out` (24,) (chains (2, ·): the packed
    chains, left then right)."""
    R_WH, _ = tool_pose(chains[0], left_state[:7])
    _wrench(R_WH, F_left, p_HCom, hand_weight, out[:12])
    R_WH, _ = tool_pose(chains[1], right_state[:7])
    _wrench(R_WH, F_right, p_HCom, hand_weight, out[12:])
