"""Peel Note: the adhesive's physics (analytic), the success tests, one demonstration."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import SpatialInertia

from unireflex_drake.scenario import load_scenario
from unireflex_drake.tasks.adhesion import Adhesion, AdhesionParams
from unireflex_drake.tasks import peel_note
from unireflex_drake.teleop import run_demonstration

P = AdhesionParams(stiffness=1000.0, damping=0.0, yield_force=0.5, yield_time=0.1, tear_force=3.0)


def two_bodies():
    plant = MultibodyPlant(0.0)
    inertia = SpatialInertia.SolidSphereWithMass(0.1, 0.01)
    a = plant.AddRigidBody("a", plant.AddModelInstance("a"), inertia)
    b = plant.AddRigidBody("b", plant.AddModelInstance("b"), inertia)
    plant.Finalize()
    return plant, a, b


def free_state(position=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)):
    """A free body's state [q_wxyz, p, ω, v] at the identity rotation."""
    return np.r_[1.0, 0.0, 0.0, 0.0, position, omega, velocity]


def adhesion_context(separation, n_bonds=2, params=P):
    """Bonds at x = ±1 cm between A and B; A displaced by `separation` (world)."""
    plant, a, b = two_bodies()
    points = np.array([[0.01 * (2 * i - 1), 0.0, 0.0] for i in range(n_bonds)])
    system = Adhesion(plant, a, b, points, points, params)
    context = system.CreateDefaultContext()
    system.GetInputPort("A_state").FixValue(context, free_state(separation))
    system.GetInputPort("B_state").FixValue(context, free_state())
    return system, context, a, b


def step(system, context, steps):
    for _ in range(steps):
        context.get_mutable_discrete_state().SetFrom(system.EvalUniquePeriodicDiscreteUpdate(context))


def test_bond_forces_are_springs_and_act_equal_and_opposite():
    system, context, a, b = adhesion_context([0.0, 0.0, 0.001])
    on_a, on_b = system.body_wrenches(context)
    np.testing.assert_allclose(on_a[3:], [0, 0, -2 * 1000 * 0.001])  # 2 bonds
    np.testing.assert_allclose(on_b[3:], -on_a[3:])
    # Both are about their own origin; the bodies' origins are 1 mm apart along z, which the
    # moments must account for: total moment about B's origin is zero.
    r = np.array([0, 0, 0.001])
    total = on_a[:3] + np.cross(r, on_a[3:]) + on_b[:3]
    np.testing.assert_allclose(total, 0.0, atol=1e-15)
    # …and the plant receives them as generalized forces at each free body's velocities.
    tau = system.GetOutputPort("generalized_forces").Eval(context)
    np.testing.assert_array_equal(tau[a.floating_velocities_start_in_v():][:6], on_a)
    np.testing.assert_array_equal(tau[b.floating_velocities_start_in_v():][:6], on_b)


def test_damping_opposes_the_relative_velocity_of_the_bond_points():
    """A spinning at ω about z with B still: bond point r = (±1 cm, 0, 0) moves at ω × r; the
    damper's force on A is −c (ω × r) per bond, and the pair of them is a pure torque."""
    params = AdhesionParams(stiffness=1000.0, damping=3.0)
    system, context, _, _ = adhesion_context([0.0, 0.0, 0.0], params=params)
    system.GetInputPort("A_state").FixValue(context, free_state(omega=(0.0, 0.0, 2.0)))
    f, r = system.bond_forces(context)
    np.testing.assert_allclose(f, -3.0 * np.cross([0.0, 0.0, 2.0], r), atol=1e-15)
    on_a, _ = system.body_wrenches(context)
    np.testing.assert_allclose(on_a[3:], 0.0, atol=1e-15)
    np.testing.assert_allclose(on_a[:3], [0.0, 0.0, -2 * 3.0 * 2.0 * 0.01 ** 2], atol=1e-15)


