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
from ..teleop.script import GraspChange, Segment, TeleopScript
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
    # Success tests. Phase I: the held wiper's pad is lifted at least this high [m].
    lift_success_height: float = 0.05
    # Phase II: the share of the strip (the wipe line, stroke_length long, split in
    # coverage_bins) the pad centre passed over while the normal force was in force_band [N].
    strip_length: float = 0.16
    coverage_bins: int = 16
    force_band: list[float] = field(default_factory=lambda: [2.0, 30.0])
    coverage_success: float = 0.8

    def __post_init__(self):
        lo, hi = self.incline_deg
        if not 0.0 <= lo <= hi <= 60.0:
            raise ValueError(f"wipe_incline.incline_deg must satisfy 0 <= min <= max <= 60, got "
                             f"{self.incline_deg}")
        for name in ("board_size", "wiper_pad_size", "wiper_handle_size"):
            if len(getattr(self, name)) != 3 or min(getattr(self, name)) <= 0:
                raise ValueError(f"wipe_incline.{name} must be 3 positive lengths, got "
                                 f"{getattr(self, name)}")
        if not (0 < self.force_band[0] < self.force_band[1]) or not 0 < self.coverage_success <= 1 \
                or self.coverage_bins < 1 or not 0 < self.strip_length <= self.board_size[0]:
            raise ValueError(
                f"wipe_incline success parameters need 0 < force_band[0] < force_band[1], "
                f"0 < coverage_success <= 1, coverage_bins >= 1 and 0 < strip_length <= board "
                f"length; got {self.force_band}, {self.coverage_success}, {self.coverage_bins}, "
                f"{self.strip_length}")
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
        contact_pairs=((WIPER, BOARD),),
        info={"incline_deg": float(np.rad2deg(incline))},
    )


# --- the teleoperation demonstrator's script ---

def teleop_script(layout: TaskLayout, task: WipeInclineConfig, cfg) -> TeleopScript:
    """The right arm's master: reach the handle, grasp, lift (Phase I), transfer above the
    board, approach into it, wipe `passes` times along its x axis, retreat. The left arm holds
    the board still (its grasp is closed from the start). `cfg`: the scenario's TeleopConfig."""
    d = cfg.durations
    X_WB = layout.object(BOARD).X_WO
    X_WP = layout.object(WIPER).X_WO
    X_grasp_tcp = layout.grasp("right", WIPER).X_TcpObject.inverse()  # TCP in P
    X_start = layout.initial_tcp_poses["right"]
    n_B = X_WB.rotation().matrix()[:, 2]
    top = task.board_size[2] / 2

    def on_board(x: float, depth: float) -> RigidTransform:
        """TCP pose with the pad centre at board point (x, wipe_line_y) at `depth` below."""
        return X_WB @ RigidTransform([x, task.wipe_line_y, top - depth]) @ X_grasp_tcp

    X_grasp = X_WP @ X_grasp_tcp
    X_lift = RigidTransform([0, 0, cfg.lift_height]) @ X_grasp
    half = cfg.stroke_length / 2
    X_above = RigidTransform(cfg.approach_clearance * n_B) @ on_board(-half, 0.0)
    var = cfg.press_depth_variation
    segments = [Segment("settle", d["settle"], X_start), Segment("reach", d["reach"], X_grasp),
                Segment("grasp", d["grasp"], X_grasp), Segment("lift", d["lift"], X_lift),
                Segment("transfer", d["transfer"], X_above),
                Segment("approach", d["approach"], on_board(-half, 0.0),
                        depth_profile=lambda s: cfg.press_depth * s, normal=n_B)]
    for k in range(cfg.passes):
        x_end = half if k % 2 == 0 else -half
        segments.append(Segment(
            "pass", d["pass"], on_board(x_end, 0.0), normal=n_B,
            depth_profile=lambda s, k=k: cfg.press_depth * (1 + var * np.sin(np.pi * s) * (-1) ** k)))
    X_last = on_board(half if cfg.passes % 2 == 1 else -half, 0.0)
    segments.append(Segment("retreat", d["retreat"], RigidTransform(cfg.approach_clearance * n_B)
                            @ X_last, depth_profile=lambda s: cfg.press_depth * (1 - s), normal=n_B))
    return TeleopScript(masters={"right": (X_start, segments)},
                        grasp_changes=(GraspChange("right", WIPER, True, "grasp"),),
                        contact_segments=("approach", "pass"), contact_axis=n_B, contact_arm="right")


