"""Wiping success tests (Wipe (Incline)) on hand-made physical states."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from unireflex_drake.tasks import wipe_incline
from unireflex_drake.tasks.wiping import frame_from_points

CFG = wipe_incline.WipeInclineConfig()
X_WB = RigidTransform(RotationMatrix.MakeXRotation(0.3), [0.55, 0.0, 0.17])
N_B = X_WB.rotation().matrix()[:, 2]


def episode(pad_B: np.ndarray, force: np.ndarray, held=1.0, pad_world=None) -> dict:
    """Arrays of a hand-made episode: the pad at board-frame points, the board pushing on it
    with `force` along its normal."""
    n = len(pad_B)
    board = [X_WB @ np.asarray(p) for p in wipe_incline._board_points(CFG)]
    rows = []
    for p in pad_B:
        pad = X_WB @ np.asarray(p) if pad_world is None else np.asarray(pad_world)
        rows.append(np.concatenate([pad, pad + [0, 0, 0.1], *board]))
    return {"time": np.arange(n) * 0.01, "keypoints_true": np.array(rows),
            "object_contact_forces": np.outer(force, N_B), "gripper": np.tile([1.0, held], (n, 1))}


def sweep(n=200, y=CFG.strip.line_y, h=0.0):
    return np.stack([np.linspace(-0.09, 0.09, n), np.full(n, y), np.full(n, h)], axis=1)


def test_frame_fit_recovers_a_rigid_pose():
    p_B = np.array(wipe_incline._board_points(CFG))
    X = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [0.1, 0.2, 0.3])
    R, p = frame_from_points(np.array([[X @ q for q in p_B]]), p_B)
    np.testing.assert_allclose(R[0], X.rotation().matrix(), atol=1e-12)
    np.testing.assert_allclose(p[0], X.translation(), atol=1e-12)


def test_a_full_sweep_with_force_in_band_succeeds():
    result = wipe_incline.success(CFG, episode(sweep(), np.full(200, 10.0),
                                               pad_world=None), layout=None)
    assert result["strip_coverage"] == 1.0
    # …but only if the wiper was lifted first (Phase II counts after Phase I):
    assert result["phase_I"] == 1.0 and result["phase_II"] == 1.0


@pytest.mark.parametrize("case", ["no force", "a light touch", "too hard", "off the line",
                                  "half the strip", "hovering"])
def test_clear_phase_two_failures(case):
    pads, force = sweep(), np.full(200, 10.0)
    if case == "no force":
        force[:] = 0.5
    elif case == "a light touch":  # what a frozen position policy presses: 3 N, F* = 10.5 N
        force[:] = 3.0
    elif case == "too hard":
        force[:] = 80.0
    elif case == "off the line":
        pads = sweep(y=CFG.strip.line_y + 0.06)
    elif case == "half the strip":
        pads, force = pads[:90], force[:90]
    else:
        pads = sweep(h=0.02)  # 2 cm above the board: a force there is not the pad's
    assert wipe_incline.success(CFG, episode(pads, force), layout=None)["phase_II"] == 0.0


@pytest.mark.parametrize("case, bins, reached", [
    ("in band", "W" * 16, 1.0),
    ("a light touch", "f" * 16, 1.0),  # the pad went everywhere: only the force failed
    ("off the line", "o" * 16, 0.0),
    ("hovering", "." * 16, 0.0),
    ("half the strip", "W" * 8 + "." * 8, 0.5),  # where the chunk took the pad: no force helps
    ("light on the far half", "W" * 8 + "f" * 8, 1.0)])
def test_each_strip_bin_says_why_it_was_not_wiped(case, bins, reached):
    pads, force = sweep(), np.full(200, 10.0)
    if case == "a light touch":
        force[:] = 3.0
    elif case == "off the line":
        pads = sweep(y=CFG.strip.line_y + 0.06)
    elif case == "hovering":
        pads = sweep(h=0.02)
    elif case == "half the strip":  # the sweep from s = −9 cm stops at the strip's middle
        keep = pads[:, 0] < 0.0
        pads, force = pads[keep], force[keep]
    elif case == "light on the far half":
        force[pads[:, 0] >= 0.0] = 3.0
    result = wipe_incline.success(CFG, episode(pads, force), layout=None)
    assert result["strip_bins"] == bins
    assert result["strip_reached"] == reached
    assert result["strip_coverage"] == bins.count("W") / 16


def test_lift_needs_the_wiper_held_and_high():
    high = episode(sweep(3), np.zeros(3), pad_world=[0.45, -0.25, 0.08])
    low = episode(sweep(3), np.zeros(3), pad_world=[0.45, -0.25, 0.01])
    dropped = episode(sweep(3), np.zeros(3), held=0.0, pad_world=[0.45, -0.25, 0.08])
    assert wipe_incline.success(CFG, high, None)["phase_I"] == 1.0
    assert wipe_incline.success(CFG, low, None)["phase_I"] == 0.0
    assert wipe_incline.success(CFG, dropped, None)["phase_I"] == 0.0


def test_the_force_band_is_relative_to_the_task_target_force():
    """[0.5, 2]·F*: the same 6 N sweep passes at F* = 10.5 N and fails at F* = 13 N; 20 N
    passes at 10.5 and fails at F* = 9; just inside and outside the lower edge."""
    six, twenty = episode(sweep(), np.full(200, 6.0)), episode(sweep(), np.full(200, 20.0))
    strong, weak = (wipe_incline.WipeInclineConfig(target_force=f) for f in (13.0, 9.0))
    assert wipe_incline.success(CFG, six, None)["phase_II"] == 1.0
    assert wipe_incline.success(strong, six, None)["phase_II"] == 0.0
    assert wipe_incline.success(CFG, twenty, None)["phase_II"] == 1.0
    assert wipe_incline.success(weak, twenty, None)["phase_II"] == 0.0
    for factor, passed in ((0.51, 1.0), (0.49, 0.0)):
        edge = episode(sweep(), np.full(200, factor * CFG.target_force))
        assert wipe_incline.success(CFG, edge, None)["phase_II"] == passed


@pytest.mark.parametrize("band", [[2.0, 30.0], [0.5, 0.9], [0.0, 2.0], [0.5, 1.5, 2.0]])
def test_a_force_band_in_newtons_or_not_around_the_target_is_refused(band):
    from unireflex_drake.tasks.wiping import WipeStripConfig

    with pytest.raises(ValueError, match="multiples of the target force"):
        WipeStripConfig(force_band=band)
