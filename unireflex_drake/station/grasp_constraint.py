"""A grasp that locks the object where it is when the fingers close.

A gripper closing on an object within its capture range holds it at the pose it has in the
hand at that moment; it does not teleport the object onto a nominal grasp pose, nor pull it
there within a solver step. A weld constraint's frames are fixed when the plant is built, so a
weld can only hold the nominal pose: closed 1 cm off it, it yanks the arm (a torque-rate spike
of ~1e5 N·m/s), and seating the object there first moves whatever holds it (the glued note's
bonds took up to 59 N against a 20 N tear force and tore in every episode). Drake's distance
constraints keep their parameters in the Context, so a grasp here is six of them, hard (SAP,
infinite stiffness), arranged as a 3-3 hexapod between a triangle on the hand and a triangle on
the object:

    hand points   P_i = r (cos θ_i, sin θ_i, 0)            θ_i = 90° + 120°·i   (TCP frame)
    object points Q_j = r (cos(θ_j + 60°), sin(θ_j + 60°), h)                   (TCP frame, at closing)
    legs          P_i–Q_i and P_i–Q_{i−1}, each of length √(r² + h²)

``lock`` places the object's triangle at the object's *current* pose in the hand (each Q_j
expressed in the object's frame then) and activates the legs: the constraint holds with zero
violation from the first step, so nothing moves. The legs are rigid as a Gough–Stewart
platform of rotated triangles (``tests/test_station.py`` checks that a locked tool follows the
hand to 1e-4 m under load).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import DistanceConstraintParams, MultibodyPlant

RADIUS = 0.03  # r: the triangles' circumradius [m]
HEIGHT = 0.03  # h: the object's triangle along the TCP's z (into the object) [m]
_ANGLES = [math.radians(90.0 + 120.0 * i) for i in range(3)]
_HAND_POINTS = np.array([[RADIUS * math.cos(a), RADIUS * math.sin(a), 0.0] for a in _ANGLES])
_OBJECT_POINTS = np.array([[RADIUS * math.cos(a + math.pi / 3), RADIUS * math.sin(a + math.pi / 3),
                            HEIGHT] for a in _ANGLES])
_LEGS = [(i, j) for i in range(3) for j in (i, (i - 1) % 3)]  # (hand point, object point)
LEG_LENGTH = math.sqrt(RADIUS ** 2 + HEIGHT ** 2)


class GraspConstraint:
    """The six legs of one arm's grasp of one object (added to `plant` before Finalize).

    `X_HandTcp`: the TCP frame in the hand body's frame."""

    def __init__(self, plant: MultibodyPlant, hand, obj, X_HandTcp: RigidTransform):
        self._hand, self._object, self._X_HandTcp = hand, obj, X_HandTcp
        self._ids = []
        for i, j in _LEGS:
            self._ids.append(plant.AddDistanceConstraint(
                hand, X_HandTcp @ _HAND_POINTS[i], obj, _OBJECT_POINTS[j] + [0.0, 0.0, 0.1],
                LEG_LENGTH, math.inf, 0.0))  # placeholder geometry: `lock` sets the real one

    def lock(self, plant: MultibodyPlant, plant_context) -> None:
        """Holds the object at its current pose in the hand (activates the legs there)."""
        X_WTcp = plant.EvalBodyPoseInWorld(plant_context, self._hand) @ self._X_HandTcp
        X_OTcp = plant.EvalBodyPoseInWorld(plant_context, self._object).inverse() @ X_WTcp
        for (i, j), constraint in zip(_LEGS, self._ids):
            plant.SetDistanceConstraintParams(plant_context, constraint, DistanceConstraintParams(
                self._hand.index(), self._X_HandTcp @ _HAND_POINTS[i], self._object.index(),
                X_OTcp @ _OBJECT_POINTS[j], LEG_LENGTH, math.inf, 0.0))
            plant.SetConstraintActiveStatus(plant_context, constraint, True)

    def release(self, plant: MultibodyPlant, plant_context) -> None:
        for constraint in self._ids:
            plant.SetConstraintActiveStatus(plant_context, constraint, False)

    def is_locked(self, plant: MultibodyPlant, plant_context) -> bool:
        return plant.GetConstraintActiveStatus(plant_context, self._ids[0])
