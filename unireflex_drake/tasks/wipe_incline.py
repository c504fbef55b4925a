"""Wipe (Incline): the right arm lifts a wiper from the table (Phase I) and wipes a board that
the left arm holds at a random incline (Phase II).

Frames: the board frame B is at the centre of the board's top face, z_B its surface normal; the
board is tilted by the incline θ about the world x axis (R_WB = RotX(θ)), so its +y edge — the
one the left arm holds — is the high one. The strip runs along x_B at y_B = strip.line_y.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from ..models.sdf import box_collision_sdf, box_inertia_sdf, box_visual_sdf, model_sdf
from ..teleop.script import TeleopScript
from .layout import FreeObject, GraspSpec, Keypoint, TaskLayout, face_points, uniform_in
from .wiping import (TOOL_DOWN, WIPER, WipeOperatorConfig, WipeStripConfig, WiperConfig,
                     board_surface_material, sample_operator, wipe_script, wiper_keypoints,
                     wiper_on_table, wiping_success)

BOARD = "board"


@dataclass
class WipeInclineConfig:
    """Randomisation ranges and object parameters of Wipe (Incline)."""

    # The task's target force [N] along its contact axis (the wiping arm's push on the board):
    # the mean force the 80 demonstrations exert while the contact is engaged
    # (evaluation.task_force_error's F*).
    target_force: float = 10.5

    # Board incline θ about the world x axis is uniform in [min, max] [deg].
    incline_deg: list[float] = field(default_factory=lambda: [0.0, 25.0])
    # Centre of the board's top face: nominal and half-width of its uniform jitter [m].
    board_center: list[float] = field(default_factory=lambda: [0.55, 0.0, 0.1675])
    board_center_jitter: list[float] = field(default_factory=lambda: [0.03, 0.03, 0.02])
    # Board box size (x = wiping direction, y = up the incline, z = thickness) [m] and mass [kg].
    board_size: list[float] = field(default_factory=lambda: [0.34, 0.24, 0.015])
    board_mass: float = 0.4
    # Left-hand grasp point: distance of the TCP in from the board's +y edge [m].
    hold_inset: float = 0.03
    # Start with the wiper already held, its pad on the strip's centre (for Phase II studies
    # and the real-time benchmark) instead of lying on the table.
    start_in_contact: bool = False
    wiper: WiperConfig = field(default_factory=WiperConfig)
    strip: WipeStripConfig = field(default_factory=WipeStripConfig)
    # The demonstrator's per-episode variation (speed, force level, path).
    operator: WipeOperatorConfig = field(default_factory=WipeOperatorConfig)

    def __post_init__(self):
        lo, hi = self.incline_deg
        if not 0.0 <= lo <= hi <= 60.0:
            raise ValueError(f"wipe_incline.incline_deg must satisfy 0 <= min <= max <= 60, got "
                             f"{self.incline_deg}")
        if len(self.board_size) != 3 or min(self.board_size) <= 0 or self.board_mass <= 0:
            raise ValueError(f"wipe_incline.board_size must be 3 positive lengths and board_mass "
                             f"> 0, got {self.board_size}, {self.board_mass}")
        if self.strip.length > self.board_size[0]:
            raise ValueError(f"wipe_incline.strip.length = {self.strip.length} m is longer than "
                             f"the board ({self.board_size[0]} m)")
        self.wiper.__post_init__()
        self.strip.__post_init__()
        self.operator.__post_init__()


def _board_sdf(cfg: WipeInclineConfig) -> str:
    size, center = cfg.board_size, (0.0, 0.0, -cfg.board_size[2] / 2)
    body = (box_inertia_sdf(cfg.board_mass, size, center)
            + box_visual_sdf("board", size, center, (0.85, 0.75, 0.55, 1))
            + box_collision_sdf("board", size, center, board_surface_material(cfg.wiper)))
    return model_sdf(BOARD, BOARD, body)


def _board_points(cfg: WipeInclineConfig) -> tuple:
    """Board keypoints in B: top centre, +x edge, +y edge."""
    return face_points(cfg.board_size)


def make_wipe_incline_layout(cfg: WipeInclineConfig, rng: np.random.Generator) -> TaskLayout:
    """Samples the incline, the board pose, the wiper position and the operator."""
    incline = np.deg2rad(rng.uniform(*cfg.incline_deg))
    X_WB = RigidTransform(RotationMatrix.MakeXRotation(incline),
                          uniform_in(rng, cfg.board_center, cfg.board_center_jitter))
    wiper = wiper_on_table(cfg.wiper, rng)
    if cfg.start_in_contact:
        wiper = FreeObject(WIPER, wiper.sdf, X_WB @ RigidTransform([0.0, cfg.strip.line_y, 0.0]))
    X_BHold = RigidTransform(TOOL_DOWN, [0.0, cfg.board_size[1] / 2 - cfg.hold_inset, 0.0])
    X_start_right = wiper.X_WO @ cfg.wiper.X_PadGrasp
    if not cfg.start_in_contact:
        X_start_right = RigidTransform([0, 0, 0.15]) @ X_start_right
    return TaskLayout(
        task="wipe_incline",
        objects=(FreeObject(BOARD, _board_sdf(cfg), X_WB), wiper),
        grasps=(GraspSpec("left", BOARD, X_BHold.inverse(), active_at_start=True),
                GraspSpec("right", WIPER, cfg.wiper.X_PadGrasp.inverse(),
                          active_at_start=cfg.start_in_contact)),
        keypoints=wiper_keypoints(cfg.wiper) + tuple(Keypoint(BOARD, p) for p in _board_points(cfg)),
        initial_tcp_poses={"left": X_WB @ X_BHold, "right": X_start_right},
        contact_pairs=((WIPER, BOARD),),
        info={"incline_deg": float(np.rad2deg(incline)), **sample_operator(cfg.operator, rng)},
    )


def pad_pose(cfg: WipeInclineConfig, s: float, depth: float) -> RigidTransform:
    """The pad-bottom frame at strip coordinate s, `depth` into the flat board (board frame)."""
    return RigidTransform([s, cfg.strip.line_y, -depth])


def coordinates(pad_B: np.ndarray) -> np.ndarray:
    """(s, y, height) of board-frame points: the board is flat, so these are (x, y, z)."""
    return np.asarray(pad_B, float)


def teleop_script(layout: TaskLayout, cfg: WipeInclineConfig, teleop) -> TeleopScript:
    """See ``wiping.wipe_script``: the strip is a straight line on the tilted board."""
    return wipe_script(layout, BOARD, lambda s, depth: pad_pose(cfg, s, depth), teleop)


def success(cfg: WipeInclineConfig, arrays: dict, layout: TaskLayout) -> dict[str, float | str]:
    """Phase I: the wiper lifted; Phase II: the strip covered with force in band."""
    return wiping_success(cfg.strip, cfg.wiper, cfg.target_force, arrays,
                          _board_points(cfg), coordinates,
                          lambda s: np.tile([0.0, 0.0, 1.0], (len(s), 1)))
