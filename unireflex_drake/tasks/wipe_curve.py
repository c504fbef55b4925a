"""Wipe (Curve): the right arm lifts the wiper (Phase I) and wipes a convex curved board of
random curvature that the left arm holds, keeping the normal force in a band (Phase II).

The board is an arc of radius R (curvature 1/R) about an axis parallel to y: its frame B is at
the apex of the top surface, z_B the normal there, x_B along the arc. The surface point at arc
length s is (R sin φ, y, R cos φ − R) with φ = s/R, normal (sin φ, 0, cos φ). Its collision
geometry is `segments` rigid boxes tangent to the arc (facets; sagitta below 0.3 mm at defaults).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from ..models.sdf import box_collision_sdf, box_inertia_sdf, box_visual_sdf, model_sdf
from ..teleop.script import TeleopScript
from .disturbance import DisturbanceConfig
from .layout import FreeObject, GraspSpec, Keypoint, TaskLayout, uniform_in
from .wiping import (TOOL_DOWN, WipeOperatorConfig, WipeStripConfig, WiperConfig,
                     board_surface_material, sample_operator, wipe_script, wiper_keypoints,
                     wiper_on_table, wiping_success)

BOARD, WIPER = "board", "wiper"


@dataclass
class WipeCurveConfig:
    """Randomisation ranges and object parameters of Wipe (Curve)."""

    # The task's target force [N] along its contact axis (the wiping arm's push on the board):
    # the mean force the 80 demonstrations exert while the contact is engaged
    # (evaluation.task_force_error's F*).
    target_force: float = 12.6

    # Arc radius R of the board's top surface, uniform in [min, max] [m] (curvature 1/R).
    radius: list[float] = field(default_factory=lambda: [0.25, 0.6])
    # Apex of the top surface: nominal and half-width of its uniform jitter [m].
    apex: list[float] = field(default_factory=lambda: [0.48, 0.0, 0.17])
    apex_jitter: list[float] = field(default_factory=lambda: [0.03, 0.03, 0.02])
    # Board arc length (along x), width (y) and thickness [m], mass [kg], facets.
    board_size: list[float] = field(default_factory=lambda: [0.30, 0.24, 0.015])
    board_mass: float = 0.4
    segments: int = 16
    # Left-hand grasp point at the apex: distance in from the board's +y edge [m].
    hold_inset: float = 0.03
    # A shorter pad than Wipe (Incline)'s so that it stays flush on the curve.
    wiper: WiperConfig = field(default_factory=lambda: WiperConfig(pad_size=[0.05, 0.05, 0.02]))
    strip: WipeStripConfig = field(default_factory=WipeStripConfig)
    # The demonstrator's per-episode variation (speed, force level, path).
    operator: WipeOperatorConfig = field(default_factory=WipeOperatorConfig)
    # Table 3's disturbance (off by default): a hand pressing the board down near its +x end,
    # 0.5–2 s into the wipe, for about a second (the holding arm yields: the surface moves).
    disturbance: DisturbanceConfig = field(default_factory=lambda: DisturbanceConfig(
        body=BOARD, force=[0.0, 0.0, -15.0], point=[0.08, 0.0, 0.0], delay=[0.5, 2.0],
        rise_time=0.2, hold_time=0.8))

    def __post_init__(self):
        lo, hi = self.radius
        if not 0.1 <= lo <= hi:
            raise ValueError(f"wipe_curve.radius must satisfy 0.1 <= min <= max [m], got {self.radius}")
        if len(self.board_size) != 3 or min(self.board_size) <= 0 or self.board_mass <= 0 \
                or self.segments < 2:
            raise ValueError(f"wipe_curve needs 3 positive board_size lengths, board_mass > 0 and "
                             f"segments >= 2; got {self.board_size}, {self.board_mass}, {self.segments}")
        if self.board_size[0] / lo > np.pi / 2:
            raise ValueError(f"wipe_curve: an arc of {self.board_size[0]} m on radius {lo} m spans "
                             f"more than 90°")
        if self.strip.length > self.board_size[0]:
            raise ValueError(f"wipe_curve.strip.length = {self.strip.length} m is longer than the "
                             f"board ({self.board_size[0]} m)")
        self.wiper.__post_init__()
        self.strip.__post_init__()
        self.operator.__post_init__()
        self.disturbance.__post_init__()


def surface_point(R: float, s, y=0.0) -> np.ndarray:
    phi = np.asarray(s) / R
    return np.stack(np.broadcast_arrays(R * np.sin(phi), y, R * np.cos(phi) - R), axis=-1)


def surface_normal(R: float, s) -> np.ndarray:
    phi = np.asarray(s) / R
    return np.stack(np.broadcast_arrays(np.sin(phi), 0.0 * phi, np.cos(phi)), axis=-1)


def _board_sdf(cfg: WipeCurveConfig, R: float) -> str:
    length, width, thickness = cfg.board_size
    half_angle = length / 2 / R
    step = 2 * half_angle / cfg.segments
    chord = 2 * (R - thickness / 2) * np.sin(step / 2) * 1.02  # 2 % overlap: no gaps
    material = board_surface_material(cfg.wiper)
    body = box_inertia_sdf(cfg.board_mass, cfg.board_size, (0.0, 0.0, -thickness / 2))
    for k in range(cfg.segments):
        phi = -half_angle + (k + 0.5) * step
        center = (R - thickness / 2) * np.array([np.sin(phi), 0.0, np.cos(phi)]) - [0, 0, R]
        size, rpy = (chord, width, thickness), (0.0, phi, 0.0)
        body += box_visual_sdf(f"facet{k}", size, center, (0.55, 0.75, 0.85, 1), rpy)
        body += box_collision_sdf(f"facet{k}", size, center, material, rpy)
    return model_sdf(BOARD, BOARD, body)


def _board_points(cfg: WipeCurveConfig, R: float) -> tuple:
    """Board keypoints in B: the apex, the +x end of the arc, the +y edge at the apex."""
    return ((0.0, 0.0, 0.0), tuple(surface_point(R, cfg.board_size[0] / 2)),
            (0.0, cfg.board_size[1] / 2, 0.0))


def make_wipe_curve_layout(cfg: WipeCurveConfig, rng: np.random.Generator) -> TaskLayout:
    """Samples the radius, the board's apex, the wiper's position and the operator."""
    R = float(rng.uniform(*cfg.radius))
    X_WB = RigidTransform(RotationMatrix(), uniform_in(rng, cfg.apex, cfg.apex_jitter))
    wiper = wiper_on_table(cfg.wiper, rng)
    X_BHold = RigidTransform(TOOL_DOWN, [0.0, cfg.board_size[1] / 2 - cfg.hold_inset, 0.0])
    return TaskLayout(
        task="wipe_curve",
        objects=(FreeObject(BOARD, _board_sdf(cfg, R), X_WB), wiper),
        grasps=(GraspSpec("left", BOARD, X_BHold.inverse(), active_at_start=True),
                GraspSpec("right", WIPER, cfg.wiper.X_PadGrasp.inverse(), active_at_start=False)),
        keypoints=wiper_keypoints(cfg.wiper) + tuple(Keypoint(BOARD, p) for p in _board_points(cfg, R)),
        initial_tcp_poses={"left": X_WB @ X_BHold,
                           "right": RigidTransform([0, 0, 0.15]) @ wiper.X_WO @ cfg.wiper.X_PadGrasp},
        contact_pairs=((WIPER, BOARD),),
        info={"radius_m": R, **sample_operator(cfg.operator, rng)},
    )


def teleop_script(layout: TaskLayout, cfg: WipeCurveConfig, teleop) -> TeleopScript:
    """See ``wiping.wipe_script``: the strip follows the arc, the pad kept normal to it."""
    R, y = layout.info["radius_m"], cfg.strip.line_y

    def pad_pose(s: float, depth: float) -> RigidTransform:
        return RigidTransform(RotationMatrix.MakeYRotation(s / R),
                              surface_point(R, s, y) - depth * surface_normal(R, s))

    return wipe_script(layout, BOARD, pad_pose, teleop)


def success(cfg: WipeCurveConfig, arrays: dict, layout: TaskLayout) -> dict[str, float | str]:
    """Phase I: the wiper lifted; Phase II: the curved strip covered with force in band."""
    R = layout.info["radius_m"]

    def coordinates(p_B: np.ndarray) -> np.ndarray:
        x, y, z = np.asarray(p_B, float).T
        return np.stack([R * np.arctan2(x, z + R), y, np.hypot(x, z + R) - R], axis=1)

    return wiping_success(cfg.strip, cfg.wiper, cfg.target_force, arrays,
                          _board_points(cfg, R), coordinates,
                          lambda s: surface_normal(R, s))
