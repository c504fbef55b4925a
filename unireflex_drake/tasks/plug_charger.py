"""Plug Charger: the right arm lifts a charger from the table (Phase I) and inserts its plug into
a tight socket that the left arm holds at a random pose (Phase II).

Frames: the socket frame S is at the centre of the hole's mouth (the socket's top face), z_S
out of the hole along its axis; the left hand holds a tab that sticks out of the block along
+y_S. The charger frame C is at the centre of the plug's tip, z_C up through the plug into the
charger body; inserted, C sits at (0, 0, −plug length) in S, axes aligned. The charger starts
standing on its plug on the table.

Contact: the socket (block, walls, floor, tab) is rigid hydroelastic, the charger's plug and
body are compliant hydroelastic; the plug has `clearance` per side in the hole, and the body's
underside (the shoulder) seats on the socket's face, which stops the insertion at the plug's
length (`socket_depth` is a little deeper, so the tip never bottoms out).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from ..models.sdf import ContactMaterial, box_collision_sdf, box_inertia_sdf, box_visual_sdf, model_sdf
from ..teleop.script import GraspChange, Segment, TeleopScript
from .layout import FreeObject, GraspSpec, Keypoint, TaskLayout, face_points, uniform_in

SOCKET, CHARGER = "socket", "charger"
# Hands approach from above: the TCP's z axis points down into the object (RotX(π)).
_TOOL_DOWN = RotationMatrix.MakeXRotation(np.pi)
_SEGMENTS = ("settle", "reach", "grasp", "lift", "transfer", "align", "insert", "press", "relax",
             "release", "retreat")


@dataclass
class PlugChargerConfig:
    """Randomisation ranges, object parameters, success tests and the demonstrator's script
    of Plug Charger."""

    # The task's target force [N] along its contact axis (the inserting arm's push along the socket):
    # the mean force the 80 demonstrations exert while the contact is engaged
    # (evaluation.task_force_error's F*).
    target_force: float = 5.1

    # Socket mouth centre (origin of S): nominal [m] and half-width of its uniform jitter [m].
    socket_center: list[float] = field(default_factory=lambda: [0.55, 0.0, 0.18])
    socket_center_jitter: list[float] = field(default_factory=lambda: [0.03, 0.03, 0.02])
    # Socket axis tilt: roll and pitch each uniform in ±socket_tilt_deg, yaw uniform in
    # ±socket_yaw_deg (R_WS = RollPitchYaw(roll, pitch, yaw)) [deg].
    socket_tilt_deg: float = 8.0
    socket_yaw_deg: float = 15.0
    # Socket block outer size (x, y, z = height) [m], hole depth below the mouth [m], the
    # clearance between plug and hole wall per side [m] and the socket's mass [kg].
    socket_block_size: list[float] = field(default_factory=lambda: [0.06, 0.05, 0.04])
    socket_depth: float = 0.026
    clearance: float = 0.001
    socket_mass: float = 0.25
    # The tab the left hand holds (x, y = how far it sticks out along +y_S, z) [m], flush with
    # the socket's face, and the left TCP's distance in from the tab's end [m].
    socket_tab_size: list[float] = field(default_factory=lambda: [0.04, 0.07, 0.015])
    hold_inset: float = 0.015
    # Charger: plug box (x, y, z = length) [m], body box above it (x, y, z) [m], mass [kg].
    plug_size: list[float] = field(default_factory=lambda: [0.016, 0.010, 0.024])
    body_size: list[float] = field(default_factory=lambda: [0.04, 0.03, 0.04])
    charger_mass: float = 0.08
    # Charger start, standing on its plug on the table: (x, y) nominal and jitter half-width
    # [m], and yaw uniform in ±charger_yaw_deg [deg].
    charger_xy: list[float] = field(default_factory=lambda: [0.45, -0.25])
    charger_xy_jitter: list[float] = field(default_factory=lambda: [0.03, 0.03])
    charger_yaw_deg: float = 20.0
    # Compliant hydroelastic moduli of the charger's plug and body [Pa], their Hunt–Crossley
    # dissipation [s/m] and the charger/socket friction (static, dynamic).
    plug_modulus: float = 1e6
    body_modulus: float = 1e6
    dissipation: float = 10.0
    friction: list[float] = field(default_factory=lambda: [0.3, 0.25])
    # Success tests. Phase I: the held charger's plug tip is at least this high above the
    # table [m]. Phase II: the plug tip is at least insertion_success × socket_depth below the
    # mouth, inside the hole's cross-section, the plug's axis within max_axis_angle_deg of the
    # socket's, at some sample while held and still at the last sample.
    lift_success_height: float = 0.05
    insertion_success: float = 0.8
    max_axis_angle_deg: float = 10.0
    # The demonstrator (a person at the master): segment durations at speed 1 [s] — settle,
    # reach the charger, dwell (grasp closes in the middle), lift, transfer above the socket,
    # align (descend to hover just above the mouth), insert (down to seated and beyond), press
    # (hold the push), relax (let the push go), release (dwell, grasp opens in the middle),
    # retreat (up along the socket axis).
    durations: dict[str, float] = field(default_factory=lambda: {
        "settle": 0.2, "reach": 0.8, "grasp": 0.3, "lift": 0.6, "transfer": 1.2, "align": 0.5,
        "insert": 0.9, "press": 0.4, "relax": 0.3, "release": 0.3, "retreat": 0.5})
    # Per-episode human variation (uniform): all durations divided by a speed factor in
    # speed_range; the push beyond seated — the force intent — in push_depth_range [m];
    # the aim at the hole off by up to ±aim_error per socket axis (x_S, y_S) [m].
    speed_range: list[float] = field(default_factory=lambda: [0.85, 1.15])
    push_depth_range: list[float] = field(default_factory=lambda: [0.002, 0.006])
    aim_error: float = 0.0003
    # Lift height above the grasp [m], the plug tip's height above the mouth at the end of the
    # transfer and of the align segment [m], and the hand's rise along the axis when it retreats.
    lift_height: float = 0.10
    approach_clearance: float = 0.04
    hover_clearance: float = 0.005
    retreat_height: float = 0.06
    # At the end the person lets go of the seated charger and withdraws the hand (True), as one
    # plugs a charger in, or keeps holding it pushed home (False: no release/retreat segments).
    release_at_end: bool = True

    def __post_init__(self):
        for name in ("socket_block_size", "socket_tab_size", "plug_size", "body_size"):
            v = getattr(self, name)
            if len(v) != 3 or min(v) <= 0:
                raise ValueError(f"plug_charger.{name} must be 3 positive lengths, got {v}")
        if not 0 <= self.socket_tilt_deg <= 30 or not 0 <= self.socket_yaw_deg <= 90 \
                or not 0 <= self.charger_yaw_deg <= 90:
            raise ValueError(f"plug_charger needs 0 <= socket_tilt_deg <= 30, 0 <= socket_yaw_deg "
                             f"<= 90, 0 <= charger_yaw_deg <= 90; got {self.socket_tilt_deg}, "
                             f"{self.socket_yaw_deg}, {self.charger_yaw_deg}")
        hole = self.hole_size
        if not self.clearance > 0 or hole[0] >= self.socket_block_size[0] \
                or hole[1] >= self.socket_block_size[1]:
            raise ValueError(f"plug_charger: the hole (plug_size + 2 clearance = {hole[:2]}) must "
                             f"fit inside socket_block_size {self.socket_block_size[:2]} with "
                             f"clearance > 0 (got {self.clearance})")
        if not self.plug_size[2] < self.socket_depth < self.socket_block_size[2]:
            raise ValueError(f"plug_charger needs plug length < socket_depth < block height (the "
                             f"shoulder seats, the tip never bottoms out); got "
                             f"{self.plug_size[2]}, {self.socket_depth}, "
                             f"{self.socket_block_size[2]}")
        if self.plug_size[2] < self.insertion_success * self.socket_depth:
            raise ValueError(f"plug_charger: a plug of length {self.plug_size[2]} cannot reach "
                             f"insertion_success × socket_depth = "
                             f"{self.insertion_success * self.socket_depth}")
        if not (self.body_size[0] > hole[0] and self.body_size[1] > hole[1]):
            raise ValueError(f"plug_charger.body_size {self.body_size[:2]} must be wider than the "
                             f"hole {hole[:2]} (its shoulder is the stop)")
        if not 0 < self.hold_inset < self.socket_tab_size[1]:
            raise ValueError(f"plug_charger.hold_inset must be in (0, tab length "
                             f"{self.socket_tab_size[1]}), got {self.hold_inset}")
        if min(self.socket_mass, self.charger_mass, self.plug_modulus, self.body_modulus) <= 0 \
                or self.dissipation < 0 or not 0 <= self.friction[1] <= self.friction[0]:
            raise ValueError(f"plug_charger needs positive masses and moduli, dissipation >= 0 and "
                             f"0 <= dynamic <= static friction; got "
                             f"socket_mass={self.socket_mass}, charger_mass={self.charger_mass}, "
                             f"plug_modulus={self.plug_modulus}, body_modulus={self.body_modulus}, "
                             f"dissipation={self.dissipation}, friction={self.friction}")
        if not 0 < self.insertion_success <= 1 or not 0 < self.max_axis_angle_deg < 90 \
                or not self.lift_success_height > 0:
            raise ValueError(f"plug_charger needs 0 < insertion_success <= 1, 0 < "
                             f"max_axis_angle_deg < 90 and lift_success_height > 0; got "
                             f"{self.insertion_success}, {self.max_axis_angle_deg}, "
                             f"{self.lift_success_height}")
        if set(self.durations) != set(_SEGMENTS) or min(self.durations.values()) <= 0:
            raise ValueError(f"plug_charger.durations must give a positive duration for exactly "
                             f"{sorted(_SEGMENTS)}, got {self.durations}")
        lo, hi = self.speed_range
        p_lo, p_hi = self.push_depth_range
        if not 0 < lo <= hi or not 0 <= p_lo <= p_hi or not 0 <= self.aim_error < self.clearance:
            raise ValueError(f"plug_charger needs 0 < speed_range[0] <= [1], 0 <= "
                             f"push_depth_range[0] <= [1] and 0 <= aim_error < clearance; got "
                             f"{self.speed_range}, {self.push_depth_range}, {self.aim_error} "
                             f"(clearance {self.clearance})")
        if not 0 < self.hover_clearance < self.approach_clearance or self.lift_height <= 0 \
                or self.retreat_height <= 0:
            raise ValueError(f"plug_charger needs 0 < hover_clearance < approach_clearance and "
                             f"positive lift_height, retreat_height; got {self.hover_clearance}, "
                             f"{self.approach_clearance}, {self.lift_height}, "
                             f"{self.retreat_height}")

    @property
    def hole_size(self) -> tuple[float, float, float]:
        """The hole (x, y, depth) [m]: the plug's cross-section plus the clearance per side."""
        return (self.plug_size[0] + 2 * self.clearance, self.plug_size[1] + 2 * self.clearance,
                self.socket_depth)

    @property
    def X_ChargerGrasp(self) -> RigidTransform:
        """The right hand's TCP in the charger frame C: the middle of the body, pointing down."""
        return RigidTransform(_TOOL_DOWN, [0.0, 0.0, self.plug_size[2] + self.body_size[2] / 2])

    @property
    def X_SocketHold(self) -> RigidTransform:
        """The left hand's TCP in the socket frame S: on the tab's top, pointing down."""
        y = self.socket_block_size[1] / 2 + self.socket_tab_size[1] - self.hold_inset
        return RigidTransform(_TOOL_DOWN, [0.0, y, 0.0])


