"""Closed-loop rollouts: the policy's gripper command closes and opens the grasp constraints."""

import numpy as np
import pytest
import torch
from pydrake.math import RigidTransform

from unireflex_drake.diagram import MakeUniReflexDiagram, holding_networks
from unireflex_drake.models.hand import TCP_OFFSET
from unireflex_drake.pose import pose_from_transform
from unireflex_drake.rollout import record_rollout, run_rollout
from unireflex_drake.scenario import load_scenario
from unireflex_drake.station.bimanual_station import MakeBimanualStation
from unireflex_drake.systems.safety_limits import decode_status

SMALL_REFLEX = "{controllers: {reflex: {hidden_dim: 32}}}"


def holding_policy(scenario, right_target, right_gripper: float):
    """Untrained networks whose output statistics command fixed targets (σ = 1e-5): the same
    pose from the chunk and from the reflex, no reference force."""
    torch.manual_seed(0)
    station = MakeBimanualStation(scenario)
    targets = {"left": pose_from_transform(station.layout.initial_tcp_poses["left"]),
               "right": pose_from_transform(right_target)}
    backbone, reflex = holding_networks(scenario, targets, {"left": 1.0, "right": right_gripper},
                                        station.observation_size, latent_dim=16, widths=(32,))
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


def _grasp_off_the_pose(task: str, arm: str, name: str, offset_in_object):
    """A holding policy whose hand stops `offset_in_object` [m] (object frame) off the grasp
    pose of `name` and closes; (events, arrays, X_WO at the start, X_WO at the end, the
    object's pose in the TCP frame at the end, the station, its layout)."""
    scenario = load_scenario(f"{task}_demo", override=SMALL_REFLEX)
    layout = MakeBimanualStation(scenario).layout
    X_WO = layout.object(name).X_WO
    X_grasp = X_WO @ layout.grasp(arm, name).X_TcpObject.inverse()
    offset = X_WO.rotation() @ np.asarray(offset_in_object)
    diagram = holding_policy(scenario, RigidTransform(X_grasp.rotation(),
                                                      X_grasp.translation() + offset), 1.0)
    extra = ("task_state",) if diagram.HasOutputPort("task_state") else ()
    simulator, events, arrays = record_rollout(diagram, 2.5, ports=(f"{arm}.safety_status",) + extra)
    station, context = diagram.GetSubsystemByName("station"), simulator.get_context()
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    X_WO_now = plant.EvalBodyPoseInWorld(plant_context, station.object_bodies[name])
    X_WTcp = plant.EvalBodyPoseInWorld(plant_context, station.hand_bodies[arm]) @ RigidTransform(
        [0.0, 0.0, TCP_OFFSET])
    return events, arrays, X_WO, X_WO_now, X_WTcp.inverse() @ X_WO_now, station, layout


def test_a_grasp_closed_off_the_grasp_pose_holds_the_object_where_it_is():
    """The hand stops 1 cm off the wiper's grasp pose (inside the tolerance; the offset a
    π0-style policy's rollout grasped with) and closes: the wiper is held where it lay — not
    moved onto the grasp pose — and the arm's safe stop stays quiet. (A weld closed there pulled
    the wiper the centimetre within a step and tripped torque_rate, 1.0e5 N·m/s > 1e3.)"""
    offset = np.array([-0.009, -0.002, -0.0035])
    events, arrays, X_WO, X_WO_now, X_TcpO, station, layout = _grasp_off_the_pose(
        "wipe_incline", "right", "wiper", offset)
    assert any("right grasps wiper" in e for e in events)
    assert decode_status(arrays["right.safety_status"][-1]) is None, events
    np.testing.assert_allclose(X_WO_now.translation(), X_WO.translation(), atol=1e-3)  # not moved
    nominal = layout.grasp("right", "wiper").X_TcpObject
    # held at its offset pose in the hand (the hand is 1 cm off its nominal grasp pose)
    assert np.linalg.norm(X_TcpO.translation() - nominal.translation()) > 5e-3


def test_a_grasp_closed_on_the_glued_note_leaves_every_bond_intact():
    """Closing on the glued note 6 mm off its tab's grasp pose: nothing pulls the note, so no
    bond breaks and the note is not torn (a grasp that seated the note in the hand moved it onto
    the grasp pose within a step: 23–59 N on the bonds against a 20 N tear force)."""
    events, arrays, X_WO, X_WO_now, _, _, _ = _grasp_off_the_pose(
        "peel_note", "right", "note", [0.004, -0.003, 0.003])
    [closed] = [float(e.split()[0][2:]) for e in events if "right grasps note" in e]
    assert closed < 2.4
    state = arrays["task_state"]  # [broken fraction, torn, total intact bond force]
    assert state[:, 0].max() == 0.0 and state[:, 1].max() == 0.0
    assert state[:, 2].max() < 10.0  # [N]: the arm's spring pulling toward its offset target (~3 N
    # held), half the tear force at most
    assert decode_status(arrays["right.safety_status"][-1]) is None, events


def test_gripper_release_opens_a_held_grasp():
    scenario = load_scenario("wipe_incline_benchmark", override=SMALL_REFLEX)
    layout = MakeBimanualStation(scenario).layout
    diagram = holding_policy(scenario, layout.initial_tcp_poses["right"], right_gripper=0.0)
    simulator, events = run_rollout(diagram, duration=0.05)
    assert not diagram.GetSubsystemByName("station").is_grasped(simulator.get_context(), "right", "wiper")
    assert events == ["t=0.000 right releases wiper"]


def _left_sag(scenario, monkeypatch=None) -> float:
    """How far [m] the left TCP sinks below its (held) target after 1.5 s of holding."""
    layout = MakeBimanualStation(scenario).layout
    diagram = holding_policy(scenario, layout.initial_tcp_poses["right"], right_gripper=0.0)
    simulator, _ = run_rollout(diagram, duration=1.5)
    station = diagram.GetSubsystemByName("station")
    context = station.GetMyContextFromRoot(simulator.get_context())
    tcp = station.GetOutputPort("left.tcp_pose").Eval(context)
    return float(layout.initial_tcp_poses["left"].translation()[2] - tcp[2])


def test_the_vic_carries_the_arms_load_setting(monkeypatch):
    """Peel Note's left hand holds the 1 kg support from the start. The VIC's gravity model
    carries it (the arm's load setting, as the demonstrations' slave): the hand holds its
    target. Without the load setting it sinks by m·g/k_z (1 kg · 9.81 / 800 N/m = 12 mm)."""
    scenario = load_scenario("peel_note_demo", override=SMALL_REFLEX)
    station = MakeBimanualStation(scenario)
    mass, _ = station.load_setting("left")
    assert mass == station.plant.GetBodyByName("support").default_mass() == 1.0
    assert station.load_setting("right") is None  # the note is grasped later: not in it
    assert abs(_left_sag(scenario)) < 2e-3
    from unireflex_drake.station.bimanual_station import BimanualStation
    monkeypatch.setattr(BimanualStation, "load_setting", lambda self, arm: None)
    k_z = scenario.controllers.vic.k_base[2]
    held = mass + station.plant.GetBodyByName("note").default_mass()  # the note is glued on
    assert _left_sag(scenario) == pytest.approx(held * 9.81 / k_z, rel=0.25)
