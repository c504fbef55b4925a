"""Peel Note: the right arm takes a sticky note by its tab (Phase I) and peels it off a support
block the left arm holds (Phase II) — the adhesive (``tasks/adhesion.py``) yields only under a
sustained pull and tears the note under an excessive one.

Frames: the support frame S is at the centre of the support's top face, z_S its normal; the
support is tilted by the incline θ about the world x axis. The note frame N is at the centre of
the note's bottom face; the tab is at the note's −x edge. Peeling lifts the tab up and over
toward +x, rotating the (rigid) note about its far edge, so that the bonds give way from the
tab side on.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from ..models.sdf import (ContactMaterial, box_collision_sdf, box_inertia_sdf, box_visual_sdf,
                          model_sdf)
from .adhesion import Adhesion, AdhesionParams
from ..teleop.script import GraspChange, Segment, TeleopScript
from .disturbance import DisturbanceConfig
from .layout import FreeObject, GraspSpec, Keypoint, TaskLayout, face_points, uniform_in
from .wiping import TOOL_DOWN, frame_from_points

SUPPORT, NOTE = "support", "note"


@dataclass
class PeelNoteConfig:
    """Randomisation ranges, objects, adhesive and success tests of Peel Note."""

    # The task's target force [N] along its contact axis (the peeling arm's pull on the note while its bonds hold):
    # the mean force the 80 demonstrations exert while the contact is engaged
    # (evaluation.task_force_error's F*).
    target_force: float = 2.3

    # Support incline about the world x axis, uniform in [min, max] [deg].
    incline_deg: list[float] = field(default_factory=lambda: [0.0, 15.0])
    # Centre of the support's top face: nominal and half-width of its uniform jitter [m].
    support_center: list[float] = field(default_factory=lambda: [0.48, 0.0, 0.15])
    support_center_jitter: list[float] = field(default_factory=lambda: [0.03, 0.03, 0.02])
    support_size: list[float] = field(default_factory=lambda: [0.20, 0.16, 0.03])
    support_mass: float = 1.0
    # Note (x along the peel, y, thickness) [m], its centre on the support (S frame) and its
    # jitter [m]; the tab on top of its −x edge [m]; note + tab mass [kg].
    note_size: list[float] = field(default_factory=lambda: [0.076, 0.076, 0.002])
    note_xy: list[float] = field(default_factory=lambda: [0.0, -0.03])
    note_xy_jitter: list[float] = field(default_factory=lambda: [0.02, 0.01])
    tab_size: list[float] = field(default_factory=lambda: [0.02, 0.03, 0.02])
    note_mass: float = 0.1
    # Bonds: a grid of (along x, along y) bonds over the note's bottom face.
    bond_grid: list[int] = field(default_factory=lambda: [6, 2])
    adhesive: AdhesionParams = field(default_factory=AdhesionParams)
    # Left-hand grasp of the support: distance of the TCP in from its +y edge [m].
    hold_inset: float = 0.03
    # Phase I: the held tab raised at least this far off the support [m].
    tab_lift_success: float = 0.005
    # The demonstrator: peel by rotating the note this far about its far edge [deg] in
    # `peel_time` [s], then pull it off along the support normal by `pull_off` [m] in
    # `pull_off_time` [s], the master leading the slave by `pull_lead` [m] along the motion.
    peel_angle_deg: float = 45.0
    peel_time: float = 3.0
    pull_off: float = 0.04
    pull_off_time: float = 1.5
    pull_lead: float = 0.004
    # The demonstrator's per-episode variation: speed factor (every duration is divided by it)
    # and scale of the pull lead (the force level), each uniform in [min, max].
    speed_range: list[float] = field(default_factory=lambda: [0.85, 1.15])
    pull_scale_range: list[float] = field(default_factory=lambda: [0.8, 1.2])
    # Table 3's disturbance (off by default): the support's incline changed during the peel —
    # a torque about the world x axis, ramped in over 0.5 s at 2.2–3.5 s and held to the end
    # (the note's contact with its support is filtered out, so the onset is timed).
    disturbance: DisturbanceConfig = field(default_factory=lambda: DisturbanceConfig(
        body=SUPPORT, torque=[3.0, 0.0, 0.0], trigger="time", delay=[2.2, 3.5], rise_time=0.5,
        hold_time=60.0))

    def __post_init__(self):
        lo, hi = self.incline_deg
        if not 0.0 <= lo <= hi <= 45.0:
            raise ValueError(f"peel_note.incline_deg must satisfy 0 <= min <= max <= 45, got "
                             f"{self.incline_deg}")
        for name in ("support_size", "note_size", "tab_size"):
            if len(getattr(self, name)) != 3 or min(getattr(self, name)) <= 0:
                raise ValueError(f"peel_note.{name} must be 3 positive lengths, got {getattr(self, name)}")
        if min(self.bond_grid) < 1 or self.note_mass <= 0 or self.support_mass <= 0:
            raise ValueError(f"peel_note needs bond_grid >= 1 and positive masses, got "
                             f"{self.bond_grid}, {self.note_mass}, {self.support_mass}")
        if not (0 < self.peel_angle_deg <= 180 and self.peel_time > 0 and self.pull_lead >= 0):
            raise ValueError(f"peel_note needs 0 < peel_angle_deg <= 180, peel_time > 0, "
                             f"pull_lead >= 0; got {self.peel_angle_deg}, {self.peel_time}, "
                             f"{self.pull_lead}")
        for name in ("speed_range", "pull_scale_range"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"peel_note.{name} must be [min, max] with 0 < min <= max, got "
                                 f"{[lo, hi]}")
        self.adhesive.__post_init__()
        self.disturbance.__post_init__()


def _support_sdf(cfg: PeelNoteConfig) -> str:
    size, center = cfg.support_size, (0.0, 0.0, -cfg.support_size[2] / 2)
    body = (box_inertia_sdf(cfg.support_mass, size, center)
            + box_visual_sdf("support", size, center, (0.6, 0.6, 0.65, 1))
            + box_collision_sdf("support", size, center, ContactMaterial(compliant=False)))
    return model_sdf(SUPPORT, SUPPORT, body)


def _tab_center(cfg: PeelNoteConfig) -> np.ndarray:
    lx, _, t = cfg.note_size
    return np.array([-lx / 2 + cfg.tab_size[0] / 2, 0.0, t + cfg.tab_size[2] / 2])


def _note_sdf(cfg: PeelNoteConfig) -> str:
    lx, ly, t = cfg.note_size
    note_c = (0.0, 0.0, t / 2)
    body = (box_inertia_sdf(cfg.note_mass, (lx, ly, t + cfg.tab_size[2]), note_c)
            + box_visual_sdf("note", cfg.note_size, note_c, (1.0, 0.9, 0.2, 1))
            + box_visual_sdf("tab", cfg.tab_size, _tab_center(cfg), (0.9, 0.5, 0.1, 1))
            + box_collision_sdf("note", cfg.note_size, note_c, ContactMaterial(
                compliant=True, hydroelastic_modulus=1e6, mu_static=0.6, mu_dynamic=0.5)))
    return model_sdf(NOTE, NOTE, body)


def _bond_points(cfg: PeelNoteConfig) -> np.ndarray:
    """(M, 3) bond points on the note's bottom face (N frame)."""
    lx, ly, _ = cfg.note_size
    nx, ny = cfg.bond_grid
    xs = (np.arange(nx) + 0.5) / nx * lx - lx / 2
    ys = (np.arange(ny) + 0.5) / ny * ly - ly / 2
    return np.array([(x, y, 0.0) for x in xs for y in ys])


