"""What the two wiping tasks share: the wiper, its pick-up, the wiping script over a surface,
and the strip-coverage success test.

A wiping surface is described by two functions of the strip coordinate s (arc length along the
wipe line, 0 at the board's centre): `pad_pose(s, depth)` — the pad-bottom frame in the board
frame, z along the outward surface normal, pushed `depth` into the surface — and
`coordinates(p_B)` — (s, y, height above the surface) of points given in the board frame.
"""

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from ..models.sdf import ContactMaterial, box_collision_sdf, box_inertia_sdf, box_visual_sdf, model_sdf
from ..teleop.script import GraspChange, Segment, TeleopScript
from .layout import FreeObject, Keypoint, uniform_in

WIPER = "wiper"
# Hands approach from above: the TCP's z axis points down into the object (RotX(π)).
TOOL_DOWN = RotationMatrix.MakeXRotation(np.pi)


@dataclass
class WiperConfig:
    """The wiper (a compliant pad under a handle) and where it lies on the table."""

    # Pad centre on the table (x, y): nominal and half-width of the uniform jitter [m].
    xy: list[float] = field(default_factory=lambda: [0.45, -0.25])
    xy_jitter: list[float] = field(default_factory=lambda: [0.03, 0.03])
    # Pad and handle boxes (x = wiping direction) [m] and total mass [kg].
    pad_size: list[float] = field(default_factory=lambda: [0.10, 0.05, 0.02])
    handle_size: list[float] = field(default_factory=lambda: [0.03, 0.03, 0.08])
    mass: float = 0.15
    # Pad (compliant hydroelastic) modulus [Pa] and pad/surface friction (static, dynamic).
    pad_modulus: float = 3e5
    friction: list[float] = field(default_factory=lambda: [0.35, 0.3])

    def __post_init__(self):
        for name in ("pad_size", "handle_size"):
            if len(getattr(self, name)) != 3 or min(getattr(self, name)) <= 0:
                raise ValueError(f"wiper.{name} must be 3 positive lengths, got {getattr(self, name)}")
        if self.mass <= 0 or self.pad_modulus <= 0 or not 0 <= self.friction[1] <= self.friction[0]:
            raise ValueError(f"wiper needs mass > 0, pad_modulus > 0 and 0 <= dynamic <= static "
                             f"friction; got {self.mass}, {self.pad_modulus}, {self.friction}")

    @property
    def grasp_height(self) -> float:
        """Height of the grasp point (middle of the handle) above the pad's bottom face [m]."""
        return self.pad_size[2] + self.handle_size[2] / 2

    @property
    def X_PadGrasp(self) -> RigidTransform:
        """The right hand's TCP in the wiper frame P (pad-bottom centre, z up the handle)."""
        return RigidTransform(TOOL_DOWN, [0.0, 0.0, self.grasp_height])


@dataclass
class WipeStripConfig:
    """The strip to wipe and the success tests."""

    # y of the wipe line on the board (board frame) [m] and the strip's length along it [m].
    line_y: float = -0.03
    length: float = 0.16
    # Phase I: the held wiper's pad is lifted at least this high above the table [m].
    lift_height: float = 0.05
    # Phase II: the share of the strip's bins the pad centre passed over while the normal force
    # was in the band must reach coverage_success. The band is relative to the task's target
    # force F* (``target_force``, the mean force of the demonstrations): the normal force must
    # be within [force_band[0]·F*, force_band[1]·F*]. Why relative, and why half to twice F*:
    # a wipe is judged by the force it cleans with, not by a touch. An absolute 2 N floor (what
    # this test had) passed the frozen DP's 3–4 N skim against F* = 10.5–12.6 N: frozen and
    # UniReflex succeeded and failed on the same seeds, so no force regulation could change the
    # outcome. The demonstrator (press scale 0.75–1.3) passes this band in 50/50 episodes of
    # each wipe (``benchmarks/demonstrator_success.py``, seeds 1000–1049).
    bins: int = 16
    force_band: list[float] = field(default_factory=lambda: [0.5, 2.0])
    coverage_success: float = 0.8

    def __post_init__(self):
        if not (len(self.force_band) == 2 and 0 < self.force_band[0] < 1 < self.force_band[1]
                and 0 < self.coverage_success <= 1
                and self.bins >= 1 and self.length > 0 and self.lift_height > 0):
            raise ValueError(f"strip needs 0 < force_band[0] < 1 < force_band[1] (multiples of the "
                             f"target force), 0 < coverage_success "
                             f"<= 1, bins >= 1, length > 0, lift_height > 0; got {self.force_band}, "
                             f"{self.coverage_success}, {self.bins}, {self.length}, {self.lift_height}")

    def force_band_N(self, target_force: float) -> tuple[float, float]:
        """(low, high) [N]: ``force_band`` times the task's `target_force` (finite, > 0)."""
        if not (np.isfinite(target_force) and target_force > 0):
            raise ValueError(f"target_force must be finite and > 0, got {target_force}")
        low, high = self.force_band
        return low * target_force, high * target_force


