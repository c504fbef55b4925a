"""benchmarks/contact_trace.py: each task's progress column reads its geometry right — the box's
tilt from its keypoints, the plug tip in the socket's frame, Peel Note's detached share, a
wipe's force against its band."""

import numpy as np
import pytest
from pydrake.math import RotationMatrix

from benchmark_scripts import load_benchmark
from unireflex_drake.tasks.flip_chip_box import FlipChipBoxConfig, box_points
from unireflex_drake.tasks.plug_charger import PlugChargerConfig


@pytest.fixture(scope="module")
def trace():
    return load_benchmark("contact_trace")


def test_flip_progress_is_the_box_tilt(trace):
    cfg = FlipChipBoxConfig()
    centre = np.array([0.5, 0.0, 0.02])
    frames = []
    for angle in (0.0, 30.0):  # the box turned about +y: its long axis (x_B) rises by the angle
        R = RotationMatrix.MakeYRotation(-np.deg2rad(angle)).matrix()
        frames.append(np.r_[(box_points(cfg) @ R.T + centre).ravel(), np.zeros(9)])
    run = {"arrays": {"keypoints_true": np.array(frames)}}
    rows = trace.progress("flip_chip_box", cfg, run, np.array([0, 1]))
    assert rows[0].startswith("tilt=  0.0°") and rows[1].startswith("tilt= 30.0°")


def test_plug_progress_is_the_tip_in_the_socket_frame(trace):
    # socket frame: origin (0.5, 0, 0.2), x_S = world y, y_S = −world x (a quarter turn about z)
    origin = np.array([0.5, 0.0, 0.2])
    tip = origin + np.array([-0.002, 0.001, -0.003])  # x_S = 1 mm, y_S = 2 mm, 3 mm below the mouth
    kp = np.r_[tip, tip + [0, 0, 0.02], origin, origin + [0, 0.01, 0], origin + [-0.01, 0, 0]]
    run = {"arrays": {"keypoints_true": kp[None]}}
    row, = trace.progress("plug_charger", PlugChargerConfig(), run, np.array([0]))
    assert row == "tip=(   1.0,    2.0,   -3.0) mm"


def test_peel_and_wipe_progress(trace):
    run = {"arrays": {"keypoints_true": np.zeros((2, 6)), "task_state": np.array([[0.25, 0, 0], [1.0, 0, 0]])}}
    assert trace.progress("peel_note", None, run, np.array([0, 1])) == ["detached=0.25", "detached=1.00"]
    run = {"arrays": {"keypoints_true": np.zeros((2, 6))}, "band": (5.0, 20.0),
           "contact": (np.array([4.0, 6.0]), None, 10.0)}
    rows = trace.progress("wipe_incline", None, run, np.array([0, 1]))
    assert rows == ["in band [5.0, 20.0] N: 0", "in band [5.0, 20.0] N: 1"]