def _support_points(cfg: PeelNoteConfig) -> tuple:
    """Support keypoints in S: top centre, +x edge, +y edge."""
    return face_points(cfg.support_size)


def make_peel_note_layout(cfg: PeelNoteConfig, rng: np.random.Generator) -> TaskLayout:
    """Samples the support's incline and pose, the note's place on it and the operator's
    speed and pull (``info``)."""
    incline = np.deg2rad(rng.uniform(*cfg.incline_deg))
    X_WS = RigidTransform(RotationMatrix.MakeXRotation(incline),
                          uniform_in(rng, cfg.support_center, cfg.support_center_jitter))
    note_xy = uniform_in(rng, cfg.note_xy, cfg.note_xy_jitter)
    X_SN = RigidTransform([note_xy[0], note_xy[1], 0.0])
    X_WN = X_WS @ X_SN
    X_SHold = RigidTransform(TOOL_DOWN, [0.0, cfg.support_size[1] / 2 - cfg.hold_inset, 0.0])
    X_NTab = RigidTransform(TOOL_DOWN, _tab_center(cfg))
    bonds = _bond_points(cfg)
    anchors = np.array([X_SN @ p for p in bonds])

    def adhesive(plant, bodies):
        return Adhesion(plant, bodies[NOTE], bodies[SUPPORT], bonds, anchors, cfg.adhesive)

    lx = cfg.note_size[0]
    return TaskLayout(
        task="peel_note",
        objects=(FreeObject(SUPPORT, _support_sdf(cfg), X_WS), FreeObject(NOTE, _note_sdf(cfg), X_WN)),
        grasps=(GraspSpec("left", SUPPORT, X_SHold.inverse(), active_at_start=True),
                GraspSpec("right", NOTE, X_NTab.inverse(), active_at_start=False)),
        keypoints=(Keypoint(NOTE, tuple(_tab_center(cfg))), Keypoint(NOTE, (lx / 2, 0.0, 0.0)),
                   *(Keypoint(SUPPORT, p) for p in _support_points(cfg))),
        initial_tcp_poses={"left": X_WS @ X_SHold,
                           "right": RigidTransform(0.12 * X_WS.rotation().matrix()[:, 2]) @ X_WN @ X_NTab},
        contact_pairs=((NOTE, SUPPORT),),
        no_collision=((NOTE, SUPPORT),),  # the glue layer holds the note (tasks/adhesion.py)
        force_element=adhesive,
        info={"incline_deg": float(np.rad2deg(incline)),
              "speed": float(rng.uniform(*cfg.speed_range)),
              "pull_scale": float(rng.uniform(*cfg.pull_scale_range))},
    )


