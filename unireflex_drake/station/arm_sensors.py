"""Wrist force/torque sensor and tool-centre-point pose/velocity of one arm."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.systems.framework import LeafSystem

from ..pose import POSE_DIM, cross, pose_from_transform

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

    def _raw(self, context) -> tuple[np.ndarray, np.ndarray]:
        R_WH = self._poses.Eval(context)[self._hand].rotation().matrix()
        F = self._reactions.Eval(context)[self._wrist]  # on the hand, in the hand frame
        return -R_WH @ F.rotational(), -R_WH @ F.translational()

    def _calc_wrench_raw(self, context, output):
        torque, force = self._raw(context)
        output.SetFromVector(np.concatenate([torque, force]))

    def _calc_wrench(self, context, output):
        torque, force = self._raw(context)
        R_WH = self._poses.Eval(context)[self._hand].rotation().matrix()
        weight_torque = cross(R_WH @ self._p_HCom, self._hand_weight)
        output.SetFromVector(np.concatenate([torque - weight_torque, force - self._hand_weight]))

    def _calc_tcp_pose(self, context, output):
        X_WH = self._poses.Eval(context)[self._hand]
        output.SetFromVector(pose_from_transform(X_WH @ RigidTransform(self._p_HTcp)))

    def _calc_tcp_velocity(self, context, output):
        R_WH = self._poses.Eval(context)[self._hand].rotation().matrix()
        V = self._velocities.Eval(context)[self._hand]
        w = V.rotational()
        output.SetFromVector(np.concatenate([w, V.translational() + cross(w, R_WH @ self._p_HTcp)]))
