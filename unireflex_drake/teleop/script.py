"""What a task tells the teleoperation demonstrator: each master arm's TCP script, when grasps
close or open, and where contact (Phase II) is expected."""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform


@dataclass(frozen=True)
class Segment:
    """Move the TCP from the previous segment's end to `X_end` in `duration` seconds
    (min-jerk position, slerp rotation). `depth_profile(τ)`, τ ∈ [0, 1] the normalised time,
    pushes the master that far beyond the pose along −`normal` (into a surface): the operator's
    force intent. `path(u, τ)`, if given, replaces the interpolation: the pose at min-jerk phase
    u (for curved paths; it must end at `X_end`)."""

    name: str
    duration: float
    X_end: RigidTransform
    depth_profile: Callable[[float], float] | None = None
    normal: np.ndarray | None = None
    path: Callable[[float, float], RigidTransform] | None = None


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)


@dataclass(frozen=True)
class GraspChange:
    """`arm` closes (active=True) or opens its grasp of `object_name` in the middle of the
    segment named `segment` of that arm's script."""

    arm: str
    object_name: str
    active: bool
    segment: str


@dataclass(frozen=True)
class TeleopScript:
    """A task's demonstration script.

    `masters`: arm → (start TCP pose, segments); an arm without a script holds its start pose.
    `contact_segments`: segments in which Phase II begins at the first sample whose contact
    force on the layout's first contact pair exceeds the threshold; it ends when a segment
    named "retreat" starts. `engaged(arrays)`, if given, replaces that force test by the task's
    own (N,) boolean (e.g. the note's adhesive under load). `contact_axis` (3,): the direction
    the task's "normal force" is reported along (the force on the contact arm's hand);
    `contact_arm`: whose wrist feels it. `hold_axis_at_hand`, for an insertion: Table 2's ``manual``
    schedule (the DAgger expert) holds the contact arm's target at the hand along the push where
    the chunk's is deeper, leaving the press to the task's target force
    (``systems/axis_held_target.py``).
    """

    masters: dict[str, tuple[RigidTransform, list[Segment]]]
    grasp_changes: tuple[GraspChange, ...]
    contact_segments: tuple[str, ...]
    contact_axis: np.ndarray
    contact_arm: str
    engaged: Callable[[dict], np.ndarray] | None = None
    hold_axis_at_hand: bool = False
