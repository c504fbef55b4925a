"""Flip Chip Box: the tilt measure, the success tests on hand-made states, one demonstration."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from unireflex_drake.scenario import Scenario, load_scenario, make_task_layout
from unireflex_drake.tasks import flip_chip_box as fcb
from unireflex_drake.teleop import run_demonstration
from unireflex_drake.teleop.demonstration import PHASE_II

CFG = fcb.FlipChipBoxConfig()
LENGTH, _, HEIGHT = CFG.box_size
X_WS = RigidTransform(RotationMatrix.MakeZRotation(0.2), [0.56, -0.05, 0.0])


def box_pose(theta: float, x_front: float = 0.0) -> RigidTransform:
    """The box turned by θ about the foot's edge (its front face at x_front when flat), S frame."""
    X_edge_B = RigidTransform([-LENGTH / 2, 0.0, HEIGHT / 2])
    return RigidTransform(RotationMatrix.MakeYRotation(theta), [x_front, 0.0, 0.0]) @ X_edge_B


def episode(thetas, forces, x_front=None, dt=0.01):
    """Keypoints of the box at angles `thetas` (and the stop), contact forces on the box."""
    x_front = np.zeros(len(thetas)) if x_front is None else x_front
    kp = []
    for theta, x in zip(thetas, x_front):
        X_WB = X_WS @ box_pose(theta, x)
        kp.append(np.concatenate([*(X_WB @ p for p in fcb.box_points(CFG)),
                                  *(X_WS @ p for p in fcb.stop_points(CFG))]))
    n = len(thetas)
    return {"time": np.arange(n) * dt, "keypoints_true": np.array(kp),
            "object_contact_forces": np.outer(forces, -X_WS.rotation().matrix()[:, 0]),
            "gripper": np.zeros((n, 2))}


def test_tilt_is_the_long_axis_angle_above_the_table():
    thetas = np.deg2rad([0.0, 30.0, 60.0, 90.0, 95.0])
    tilt = fcb.box_tilt_deg(CFG, episode(thetas, np.zeros(5))["keypoints_true"])
    np.testing.assert_allclose(tilt, [0.0, 30.0, 60.0, 90.0, 85.0], atol=1e-9)


def pushed_then_flipped(final_deg=90.0, n=300):
    thetas = np.deg2rad(np.concatenate([np.zeros(100), np.linspace(0, final_deg, 100),
                                        np.full(n - 200, final_deg)]))
    forces = np.concatenate([np.full(200, 8.0), np.full(n - 200, 2.0)])
    return episode(thetas, forces)


def test_a_box_pushed_to_the_stop_and_flipped_upright_succeeds():
    result = fcb.success(CFG, pushed_then_flipped(), None)
    assert result["phase_I"] == 1.0 and result["phase_II"] == 1.0
    assert result["final_tilt_deg"] == pytest.approx(90.0)
    assert result["final_speed_m_s"] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("case", ["never reaches the stop", "only half way up", "still moving",
                                  "fell back flat"])
def test_clear_failures(case):
    arrays = pushed_then_flipped(final_deg=45.0 if case == "only half way up" else 90.0)
    if case == "never reaches the stop":
        arrays["object_contact_forces"][:] = 0.0
    elif case == "still moving":  # sliding 5 cm/s over the last samples
        n = len(arrays["time"])
        arrays = episode(np.deg2rad(np.r_[np.zeros(100), np.linspace(0, 90, 100), np.full(n - 200, 90)]),
                         np.full(n, 8.0), x_front=np.r_[np.zeros(n - 40), -0.0005 * np.arange(40)])
    elif case == "fell back flat":
        arrays = episode(np.deg2rad(np.r_[np.zeros(100), np.linspace(0, 85, 100), np.zeros(100)]),
                         np.full(300, 8.0))
    result = fcb.success(CFG, arrays, None)
    assert result["phase_II"] == 0.0
    assert result["phase_I"] == (0.0 if case == "never reaches the stop" else 1.0)


