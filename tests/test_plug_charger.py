"""Plug Charger: success tests on hand-made physical states, the layout's ranges, and one
teleoperated demonstration."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from unireflex_drake.scenario import load_scenario
from unireflex_drake.tasks import make_task_layout
from unireflex_drake.tasks.plug_charger import (PlugChargerConfig, charger_in_socket_frame,
                                                inserted, phase_one_success, phase_two_success,
                                                success)
from unireflex_drake.teleop import run_demonstration
from unireflex_drake.teleop.demonstration import EPISODE_FIELDS, PHASE_I, PHASE_II, RETREAT

CFG = PlugChargerConfig()
L = CFG.plug_size[2]
TOP = L + CFG.body_size[2]
X_WS = RigidTransform(RollPitchYaw(0.1, -0.08, 0.2), [0.55, 0.02, 0.18])


def keypoints(X_SC_list, X_WS=X_WS) -> np.ndarray:
    """(N, 15) true keypoints for charger poses given in the socket frame."""
    bx, by, _ = CFG.socket_block_size
    socket = np.concatenate([X_WS @ np.array(p)
                             for p in ([0, 0, 0], [bx / 2, 0, 0], [0, by / 2, 0])])
    rows = []
    for X_SC in X_SC_list:
        X_WC = X_WS @ X_SC
        rows.append(np.concatenate([X_WC @ np.zeros(3), X_WC @ np.array([0, 0, TOP]), socket]))
    return np.array(rows)


def at(x=0.0, y=0.0, tip_depth=L, tilt=0.0) -> RigidTransform:
    """Charger pose in S: plug tip at (x, y, −tip_depth), axis tilted by `tilt` about x_S."""
    return RigidTransform(RotationMatrix.MakeXRotation(tilt), [x, y, -tip_depth])


def on_table(height: float) -> np.ndarray:
    """(3, 15) keypoints of an upright charger whose tip is `height` above the table."""
    X_SW = X_WS.inverse()
    return keypoints([X_SW @ RigidTransform([0.45, -0.25, height])] * 3)


def test_the_charger_pose_is_recovered_in_the_socket_frame():
    tip, axis = charger_in_socket_frame(keypoints([at(0.0005, -0.0003, 0.02, 0.05)]))
    np.testing.assert_allclose(tip[0], [0.0005, -0.0003, -0.02], atol=1e-12)
    np.testing.assert_allclose(axis[0], [0.0, -np.sin(0.05), np.cos(0.05)], atol=1e-12)


def test_lift_success_needs_the_charger_held_and_high():
    held, free = np.ones(3), np.zeros(3)
    assert phase_one_success(CFG, on_table(0.08), held)
    assert not phase_one_success(CFG, on_table(0.01), held)  # grasped but not lifted
    assert not phase_one_success(CFG, on_table(0.08), free)  # e.g. knocked into the air


def test_a_charger_pushed_home_and_let_go_succeeds():
    path = [at(tip_depth=d) for d in np.linspace(-0.03, L, 20)] + [at(0.0004, 0.0002)] * 5
    held = np.r_[np.ones(22), np.zeros(3)]  # let go once seated
    assert inserted(CFG, keypoints(path))[-1]
    assert phase_two_success(CFG, keypoints(path), held)
    assert phase_two_success(CFG, keypoints(path), np.ones(25))  # or kept holding


@pytest.mark.parametrize("case", ["jammed half-way", "on the face", "beside the block", "tilted",
                                  "pulled out", "dropped in"])
def test_clear_failures(case):
    held = np.ones(5)
    if case == "jammed half-way":
        path = [at(tip_depth=0.012)] * 5  # 46% of the depth
    elif case == "on the face":
        path = [at(0.015, 0.0, 0.0)] * 5  # missed the hole: tip resting on the socket's face
    elif case == "beside the block":
        path = [at(CFG.socket_block_size[0] / 2 + 0.01, 0.0, L)] * 5  # deep, but outside
    elif case == "tilted":
        path = [at(tip_depth=L, tilt=np.deg2rad(25))] * 5
    elif case == "pulled out":
        path = [at()] * 4 + [at(tip_depth=-0.02)]  # it was in, the hand pulled it back out
    else:
        path, held = [at()] * 5, np.zeros(5)  # never inserted by the hand
    assert not phase_two_success(CFG, keypoints(path), held)


def _episode(path, held) -> dict:
    """An episode's arrays for `success`: lifted off the table first, then `path` in S."""
    kp = np.concatenate([on_table(0.08), keypoints(path)])
    held = np.r_[np.ones(3), held]
    return {"keypoints_true": kp, "gripper": np.c_[1.0 - held, held],
            "object_contact_forces": np.zeros((len(kp), 6))}


