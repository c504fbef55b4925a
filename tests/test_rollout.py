"""Closed-loop rollouts: the policy's gripper command closes and opens the grasp constraints."""

import torch

from unireflex_drake.diagram import MakeUniReflexDiagram, holding_networks
from unireflex_drake.pose import pose_from_transform
from unireflex_drake.rollout import run_rollout
from unireflex_drake.scenario import load_scenario
from unireflex_drake.station.bimanual_station import MakeBimanualStation

SMALL_REFLEX = "{controllers: {reflex: {hidden_dim: 32}}}"


def holding_policy(scenario, right_target, right_gripper: float):
    """Untrained networks whose output statistics command fixed targets (σ = 1e-5): the same
    pose from the chunk and from the reflex, no reference force."""
    torch.manual_seed(0)
    layout = MakeBimanualStation(scenario).layout
    targets = {"left": pose_from_transform(layout.initial_tcp_poses["left"]),
               "right": pose_from_transform(right_target)}
    backbone, reflex = holding_networks(scenario, targets, {"left": 1.0, "right": right_gripper}, 33,
                                        latent_dim=16, widths=(32,))
    return MakeUniReflexDiagram(scenario, backbone, reflex)


def test_gripper_command_grasps_the_wiper_only_once_the_hand_is_there():
    scenario = load_scenario("wipe_incline_demo", override=SMALL_REFLEX)
    layout = MakeBimanualStation(scenario).layout
    X_grasp = layout.object("wiper").X_WO @ layout.grasp("right", "wiper").X_TcpObject.inverse()
    diagram = holding_policy(scenario, X_grasp, right_gripper=1.0)
    simulator, events = run_rollout(diagram, duration=2.5)
    station = diagram.GetSubsystemByName("station")
    context = simulator.get_context()
    assert station.is_grasped(context, "right", "wiper")
    [event] = [e for e in events if "right grasps wiper" in e]
    assert float(event.split()[0][2:]) > 0.3  # not at once: the hand had 15 cm to go


def test_gripper_release_opens_a_held_grasp():
    scenario = load_scenario("wipe_incline_benchmark", override=SMALL_REFLEX)
    layout = MakeBimanualStation(scenario).layout
    diagram = holding_policy(scenario, layout.initial_tcp_poses["right"], right_gripper=0.0)
    simulator, events = run_rollout(diagram, duration=0.05)
    assert not diagram.GetSubsystemByName("station").is_grasped(simulator.get_context(), "right", "wiper")
    assert events == ["t=0.000 right releases wiper"]