def teleop_script(layout: TaskLayout, cfg: PeelNoteConfig, teleop) -> TeleopScript:
    """The right arm's master: reach the tab, grasp it (Phase I), then peel — the tab swung up
    about the note's far edge (rotation about +y lifts the −x edge), the master leading the
    slave by `pull_lead` along the motion (the operator's pull), then a straight pull off
    along the support normal for the bonds at the far edge — and retreat upward with the note.
    The left arm holds the support still. The episode's speed and pull scale: ``layout.info``."""
    speed, lead_length = layout.info["speed"], cfg.pull_lead * layout.info["pull_scale"]
    d = {name: duration / speed for name, duration in teleop.durations.items()}
    X_WN = layout.object(NOTE).X_WO
    X_Tab = layout.grasp("right", NOTE).X_TcpObject.inverse()  # TCP in N
    X_start = layout.initial_tcp_poses["right"]
    X_grasp = X_WN @ X_Tab
    hinge = np.array([cfg.note_size[0] / 2, 0.0, 0.0])  # the far edge, N frame
    angle = np.deg2rad(cfg.peel_angle_deg)

    def tab_pose(a: float) -> RigidTransform:
        """The TCP on the tab after rotating the note by `a` about its far edge (N frame)."""
        return (RigidTransform(hinge) @ RigidTransform(RotationMatrix.MakeYRotation(a))
                @ RigidTransform(-hinge) @ X_Tab)

    def peeled(u: float, tau: float) -> RigidTransform:
        """Peel phase u ∈ [0, 1], plus the master's lead along the tab's motion."""
        X = tab_pose(u * angle)
        tangent = tab_pose(u * angle + 1e-4).translation() - X.translation()
        lead = lead_length * min(1.0, 4.0 * tau) * tangent / np.linalg.norm(tangent)
        return X_WN @ RigidTransform(lead) @ X

    n_S = layout.object(SUPPORT).X_WO.rotation().matrix()[:, 2]
    X_peeled = peeled(1.0, 1.0)
    X_off = RigidTransform(cfg.pull_off * n_S) @ X_peeled
    segments = [Segment("settle", d["settle"], X_start), Segment("reach", d["reach"], X_grasp),
                Segment("grasp", d["grasp"], X_grasp),
                Segment("peel", cfg.peel_time / speed, X_peeled, path=peeled),
                Segment("peel", cfg.pull_off_time / speed, X_off),  # the last bonds need a straight pull
                Segment("retreat", d["retreat"], RigidTransform(0.05 * n_S) @ X_off)]
    return TeleopScript(
        masters={"right": (X_start, segments)},
        grasp_changes=(GraspChange("right", NOTE, True, "grasp"),),
        contact_segments=("peel",), contact_axis=-n_S, contact_arm="right",
        engaged=lambda arrays: arrays["task_state"][:, 2] > teleop.contact_threshold)


def success(cfg: PeelNoteConfig, arrays: dict, layout: TaskLayout) -> dict[str, float]:
    """Phase I: the tab held and raised off the support; Phase II (after Phase I): the note
    fully detached — every bond broken — and not torn."""
    state = np.asarray(arrays["task_state"])
    kp = np.asarray(arrays["keypoints_true"], float).reshape(len(state), -1, 3)
    R_WS, p_WS = frame_from_points(kp[:, 2:], np.asarray(_support_points(cfg), float))
    tab_height = np.einsum("nji,nj->ni", R_WS, kp[:, 0] - p_WS)[:, 2] - _tab_center(cfg)[2]
    held = np.asarray(arrays["gripper"])[:, 1] > 0.5
    lifted = bool(np.any(held & (tab_height >= cfg.tab_lift_success)))
    detached, torn = bool(state[-1, 0] >= 1.0), bool(state[:, 1].max() > 0.5)
    return {"phase_I": float(lifted), "phase_II": float(lifted and detached and not torn),
            "detached_fraction": float(state[-1, 0]), "torn": float(torn),
            "max_bond_force_N": float(state[:, 2].max())}
