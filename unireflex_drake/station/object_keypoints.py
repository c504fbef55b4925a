"""True world positions of the task objects' keypoints (the "camera" before its noise)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


class ObjectKeypoints(LeafSystem):
    """Stacks the world positions of fixed points on bodies.

    .. pydrake_system::

        name: ObjectKeypoints
        input_ports:
        - body_poses
        output_ports:
        - keypoints

    ``keypoints`` is (3·K,): ``[x0, y0, z0, x1, …]`` in the order given.
    """

    def __init__(self, body_indices, points, name: str = "object_keypoints"):
        super().__init__()
        self.set_name(name)
        if len(body_indices) != len(points):
            raise ValueError(f"{len(body_indices)} bodies for {len(points)} keypoints")
        self._bodies = [int(b) for b in body_indices]
        self._points = np.asarray(points, float).reshape(-1, 3)
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorOutputPort("keypoints", 3 * len(self._bodies), self._calc,
                                     {self._poses.ticket()})

    def _calc(self, context, output):
        poses = self._poses.Eval(context)
        output.SetFromVector(np.concatenate(
            [poses[b] @ p for b, p in zip(self._bodies, self._points)]))