def test_layout_is_sampled_in_range_and_the_config_is_validated():
    for seed in range(10):
        layout = make_task_layout(Scenario(seed=seed, task="flip_chip_box"))
        X_SB = layout.object(fcb.STOP).X_WO.inverse() @ layout.object(fcb.BOX).X_WO
        front = X_SB.translation()[0] + LENGTH / 2
        assert -CFG.start_distance[1] - 1e-9 <= front <= -CFG.start_distance[0] + 1e-9
        assert CFG.speed_range[0] <= layout.info["speed"] <= CFG.speed_range[1]
    with pytest.raises(ValueError, match="wall_gap"):
        fcb.FlipChipBoxConfig(wall_gap=0.03)
    with pytest.raises(ValueError, match="pivot_angle_deg"):
        fcb.FlipChipBoxConfig(pivot_angle_deg=60.0)


@pytest.fixture(scope="module")
def demo():
    return run_demonstration(load_scenario("flip_chip_box_demo"), progress=False)


def test_the_demonstration_flips_the_box(demo):
    assert demo.success["phase_I"] == 1.0 and demo.success["phase_II"] == 1.0
    tilt = fcb.box_tilt_deg(load_scenario("flip_chip_box_demo").flip_chip_box,
                            demo.arrays["keypoints_true"])
    phase2 = demo.phase == PHASE_II
    assert tilt[~phase2 & (demo.times < demo.times[phase2][0])].max() < CFG.flat_tilt_deg
    assert tilt[phase2].max() > 80.0  # the pivot happens in Phase II
    # The fingertip pushes the box: the box–stop force is what the right wrist feels along x_S.
    force = np.linalg.norm(demo.arrays["object_contact_forces"], axis=1)
    assert force[phase2].mean() > 2.0


@pytest.mark.parametrize("seed", [1, 9])  # the fastest operators of the first ten (speed ≈ 1.2)
def test_the_scripted_tool_turn_stays_within_the_pandas_limits(seed):
    """The master's tool turns slower than the Panda may (2.5 rad/s, with margin for the slave's
    lag) and its wrist never reaches a joint limit: with the tool rolled exactly π, joint 7 ran
    into its +2.90 rad stop at the end of the reach and the slave jerked at up to 5.5 rad/s."""
    from unireflex_drake.models.arm_plant import make_arm_control_plant
    from unireflex_drake.models.panda import POSITION_LOWER, POSITION_UPPER
    from unireflex_drake.station.bimanual_station import MakeBimanualStation, arm_base_pose
    from unireflex_drake.teleop.master import sample_master

    scenario = load_scenario("flip_chip_box_demo", override=f"{{seed: {seed}}}")
    station = MakeBimanualStation(scenario)
    script = fcb.teleop_script(station.layout, scenario.flip_chip_box, scenario.teleop)
    plant, tcp = make_arm_control_plant(arm_base_pose(scenario.station, "right"))
    master = sample_master(*script.masters["right"], plant, tcp, station.initial_positions["right"],
                           scenario.teleop.sample_period)
    R = master.X_WT[:, :3, :3]
    turn = np.array([RotationMatrix(a.T @ b).ToAngleAxis().angle() for a, b in zip(R[:-1], R[1:])])
    assert (turn / np.diff(master.times)).max() < 2.0  # rad/s
    margin = np.minimum(master.q - POSITION_LOWER, POSITION_UPPER - master.q)
    assert margin.min() > 0.1  # rad, every joint at every sample
    # ... and the (rolled) fingertip block never dips into the table (top face at z = 0)
    from unireflex_drake.models.hand import FINGERTIP_BOX
    corners = np.array([[sx, sy, sz, 1.0] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners[:, :3] *= np.asarray(FINGERTIP_BOX) / 2  # homogeneous, in the TCP frame
    assert (master.X_WT @ corners.T)[:, 2].min() > 0.0
