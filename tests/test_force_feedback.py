"""The operator's force feedback (teleop/force_feedback.py): the integral law on its own, then a
disturbed Wipe (Curve) demonstration with and without it, scored against the task's target force."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from unireflex_drake.models.arm_plant import make_arm_control_plant
from unireflex_drake.scenario import load_scenario
from unireflex_drake.station.bimanual_station import arm_base_pose
from unireflex_drake.teleop import run_demonstration
from unireflex_drake.teleop.demonstration import PHASE_II
from unireflex_drake.teleop.force_feedback import ForceFeedbackConfig, ForceFeedbackMaster

Q_MASTER = np.array([0.0, 0.3, 0.0, -1.8, 0.0, 2.1, 0.8])
AXIS = np.array([0.0, 0.0, 1.0])


def _run_master(force_n: float, windows, t_end: float, cfg: ForceFeedbackConfig, goal=10.0):
    """The system alone: a still master, a constant wrist force `force_n` along AXIS."""
    scenario = load_scenario("wipe_curve_demo")
    plant, tcp = make_arm_control_plant(arm_base_pose(scenario.station, "right"))
    builder = DiagramBuilder()
    master = builder.AddSystem(ConstantVectorSource(np.concatenate([Q_MASTER, np.zeros(7)])))
    wrench = builder.AddSystem(ConstantVectorSource(np.concatenate([np.zeros(3), force_n * AXIS])))
    system = builder.AddSystem(ForceFeedbackMaster(cfg, plant, tcp, AXIS, goal, np.zeros(3), windows, 1.0))
    builder.Connect(master.get_output_port(), system.get_input_port(0))
    builder.Connect(wrench.get_output_port(), system.get_input_port(1))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(t_end)
    context = system.GetMyContextFromRoot(simulator.get_context())
    q = system.GetOutputPort("desired_state").Eval(context)[:7]
    p = []
    for qi in (Q_MASTER, q):
        pc = plant.CreateDefaultContext()
        plant.SetPositions(pc, qi)
        p.append(tcp.CalcPoseInWorld(pc).translation())
    return system.depth(context), p[1] - p[0]


def test_depth_integrates_the_force_error_and_moves_the_tcp_into_the_contact():
    cfg = ForceFeedbackConfig(gain=0.01, max_depth=0.05, period=0.005)
    # 4 N against a 10 N goal for 0.5 s: δ = 0.5 s · 0.01 m/(N s) · 6 N = 30 mm (±1 update)
    depth, moved = _run_master(4.0, [(0.0, 10.0)], 0.5, cfg)
    assert depth == pytest.approx(0.03, abs=0.01 * 6 * 0.005 + 1e-9)
    np.testing.assert_allclose(moved, -AXIS * depth, atol=1.5e-3)  # into the contact, first order
    # too hard: it eases off (negative depth), bounded by max_depth
    depth, moved = _run_master(30.0, [(0.0, 10.0)], 1.0, cfg)
    assert depth == pytest.approx(-0.05)
    assert moved @ AXIS > 0.04


def test_no_correction_outside_the_contact_windows_or_before_contact():
    cfg = ForceFeedbackConfig(gain=0.01, release_time=0.1)
    # in the window but the force never reached the 1 N contact threshold: nothing to follow
    assert _run_master(0.5, [(0.0, 10.0)], 0.5, cfg)[0] == 0.0
    # engaged until 0.3 s (δ = 18 mm), then out of the window: δ relaxes by (1 − T/release)
    # per update, 140 updates in the last 0.7 s (±1 either side)
    depth, moved = _run_master(4.0, [(0.0, 0.3)], 1.0, cfg)
    assert depth == pytest.approx(0.3 * 0.01 * 6 * 0.95 ** 140, rel=0.15)
    assert np.linalg.norm(moved) < 1e-4


def test_config_refuses_bad_values():
    with pytest.raises(ValueError, match="force_feedback"):
        ForceFeedbackConfig(gain=-0.01)
    with pytest.raises(ValueError, match="force_feedback"):
        ForceFeedbackConfig(max_depth=0.0)


@pytest.fixture(scope="module")
def disturbed_demos():
    """Wipe (Curve) seed 5 with the board pressed down during the wipe, open loop and with the
    operator's force feedback."""
    out = {}
    for gain in (0.0, 0.015):
        scenario = load_scenario("wipe_curve_demo", override=(
            f"{{teleop: {{force_feedback: {{gain: {gain}}}}}, wipe_curve: {{disturbance: {{enabled: true}}}}}}"))
        out[gain] = run_demonstration(dataclasses.replace(scenario, seed=5).validate(), progress=False)
    return out, scenario.wipe_curve.target_force


def test_feedback_holds_the_task_target_force_through_the_push(disturbed_demos):
    demos, target = disturbed_demos
    err = {}
    for gain, demo in demos.items():
        force, phase2 = demo.contact_normal_force(), demo.phase == PHASE_II
        err[gain] = np.abs(force[phase2] - target).mean() / target
        assert demo.success["phase_II"] == 1.0
    # measured: 0.47 open loop (the pushed board leaves the pad for ≈ 1 s), 0.084 with feedback
    assert err[0.0] > 0.3 and err[0.015] < 0.12
    assert demos[0.0].operator_depth is None


def test_the_labels_see_the_corrected_master(disturbed_demos):
    demos, _ = disturbed_demos
    demo = demos[0.015]
    depth = demo.operator_depth
    assert depth.shape == demo.times.shape and np.abs(depth).max() > 0.01  # it followed the board
    # the same script, so the masters differ by the correction alone: −axis·δ, to first order
    moved = demo.arrays["x_master"][:, 1, :3] - demos[0.0].arrays["x_master"][:, 1, :3]
    np.testing.assert_allclose(moved @ demo.contact_axis, -depth, atol=2e-3)
