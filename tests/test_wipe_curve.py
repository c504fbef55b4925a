"""Wipe (Curve): the arc geometry, the success tests on hand-made states, one demonstration."""

import numpy as np
import pytest
from pydrake.math import RigidTransform

from unireflex_drake.scenario import load_scenario
from unireflex_drake.tasks import wipe_curve
from unireflex_drake.teleop import run_demonstration
from unireflex_drake.teleop.demonstration import PHASE_II

CFG = wipe_curve.WipeCurveConfig()
R = 0.3
LAYOUT_INFO = type("Layout", (), {"info": {"radius_m": R}})()
X_WB = RigidTransform([0.55, 0.0, 0.17])


def episode(s, force, lift_offset=0.0, y=CFG.strip.line_y):
    """The pad on the arc at arc lengths s (plus `lift_offset` along the normal), the board
    pushing on it with `force` along the local normal."""
    pad = wipe_curve.surface_point(R, s, y) + lift_offset * wipe_curve.surface_normal(R, s)
    board = np.array(wipe_curve._board_points(CFG, R))
    kp = [np.concatenate([X_WB @ p, X_WB @ p + [0, 0, 0.1], *(X_WB @ b for b in board)]) for p in pad]
    return {"time": np.arange(len(s)) * 0.01, "keypoints_true": np.array(kp),
            "object_contact_forces": force[:, None] * wipe_curve.surface_normal(R, s),
            "gripper": np.ones((len(s), 2))}


def test_surface_normals_are_unit_and_orthogonal_to_the_arc():
    s = np.linspace(-0.15, 0.15, 7)
    n = wipe_curve.surface_normal(R, s)
    h = 1e-6
    tangent = (wipe_curve.surface_point(R, s + h) - wipe_curve.surface_point(R, s - h)) / (2 * h)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    np.testing.assert_allclose(np.sum(n * tangent, axis=1), 0.0, atol=1e-8)


def test_sweeping_the_arc_with_force_in_band_succeeds():
    s = np.linspace(-0.09, 0.09, 200)
    result = wipe_curve.success(CFG, episode(s, np.full(200, 10.0)), LAYOUT_INFO)
    assert result == {"phase_I": 1.0, "phase_II": 1.0, "strip_coverage": 1.0, "strip_reached": 1.0,
                      "strip_bins": "W" * 16}


@pytest.mark.parametrize("case", ["hovering 1 cm", "pressing too hard", "a third of the arc"])
def test_clear_failures(case):
    s, force, offset = np.linspace(-0.09, 0.09, 200), np.full(200, 10.0), 0.0
    if case == "hovering 1 cm":
        offset = 0.01
    elif case == "pressing too hard":
        force[:] = 60.0
    else:
        s = s[:70]
        force = force[:70]
    assert wipe_curve.success(CFG, episode(s, force, offset), LAYOUT_INFO)["phase_II"] == 0.0


def test_radius_is_sampled_in_range_and_validated():
    from unireflex_drake.scenario import Scenario, make_task_layout
    radii = [make_task_layout(Scenario(seed=k, task="wipe_curve")).info["radius_m"] for k in range(10)]
    assert min(radii) >= CFG.radius[0] and max(radii) <= CFG.radius[1]
    with pytest.raises(ValueError, match="more than 90"):
        wipe_curve.WipeCurveConfig(radius=[0.15, 0.2], board_size=[0.30, 0.24, 0.015])


def test_a_demonstration_wipes_the_curve():
    demo = run_demonstration(load_scenario("wipe_curve_demo", override="{teleop: {passes: 2}}"),
                             progress=False)
    assert demo.success["phase_I"] == demo.success["phase_II"] == 1.0
    phase2 = demo.phase == PHASE_II
    assert phase2.sum() > 100
    assert np.corrcoef(demo.contact_normal_force()[phase2], demo.intent_normal_force()[phase2])[0, 1] > 0.8