def _socket_sdf(cfg: PlugChargerConfig) -> str:
    """A block with a rectangular hole from five boxes (floor, four walls) and a tab."""
    bx, by, bz = cfg.socket_block_size
    hx, hy, d = cfg.hole_size
    tx, ty, tz = cfg.socket_tab_size
    boxes = {  # name: (size, centre in S)
        "floor": ((bx, by, bz - d), (0.0, 0.0, -d - (bz - d) / 2)),
        "wall_-x": (((bx - hx) / 2, by, d), (-(hx + bx) / 4, 0.0, -d / 2)),
        "wall_+x": (((bx - hx) / 2, by, d), ((hx + bx) / 4, 0.0, -d / 2)),
        "wall_-y": ((hx, (by - hy) / 2, d), (0.0, -(hy + by) / 4, -d / 2)),
        "wall_+y": ((hx, (by - hy) / 2, d), (0.0, (hy + by) / 4, -d / 2)),
        "tab": ((tx, ty, tz), (0.0, by / 2 + ty / 2, -tz / 2)),
    }
    # Inertia: the solid bounding box of block and tab, at the volume-weighted centre (the
    # hole is small; the socket only ever hangs from the left hand's weld).
    v_block, v_tab = bx * by * bz, tx * ty * tz
    com = (0.0, v_tab * (by / 2 + ty / 2) / (v_block + v_tab),
           (v_block * -bz / 2 + v_tab * -tz / 2) / (v_block + v_tab))
    material = ContactMaterial(compliant=False, hunt_crossley_dissipation=cfg.dissipation,
                               mu_static=cfg.friction[0], mu_dynamic=cfg.friction[1])
    body = box_inertia_sdf(cfg.socket_mass, (bx, by + ty, bz), com)
    for name, (size, center) in boxes.items():
        body += box_visual_sdf(name, size, center, (0.92, 0.92, 0.88, 1) if name != "tab"
                               else (0.5, 0.5, 0.55, 1))
        body += box_collision_sdf(name, size, center, material)
    return model_sdf(SOCKET, SOCKET, body)


