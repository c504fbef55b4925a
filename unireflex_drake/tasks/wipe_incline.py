"""Wipe (Incline): the right arm lifts a wiper from the table (Phase I) and wipes a board that
the left arm holds at a random incline (Phase II).

Frames: the board frame B is at the board's centre, z_B its surface normal; the board is tilted
by the incline θ about the world x axis (R_WB = RotX(θ)), so its +y edge — the one the left arm
holds — is the high one. The wiper frame P is at the centre of the pad's bottom face, z_P up
through the handle.
"""


from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from ..models.sdf import ContactMaterial, box_collision_sdf, box_inertia_sdf, box_visual_sdf, model_sdf
from .layout import FreeObject, GraspSpec, Keypoint, TaskLayout, uniform_in

BOARD, WIPER = "board", "wiper"


@dataclass
class WipeInclineConfig:
    """Randomisation ranges and object parameters of Wipe (Incline)."""

    # Board incline θ about the world x axis is uniform in [min, max] [deg].
    incline_deg: list[float] = field(default_factory=lambda: [0.0, 25.0])
    # Board centre: nominal [m] and the half-width of its uniform jitter per axis [m].
    board_center: list[float] = field(default_factory=lambda: [0.55, 0.0, 0.16])
    board_center_jitter: list[float] = field(default_factory=lambda: [0.03, 0.03, 0.02])
    # Board box size (x = wiping direction, y = up the incline, z = thickness) [m] and mass [kg].
    board_size: list[float] = field(default_factory=lambda: [0.34, 0.24, 0.015])
    board_mass: float = 0.4
    # Wiper pad centre on the table (x, y): nominal and jitter half-width [m].
    wiper_xy: list[float] = field(default_factory=lambda: [0.45, -0.25])
    wiper_xy_jitter: list[float] = field(default_factory=lambda: [0.03, 0.03])
    # Wiper pad and handle boxes [m], total mass [kg].
    wiper_pad_size: list[float] = field(default_factory=lambda: [0.10, 0.05, 0.02])
    wiper_handle_size: list[float] = field(default_factory=lambda: [0.03, 0.03, 0.08])
    wiper_mass: float = 0.15
    # Pad (compliant hydroelastic) modulus [Pa] and pad/board friction (static, dynamic).
    pad_modulus: float = 3e5
    pad_friction: list[float] = field(default_factory=lambda: [0.35, 0.3])
    # Left-hand grasp point: distance of the TCP in from the board's +y edge [m].
    hold_inset: float = 0.03
    # The line to wipe: y coordinate on the board (board frame) of the pad's centre [m].
    wipe_line_y: float = -0.03
    # Start with the wiper already held, its pad resting on the board's centre line (for
    # Phase II studies and the real-time benchmark) instead of lying on the table.
    start_in_contact: bool = False

    def __post_init__(self):
        lo, hi = self.incline_deg
        if not 0.0 <= lo <= hi <= 60.0:
            raise ValueError(f"wipe_incline.incline_deg must satisfy 0 <= min <= max <= 60, got "
                             f"{self.incline_deg}")
        for name in ("board_size", "wiper_pad_size", "wiper_handle_size"):
            if len(getattr(self, name)) != 3 or min(getattr(self, name)) <= 0:
                raise ValueError(f"wipe_incline.{name} must be 3 positive lengths, got "
                                 f"{getattr(self, name)}")
        if self.board_mass <= 0 or self.wiper_mass <= 0 or self.pad_modulus <= 0:
            raise ValueError("wipe_incline masses and pad_modulus must be positive, got "
                             f"board_mass={self.board_mass}, wiper_mass={self.wiper_mass}, "
                             f"pad_modulus={self.pad_modulus}")


def _board_sdf(cfg: WipeInclineConfig) -> str:
    size = cfg.board_size
    body = (box_inertia_sdf(cfg.board_mass, size)
            + box_visual_sdf("board", size, (0, 0, 0), (0.85, 0.75, 0.55, 1))
            + box_collision_sdf("board", size, (0, 0, 0), ContactMaterial(
                compliant=False, mu_static=cfg.pad_friction[0], mu_dynamic=cfg.pad_friction[1])))
    return model_sdf(BOARD, BOARD, body)


