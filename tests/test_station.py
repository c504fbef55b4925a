"""The authored Panda, the bimanual station, its wrist sensor and its grasps."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from unireflex_drake.kinematics import solve_tcp_ik
from unireflex_drake.models.arm_plant import make_arm_control_plant
from unireflex_drake.models.hand import HAND_MASS, TCP_OFFSET
from unireflex_drake.models.panda import (POSITION_LOWER, POSITION_UPPER, READY_POSITIONS,
                                          dh_flange_transform)
from unireflex_drake.pose import pose_from_transform
from unireflex_drake.scenario import Scenario
from unireflex_drake.station.bimanual_station import ARMS, MakeBimanualStation, arm_base_pose
from unireflex_drake.systems.variable_impedance_controller import (VariableImpedanceController,
                                                                   VicParams)


@pytest.fixture(scope="module")
def station():
    return MakeBimanualStation(Scenario(seed=3))


def test_forward_kinematics_matches_an_independent_dh_computation(station):
    plant = station.plant
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(50):
        for arm in ARMS:
            q = rng.uniform(POSITION_LOWER, POSITION_UPPER)
            plant.SetPositions(context, station.arm_instances[arm], q)
            X = plant.GetFrameByName("panda_flange", station.arm_instances[arm]).CalcPoseInWorld(
                context).GetAsMatrix4()
            X_dh = arm_base_pose(station.config, arm).GetAsMatrix4() @ dh_flange_transform(q)
            worst = max(worst, np.abs(X - X_dh).max())
    assert worst <= 1e-9


def test_exported_ports(station):
    for arm in ARMS:
        assert station.GetInputPort(f"{arm}.actuation").size() == 7
        assert station.GetOutputPort(f"{arm}.state").size() == 14
        for port, size in (("wrench", 6), ("wrench_raw", 6), ("tcp_pose", 9), ("tcp_velocity", 6)):
            assert station.GetOutputPort(f"{arm}.{port}").size() == size
        assert not station.HasInputPort(f"{arm}.desired_state")  # torque control by default
    # 5 keypoints (15) + both TCP poses (18) + both grasp statuses (2)
    assert station.GetOutputPort("observation").size() == station.observation_size == 35
    assert station.GetOutputPort("grasp_status").size() == 2
    pd = MakeBimanualStation(Scenario(seed=3), joint_pd=True)
    assert pd.GetInputPort("right.desired_state").size() == 14


def test_initial_state_puts_each_tcp_at_its_layout_pose(station):
    context = station.CreateDefaultContext()
    for arm in ARMS:
        tcp = station.GetOutputPort(f"{arm}.tcp_pose").Eval(context)
        np.testing.assert_allclose(tcp, pose_from_transform(station.layout.initial_tcp_poses[arm]),
                                   atol=1e-9)


def test_grasps_toggle_per_context_and_unknown_grasps_are_named(station):
    context = station.CreateDefaultContext()
    station.initialize_grasps(context)
    assert station.is_grasped(context, "left", "board")
    assert not station.is_grasped(context, "right", "wiper")
    fresh = station.CreateDefaultContext()  # a new Context reports the layout's start status
    np.testing.assert_array_equal(station.GetOutputPort("grasp_status").Eval(fresh), [1.0, 0.0])
    status = lambda: station.GetOutputPort("grasp_status").Eval(context)  # noqa: E731
    observed = lambda: station.GetOutputPort("observation").Eval(context)[-2:]  # noqa: E731
    np.testing.assert_array_equal(status(), [1.0, 0.0])
    station.set_grasp(context, "right", "wiper", True)
    assert station.is_grasped(context, "right", "wiper")
    np.testing.assert_array_equal(status(), [1.0, 1.0])  # the status mirrors the constraints
    np.testing.assert_array_equal(observed(), [1.0, 1.0])  # and the policy observes it
    station.set_grasp(context, "left", "board", False)
    np.testing.assert_array_equal(observed(), [0.0, 1.0])
    assert station.GetOutputPort("grasp_status").Eval(fresh)[1] == 0.0  # per Context
    with pytest.raises(KeyError, match="no grasp of 'board' by the right arm"):
        station.set_grasp(context, "right", "board", True)


def test_a_locked_grasp_holds_the_object_rigidly_where_it_was():
    """Both arms go limp (no torque) holding their objects, the wiper locked 7 mm and 0.05 rad off
    its grasp pose: as the arms fall and swing, each object keeps its pose in the hand."""
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeBimanualStation(Scenario(seed=3)))
    for arm in ARMS:
        zero = builder.AddSystem(ConstantVectorSource(np.zeros(7)))
        builder.Connect(zero.get_output_port(), station.GetInputPort(f"{arm}.actuation"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant, plant_context = station.plant, station.plant.GetMyMutableContextFromRoot(context)
    wiper, hand = station.object_bodies["wiper"], station.hand_bodies["right"]
    X_WTcp = station.layout.initial_tcp_poses["right"]
    X_TcpO = RigidTransform(RollPitchYaw(0.05, 0.0, 0.0), [0.007, 0.0, 0.0]) @ station.layout.grasp(
        "right", "wiper").X_TcpObject
    plant.SetFreeBodyPose(plant_context, wiper, X_WTcp @ X_TcpO)  # the wiper in the right hand
    station.initialize_grasps(context)
    station.set_grasp(context, "right", "wiper", True)
    X_HTcp = RigidTransform([0.0, 0.0, TCP_OFFSET])

    def in_hand(arm, body):
        return (plant.EvalBodyPoseInWorld(plant_context, station.hand_bodies[arm]) @ X_HTcp
                ).inverse() @ plant.EvalBodyPoseInWorld(plant_context, body)

    start = {"wiper": in_hand("right", wiper), "board": in_hand("left", station.object_bodies["board"])}
    np.testing.assert_allclose(start["wiper"].GetAsMatrix34(), X_TcpO.GetAsMatrix34(), atol=1e-9)
    hand_start = plant.EvalBodyPoseInWorld(plant_context, hand).translation()
    simulator.AdvanceTo(0.3)
    assert np.linalg.norm(plant.EvalBodyPoseInWorld(plant_context, hand).translation()
                          - hand_start) > 0.05  # the arm fell
    for name, arm in (("wiper", "right"), ("board", "left")):
        now = in_hand(arm, station.object_bodies[name])
        assert np.linalg.norm(now.translation() - start[name].translation()) < 1e-4, name
        assert (now.rotation().inverse() @ start[name].rotation()).ToAngleAxis().angle() < 1e-3, name


def _hand_contact_force(station, context) -> np.ndarray:
    """Sum of the contact forces on the right hand, from the plant's contact results."""
    plant = station.plant
    results = station.GetOutputPort("contact_results").Eval(context)
    inspector = station.GetOutputPort("query_object").Eval(context).inspector()
    hand = station.hand_bodies["right"].index()
    total = np.zeros(3)
    for i in range(results.num_hydroelastic_contacts()):
        info = results.hydroelastic_contact_info(i)
        surface = info.contact_surface()
        body_M = plant.GetBodyFromFrameId(inspector.GetFrameId(surface.id_M())).index()
        body_N = plant.GetBodyFromFrameId(inspector.GetFrameId(surface.id_N())).index()
        F = info.F_Ac_W().translational()  # on the body of M
        total += F if body_M == hand else (-F if body_N == hand else 0.0)
    return total


