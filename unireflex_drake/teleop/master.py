"""The teleoperation master: a TCP script (``script.py``) sampled into a joint trajectory by IK.

The master is a kinematic copy of the slave arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.trajectories import PiecewisePolynomial

from ..kinematics import solve_tcp_ik
from .script import Segment, min_jerk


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
            if seg.path is not None:
                X = seg.path(s, tau)
            else:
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
