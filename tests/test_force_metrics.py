"""F-err (paper Eq. 8) and the recovery time T_rec on signals with known answers."""

import numpy as np
import pytest

from unireflex_drake.force_metrics import exerted_force, force_error, recovery_time_to_target


def test_exerted_force_is_minus_the_sensed_force():
    wrench = np.array([[1.0, 2.0, 3.0, 4.0, -5.0, 6.0]])
    assert exerted_force(wrench).tolist() == [[-4.0, 5.0, -6.0]]
    with pytest.raises(ValueError, match=r"expected \(N, 6\)"):
        exerted_force(np.zeros((3, 3)))


def test_force_error_is_the_l1_ratio_over_the_mask():
    reference = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 10.0], [5.0, 0.0, 0.0]])
    measured = np.array([[1.0, 0.0, 8.0], [0.0, 0.0, 10.0], [100.0, 0.0, 0.0]])
    assert force_error(measured, reference, np.array([True, True, False])) == pytest.approx(3.0 / 20.0)
    assert force_error(reference, reference) == 0.0
    assert np.isnan(force_error(measured, np.zeros_like(measured)))
    with pytest.raises(ValueError, match="non-finite"):
        force_error(np.full((3, 3), np.nan), reference)
    with pytest.raises(ValueError, match="must both be"):
        force_error(measured[:2], reference)


def test_recovery_time_to_the_task_target_waits_for_the_hold():
    t = np.arange(0, 3, 0.01)
    force = np.full(len(t), 10.0)  # the task's target: 10 N along its axis
    force[(t >= 1.0) & (t < 1.5)] = 20.0  # knocked out of the band at 1.0 s
    force[(t >= 1.6) & (t < 1.7)] = 10.0  # back for 0.1 s only: not a recovery
    force[(t >= 1.5) & (t < 1.6)] = 3.0
    force[(t >= 1.7) & (t < 1.9)] = 15.0
    # From 1.9 s on it stays at 10 N: T_rec = 0.9 s after the onset at 1.0 s.
    assert recovery_time_to_target(t, force, 10.0, onset=1.0) == pytest.approx(0.9, abs=1e-9)
    assert recovery_time_to_target(t, np.full(len(t), 11.9), 10.0, onset=1.0) == 0.0  # in ±20 %
    assert np.isnan(recovery_time_to_target(t, np.full(len(t), -10.0), 10.0, onset=1.0))  # a pull
    late = force.copy()
    late[t >= 1.0] = 30.0
    late[t >= 2.9] = 10.0  # enters the band 0.1 s before the record ends: unknown, not recovered
    assert np.isnan(recovery_time_to_target(t, late, 10.0, onset=1.0))
    with pytest.raises(ValueError, match="increasing"):
        recovery_time_to_target(t[::-1], force, 10.0, onset=1.0)
    with pytest.raises(ValueError, match="target force must be > 0"):
        recovery_time_to_target(t, force, 0.0, onset=1.0)