def _charger_sdf(cfg: PlugChargerConfig) -> str:
    plug, body_size = cfg.plug_size, cfg.body_size
    plug_c, body_c = (0, 0, plug[2] / 2), (0, 0, plug[2] + body_size[2] / 2)

    def material(modulus: float) -> ContactMaterial:
        return ContactMaterial(compliant=True, hydroelastic_modulus=modulus,
                               hunt_crossley_dissipation=cfg.dissipation,
                               mu_static=cfg.friction[0], mu_dynamic=cfg.friction[1])

    body = (box_inertia_sdf(cfg.charger_mass, body_size, body_c)  # the plug's mass is negligible
            + box_visual_sdf("plug", plug, plug_c, (0.75, 0.65, 0.2, 1))
            + box_visual_sdf("body", body_size, body_c, (0.1, 0.1, 0.1, 1))
            + box_collision_sdf("plug", plug, plug_c, material(cfg.plug_modulus))
            + box_collision_sdf("body", body_size, body_c, material(cfg.body_modulus)))
    return model_sdf(CHARGER, CHARGER, body)


def _socket_points(cfg: PlugChargerConfig) -> tuple:
    """Socket keypoints in S: mouth centre, +x edge, +y edge of the block's face."""
    return face_points(cfg.socket_block_size)


