"""benchmarks/plug_alignment_oracle.py: its target (the manual row's, moved across the push by
the true tip-to-mouth offset, the hold released once aligned) and its wiring into Plug
Charger's manual diagram."""

import numpy as np
import pytest
import torch
from benchmark_scripts import load_benchmark
from unireflex_drake.diagram import MakeUniReflexDiagram, make_reflex_network
from unireflex_drake.networks import MlpChunkBackbone
from unireflex_drake.scenario import load_scenario

oracle = load_benchmark("plug_alignment_oracle")
PUSH = np.array([0.0, 0.0, -1.0])


def _pose(position):
    return np.r_[position, 1, 0, 0, 0, 1, 0]


@pytest.mark.parametrize("across, held", [((0.006, -0.003, 0.0), True), ((0.0003, 0.0, 0.0), False)])
def test_the_target_moves_the_tip_onto_the_axis_and_lets_the_press_go_once_aligned(across, held):
    hand = np.array([0.55, 0.0, 0.20])
    depth = 0.012  # the chunk's target past the hand along the push
    target = _pose(hand + depth * PUSH + [0.001, 0.002, 0.0])
    mouth = np.array([0.56, 0.01, 0.15])
    tip = mouth - np.asarray(across) + [0.0, 0.0, 0.004]  # 4 mm above the mouth
    keypoints = np.zeros((5, 3))
    keypoints[oracle.TIP], keypoints[oracle.MOUTH] = tip, mouth
    system = oracle.SocketAlignedTarget(PUSH)
    context = system.CreateDefaultContext()
    system.GetInputPort("target").FixValue(context, target)
    system.GetInputPort("tcp_pose").FixValue(context, _pose(hand))
    system.GetInputPort("keypoints_true").FixValue(context, keypoints.ravel())
    out = system.GetOutputPort("target").Eval(context)
    expected = target[:3] + across - (depth * PUSH if held else 0.0)  # the along-push offset is not added
    np.testing.assert_allclose(out[:3], expected, atol=1e-12)
    np.testing.assert_array_equal(out[3:], target[3:])


def test_install_wires_the_true_keypoints_into_plug_chargers_manual_row(monkeypatch):
    from unireflex_drake import diagram

    for name in ("AxisHeldTarget", "_add_reflex"):  # restored after the test
        monkeypatch.setattr(diagram, name, getattr(diagram, name))
    oracle.install()
    oracle.install()  # idempotent: one connection, not two
    case = load_scenario("plug_charger_demo", override="{controllers: {ablation: manual, reflex: {hidden_dim: 32}}}")
    torch.manual_seed(0)
    from unireflex_drake.station.bimanual_station import MakeBimanualStation

    backbone = MlpChunkBackbone(obs_dim=MakeBimanualStation(case).observation_size, latent_dim=16, widths=(32,))
    built = MakeUniReflexDiagram(case, backbone, make_reflex_network(case, backbone))
    context = built.CreateDefaultContext()
    held = built.GetSubsystemByName("right_axis_held_target")
    station = built.GetSubsystemByName("station")
    assert isinstance(held, oracle.SocketAlignedTarget)
    np.testing.assert_array_equal(
        held.GetInputPort("keypoints_true").Eval(held.GetMyContextFromRoot(context)),
        station.GetOutputPort("keypoints_true").Eval(station.GetMyContextFromRoot(context)))
