"""Dynamic disturbances: the push profile, the onset trigger, and the push's physics in a station."""

import numpy as np
import pytest
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from unireflex_drake.scenario import load_scenario
from unireflex_drake.station.bimanual_station import ARMS, MakeBimanualStation
from unireflex_drake.tasks.disturbance import DisturbanceConfig, ExternalPush, push_profile

FORCE, TORQUE = np.array([1.0, -2.0, 3.0]), np.array([0.0, 0.5, 0.0])


def test_profile_rises_holds_and_falls_smoothly():
    rise, hold = 0.2, 0.5
    assert push_profile(-0.01, rise, hold) == 0.0
    assert push_profile(rise / 2, rise, hold) == pytest.approx(0.5)
    assert push_profile(rise + hold / 2, rise, hold) == 1.0
    assert push_profile(2 * rise + hold + 1e-6, rise, hold) == 0.0
    t = np.linspace(-0.1, 1.1, 2401)
    s = np.array([push_profile(x, rise, hold) for x in t])
    assert np.abs(np.diff(s)).max() <= np.pi / 2 * (t[1] - t[0]) / rise + 1e-12  # max slope
    assert s.min() == 0.0 and s.max() == 1.0


def make_push(trigger, delay=0.3, **kw):
    cfg = DisturbanceConfig(enabled=True, body="box", force=FORCE.tolist(), torque=TORQUE.tolist(),
                            point=[0.01, 0.0, 0.0], trigger=trigger, rise_time=0.1, hold_time=0.2,
                            period=0.01, **kw)
    push = ExternalPush(BodyIndex(3), cfg, delay)
    return push, push.CreateDefaultContext()


def test_time_trigger_scales_the_wrench_and_passes_other_forces_through():
    push, context = make_push("time")
    other = ExternallyAppliedSpatialForce()
    other.body_index, other.F_Bq_W = BodyIndex(5), SpatialForce(np.ones(3), np.ones(3))
    push.GetInputPort("spatial_forces_in").FixValue(context, [other])
    push.GetInputPort("trigger_signal").FixValue(context, np.zeros(3))
    for t, scale in [(0.2, 0.0), (0.35, 0.5), (0.5, 1.0), (0.8, 0.0)]:
        context.SetTime(t)
        forces = push.GetOutputPort("spatial_forces").Eval(context)
        assert len(forces) == 2 and int(forces[0].body_index) == 5
        assert int(forces[1].body_index) == 3
        np.testing.assert_allclose(forces[1].p_BoBq_B, [0.01, 0.0, 0.0])
        np.testing.assert_allclose(forces[1].F_Bq_W.translational(), scale * FORCE, atol=1e-12)
        np.testing.assert_allclose(forces[1].F_Bq_W.rotational(), scale * TORQUE, atol=1e-12)
        assert push.GetOutputPort("scale").Eval(context)[0] == pytest.approx(scale)


def test_contact_trigger_latches_at_the_first_crossing_plus_the_delay():
    push, context = make_push("contact", delay=0.25, trigger_force=2.0)
    signal = push.GetInputPort("trigger_signal")
    simulator = Simulator(push, context)
    signal.FixValue(context, [1.0, 1.0, 0.0])  # |f| = 1.41 < 2: nothing
    simulator.AdvanceTo(0.5)
    assert push.onset(context) == np.inf
    signal.FixValue(context, [0.0, 3.0, 0.0])  # seen by the tick at 0.5 (Drake runs it when
    simulator.AdvanceTo(0.515)                 # the simulation leaves 0.5)
    assert push.onset(context) == pytest.approx(0.5 + 0.25)
    signal.FixValue(context, [0.0, 0.0, 0.0])  # contact lost: the onset stays
    simulator.AdvanceTo(0.9)
    assert push.onset(context) == pytest.approx(0.75)
    assert push.GetOutputPort("scale").Eval(context)[0] == pytest.approx(1.0)  # 0.15 s in: hold


def test_config_is_validated():
    with pytest.raises(ValueError, match="trigger"):
        DisturbanceConfig(trigger="sometimes")
    with pytest.raises(ValueError, match="delay"):
        DisturbanceConfig(delay=[2.0, 1.0])
    with pytest.raises(ValueError, match="body"):
        DisturbanceConfig(enabled=True)
    with pytest.raises(ValueError, match="disturbance.body 'plate' is not an object"):
        MakeBimanualStation(load_scenario("flip_chip_box_demo", override=(
            "{flip_chip_box: {disturbance: {enabled: true, body: plate}}}")))


def test_a_push_accelerates_the_free_box_as_newton_and_coulomb_say():
    """The box lies free on the table; a 2 N sideways push low on it (too little to tip it),
    timed at 0.3 s, must slide it flat at a = (F − μ m g)/m during the hold (μ: the box–table
    dynamic friction, combined as the plant does: 2 μ_a μ_b / (μ_a + μ_b); 9.29 m/s²)."""
    F, m, mu_box, mu_table = 2.0, 0.15, 0.35, 0.5
    scenario = load_scenario("flip_chip_box_demo", override=(
        "{flip_chip_box: {disturbance: {enabled: true, force: [0, 2, 0], point: [0, 0, -0.015], "
        "trigger: time, delay: [0.3, 0.3], rise_time: 0.05, hold_time: 0.4}}}"))
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeBimanualStation(scenario, joint_pd=True))
    for arm in ARMS:  # the arms hold still, away from the box
        q0 = station.initial_positions[arm]
        hold = builder.AddSystem(ConstantVectorSource(np.r_[q0, np.zeros(7)]))
        builder.Connect(hold.get_output_port(), station.GetInputPort(f"{arm}.desired_state"))
        zero = builder.AddSystem(ConstantVectorSource(np.zeros(7)))
        builder.Connect(zero.get_output_port(), station.GetInputPort(f"{arm}.actuation"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.initialize_grasps(context)
    plant, box = station.plant, station.object_bodies["box"]
    plant_context = plant.GetMyContextFromRoot(context)

    def box_velocity():
        return box.EvalSpatialVelocityInWorld(plant_context).translational()

    simulator.AdvanceTo(0.29)
    assert np.linalg.norm(box_velocity()) < 1e-3  # at rest before the onset
    assert station.GetOutputPort("disturbance_scale").Eval(
        station.GetMyContextFromRoot(context))[0] == 0.0
    simulator.AdvanceTo(0.45)
    v0 = box_velocity()[1]
    z0 = box.EvalPoseInWorld(plant_context).translation()[2]
    spin = []
    for t in np.arange(0.46, 0.651, 0.01):
        simulator.AdvanceTo(t)
        spin.append(np.linalg.norm(box.EvalSpatialVelocityInWorld(plant_context).rotational()))
        # it slides flat on the table: no hop, no tumble (SAP's convex approximation glided:
        # the box left the table and tumbled at up to 13 rad/s)
        assert abs(box.EvalPoseInWorld(plant_context).translation()[2] - z0) < 1e-3
    assert max(spin) < 0.1
    acceleration = (box_velocity()[1] - v0) / 0.2
    mu = 2 * mu_box * mu_table / (mu_box + mu_table)
    assert acceleration == pytest.approx((F - mu * m * 9.81) / m, rel=0.05)
