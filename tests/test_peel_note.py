"""Peel Note: the adhesive's physics (analytic), the success tests, one demonstration."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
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
    a, b = plant.AddRigidBody("a", inertia), plant.AddRigidBody("b", inertia)
    plant.Finalize()
    return plant, a, b


def adhesion_context(separation, n_bonds=2, params=P):
    """Bonds at x = ±1 cm between A and B; A displaced by `separation` (world)."""
    plant, a, b = two_bodies()
    points = np.array([[0.01 * (2 * i - 1), 0.0, 0.0] for i in range(n_bonds)])
    system = Adhesion(a, b, points, points, params)
    context = system.CreateDefaultContext()
    poses = [RigidTransform() for _ in range(plant.num_bodies())]
    poses[a.index()] = RigidTransform(np.asarray(separation, float))
    system.GetInputPort("body_poses").FixValue(context, poses)
    system.GetInputPort("body_spatial_velocities").FixValue(
        context, [SpatialVelocity.Zero() for _ in range(plant.num_bodies())])
    return system, context, a, b


def step(system, context, steps):
    for _ in range(steps):
        context.get_mutable_discrete_state().SetFrom(system.EvalUniquePeriodicDiscreteUpdate(context))


def test_bond_forces_are_springs_and_act_equal_and_opposite():
    system, context, a, b = adhesion_context([0.0, 0.0, 0.001])
    forces = system.GetOutputPort("spatial_forces").Eval(context)
    on_a, on_b = forces
    np.testing.assert_allclose(on_a.F_Bq_W.translational(), [0, 0, -2 * 1000 * 0.001])  # 2 bonds
    np.testing.assert_allclose(on_b.F_Bq_W.translational(), -on_a.F_Bq_W.translational())
    # Both are about their own origin; the bodies' origins are 1 mm apart along z, which the
    # moments must account for: total moment about B's origin is zero.
    r = np.array([0, 0, 0.001])
    total = on_a.F_Bq_W.rotational() + np.cross(r, on_a.F_Bq_W.translational()) + on_b.F_Bq_W.rotational()
    np.testing.assert_allclose(total, 0.0, atol=1e-15)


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