def make_plug_charger_layout(cfg: PlugChargerConfig, rng: np.random.Generator) -> TaskLayout:
    """Samples the socket pose, the charger's place on the table and the demonstrator's
    variation (speed, push depth, aim error; in ``info``, read by ``teleop_script``)."""
    tilt, yaw = np.deg2rad(cfg.socket_tilt_deg), np.deg2rad(cfg.socket_yaw_deg)
    rpy = RollPitchYaw(rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), rng.uniform(-yaw, yaw))
    X_WS = RigidTransform(rpy, uniform_in(rng, cfg.socket_center, cfg.socket_center_jitter))
    xy = uniform_in(rng, cfg.charger_xy, cfg.charger_xy_jitter)
    charger_yaw = np.deg2rad(rng.uniform(-cfg.charger_yaw_deg, cfg.charger_yaw_deg))
    X_WC = RigidTransform(RotationMatrix.MakeZRotation(charger_yaw), [xy[0], xy[1], 0.0])
    info = {"socket_tilt_deg": float(np.rad2deg(np.arccos(np.clip(
                X_WS.rotation().matrix()[2, 2], -1, 1)))),
            "socket_yaw_deg": float(np.rad2deg(rpy.yaw_angle())),
            "speed": float(rng.uniform(*cfg.speed_range)),
            "push_depth_mm": float(1e3 * rng.uniform(*cfg.push_depth_range)),
            "aim_x_mm": float(1e3 * rng.uniform(-cfg.aim_error, cfg.aim_error)),
            "aim_y_mm": float(1e3 * rng.uniform(-cfg.aim_error, cfg.aim_error))}
    tip_top = cfg.plug_size[2] + cfg.body_size[2]
    return TaskLayout(
        task="plug_charger",
        objects=(FreeObject(SOCKET, _socket_sdf(cfg), X_WS),
                 FreeObject(CHARGER, _charger_sdf(cfg), X_WC)),
        grasps=(GraspSpec("left", SOCKET, cfg.X_SocketHold.inverse(), active_at_start=True),
                GraspSpec("right", CHARGER, cfg.X_ChargerGrasp.inverse(), active_at_start=False)),
        keypoints=(Keypoint(CHARGER, (0.0, 0.0, 0.0)), Keypoint(CHARGER, (0.0, 0.0, tip_top)))
        + tuple(Keypoint(SOCKET, p) for p in _socket_points(cfg)),
        initial_tcp_poses={"left": X_WS @ cfg.X_SocketHold,
                           "right": RigidTransform([0, 0, 0.12]) @ X_WC @ cfg.X_ChargerGrasp},
        contact_pairs=((CHARGER, SOCKET),),
        info=info,
    )


