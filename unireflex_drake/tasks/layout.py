"""What a task puts in the station: its free objects, its grasps, its keypoints, its start."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform


@dataclass(frozen=True)
class FreeObject:
    """A floating rigid object: SDF text of a one-link model named `name` (link `name`), and
    its initial pose in the world."""

    name: str
    sdf: str
    X_WO: RigidTransform


@dataclass(frozen=True)
class GraspSpec:
    """A grasp of `object_name` by `arm`'s hand: the object's pose in the TCP frame while held."""

    arm: str
    object_name: str
    X_TcpObject: RigidTransform
    active_at_start: bool


@dataclass(frozen=True)
class Keypoint:
    """A point fixed on an object, observed (with noise) by the slow policy's "camera"."""

    object_name: str
    p_O: tuple[float, float, float]


@dataclass(frozen=True)
class TaskLayout:
    """One randomised instance of a task.

    `initial_tcp_poses` maps each arm to the TCP pose it starts at (the station solves IK);
    `contact_pairs` names the (A, B) object pairs whose contact force on A the station reports
    for success tests; `no_collision` the object pairs that never collide; `force_element(plant, object_bodies)`, if given, makes a LeafSystem of
    task physics (inputs ``body_poses``, ``body_spatial_velocities``; outputs
    ``spatial_forces`` — applied to the plant — and ``state``, exported as ``task_state``);
    `info` holds the sampled task variables (e.g. the incline)."""

    task: str
    objects: tuple[FreeObject, ...]
    grasps: tuple[GraspSpec, ...]
    keypoints: tuple[Keypoint, ...]
    initial_tcp_poses: dict[str, RigidTransform]
    contact_pairs: tuple[tuple[str, str], ...] = ()
    no_collision: tuple[tuple[str, str], ...] = ()
    force_element: Callable | None = None
    info: dict[str, float] = field(default_factory=dict)

    def grasp(self, arm: str, object_name: str) -> GraspSpec:
        for g in self.grasps:
            if g.arm == arm and g.object_name == object_name:
                return g
        raise KeyError(f"task {self.task!r} has no grasp of {object_name!r} by the {arm} arm; "
                       f"it has {[(g.arm, g.object_name) for g in self.grasps]}")

    def object(self, name: str) -> FreeObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"task {self.task!r} has no object {name!r}; it has "
                       f"{[o.name for o in self.objects]}")


def face_points(size) -> tuple:
    """Three keypoints of a box's top face in a frame at its centre: the centre, the middle of
    the +x edge and the middle of the +y edge (enough to recover the face's pose)."""
    return ((0.0, 0.0, 0.0), (size[0] / 2, 0.0, 0.0), (0.0, size[1] / 2, 0.0))


def uniform_in(rng: np.random.Generator, center, half_width) -> np.ndarray:
    """Uniform sample in the box center ± half_width."""
    center, half_width = np.asarray(center, float), np.asarray(half_width, float)
    return center + rng.uniform(-1.0, 1.0, size=center.shape) * half_width
