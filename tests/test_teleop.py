"""Simulated bilateral teleoperation of Wipe (Incline): the demonstration and its labels."""

import numpy as np
import pytest

from unireflex_drake.scenario import load_scenario
from unireflex_drake.teleop import run_demonstration
from unireflex_drake.teleop.demonstration import EPISODE_FIELDS, PHASE_I, PHASE_II, RIGHT
from unireflex_drake.teleop.labels import intent_labels, virtual_stiffness

FREE_SEGMENTS = ("settle", "reach", "grasp", "lift", "transfer")


@pytest.fixture(scope="module")
def demo():
    return run_demonstration(load_scenario("wipe_incline_demo"), progress=False)


def test_phases_and_contact(demo):
    s = demo.summary()
    assert s["phase_I_s"] > 3.0 and s["phase_II_s"] > 3.0
    assert s["contact_fraction_phase_II"] >= 0.95
    assert 3.0 < s["mean_phase_II_normal_force_N"] < 30.0
    first_contact = np.argmax(demo.phase == PHASE_II)
    assert np.all(demo.phase[:first_contact] == PHASE_I)
    assert demo.segment[first_contact] in ("approach", "pass")
    assert demo.success["phase_I"] == demo.success["phase_II"] == 1.0


def test_episode_arrays_have_the_documented_shapes(demo):
    n = len(demo.times)
    for name, shape in EPISODE_FIELDS.items():
        if shape is not None:
            assert demo.arrays[name].shape == (n,) + shape, name
    assert demo.arrays["keypoints"].shape == (n, 15)
    np.testing.assert_allclose(np.diff(demo.times), 0.01, atol=1e-9)  # the fast rate


def test_delta_x_grows_in_contact(demo):
    normal_dx = -(demo.arrays["delta_x"][:, RIGHT] @ demo.contact_axis)  # master into the board
    in_contact = normal_dx[demo.phase == PHASE_II].mean()
    free = max(abs(normal_dx[demo.segment == seg].mean()) for seg in FREE_SEGMENTS)
    assert in_contact > 1e-3  # > 1 mm
    assert in_contact > 3.0 * free


def test_intent_tracks_the_measured_normal_force(demo):
    phase2 = demo.phase == PHASE_II
    r = np.corrcoef(demo.contact_normal_force()[phase2], demo.intent_normal_force()[phase2])[0, 1]
    assert r >= 0.9


def test_label_equations_hold_on_the_log(demo):
    L = demo.arrays
    np.testing.assert_allclose(L["F_intent"], np.einsum("naij,naj->nai", L["K_virtual"], L["delta_x"]),
                               atol=1e-12)
    np.testing.assert_allclose(L["delta_x"], L["x_master"][..., :3] - L["x_slave"][..., :3], atol=1e-15)
    moving = np.linalg.norm(L["delta_x"], axis=-1) > 0
    np.testing.assert_allclose(np.linalg.norm(L["n"][moving], axis=-1), 1.0, atol=1e-12)
    eps = load_scenario("wipe_incline_demo").teleop.label_epsilon
    diag = np.diagonal(L["K_label"], axis1=-2, axis2=-1)
    np.testing.assert_allclose(diag, np.abs(L["n"]) + eps, atol=1e-15)
    assert np.all(diag >= eps) and np.allclose(L["K_label"] - np.eye(3) * diag[..., None], 0.0)
    # K_virtual is the symmetric positive-definite Cartesian stiffness of the joint servo.
    w = np.linalg.eigvalsh(L["K_virtual"])
    assert np.all(w > 0)


def test_labels_on_synthetic_data():
    J = np.array([[1.0, 0, 0, 0.5, 0, 0, 0], [0, 2.0, 0, 0, 0, 0, 0], [0, 0, 1.0, 0, 0, 0, 1.0]])
    Kp = np.array([100.0, 200, 300, 400, 500, 600, 700])
    K = virtual_stiffness(J, Kp)
    np.testing.assert_allclose(np.linalg.inv(K), J @ np.diag(1 / Kp) @ J.T)
    dx = np.array([[0.0, 0.0, -0.003], [0.001, -0.002, 0.002], [0.0, 0.0, 0.0]])
    out = intent_labels(dx, np.zeros_like(dx), np.repeat(K[None], 3, 0), mode="outer", epsilon=0.1)
    n = dx[1] / np.linalg.norm(dx[1])
    np.testing.assert_allclose(out["K_label"][1], np.outer(n, n) + 0.1 * np.eye(3))
    np.testing.assert_allclose(out["n"][2], 0.0)  # no mismatch: no direction
    np.testing.assert_allclose(out["F_intent"][0], K @ dx[0])
    with pytest.raises(ValueError, match="label mode"):
        intent_labels(dx, dx, np.repeat(K[None], 3, 0), mode="cube")
