"""Force-tracking metrics of a rollout: F-err (paper Eq. 8) and the recovery time T_rec (to a
task's target force).

Forces are what the robot exerts on the environment, world frame (N, 3): the wrist sensor's
compensated reading is the environment's force on the hand, so ``exerted_force(wrench) =
−wrench[:, 3:6]`` (Drake's spatial force order: torque first).
"""

from __future__ import annotations

import numpy as np


def exerted_force(wrench: np.ndarray) -> np.ndarray:
    """(N, 6) compensated wrist wrenches -> (N, 3) the force the hand exerts on what it touches."""
    wrench = np.asarray(wrench, dtype=float)
    if wrench.ndim != 2 or wrench.shape[1] != 6:
        raise ValueError(f"wrench has shape {wrench.shape}, expected (N, 6)")
    return -wrench[:, 3:6]


def _check(measured: np.ndarray, reference: np.ndarray, mask: np.ndarray | None):
    measured, reference = np.asarray(measured, float), np.asarray(reference, float)
    if measured.shape != reference.shape or measured.ndim != 2:
        raise ValueError(f"measured {measured.shape} and reference {reference.shape} must both be (N, d)")
    mask = np.ones(len(measured), bool) if mask is None else np.asarray(mask, bool)
    if mask.shape != (len(measured),):
        raise ValueError(f"mask has shape {mask.shape}, expected ({len(measured)},)")
    if not (np.isfinite(measured[mask]).all() and np.isfinite(reference[mask]).all()):
        raise ValueError("measured or reference force has non-finite entries in the mask")
    return measured, reference, mask


def force_error(measured: np.ndarray, reference: np.ndarray, mask: np.ndarray | None = None) -> float:
    """F-err = Σ‖F_meas − F_tar‖₁ / Σ‖F_tar‖₁ over the samples `mask` (paper Eq. 8); NaN when
    the reference is zero there."""
    measured, reference, mask = _check(measured, reference, mask)
    denominator = np.abs(reference[mask]).sum()
    return float(np.abs(measured[mask] - reference[mask]).sum() / denominator) if denominator > 0 else float("nan")


def recovery_time_to_target(time: np.ndarray, force: np.ndarray, target: float, onset: float,
                            band: float = 0.2, hold: float = 0.2) -> float:
    """Seconds from `onset` until the (N,) `force` along a task's contact axis is within
    ±`band`·`target` of the task's `target` force (> 0) and stays there `hold` s; NaN if never.
    The same target for every controller: a row cannot pass by setting its own reference."""
    force = np.asarray(force, float)
    if force.ndim != 1 or not np.isfinite(force).all():
        raise ValueError(f"force must be (N,) and finite, got shape {force.shape}")
    if not (np.isfinite(target) and target > 0):
        raise ValueError(f"target force must be > 0, got {target}")
    return _first_hold(time, np.abs(force - target) <= band * target, onset, hold)


def _first_hold(time: np.ndarray, inside: np.ndarray, onset: float, hold: float) -> float:
    """Seconds from `onset` to the first entry into `inside` that lasts `hold` s (NaN if none)."""
    time = np.asarray(time, float)
    if time.shape != inside.shape or np.any(np.diff(time) <= 0):
        raise ValueError(f"time must be increasing with shape {inside.shape}, got {time.shape}")
    after = np.flatnonzero(time >= onset)
    for i in after:
        if not inside[i] or (i > after[0] and inside[i - 1]):
            continue  # a recovery starts where the force enters the band
        end = np.searchsorted(time, time[i] + hold, side="left")
        if end >= len(time):
            break  # the record ends before the hold is over
        if inside[i:end + 1].all():
            return float(time[i] - onset)
    return float("nan")