@dataclass
class WipeOperatorConfig:
    """How the simulated operator differs from one episode to the next (drawn per seed into
    the layout's ``info`` by ``sample_operator``, read by ``wipe_script``)."""

    # Speed factor: every segment's duration is divided by it; uniform in [min, max].
    speed: list[float] = field(default_factory=lambda: [0.85, 1.2])
    # Scale of the press depth (the force level); uniform in [min, max].
    press_scale: list[float] = field(default_factory=lambda: [0.75, 1.3])
    # Sideways offset of the wipe line and amplitude of its waviness over each pass [m]
    # (uniform in ±; the pad's half-width keeps the strip covered).
    line_offset: float = 0.004
    waviness: float = 0.004

    def __post_init__(self):
        if not (0 < self.speed[0] <= self.speed[1] and 0 < self.press_scale[0] <= self.press_scale[1]
                and self.line_offset >= 0 and self.waviness >= 0):
            raise ValueError(f"operator needs 0 < speed min <= max, 0 < press_scale min <= max, "
                             f"line_offset >= 0, waviness >= 0; got {self.speed}, "
                             f"{self.press_scale}, {self.line_offset}, {self.waviness}")


def sample_operator(cfg: WipeOperatorConfig, rng: np.random.Generator) -> dict[str, float]:
    """One episode's operator: speed, press scale, line offset and waviness (mm), wave phase."""
    return {"speed": float(rng.uniform(*cfg.speed)),
            "press_scale": float(rng.uniform(*cfg.press_scale)),
            "line_offset_mm": 1e3 * float(rng.uniform(-cfg.line_offset, cfg.line_offset)),
            "waviness_mm": 1e3 * float(rng.uniform(-cfg.waviness, cfg.waviness)),
            "wave_phase": float(rng.uniform(0.0, 2 * np.pi))}


def wiper_sdf(cfg: WiperConfig) -> str:
    pad, handle = cfg.pad_size, cfg.handle_size
    pad_c, handle_c = (0, 0, pad[2] / 2), (0, 0, pad[2] + handle[2] / 2)
    body = (box_inertia_sdf(cfg.mass, (pad[0], pad[1], pad[2] + handle[2]),
                            (0, 0, (pad[2] + handle[2]) / 2))
            + box_visual_sdf("pad", pad, pad_c, (0.2, 0.4, 0.9, 1))
            + box_visual_sdf("handle", handle, handle_c, (0.15, 0.15, 0.15, 1))
            + box_collision_sdf("pad", pad, pad_c, ContactMaterial(
                compliant=True, hydroelastic_modulus=cfg.pad_modulus,
                mu_static=cfg.friction[0], mu_dynamic=cfg.friction[1])))
    return model_sdf(WIPER, WIPER, body)


def wiper_on_table(cfg: WiperConfig, rng: np.random.Generator) -> FreeObject:
    xy = uniform_in(rng, cfg.xy, cfg.xy_jitter)
    return FreeObject(WIPER, wiper_sdf(cfg), RigidTransform([xy[0], xy[1], 0.0]))


def wiper_keypoints(cfg: WiperConfig) -> tuple[Keypoint, Keypoint]:
    """Pad-bottom centre (row 0) and handle top (row 1)."""
    return (Keypoint(WIPER, (0.0, 0.0, 0.0)),
            Keypoint(WIPER, (0.0, 0.0, cfg.pad_size[2] + cfg.handle_size[2])))