def _wiper_sdf(cfg: WipeInclineConfig) -> str:
    pad, handle = cfg.wiper_pad_size, cfg.wiper_handle_size
    pad_c, handle_c = (0, 0, pad[2] / 2), (0, 0, pad[2] + handle[2] / 2)
    body = (box_inertia_sdf(cfg.wiper_mass, (pad[0], pad[1], pad[2] + handle[2]),
                            (0, 0, (pad[2] + handle[2]) / 2))
            + box_visual_sdf("pad", pad, pad_c, (0.2, 0.4, 0.9, 1))
            + box_visual_sdf("handle", handle, handle_c, (0.15, 0.15, 0.15, 1))
            + box_collision_sdf("pad", pad, pad_c, ContactMaterial(
                compliant=True, hydroelastic_modulus=cfg.pad_modulus,
                mu_static=cfg.pad_friction[0], mu_dynamic=cfg.pad_friction[1])))
    return model_sdf(WIPER, WIPER, body)


# Hands approach from above: the TCP's z axis points down into the object (RotX(π)).
_TOOL_DOWN = RotationMatrix.MakeXRotation(np.pi)


def wiper_grasp_height(cfg: WipeInclineConfig) -> float:
    """Height of the grasp point (middle of the handle) above the pad's bottom face [m]."""
    return cfg.wiper_pad_size[2] + cfg.wiper_handle_size[2] / 2


def make_wipe_incline_layout(cfg: WipeInclineConfig, rng: np.random.Generator) -> TaskLayout:
    """Samples the incline, the board centre and the wiper position."""
    incline = np.deg2rad(rng.uniform(*cfg.incline_deg))
    X_WB = RigidTransform(RotationMatrix.MakeXRotation(incline),
                          uniform_in(rng, cfg.board_center, cfg.board_center_jitter))
    wiper_xy = uniform_in(rng, cfg.wiper_xy, cfg.wiper_xy_jitter)
    X_WP = RigidTransform(RollPitchYaw(0, 0, 0), [wiper_xy[0], wiper_xy[1], 0.0])

    sx, sy, sz = cfg.board_size
    if cfg.start_in_contact:
        X_WP = X_WB @ RigidTransform([0.0, cfg.wipe_line_y, sz / 2])
    X_BHold = RigidTransform(_TOOL_DOWN, [0.0, sy / 2 - cfg.hold_inset, sz / 2])  # left TCP on B
    X_PGrasp = RigidTransform(_TOOL_DOWN, [0.0, 0.0, wiper_grasp_height(cfg)])  # right TCP on P
    X_start_right = X_WP @ X_PGrasp
    if not cfg.start_in_contact:
        X_start_right = RigidTransform([0, 0, 0.15]) @ X_start_right
    top = cfg.wiper_pad_size[2] + cfg.wiper_handle_size[2]
    return TaskLayout(
        task="wipe_incline",
        objects=(FreeObject(BOARD, _board_sdf(cfg), X_WB), FreeObject(WIPER, _wiper_sdf(cfg), X_WP)),
        grasps=(GraspSpec("left", BOARD, X_BHold.inverse(), active_at_start=True),
                GraspSpec("right", WIPER, X_PGrasp.inverse(), active_at_start=cfg.start_in_contact)),
        keypoints=(Keypoint(WIPER, (0.0, 0.0, 0.0)), Keypoint(WIPER, (0.0, 0.0, top)),
                   Keypoint(BOARD, (0.0, 0.0, sz / 2)), Keypoint(BOARD, (sx / 2, 0.0, sz / 2)),
                   Keypoint(BOARD, (0.0, sy / 2, sz / 2))),
        initial_tcp_poses={"left": X_WB @ X_BHold, "right": X_start_right},
        info={"incline_rad": float(incline), "board_thickness": float(sz)},
    )