def test_generalized_forces_move_the_plant_as_the_spatial_forces_would():
    """One plant step with the bonds' generalized forces equals one with the same wrenches as
    ExternallyAppliedSpatialForces (the free joint's velocity order is [ω; v])."""
    from pydrake.multibody.math import SpatialForce
    from pydrake.multibody.plant import ExternallyAppliedSpatialForce

    results = []
    for mode in ("generalized", "spatial"):
        plant = MultibodyPlant(0.001)
        inertia = SpatialInertia.SolidBoxWithMass(0.05, 0.1, 0.02, 0.01)
        a = plant.AddRigidBody("a", plant.AddModelInstance("a"), inertia)
        b = plant.AddRigidBody("b", plant.AddModelInstance("b"), inertia)
        plant.Finalize()
        points = np.array([[0.02, 0.01, 0.0], [-0.02, 0.0, 0.005]])
        system = Adhesion(plant, a, b, points, points + [0.0, 0.0, 0.003], P)
        context = plant.CreateDefaultContext()
        plant.SetFreeBodyPose(context, a, RigidTransform([0.001, -0.002, 0.004]))
        sys_context = system.CreateDefaultContext()
        for port, body in (("A_state", a), ("B_state", b)):
            system.GetInputPort(port).FixValue(sys_context, plant.GetPositionsAndVelocities(
                context, body.model_instance()))
        if mode == "generalized":
            plant.get_applied_generalized_force_input_port().FixValue(
                context, system.GetOutputPort("generalized_forces").Eval(sys_context))
        else:
            forces = []
            for body, wrench in zip((a, b), system.body_wrenches(sys_context)):
                force = ExternallyAppliedSpatialForce()
                force.body_index, force.p_BoBq_B = body.index(), np.zeros(3)
                force.F_Bq_W = SpatialForce(wrench[:3], wrench[3:])
                forces.append(force)
            plant.get_applied_spatial_force_input_port().FixValue(context, forces)
        state = plant.AllocateDiscreteVariables()
        plant.CalcForcedDiscreteVariableUpdate(context, state)
        results.append(state.get_vector().CopyToVector())
    assert np.abs(results[0] - results[1]).max() < 1e-12
    assert np.abs(results[0][7:13]).max() > 1e-3  # the bonds did move the bodies


def test_a_bond_at_twice_the_yield_force_breaks_after_the_yield_time():
    stretch = 2 * P.yield_force / P.stiffness  # each bond at 2·f_yield
    system, context, _, _ = adhesion_context([0.0, 0.0, stretch], n_bonds=1)
    n = round(P.yield_time / P.period)
    step(system, context, n - 2)
    assert system.GetOutputPort("state").Eval(context)[0] == 0.0  # not yet
    step(system, context, 3)
    assert system.GetOutputPort("state").Eval(context)[0] == 1.0  # broken
    assert system.GetOutputPort("state").Eval(context)[2] == 0.0  # and carries nothing


def test_below_the_yield_force_bonds_hold_for_ever():
    system, context, _, _ = adhesion_context([0.0, 0.0, 0.9 * P.yield_force / P.stiffness], 1)
    step(system, context, 2000)
    assert system.GetOutputPort("state").Eval(context)[0] == 0.0


def test_an_excessive_pull_tears_the_note():
    system, context, _, _ = adhesion_context([0.0, 0.0, 0.002])  # 2 bonds × 2 N > 3 N
    step(system, context, 1)
    assert system.GetOutputPort("state").Eval(context)[1] == 1.0


def episode(detached, torn, tab_lift, held=1.0, n=50):
    cfg = peel_note.PeelNoteConfig()
    support = np.array(peel_note._support_points(cfg))
    tab = peel_note._tab_center(cfg) + [0, 0, tab_lift]
    kp = np.tile(np.concatenate([tab, [0.04, 0, 0], *support]), (n, 1))
    state = np.zeros((n, 3))
    state[-1, 0] = detached
    state[n // 2, 1] = torn
    return cfg, {"time": np.arange(n) * 0.01, "keypoints_true": kp, "task_state": state,
                 "gripper": np.tile([1.0, held], (n, 1))}


@pytest.mark.parametrize("detached, torn, lift, held, phase_I, phase_II", [
    (1.0, 0.0, 0.02, 1.0, 1.0, 1.0),  # peeled off whole
    (1.0, 1.0, 0.02, 1.0, 1.0, 0.0),  # torn on the way
    (0.5, 0.0, 0.02, 1.0, 1.0, 0.0),  # half stuck
    (1.0, 0.0, 0.001, 1.0, 0.0, 0.0),  # tab never raised
    (1.0, 0.0, 0.02, 0.0, 0.0, 0.0),  # not held
])
def test_success_on_hand_made_states(detached, torn, lift, held, phase_I, phase_II):
    cfg, arrays = episode(detached, torn, lift, held)
    result = peel_note.success(cfg, arrays, None)
    assert (result["phase_I"], result["phase_II"]) == (phase_I, phase_II)


def test_a_demonstration_peels_the_note_whole():
    demo = run_demonstration(load_scenario("peel_note_demo"), progress=False)
    assert demo.success["phase_I"] == demo.success["phase_II"] == 1.0
    assert demo.success["max_bond_force_N"] > P.yield_force  # it really had to pull