# --- the teleoperation demonstrator's script ---

def teleop_script(layout: TaskLayout, cfg: PlugChargerConfig, teleop=None) -> TeleopScript:
    """The right arm's master: reach the charger, grasp, lift (Phase I), transfer above the
    socket with the plug aligned to its axis, descend to hover, insert along −z_S down to the
    seated pose and `push_depth` beyond it (the force intent: the shoulder is pressed onto the
    socket's face), hold the push, relax it, then let go and withdraw along the axis (or keep
    holding: ``release_at_end``). The left arm holds the socket still (grasp closed from the
    start). The episode's speed, push depth and aim error come from ``layout.info``; `teleop`
    (the scenario's TeleopConfig) is not needed: this task's script parameters are its own."""
    info = layout.info
    d = {k: v / info["speed"] for k, v in cfg.durations.items()}
    push = info["push_depth_mm"] * 1e-3
    aim = np.array([info["aim_x_mm"], info["aim_y_mm"]]) * 1e-3
    X_WS = layout.object(SOCKET).X_WO
    z_S = X_WS.rotation().matrix()[:, 2]
    L = cfg.plug_size[2]

    def on_axis(height: float) -> RigidTransform:
        """TCP pose with the plug tip `height` above its seated place (−L in S), on the
        (mis)aimed axis."""
        return X_WS @ RigidTransform([aim[0], aim[1], height - L]) @ cfg.X_ChargerGrasp

    X_start = layout.initial_tcp_poses["right"]
    X_grasp = layout.object(CHARGER).X_WO @ cfg.X_ChargerGrasp
    X_seated = on_axis(0.0)
    segments = [
        Segment("settle", d["settle"], X_start), Segment("reach", d["reach"], X_grasp),
        Segment("grasp", d["grasp"], X_grasp),
        Segment("lift", d["lift"], RigidTransform([0, 0, cfg.lift_height]) @ X_grasp),
        Segment("transfer", d["transfer"], on_axis(L + cfg.approach_clearance)),
        Segment("align", d["align"], on_axis(L + cfg.hover_clearance)),
        # The push builds up as the plug goes in (quadratic in time: little until near seated).
        Segment("insert", d["insert"], X_seated, depth_profile=lambda tau: push * tau ** 2,
                normal=z_S),
        Segment("press", d["press"], X_seated, depth_profile=lambda tau: push, normal=z_S),
        Segment("relax", d["relax"], X_seated, depth_profile=lambda tau: push * (1 - tau),
                normal=z_S)]
    changes = [GraspChange("right", CHARGER, True, "grasp")]
    if cfg.release_at_end:
        segments += [Segment("release", d["release"], X_seated),
                     Segment("retreat", d["retreat"], on_axis(cfg.retreat_height))]
        changes.append(GraspChange("right", CHARGER, False, "release"))
    return TeleopScript(masters={"right": (X_start, segments)}, grasp_changes=tuple(changes),
                        contact_segments=("insert", "press", "relax", "release"),
                        contact_axis=z_S, contact_arm="right", hold_axis_at_hand=True)


