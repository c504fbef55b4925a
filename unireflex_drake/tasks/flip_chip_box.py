"""Flip Chip Box: the right hand's fingertip pushes a flat box along the table to a stop that
the left arm holds (Phase I), then pivots it upright about its front-bottom edge, which the
stop's low foot keeps from sliding, until it falls against the stop's wall (Phase II).

Frames: the stop frame S lies on the table at the back face of the stop's foot, x_S pointing
toward the wall (the push direction), z_S up. The foot is a low step of height `foot_height`
from x = 0 to the wall's face at x = wall_gap; the wall rises from there. The box frame B is
at the box's centre, x_B along its length; lying flat, x_B ∥ x_S. Pivoting turns the box by θ
about the foot's edge (about +y_S: its back end rises); it stands upright at θ = 90°, on its
former front face, leaning on the wall. Gravity tips it past θ = atan(length / height).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from ..models.hand import FINGERTIP_BOX
from ..models.sdf import (ContactMaterial, box_collision_sdf, box_inertia_sdf, box_visual_sdf,
                          model_sdf)
from ..teleop.script import Segment, TeleopScript
from .disturbance import DisturbanceConfig
from .layout import FreeObject, GraspSpec, Keypoint, TaskLayout, uniform_in
from .wiping import TOOL_DOWN, frame_from_points

BOX, STOP = "box", "stop"
# The fingertip pushes with the TCP's z axis along +x_S, its x axis up but rolled −30° about the
# tool axis: RotY(π/2)·RotZ(π − π/6). At a roll of exactly π the Panda's wrist (joint 7) runs
# into its +2.90 rad limit at the end of the reach and the slave jerks (up to 5.5 rad/s); rolled,
# the 2 × 6 cm fingertip pushes at 30° from level and reaches 2.4 cm below the TCP, hence a push
# height of at least 65 % of the 4 cm box.
TOOL_FORWARD = (RotationMatrix.MakeYRotation(np.pi / 2)
                @ RotationMatrix.MakeZRotation(np.pi - np.pi / 6))


@dataclass
class FlipChipBoxConfig:
    """Randomisation ranges, objects, the demonstrator's script and the success tests."""

    # The task's target force [N] along its contact axis (the pushing fingertip on the box):
    # the mean force the 80 demonstrations exert while the contact is engaged
    # (evaluation.task_force_error's F*).
    target_force: float = 7.2

    # Stop frame S on the table: nominal (x, y), its uniform jitter [m], and yaw jitter [deg].
    stop_xy: list[float] = field(default_factory=lambda: [0.56, -0.05])
    stop_xy_jitter: list[float] = field(default_factory=lambda: [0.02, 0.03])
    stop_yaw_deg: float = 10.0
    # Stop: foot height and wall gap (≥ the box height, so the upright box fits on the foot),
    # wall thickness, height and width (y) [m]; its clearance above the table [m]; mass [kg].
    foot_height: float = 0.006
    wall_gap: float = 0.05
    wall_size: list[float] = field(default_factory=lambda: [0.02, 0.16, 0.16])
    stop_clearance: float = 0.001
    stop_mass: float = 0.5
    # Box (length along the push, width, height) [m], mass [kg], friction on the table.
    box_size: list[float] = field(default_factory=lambda: [0.12, 0.08, 0.04])
    box_mass: float = 0.15
    box_friction: list[float] = field(default_factory=lambda: [0.4, 0.35])
    # Box start: distance of its front face from the foot [m], sideways offset in S [m] and
    # yaw relative to S [deg], each uniform in [min, max].
    start_distance: list[float] = field(default_factory=lambda: [0.05, 0.09])
    start_offset: list[float] = field(default_factory=lambda: [-0.01, 0.01])
    start_yaw_deg: list[float] = field(default_factory=lambda: [-3.0, 3.0])
    # The demonstrator, per episode: speed factor (durations are divided by it), the master's
    # lead into the box while pushing and pivoting [m], and the push height as a share of the
    # box height; each uniform in [min, max].
    speed_range: list[float] = field(default_factory=lambda: [0.8, 1.25])
    push_lead_range: list[float] = field(default_factory=lambda: [0.004, 0.008])
    # (≥ 65 %: the rolled fingertip reaches 2.4 cm below the TCP, see TOOL_FORWARD)
    push_height_range: list[float] = field(default_factory=lambda: [0.65, 0.8])
    # Segment durations at speed 1 [s], and the angle the master pivots the box to [deg]: past
    # 90°, so that the box ends leaning on the wall (at 90° + asin((wall_gap − height)/length)).
    durations: dict[str, float] = field(default_factory=lambda: {
        "settle": 0.3, "reach": 2.0, "approach": 0.6, "push": 1.5, "dwell": 0.3,
        "pivot": 2.5, "retreat": 1.0, "rest": 1.0})
    pivot_angle_deg: float = 92.0
    # Phase I: the box at the stop (contact force ≥ this [N]) while still flat (tilt ≤ this
    # [deg]). Phase II: at the end, tilt ≥ upright_deg and every box keypoint slower than
    # rest_speed [m/s] over the last rest_window [s].
    contact_force: float = 1.0
    flat_tilt_deg: float = 15.0
    upright_deg: float = 80.0
    rest_speed: float = 0.02
    rest_window: float = 0.3
    # Table 3's disturbance (off by default): the box knocked sideways (world +y) 0.4–1.2 s
    # after it first presses on the stop, i.e. while it is being pivoted.
    disturbance: DisturbanceConfig = field(default_factory=lambda: DisturbanceConfig(
        body=BOX, force=[0.0, 5.0, 0.0], delay=[0.4, 1.2], rise_time=0.1, hold_time=0.2))

    def __post_init__(self):
        for name in ("wall_size", "box_size"):
            if len(getattr(self, name)) != 3 or min(getattr(self, name)) <= 0:
                raise ValueError(f"flip_chip_box.{name} must be 3 positive lengths, got "
                                 f"{getattr(self, name)}")
        length, _, height = self.box_size
        if not self.wall_gap >= height:
            raise ValueError(f"flip_chip_box.wall_gap = {self.wall_gap} m must be >= the box "
                             f"height {height} m (the upright box stands on the foot)")
        if not 0 < self.foot_height < height / 2:
            raise ValueError(f"flip_chip_box.foot_height must be in (0, box height / 2 = "
                             f"{height / 2}), got {self.foot_height}")
        if not self.wall_size[2] > length + 0.02:
            raise ValueError(f"flip_chip_box.wall_size height {self.wall_size[2]} m must exceed "
                             f"the box length {length} m by 2 cm (the left hand holds its top)")
        for name in ("start_distance", "start_offset", "start_yaw_deg", "speed_range",
                     "push_lead_range", "push_height_range"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"flip_chip_box.{name} must be [min, max], got {[lo, hi]}")
        if self.start_distance[0] <= 0 or self.speed_range[0] <= 0 or self.push_lead_range[0] < 0 \
                or not 0 < self.push_height_range[0] <= self.push_height_range[1] < 1:
            raise ValueError("flip_chip_box needs start_distance > 0, speed_range > 0, "
                             "push_lead_range >= 0 and push_height_range in (0, 1); got "
                             f"{self.start_distance}, {self.speed_range}, {self.push_lead_range}, "
                             f"{self.push_height_range}")
        tipping = np.rad2deg(np.arctan2(length, height))
        if not tipping < self.pivot_angle_deg <= 120.0:
            raise ValueError(f"flip_chip_box.pivot_angle_deg must be in (tipping angle "
                             f"{tipping:.1f}, 120], got {self.pivot_angle_deg}")
        required = {"settle", "reach", "approach", "push", "dwell", "pivot", "retreat", "rest"}
        if set(self.durations) != required or min(self.durations.values()) <= 0:
            raise ValueError(f"flip_chip_box.durations must give a positive duration for exactly "
                             f"{sorted(required)}, got {self.durations}")
        self.disturbance.__post_init__()