def test_the_record_tells_a_plug_let_go_on_the_mouth_from_one_pushed_home():
    on_mouth = [at(0.0003, -0.0004, 0.002)] * 3  # 0.5 mm off the axis, 2 mm into the mouth
    pushed = success(CFG, _episode(on_mouth + [at(0.0003, -0.0004)] * 2, np.ones(5)), None)
    assert pushed["phase_I"] == pushed["phase_II"] == 1.0 and pushed["dropped_in"] == 0.0
    dropped = success(CFG, _episode(on_mouth + [at(0.0003, -0.0004)] * 2, [1, 1, 1, 0, 0]), None)
    assert dropped["phase_I"] == 1.0 and dropped["phase_II"] == 0.0 and dropped["dropped_in"] == 1.0
    assert dropped["insertion_depth"] == pytest.approx(L / CFG.socket_depth)
    assert dropped["tip_offset_mm"] == pytest.approx(0.5)
    on_face = success(CFG, _episode([at(0.009, -0.003, 0.0)] * 5, np.ones(5)), None)
    assert on_face["phase_II"] == on_face["dropped_in"] == 0.0
    assert on_face["tip_offset_mm"] == pytest.approx(np.hypot(9.0, 3.0))
    assert on_face["insertion_depth"] == pytest.approx(0.0, abs=1e-12)


def test_layouts_stay_in_their_documented_ranges():
    for seed in range(20):
        layout = make_task_layout("plug_charger", CFG, seed)
        X_WS = layout.object("socket").X_WO
        rpy = RollPitchYaw(X_WS.rotation())
        tilt = np.deg2rad(CFG.socket_tilt_deg) + 1e-9
        assert abs(rpy.roll_angle()) <= tilt and abs(rpy.pitch_angle()) <= tilt
        assert abs(rpy.yaw_angle()) <= np.deg2rad(CFG.socket_yaw_deg) + 1e-9
        assert np.all(np.abs(X_WS.translation() - CFG.socket_center)
                      <= np.array(CFG.socket_center_jitter) + 1e-12)
        p_charger = layout.object("charger").X_WO.translation()
        assert p_charger[2] == 0.0  # standing on its plug on the table
        assert np.all(np.abs(p_charger[:2] - CFG.charger_xy) <= np.array(CFG.charger_xy_jitter))
        info = layout.info
        assert CFG.speed_range[0] <= info["speed"] <= CFG.speed_range[1]
        lo, hi = 1e3 * np.asarray(CFG.push_depth_range)
        assert lo <= info["push_depth_mm"] <= hi
    a, b = make_task_layout("plug_charger", CFG, 3), make_task_layout("plug_charger", CFG, 3)
    assert a.info == b.info  # same seed, same layout


@pytest.mark.parametrize("override, names", [
    ("{plug_charger: {clearance: 0.0}}", "clearance"),
    ("{plug_charger: {socket_depth: 0.02}}", "socket_depth"),
    ("{plug_charger: {aim_error: 0.002}}", "aim_error"),
    ("{plug_charger: {durations: {insert: -1.0}}}", "durations"),
    ("{plug_charger: {push_depth_range: [0.005, 0.002]}}", "push_depth_range"),
])
def test_bad_values_are_named(override, names):
    with pytest.raises(ValueError, match=names):
        load_scenario("plug_charger_demo", override=override)


@pytest.fixture(scope="module")
def demo():
    return run_demonstration(load_scenario("plug_charger_demo"), progress=False)


def test_the_demonstration_plugs_the_charger_in(demo):
    assert demo.success["phase_I"] == demo.success["phase_II"] == 1.0
    assert demo.success["insertion_depth"] >= CFG.insertion_success
    assert demo.times[-1] <= 8.0  # short
    # Contact transients stay moderate: the compliant plug does not bounce or explode.
    force = np.linalg.norm(demo.arrays["object_contact_forces"], axis=1)
    assert 2.0 < force.max() < 200.0
    first_contact = np.argmax(demo.phase == PHASE_II)
    assert demo.phase.max() == RETREAT and np.any(demo.phase == PHASE_II)
    assert np.all(demo.phase[:first_contact] == PHASE_I)
    assert demo.segment[first_contact] == "insert"
    # Released at the end: the charger stays in the socket without the hand.
    assert demo.arrays["gripper"][-1, 1] == 0.0 and demo.arrays["gripper"][-1, 0] == 1.0


def test_demonstration_arrays_and_labels_have_the_documented_shapes(demo):
    n = len(demo.times)
    for name, shape in EPISODE_FIELDS.items():
        if shape is not None:
            assert demo.arrays[name].shape == (n,) + shape, name
    assert demo.arrays["keypoints"].shape == demo.arrays["keypoints_true"].shape == (n, 15)
    assert demo.arrays["object_contact_forces"].shape == (n, 3)
    A = demo.arrays
    np.testing.assert_allclose(A["F_intent"],
                               np.einsum("naij,naj->nai", A["K_virtual"], A["delta_x"]), atol=1e-12)
    # The push beyond seated is the force intent: the master is below the slave along −z_S.
    phase2 = demo.phase == PHASE_II
    into = -(A["delta_x"][phase2, 1] @ demo.contact_axis)
    assert into.max() > 1.5e-3