# --- success tests, from the physical state only (true keypoints, grasp status) ---
# Keypoint rows (see make_plug_charger_layout): 0 plug tip, 1 charger top, 2 socket mouth
# centre, 3 socket +x edge, 4 socket +y edge.

def charger_in_socket_frame(keypoints_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) plug-tip position and (N, 3) unit plug axis (tip → top), in the socket frame."""
    kp = np.asarray(keypoints_true, float).reshape(len(keypoints_true), -1, 3)
    x_axis = kp[:, 3] - kp[:, 2]
    x_axis /= np.linalg.norm(x_axis, axis=1, keepdims=True)
    y_axis = kp[:, 4] - kp[:, 2]
    y_axis -= np.sum(y_axis * x_axis, 1, keepdims=True) * x_axis
    y_axis /= np.linalg.norm(y_axis, axis=1, keepdims=True)
    R_WS = np.stack([x_axis, y_axis, np.cross(x_axis, y_axis)], axis=2)  # (N, 3, 3) columns
    tip_S = np.einsum("nji,nj->ni", R_WS, kp[:, 0] - kp[:, 2])
    axis = kp[:, 1] - kp[:, 0]
    axis_S = np.einsum("nji,nj->ni", R_WS, axis / np.linalg.norm(axis, axis=1, keepdims=True))
    return tip_S, axis_S


def inserted(cfg: PlugChargerConfig, keypoints_true: np.ndarray) -> np.ndarray:
    """(N,) bool: the plug tip is ≥ insertion_success × socket_depth below the mouth, inside
    the hole's cross-section, and the plug's axis within max_axis_angle_deg of the socket's."""
    tip, axis = charger_in_socket_frame(keypoints_true)
    hx, hy, depth = cfg.hole_size
    return ((-tip[:, 2] >= cfg.insertion_success * depth) & (np.abs(tip[:, 0]) <= hx / 2)
            & (np.abs(tip[:, 1]) <= hy / 2)
            & (axis[:, 2] >= np.cos(np.deg2rad(cfg.max_axis_angle_deg))))


def phase_one_success(cfg: PlugChargerConfig, keypoints_true: np.ndarray, held: np.ndarray) -> bool:
    """Lift: at some sample the charger is held and its plug tip is ≥ lift_success_height
    above the table (z = 0)."""
    tip_z = np.asarray(keypoints_true)[:, 2]
    return bool(np.any((np.asarray(held) > 0.5) & (tip_z >= cfg.lift_success_height)))


def phase_two_success(cfg: PlugChargerConfig, keypoints_true: np.ndarray, held: np.ndarray) -> bool:
    """Plug: inserted at some sample while held (pushed in by the hand, not dropped in) and
    still inserted at the last sample (it stays in: not jammed half-way, not pulled out)."""
    ok = inserted(cfg, keypoints_true)
    return bool(np.any(ok & (np.asarray(held) > 0.5)) and ok[-1])


def success(cfg: PlugChargerConfig, arrays: dict, layout: TaskLayout) -> dict[str, float]:
    """Phase I (lift) and Phase II (plug, counted only after a lift) from an episode's arrays,
    with what tells a failed plug's end apart: the final insertion depth (share of
    socket_depth), the tip's final distance from the hole's axis (`tip_offset_mm`: on the face,
    skewed in the mouth or beside the socket), whether it was `dropped_in` (inserted at the end
    but at no sample while held: the hand let go of a plug on the mouth), and the peak
    charger–socket force."""
    kp, held = arrays["keypoints_true"], np.asarray(arrays["gripper"])[:, 1]
    lifted = phase_one_success(cfg, kp, held)
    tip, _ = charger_in_socket_frame(kp[-1:])
    ok = inserted(cfg, kp)
    force = np.linalg.norm(np.asarray(arrays["object_contact_forces"])[:, :3], axis=1)
    return {"phase_I": float(lifted),
            "phase_II": float(lifted and phase_two_success(cfg, kp, held)),
            "insertion_depth": float(-tip[0, 2] / cfg.socket_depth),
            "tip_offset_mm": float(1e3 * np.hypot(tip[0, 0], tip[0, 1])),
            "dropped_in": float(ok[-1] and not np.any(ok & (held > 0.5))),
            "max_contact_force_N": float(force.max()) if len(force) else 0.0}