def board_surface_material(wiper: WiperConfig) -> ContactMaterial:
    """A rigid board with the pad's friction."""
    return ContactMaterial(compliant=False, mu_static=wiper.friction[0], mu_dynamic=wiper.friction[1])


def wipe_script(layout, board: str, pad_pose: Callable, cfg) -> TeleopScript:
    """The right arm's master over any surface: reach the handle, grasp, lift (Phase I),
    transfer above the strip's start, approach along the normal into the surface, wipe
    `passes` times along the strip following the surface at `press_depth` (modulated, as a
    person presses unevenly), retreat along the normal. `cfg`: the scenario's TeleopConfig;
    `pad_pose(s, depth)`: see the module docstring. The episode's operator (``layout.info``,
    see ``sample_operator``) sets the speed, scales the depth and shifts the line sideways,
    wavily. The left arm holds the board still."""
    info = layout.info
    d = {name: duration / info["speed"] for name, duration in cfg.durations.items()}
    offset, wave, phase = info["line_offset_mm"] * 1e-3, info["waviness_mm"] * 1e-3, info["wave_phase"]
    X_WB = layout.object(board).X_WO
    X_Tcp = layout.grasp("right", WIPER).X_TcpObject.inverse()  # TCP in the wiper frame

    def tcp(s: float, depth: float, u: float = 0.0) -> RigidTransform:
        """The TCP with the pad at strip coordinate s, `depth` in, at pass phase u."""
        dy = offset + wave * np.sin(2 * np.pi * u + phase)
        return X_WB @ RigidTransform([0.0, dy, 0.0]) @ pad_pose(s, depth) @ X_Tcp

    def normal(s: float) -> np.ndarray:
        return (X_WB @ pad_pose(s, 0.0)).rotation().matrix()[:, 2]

    X_start = layout.initial_tcp_poses["right"]
    X_grasp = layout.object(WIPER).X_WO @ X_Tcp
    half, var = cfg.stroke_length / 2, cfg.press_depth_variation
    depth = cfg.press_depth * info["press_scale"]
    segments = [Segment("settle", d["settle"], X_start), Segment("reach", d["reach"], X_grasp),
                Segment("grasp", d["grasp"], X_grasp),
                Segment("lift", d["lift"], RigidTransform([0, 0, cfg.lift_height]) @ X_grasp),
                Segment("transfer", d["transfer"],
                        RigidTransform(cfg.approach_clearance * normal(-half)) @ tcp(-half, 0.0)),
                Segment("approach", d["approach"], tcp(-half, 0.0), normal=normal(-half),
                        depth_profile=lambda tau: depth * tau)]
    for k in range(cfg.passes):
        s0, s1 = (-half, half) if k % 2 == 0 else (half, -half)
        segments.append(Segment(
            "pass", d["pass"], tcp(s1, depth),
            path=lambda u, tau, s0=s0, s1=s1, k=k: tcp(
                s0 + (s1 - s0) * u, depth * (1 + var * np.sin(np.pi * tau) * (-1) ** k), u)))
    s_end = half if cfg.passes % 2 == 1 else -half
    segments.append(Segment("retreat", d["retreat"],  # straight out of the surface
                            RigidTransform(cfg.approach_clearance * normal(s_end)) @ tcp(s_end, 0.0)))
    return TeleopScript(masters={"right": (X_start, segments)},
                        grasp_changes=(GraspChange("right", WIPER, True, "grasp"),),
                        contact_segments=("approach", "pass"), contact_axis=normal(0.0),
                        contact_arm="right")