def _stop_sdf(cfg: FlipChipBoxConfig) -> str:
    t, w, h = cfg.wall_size
    foot = (cfg.wall_gap, w, cfg.foot_height)
    foot_c = (cfg.wall_gap / 2, 0.0, cfg.foot_height / 2)
    wall_c = (cfg.wall_gap + t / 2, 0.0, h / 2)
    material = ContactMaterial(compliant=False, mu_static=0.9, mu_dynamic=0.8)
    body = (box_inertia_sdf(cfg.stop_mass, cfg.wall_size, wall_c)
            + box_visual_sdf("foot", foot, foot_c, (0.35, 0.4, 0.5, 1))
            + box_visual_sdf("wall", cfg.wall_size, wall_c, (0.35, 0.4, 0.5, 1))
            + box_collision_sdf("foot", foot, foot_c, material)
            + box_collision_sdf("wall", cfg.wall_size, wall_c, material))
    return model_sdf(STOP, STOP, body)


def _box_sdf(cfg: FlipChipBoxConfig) -> str:
    material = ContactMaterial(compliant=True, hydroelastic_modulus=5e6,
                               mu_static=cfg.box_friction[0], mu_dynamic=cfg.box_friction[1])
    body = (box_inertia_sdf(cfg.box_mass, cfg.box_size)
            + box_visual_sdf("box", cfg.box_size, (0, 0, 0), (0.85, 0.15, 0.15, 1))
            + box_collision_sdf("box", cfg.box_size, (0, 0, 0), material))
    return model_sdf(BOX, BOX, body)