def test_static_press_reads_contact_force_plus_tool_weight():
    """The bare right hand pressed on the table by a VIC: raw wrist force = contact + weight."""
    scenario = Scenario(seed=3)
    station_cfg = scenario.station
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeBimanualStation(scenario))
    plant_r, tcp_r = make_arm_control_plant(arm_base_pose(station_cfg, "right"))
    # A free table spot; the fingertip block (2 cm tall, centred at the TCP) touches at z = 1 cm.
    X_touch = RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0.45, -0.45, 0.01])
    q_touch = solve_tcp_ik(plant_r, plant_r.CreateDefaultContext(), tcp_r, X_touch,
                           READY_POSITIONS, READY_POSITIONS)
    targets = {"left": station.layout.initial_tcp_poses["left"],
               "right": RigidTransform([0, 0, -0.02]) @ X_touch}  # 2 cm below the surface
    keep = []
    for arm in ARMS:
        plant, tcp = make_arm_control_plant(arm_base_pose(station_cfg, arm))
        keep.append(plant)
        q0 = q_touch if arm == "right" else station.initial_positions[arm]
        vic = builder.AddSystem(VariableImpedanceController(plant, tcp, VicParams(), q0, name=arm))
        builder.Connect(station.GetOutputPort(f"{arm}.state"), vic.GetInputPort("state"))
        builder.Connect(vic.GetOutputPort("torque"), station.GetInputPort(f"{arm}.actuation"))
        for port, value in (("pose_target", pose_from_transform(targets[arm])),
                            ("x_reflex", pose_from_transform(targets[arm])), ("F_ref", np.zeros(3)),
                            ("Phi_K", np.zeros(3)), ("gate", [0.0])):
            builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(),
                            vic.GetInputPort(port))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    station_context = station.GetMyMutableContextFromRoot(context)
    station.plant.SetPositions(station.plant.GetMyMutableContextFromRoot(context),
                               station.arm_instances["right"], q_touch)
    station.initialize_grasps(context)
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(1.5)
    raw = station.GetOutputPort("right.wrench_raw").Eval(station_context)[3:]
    contact = _hand_contact_force(station, station_context)
    weight = HAND_MASS * np.array([0.0, 0.0, -9.81])
    assert contact[2] > 10.0  # really pressing (≈ k·2 cm = 16 N)
    np.testing.assert_allclose(raw, contact + weight, atol=1.0)
    compensated = station.GetOutputPort("right.wrench").Eval(station_context)[3:]
    np.testing.assert_allclose(compensated, contact, atol=1.0)


def test_tcp_offset_matches_the_hand_model(station):
    context = station.CreateDefaultContext()
    plant = station.plant
    X_flange = plant.GetFrameByName("panda_flange", station.arm_instances["left"]).CalcPoseInWorld(
        station.plant.GetMyContextFromRoot(context))
    tcp = station.GetOutputPort("left.tcp_pose").Eval(context)
    np.testing.assert_allclose(tcp[:3], X_flange @ np.array([0, 0, TCP_OFFSET]), atol=1e-12)
