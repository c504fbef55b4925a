"""Tool-centre-point pose and velocity of one arm, from its joint state."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from ..kernels.serial_chain import tool_kinematics, tool_pose
from ..pose import POSE_DIM


class ArmSensors(LeafSystem):
    """The TCP of one arm: its pose and spatial velocity, by the arm's forward kinematics.

    .. pydrake_system::

        name: ArmSensors
        input_ports:
        - state
        output_ports:
        - tcp_pose
        - tcp_velocity

    ``state`` (14) is the arm's ``[q; v]``; `chain` the packed ``kernels.serial_chain`` of the
    arm from the world to its TCP (the same model the plant simulates, so the values are the
    plant's to round-off). ``tcp_pose`` is the 9-vector of ``pose.py``; ``tcp_velocity`` the
    TCP's spatial velocity ``[ω; v]`` = J(q) v in the world frame.
    """

    def __init__(self, chain: np.ndarray, name: str = "arm_sensors"):
        super().__init__()
        self.set_name(name)
        self._chain = np.ascontiguousarray(chain, dtype=np.float64)
        self._state = self.DeclareVectorInputPort("state", 14)
        ticket = {self._state.ticket()}
        self.DeclareVectorOutputPort("tcp_pose", POSE_DIM, self._calc_tcp_pose, ticket)
        self.DeclareVectorOutputPort("tcp_velocity", 6, self._calc_tcp_velocity, ticket)

    def _calc_tcp_pose(self, context, output):
        R, p = tool_pose(self._chain, self._state.Eval(context)[:7])
        output.SetFromVector(np.concatenate((p, R[:, 0], R[:, 1])))  # pose.py layout

    def _calc_tcp_velocity(self, context, output):
        x = self._state.Eval(context)
        _, _, J = tool_kinematics(self._chain, x[:7])
        output.SetFromVector(J @ x[7:])
