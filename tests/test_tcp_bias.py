"""The pre-contact TCP bias: the offset it draws, the system, and its place in the diagram."""

import numpy as np
import pytest
import torch

from unireflex_drake.diagram import MakeUniReflexDiagram, make_reflex_network
from unireflex_drake.networks import MlpChunkBackbone
from unireflex_drake.scenario import load_scenario
from unireflex_drake.systems.tcp_bias import TcpBias, TcpBiasConfig

POSE = np.array([0.4, -0.1, 0.2, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0])


def test_offsets_are_seeded_in_range_and_along_a_given_direction():
    cfg = TcpBiasConfig(enabled=True)
    lengths = [np.linalg.norm(cfg.sample(seed)) for seed in range(50)]
    assert 0.01 <= min(lengths) and max(lengths) <= 0.02
    np.testing.assert_array_equal(cfg.sample(7), cfg.sample(7))
    assert not np.allclose(cfg.sample(7), cfg.sample(8))
    along = TcpBiasConfig(direction=[0.0, 0.0, -2.0], magnitude=[0.015, 0.015]).sample(3)
    np.testing.assert_allclose(along, [0.0, 0.0, -0.015])


@pytest.mark.parametrize("only_when_closed, gripper, shifted", [
    (True, 0.0, False), (True, 1.0, True), (False, 0.0, True)])
def test_the_offset_moves_the_position_only(only_when_closed, gripper, shifted):
    offset = np.array([0.01, -0.005, 0.012])
    bias = TcpBias(offset, only_when_closed)
    context = bias.CreateDefaultContext()
    bias.GetInputPort("pose_target").FixValue(context, POSE)
    bias.GetInputPort("gripper_target").FixValue(context, [gripper])
    out = bias.GetOutputPort("biased_pose_target").Eval(context)
    np.testing.assert_array_equal(out[3:], POSE[3:])
    np.testing.assert_allclose(out[:3], POSE[:3] + (offset if shifted else 0.0), atol=1e-15)


def test_bad_configs_are_refused():
    for kwargs, match in [({"arm": "middle"}, "arm"), ({"magnitude": [0.02, 0.01]}, "magnitude"),
                          ({"direction": [0.0, 0.0, 0.0]}, "direction"), ({"start": "never"}, "start")]:
        with pytest.raises(ValueError, match=match):
            TcpBiasConfig(**kwargs)
    with pytest.raises(ValueError, match="3 finite"):
        TcpBias([0.0, np.nan, 0.0], True)


def test_the_diagram_feeds_the_biased_target_to_that_arm_only():
    scenario = load_scenario("wipe_incline_demo", override=(
        "{seed: 4, tcp_bias: {enabled: true, arm: right, start: always}, "
        "controllers: {reflex: {hidden_dim: 16}}}"))
    torch.manual_seed(0)
    backbone = MlpChunkBackbone(obs_dim=35, latent_dim=8, widths=(16,))
    diagram = MakeUniReflexDiagram(scenario, backbone, make_reflex_network(scenario, backbone))
    context = diagram.CreateDefaultContext()
    diagram.GetSubsystemByName("station").initialize_grasps(context)
    diagram.ExecuteInitializationEvents(context)
    policy = diagram.GetSubsystemByName("chunk_policy")
    policy_context = policy.GetMyContextFromRoot(context)
    for arm, offset in [("right", scenario.tcp_bias.sample(4)), ("left", np.zeros(3))]:
        vic = diagram.GetSubsystemByName(f"{arm}_vic")
        fed = vic.GetInputPort("pose_target").Eval(vic.GetMyContextFromRoot(context))
        target = policy.GetOutputPort(f"{arm}.pose_target").Eval(policy_context)
        np.testing.assert_allclose(fed[:3] - target[:3], offset, atol=1e-12)
    assert np.linalg.norm(scenario.tcp_bias.sample(4)) >= 0.01
