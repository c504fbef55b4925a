"""Wrist force/torque sensor and tool-centre-point pose/velocity of one arm."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.systems.framework import LeafSystem

from ..pose import POSE_DIM, cross

GRAVITY = np.array([0.0, 0.0, -9.81])


class ArmSensors(LeafSystem):
    """Reads the plant's body poses, velocities and joint reaction forces for one arm.

    The wrist sensor is the weld between link 7 and the hand: its reaction force F (applied by
    the flange on the hand, at the hand origin = flange point) gives the raw sensor reading
    ``wrench_raw = −F`` — the wrench the hand (tool, grasped object and contacts) exerts on the
    sensor, i.e. contact wrench + tool weight in a static press. ``wrench`` removes the hand's
    own weight, as a bias-compensated F/T sensor does; a held object's weight stays in it.
    Both are in the world frame, about the flange point, Drake order ``[τ(3); f(3)]``.

    .. pydrake_system::

        name: ArmSensors
        input_ports:
        - body_poses
        - body_spatial_velocities
        - reaction_forces
        output_ports:
        - wrench
        - wrench_raw
        - tcp_pose
        - tcp_velocity

    ``tcp_pose`` is the 9-vector of ``pose.py``; ``tcp_velocity`` the TCP's spatial velocity
    ``[ω; v]`` in the world frame.
    """

    def __init__(self, hand_body_index, wrist_joint_index, p_HTcp, hand_mass: float,
                 p_HCom, name: str = "arm_sensors"):
        super().__init__()
        self.set_name(name)
        self._hand = int(hand_body_index)
        self._wrist = int(wrist_joint_index)
        self._p_HTcp = np.asarray(p_HTcp, float)
        self._hand_weight = hand_mass * GRAVITY
        self._p_HCom = np.asarray(p_HCom, float)
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self._velocities = self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()]))
        self._reactions = self.DeclareAbstractInputPort(
            "reaction_forces", AbstractValue.Make([SpatialForce()]))
        pose_ticket = {self._poses.ticket()}
        wrench_tickets = {self._poses.ticket(), self._reactions.ticket()}
        self.DeclareVectorOutputPort("wrench", 6, self._calc_wrench, wrench_tickets)
        self.DeclareVectorOutputPort("wrench_raw", 6, self._calc_wrench_raw, wrench_tickets)
        self.DeclareVectorOutputPort("tcp_pose", POSE_DIM, self._calc_tcp_pose, pose_ticket)
        self.DeclareVectorOutputPort("tcp_velocity", 6, self._calc_tcp_velocity,
                                     {self._poses.ticket(), self._velocities.ticket()})

    # These run at 1 kHz (the gates read ``wrench``). Each Eval of an abstract port converts the
    # whole std::vector to a Python list (~6 µs for ~20 entries), so each calc evaluates each
    # port once, and the rotation is applied to [τ f] in one matmul (~28 → ~20 µs per
    # wrench, hot).
    def _hand_pose(self, context) -> np.ndarray:
        """(3, 4) [R_WH | p_WH] of the hand."""
        return self._poses.Eval(context)[self._hand].GetAsMatrix34()

    def _raw(self, R_WH: np.ndarray, context) -> np.ndarray:
        """(6,) raw sensor wrench −F in the world frame."""
        F = self._reactions.Eval(context)[self._wrist].get_coeffs()  # [τ; f] on the hand, H frame
        return -(F.reshape(2, 3) @ R_WH.T).ravel()  # rows (R τ)ᵀ, (R f)ᵀ

    def _calc_wrench_raw(self, context, output):
        output.SetFromVector(self._raw(self._hand_pose(context)[:, :3], context))

    def _calc_wrench(self, context, output):
        R_WH = self._hand_pose(context)[:, :3]
        wrench = self._raw(R_WH, context)
        wrench[:3] -= cross(R_WH @ self._p_HCom, self._hand_weight)
        wrench[3:] -= self._hand_weight
        output.SetFromVector(wrench)

    def _calc_tcp_pose(self, context, output):
        X_WH = self._hand_pose(context)
        p_WTcp = X_WH[:, 3] + X_WH[:, :3] @ self._p_HTcp
        output.SetFromVector(np.concatenate((p_WTcp, X_WH[:, 0], X_WH[:, 1])))  # pose.py layout

    def _calc_tcp_velocity(self, context, output):
        R_WH = self._hand_pose(context)[:, :3]
        V = self._velocities.Eval(context)[self._hand].get_coeffs()  # [ω; v] of Ho, world frame
        w = V[:3]
        output.SetFromVector(np.concatenate((w, V[3:] + cross(w, R_WH @ self._p_HTcp))))