def box_points(cfg: FlipChipBoxConfig) -> np.ndarray:
    """Box keypoints in B: centre, front-face centre (+x), top-face centre (+z)."""
    length, _, height = cfg.box_size
    return np.array([[0.0, 0.0, 0.0], [length / 2, 0.0, 0.0], [0.0, 0.0, height / 2]])


def stop_points(cfg: FlipChipBoxConfig) -> np.ndarray:
    """Stop keypoints in S: the wall's top centre, its +y end and its face at the foot."""
    t, w, h = cfg.wall_size
    return np.array([[cfg.wall_gap, 0.0, h], [cfg.wall_gap, w / 2, h],
                     [cfg.wall_gap, 0.0, cfg.foot_height]])


def make_flip_chip_box_layout(cfg: FlipChipBoxConfig, rng: np.random.Generator) -> TaskLayout:
    """Samples the stop's pose, the box's start and the demonstrator's variation (``info``)."""
    xy = uniform_in(rng, cfg.stop_xy, cfg.stop_xy_jitter)
    yaw = np.deg2rad(rng.uniform(-cfg.stop_yaw_deg, cfg.stop_yaw_deg))
    X_WS = RigidTransform(RotationMatrix.MakeZRotation(yaw), [xy[0], xy[1], 0.0])
    length, _, height = cfg.box_size
    distance, offset = rng.uniform(*cfg.start_distance), rng.uniform(*cfg.start_offset)
    box_yaw = np.deg2rad(rng.uniform(*cfg.start_yaw_deg))
    X_SB = RigidTransform(RotationMatrix.MakeZRotation(box_yaw),
                          [-distance - length / 2, offset, height / 2])
    info = {"stop_yaw_deg": float(np.rad2deg(yaw)), "start_distance_mm": 1e3 * float(distance),
            "speed": float(rng.uniform(*cfg.speed_range)),
            "push_lead_mm": 1e3 * float(rng.uniform(*cfg.push_lead_range)),
            "push_height": float(rng.uniform(*cfg.push_height_range))}
    X_SHold = RigidTransform(TOOL_DOWN @ RotationMatrix.MakeZRotation(np.pi / 2),
                             [cfg.wall_gap + cfg.wall_size[0] / 2, 0.0, cfg.wall_size[2]])
    X_WStop = RigidTransform([0.0, 0.0, cfg.stop_clearance]) @ X_WS
    X_WB = X_WS @ X_SB
    return TaskLayout(
        task="flip_chip_box",
        objects=(FreeObject(STOP, _stop_sdf(cfg), X_WStop), FreeObject(BOX, _box_sdf(cfg), X_WB)),
        grasps=(GraspSpec("left", STOP, X_SHold.inverse(), active_at_start=True),),
        keypoints=(*(Keypoint(BOX, tuple(p)) for p in box_points(cfg)),
                   *(Keypoint(STOP, tuple(p)) for p in stop_points(cfg))),
        initial_tcp_poses={"left": X_WStop @ X_SHold,
                           "right": X_WS @ RigidTransform(TOOL_DOWN, [
                               -distance - length - 0.06, offset, height + 0.12])},
        contact_pairs=((BOX, STOP),),
        info=info,
    )