def frame_from_points(p_W: np.ndarray, p_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid fit (Kabsch) of body points known in the body frame, p_B (K, 3), to their world
    positions p_W (N, K, 3): returns R_WB (N, 3, 3) and p_WB (N, 3)."""
    c_W, c_B = p_W.mean(axis=1), p_B.mean(axis=0)
    H = np.einsum("ki,nkj->nij", p_B - c_B, p_W - c_W[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", Vt, U)))
    D = np.zeros((len(p_W), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("nji,njk,nlk->nil", Vt, D, U)
    return R, c_W - np.einsum("nij,j->ni", R, c_B)


def lift_success(strip: WipeStripConfig, keypoints_true: np.ndarray, held: np.ndarray) -> bool:
    """Phase I: at some sample the wiper is held and its pad (keypoint row 0) is at least
    `lift_height` above the table (z = 0)."""
    pad_z = np.asarray(keypoints_true)[:, 2]
    return bool(np.any((np.asarray(held) > 0.5) & (pad_z >= strip.lift_height)))


# What became of each strip bin (``strip_bins``), best first: wiped (the pad centre over it,
# on the line and the surface, with the normal force in the band), pressed out of the band
# there, over it on the surface but never on the line, never over it on the surface — the
# last two are where the pad went (the chunk's path), the second how hard it pressed.
BIN_STATES = ("wiped", "force out of band", "off the line", "not reached")
BIN_SYMBOLS = "Wfo."  # one character per state, for a strip drawn as text


def strip_bins(strip: WipeStripConfig, pad_wiper: WiperConfig, s_y_h: np.ndarray,
               normal_force: np.ndarray, target_force: float) -> np.ndarray:
    """(bins,) int: each strip bin's state, an index into BIN_STATES, from the pad centre's
    strip coordinates `s_y_h` (N, 3) = (along, across, height) and the normal force [N] (N,).
    On the surface means at most 5 mm off it, on the line within half a pad width of it, in
    the band within ``strip.force_band_N(target_force)``."""
    s, y, h = np.asarray(s_y_h, float).T
    force = np.asarray(normal_force, float)
    low, high = strip.force_band_N(target_force)
    bins = np.floor((s + strip.length / 2) / strip.length * strip.bins).astype(int)
    over = (bins >= 0) & (bins < strip.bins) & (np.abs(h) <= 0.005)
    on_line = over & (np.abs(y - strip.line_y) <= pad_wiper.pad_size[1] / 2)
    in_band = on_line & (force >= low) & (force <= high)
    state = np.full(strip.bins, BIN_STATES.index("not reached"))
    for name, sel in (("off the line", over), ("force out of band", on_line), ("wiped", in_band)):
        state[np.unique(bins[sel])] = BIN_STATES.index(name)  # each test refines the one before
    return state


def wiping_success(strip: WipeStripConfig, wiper: WiperConfig, target_force: float, arrays: dict,
                   board_points_B, coordinates: Callable, normal_B: Callable) -> dict[str, float | str]:
    """Phase I (lift) and Phase II (coverage with the normal force within
    ``strip.force_band_N(target_force)``, counted only after a lift) from an episode. Keypoint
    rows 0–1 are the wiper's, rows 2… the board's (known in the board frame as
    `board_points_B`); `normal_B(s)` is the outward normal at strip coordinate s (board frame).
    Also ``strip_reached``, the share of bins the pad went over on the line at any force, and
    ``strip_bins``, each bin's state as a BIN_SYMBOLS character (e.g. "WWWWWWff........")."""
    kp = np.asarray(arrays["keypoints_true"], float).reshape(len(arrays["time"]), -1, 3)
    R_WB, p_WB = frame_from_points(kp[:, 2:], np.asarray(board_points_B, float))
    pad_B = np.einsum("nji,nj->ni", R_WB, kp[:, 0] - p_WB)
    s_y_h = coordinates(pad_B)
    force_B = np.einsum("nji,nj->ni", R_WB, arrays["object_contact_forces"][:, :3])
    normal_force = np.einsum("ni,ni->n", force_B, normal_B(s_y_h[:, 0]))
    lifted = lift_success(strip, kp[:, 0], arrays["gripper"][:, 1])
    state = strip_bins(strip, wiper, s_y_h, normal_force, target_force)
    coverage = float(np.mean(state == BIN_STATES.index("wiped")))
    return {"phase_I": float(lifted), "phase_II": float(lifted and coverage >= strip.coverage_success),
            "strip_coverage": coverage,
            # the bins the pad went over on the line at any force: below coverage_success, no
            # force regulation could have passed the test (where the chunk took the pad)
            "strip_reached": float(np.mean(state <= BIN_STATES.index("force out of band"))),
            "strip_bins": "".join(BIN_SYMBOLS[k] for k in state)}