# --- success tests, from the physical state only (true keypoints and contact forces) ---
# Keypoint rows (see make_wipe_incline_layout): 0 pad centre, 1 handle top, 2 board top centre,
# 3 board +x edge, 4 board +y edge.

def pad_in_board_frame(keypoints_true: np.ndarray) -> np.ndarray:
    """(N, 3) pad-centre position in the board frame (origin at the top face's centre)."""
    kp = np.asarray(keypoints_true, float).reshape(len(keypoints_true), -1, 3)
    x_axis = kp[:, 3] - kp[:, 2]
    y_axis = kp[:, 4] - kp[:, 2]
    x_axis /= np.linalg.norm(x_axis, axis=1, keepdims=True)
    y_axis /= np.linalg.norm(y_axis, axis=1, keepdims=True)
    z_axis = np.cross(x_axis, y_axis)
    d = kp[:, 0] - kp[:, 2]
    return np.stack([np.sum(d * x_axis, 1), np.sum(d * y_axis, 1), np.sum(d * z_axis, 1)], axis=1)


def phase_one_success(cfg: WipeInclineConfig, keypoints_true: np.ndarray, held: np.ndarray) -> bool:
    """Lift: at some sample the wiper is held and its pad is ≥ lift_success_height above the
    table (z = 0)."""
    pad_z = np.asarray(keypoints_true)[:, 2]
    return bool(np.any((np.asarray(held) > 0.5) & (pad_z >= cfg.lift_success_height)))


def strip_coverage(cfg: WipeInclineConfig, keypoints_true: np.ndarray,
                   pad_normal_force: np.ndarray) -> float:
    """Share of the strip's bins the pad centre passed over (within half a pad width of the
    wipe line) while the board pushed on the pad with a normal force inside force_band."""
    pad = pad_in_board_frame(keypoints_true)
    force = np.asarray(pad_normal_force, float)
    on_line = np.abs(pad[:, 1] - cfg.wipe_line_y) <= cfg.wiper_pad_size[1] / 2
    in_band = (force >= cfg.force_band[0]) & (force <= cfg.force_band[1])
    half = cfg.strip_length / 2
    bins = np.floor((pad[:, 0] + half) / cfg.strip_length * cfg.coverage_bins).astype(int)
    ok = on_line & in_band & (bins >= 0) & (bins < cfg.coverage_bins)
    return len(np.unique(bins[ok])) / cfg.coverage_bins


def phase_two_success(cfg: WipeInclineConfig, keypoints_true: np.ndarray,
                      pad_normal_force: np.ndarray) -> bool:
    """Wipe: strip coverage with force in band ≥ coverage_success."""
    return strip_coverage(cfg, keypoints_true, pad_normal_force) >= cfg.coverage_success


def success(cfg: WipeInclineConfig, arrays: dict, layout: TaskLayout) -> dict[str, float]:
    """Phase I (lift) and Phase II (wipe, counted only after a lift) from an episode's arrays."""
    n_B = layout.object(BOARD).X_WO.rotation().matrix()[:, 2]
    pad_force = arrays["object_contact_forces"][:, :3] @ n_B  # the board pushing on the pad
    lifted = phase_one_success(cfg, arrays["keypoints_true"], arrays["gripper"][:, 1])
    coverage = strip_coverage(cfg, arrays["keypoints_true"], pad_force)
    return {"phase_I": float(lifted), "phase_II": float(lifted and coverage >= cfg.coverage_success),
            "strip_coverage": coverage}
