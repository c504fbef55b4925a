"""A control model of one arm: the Panda and its hand, welded at the arm's base pose.

Controllers and inverse kinematics use this model (the "control plant", as in Drake's
manipulation station): it has the arm's joints only, so its mass matrix, Jacobians and gravity
terms are those the arm's own controller would know. Objects the hand holds are not in it.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, ModelInstanceIndex, SpatialInertia, WeldJoint

from .hand import hand_sdf
from .panda import panda_arm_sdf


def add_arm_with_hand(plant: MultibodyPlant, prefix: str,
                      X_WBase: RigidTransform) -> tuple[ModelInstanceIndex, ModelInstanceIndex, WeldJoint]:
    """Adds ``{prefix}_panda`` welded at X_WBase and ``{prefix}_hand`` welded to its flange.
    Returns the arm's and the hand's model instances and the wrist weld (the F/T sensor)."""
    parser = Parser(plant)
    arm = parser.AddModelsFromString(panda_arm_sdf(f"{prefix}_panda"), "sdf")[0]
    hand = parser.AddModelsFromString(hand_sdf(f"{prefix}_hand"), "sdf")[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0", arm), X_WBase)
    wrist = plant.AddJoint(WeldJoint(
        f"{prefix}_wrist", plant.GetFrameByName("panda_flange", arm),
        plant.GetFrameByName("hand", hand), RigidTransform()))
    return arm, hand, wrist


def make_arm_control_plant(X_WBase: RigidTransform, time_step: float = 0.0,
                           payload: tuple[float, np.ndarray] | None = None) -> tuple[MultibodyPlant, Frame]:
    """Finalized single-arm plant (7 positions) and its TCP frame. `payload` = (mass [kg],
    centre of mass in the TCP frame [m]) adds a held load, as a robot's load setting does
    (gravity compensation then carries it)."""
    plant = MultibodyPlant(time_step)
    _, hand, _ = add_arm_with_hand(plant, "arm", X_WBase)
    tcp = plant.GetFrameByName("tcp", hand)
    if payload is not None and payload[0] > 0:
        mass, p_TcpCom = payload
        body = plant.AddRigidBody("payload", hand, SpatialInertia.SolidSphereWithMass(
            mass, 0.01).Shift(-np.asarray(p_TcpCom, float)))  # about the body origin (= TCP)
        plant.WeldFrames(tcp, body.body_frame())
    plant.Finalize()
    return plant, tcp
