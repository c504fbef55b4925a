"""Wipe (Incline) success tests on hand-made physical states."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from unireflex_drake.tasks.wipe_incline import (WipeInclineConfig, pad_in_board_frame,
                                                phase_one_success, phase_two_success,
                                                strip_coverage)

CFG = WipeInclineConfig()


def keypoints(pad_in_board: np.ndarray, incline=0.3, pad_height_world=None) -> np.ndarray:
    """(N, 15) true keypoints for pad centres given in the frame of a board tilted by `incline`."""
    X_WB = RigidTransform(RotationMatrix.MakeXRotation(incline), [0.55, 0.0, 0.16])
    top = CFG.board_size[2] / 2
    rows = []
    for p in pad_in_board:
        pad = X_WB @ (np.asarray(p) + [0, 0, top]) if pad_height_world is None else \
            np.array([0.45, -0.25, pad_height_world])
        rows.append(np.concatenate([pad, pad + [0, 0, 0.1], X_WB @ [0, 0, top],
                                    X_WB @ [CFG.board_size[0] / 2, 0, top],
                                    X_WB @ [0, CFG.board_size[1] / 2, top]]))
    return np.array(rows)


def sweep(n=200, y=CFG.wipe_line_y):
    x = np.linspace(-0.09, 0.09, n)
    return np.stack([x, np.full(n, y), np.zeros(n)], axis=1)


def test_pad_position_is_recovered_in_the_board_frame():
    p = sweep(5)
    np.testing.assert_allclose(pad_in_board_frame(keypoints(p)), p, atol=1e-12)


def test_a_full_sweep_with_force_in_band_succeeds():
    kp = keypoints(sweep())
    assert strip_coverage(CFG, kp, np.full(200, 10.0)) == 1.0
    assert phase_two_success(CFG, kp, np.full(200, 10.0))


@pytest.mark.parametrize("case", ["no force", "too hard", "off the line", "half the strip"])
def test_clear_failures(case):
    pads, force = sweep(), np.full(200, 10.0)
    if case == "no force":
        force[:] = 0.5  # hovering: touching lightly or not at all
    elif case == "too hard":
        force[:] = 80.0
    elif case == "off the line":
        pads = sweep(y=CFG.wipe_line_y + 0.06)
    else:
        pads = pads[:90]
        force = force[:90]
    assert not phase_two_success(CFG, keypoints(pads), force)


def test_lift_success_needs_the_wiper_held_and_high():
    low, high = keypoints(sweep(3), pad_height_world=0.01), keypoints(sweep(3), pad_height_world=0.08)
    held, free = np.ones(3), np.zeros(3)
    assert phase_one_success(CFG, high, held)
    assert not phase_one_success(CFG, low, held)
    assert not phase_one_success(CFG, high, free)  # e.g. knocked into the air, not lifted
