"""The scripted teleoperation master: a TCP pose script, and its joint trajectory by IK.

The master is a kinematic copy of the slave arm. Its script goes *into* the board during the
wipe (by ``press_depth``), which is how a human operator's force intent shows up in a
bilateral teleoperation log: the slave is stopped by the surface, the master is not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.trajectories import PiecewisePolynomial

from ..kinematics import solve_tcp_ik
from ..tasks.layout import TaskLayout
from ..tasks.wipe_incline import BOARD as BOARD_NAME
from ..tasks.wipe_incline import WIPER as WIPER_NAME
from ..tasks.wipe_incline import WipeInclineConfig
from .config import TeleopConfig


@dataclass(frozen=True)
class Segment:
    """Move the TCP from the previous segment's end to `X_end` in `duration` seconds.
    `depth_profile`: extra depth into the board (along −z_B) as a function of τ ∈ [0, 1]."""

    name: str
    duration: float
    X_end: RigidTransform
    depth_profile: object = None
    normal: np.ndarray | None = None


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)


def wipe_incline_script(layout: TaskLayout, task: WipeInclineConfig,
                        cfg: TeleopConfig) -> tuple[RigidTransform, list[Segment]]:
    """The right arm's master script: reach the handle, grasp, lift (Phase I), transfer above
    the board, approach into it, wipe `passes` times along its x axis, retreat."""
    d = cfg.durations
    X_WB = layout.object(BOARD_NAME).X_WO
    X_WP = layout.object(WIPER_NAME).X_WO
    X_grasp_tcp = layout.grasp("right", WIPER_NAME).X_TcpObject.inverse()  # TCP in P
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
    return X_start, segments


@dataclass(frozen=True)
class MasterTrajectory:
    """Sampled master: times (N,), TCP poses (N, 4, 4), joint positions (N, 7), segment names
    per sample, and the joint trajectory (cubic, C¹) for the slave's desired state."""

    times: np.ndarray
    X_WT: np.ndarray
    q: np.ndarray
    segment: np.ndarray
    q_trajectory: PiecewisePolynomial

    def segment_start(self, name: str) -> float:
        return float(self.times[np.argmax(self.segment == name)])

    def segment_end(self, name: str) -> float:
        idx = np.nonzero(self.segment == name)[0]
        return float(self.times[idx[-1]])


def sample_master(X_start: RigidTransform, segments: list[Segment], control_plant, tcp,
                  q_start: np.ndarray, sample_period: float) -> MasterTrajectory:
    """Samples the script (min-jerk position, slerp rotation, depth profile on top) and solves
    IK at every sample, each seeded by the previous solution (a continuous joint path)."""
    context = control_plant.CreateDefaultContext()
    times, poses, qs, names = [], [], [], []
    t0, X_prev, q = 0.0, X_start, np.asarray(q_start, float)
    for seg in segments:
        n = max(1, int(round(seg.duration / sample_period)))
        q_prev, q_next = X_prev.rotation().ToQuaternion(), seg.X_end.rotation().ToQuaternion()
        for i in range(1, n + 1):
            tau = i / n
            s = float(min_jerk(tau))
            p = (1 - s) * X_prev.translation() + s * seg.X_end.translation()
            if seg.depth_profile is not None:
                p = p - seg.depth_profile(tau) * seg.normal
            X = RigidTransform(q_prev.slerp(s, q_next), p)
            q = solve_tcp_ik(control_plant, context, tcp, X, q, q)
            times.append(t0 + tau * seg.duration)
            poses.append(X.GetAsMatrix4())
            qs.append(q)
            names.append(seg.name)
        t0 += seg.duration
        X_prev = seg.X_end
    times = np.concatenate([[0.0], times])
    qs = np.vstack([q_start, qs])
    poses = np.concatenate([[X_start.GetAsMatrix4()], poses])
    names = np.array([segments[0].name] + names)
    traj = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        times, qs.T, np.zeros(7), np.zeros(7))
    return MasterTrajectory(times, poses, qs, names, traj)
