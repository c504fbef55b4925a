"""A pre-contact TCP bias (paper Table 3): the slow policy's pose target shifted by a constant
1–2 cm once the arm holds its tool, as a miscalibrated camera or a worn grasp would shift it.
The reflex sees the measured pose and force, not the bias, and has to recover the contact."""

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import LeafSystem

from ..pose import POSE_DIM

BIAS_STARTS = ("grasp", "always")


@dataclass
class TcpBiasConfig:
    """A constant position offset on one arm's pose target.

    Its length is uniform in `magnitude` [m]; its direction is `direction` (normalised) or, if
    empty, uniform on the sphere; both drawn from the scenario's seed. `start`: "grasp" — only
    while the arm's gripper target is closed (after the pick-up: the bias appears before
    contact, not during the grasp); "always" — from the start (tasks without a grasp)."""

    enabled: bool = False
    arm: str = "right"
    magnitude: list[float] = field(default_factory=lambda: [0.01, 0.02])
    direction: list[float] = field(default_factory=list)
    start: str = "grasp"

    def __post_init__(self):
        if self.arm not in ("left", "right"):
            raise ValueError(f"tcp_bias.arm must be left or right, got {self.arm!r}")
        lo, hi = self.magnitude
        if not 0 <= lo <= hi <= 0.1:
            raise ValueError(f"tcp_bias.magnitude must be [min, max] with 0 <= min <= max <= "
                             f"0.1 m, got {self.magnitude}")
        if self.direction and (len(self.direction) != 3 or not np.all(np.isfinite(self.direction))
                               or np.linalg.norm(self.direction) < 1e-9):
            raise ValueError(f"tcp_bias.direction must be empty (random) or 3 finite numbers, "
                             f"not all zero; got {self.direction}")
        if self.start not in BIAS_STARTS:
            raise ValueError(f"tcp_bias.start must be one of {BIAS_STARTS}, got {self.start!r}")

    def sample(self, seed: int) -> np.ndarray:
        """The (3,) offset of episode `seed` [m]."""
        rng = np.random.default_rng([seed, 3])
        length = rng.uniform(*self.magnitude)
        direction = np.asarray(self.direction, float) if self.direction else rng.normal(size=3)
        return length * direction / np.linalg.norm(direction)


class TcpBias(LeafSystem):
    """Adds a constant offset to the position part of a pose target.

    .. pydrake_system::

        name: TcpBias
        input_ports:
        - pose_target
        - gripper_target
        output_ports:
        - biased_pose_target

    ``pose_target`` and ``biased_pose_target`` are poses (9: [p, r6d]); ``gripper_target`` (1)
    switches the bias on at ≥ 0.5 when `only_when_closed`, else it is always on (the port may
    then stay unconnected). The offset is a constant of the episode (no state).
    """

    def __init__(self, offset, only_when_closed: bool, name: str = "tcp_bias"):
        super().__init__()
        self.set_name(name)
        offset = np.asarray(offset, float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(f"TcpBias offset must be 3 finite numbers, got {offset.tolist()}")
        self._offset, self._only_when_closed = offset, bool(only_when_closed)
        self._pose = self.DeclareVectorInputPort("pose_target", POSE_DIM)
        self._gripper = self.DeclareVectorInputPort("gripper_target", 1)
        self.DeclareVectorOutputPort("biased_pose_target", POSE_DIM, self._calc,
                                     {self._pose.ticket(), self._gripper.ticket()})

    def active(self, context) -> bool:
        return not self._only_when_closed or self._gripper.Eval(context)[0] >= 0.5

    def _calc(self, context, output):
        pose = np.array(self._pose.Eval(context), float)
        if self.active(context):
            pose[:3] += self._offset
        output.SetFromVector(pose)