def teleop_script(layout: TaskLayout, cfg: FlipChipBoxConfig, teleop=None) -> TeleopScript:
    """The right arm's master: reach behind the box, approach its back face at the episode's
    push height, push the box to the foot and `push_lead` beyond (the force intent), dwell,
    then pivot: the fingertip turns with the back face about the foot's edge (rotation about
    +y_S), `push_lead` into the face, to `pivot_angle_deg`; then retreat up and back while
    gravity settles the box against the wall, and hold still while it comes to rest. The left
    arm holds the stop. Speed, lead and push height are the episode's (``layout.info``)."""
    info = layout.info
    d = {k: v / info["speed"] for k, v in cfg.durations.items()}
    lead = info["push_lead_mm"] * 1e-3
    length, _, height = cfg.box_size
    X_WS = RigidTransform(layout.object(STOP).X_WO.rotation(),
                          layout.object(STOP).X_WO.translation() - [0, 0, cfg.stop_clearance])
    offset = (X_WS.inverse() @ layout.object(BOX).X_WO).translation()[1]
    z = info["push_height"] * height

    reach = FINGERTIP_BOX[2] / 2  # the fingertip block's face is this far ahead of the TCP

    def on_back_face(x_front: float, extra: float = 0.0) -> RigidTransform:
        """The fingertip on the (flat) box's back face when its front face is at x_front,
        `extra` short of it."""
        return X_WS @ RigidTransform(TOOL_FORWARD, [x_front - length - reach - extra, offset, z])

    x_front = (X_WS.inverse() @ layout.object(BOX).X_WO).translation()[0] + length / 2
    angle = np.deg2rad(cfg.pivot_angle_deg)
    lever = np.array([-length - reach + lead, offset, z])  # the TCP from the edge, flat, led in

    def pivoted(u: float, tau: float) -> RigidTransform:
        """The fingertip on the back face turned by u·angle about the foot's edge, `lead`
        into it."""
        R = RotationMatrix.MakeYRotation(u * angle)
        return X_WS @ RigidTransform(R @ TOOL_FORWARD, R @ lever)

    X_pivot_end = pivoted(1.0, 1.0)
    X_retreat = RigidTransform(X_WS.rotation() @ np.array([-0.06, 0.0, 0.06])) @ X_pivot_end
    segments = [
        Segment("settle", d["settle"], layout.initial_tcp_poses["right"]),
        Segment("reach", d["reach"], on_back_face(x_front, extra=0.03)),
        Segment("approach", d["approach"], on_back_face(x_front)),
        Segment("push", d["push"], on_back_face(lead)),
        Segment("dwell", d["dwell"], on_back_face(lead)),
        Segment("pivot", d["pivot"], X_pivot_end, path=pivoted),
        Segment("retreat", d["retreat"], X_retreat),
        Segment("retreat", d["rest"], X_retreat)]  # still: the box comes to rest
    return TeleopScript(masters={"right": (layout.initial_tcp_poses["right"], segments)},
                        grasp_changes=(), contact_segments=("pivot",),
                        contact_axis=-X_WS.rotation().matrix()[:, 0], contact_arm="right")


# --- success tests, from the physical state only (true keypoints, contact forces) ---
# Keypoint rows: 0 box centre, 1 box front face, 2 box top face, 3-5 stop (see stop_points).

def box_tilt_deg(cfg: FlipChipBoxConfig, keypoints_true: np.ndarray) -> np.ndarray:
    """(N,) the angle [deg] of the box's long axis above the table plane: 0 flat, 90 upright."""
    kp = np.asarray(keypoints_true, float).reshape(len(keypoints_true), -1, 3)
    R_WB, _ = frame_from_points(kp[:, :3], box_points(cfg))
    return np.rad2deg(np.arcsin(np.clip(np.abs(R_WB[:, 2, 0]), 0.0, 1.0)))


def success(cfg: FlipChipBoxConfig, arrays: dict, layout: TaskLayout) -> dict[str, float]:
    """Phase I (push): at some sample the box presses on the stop with ≥ contact_force while
    still flat. Phase II (flip, after a push): upright at the end (tilt ≥ upright_deg) and at
    rest (every box keypoint slower than rest_speed over the last rest_window)."""
    kp = np.asarray(arrays["keypoints_true"], float)
    tilt = box_tilt_deg(cfg, kp)
    force = np.linalg.norm(np.asarray(arrays["object_contact_forces"], float)[:, :3], axis=1)
    pushed = bool(np.any((force >= cfg.contact_force) & (tilt <= cfg.flat_tilt_deg)))
    time = np.asarray(arrays["time"], float)
    last = time >= time[-1] - cfg.rest_window
    box_kp = kp[last, :9].reshape(-1, 3, 3)
    speed = (np.linalg.norm(np.diff(box_kp, axis=0), axis=2).max(axis=1) / np.diff(time[last])
             if np.count_nonzero(last) > 1 else np.zeros(1))  # (M,) fastest keypoint [m/s]
    upright, resting = bool(tilt[-1] >= cfg.upright_deg), bool(speed.max() <= cfg.rest_speed)
    return {"phase_I": float(pushed), "phase_II": float(pushed and upright and resting),
            "final_tilt_deg": float(tilt[-1]), "final_speed_m_s": float(speed.max()),
            "max_contact_force_N": float(force.max()) if len(force) else 0.0}
