"""VariableImpedanceController: the law against an independent computation, bounds, safe hold."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from unireflex_drake.models.arm_plant import add_arm_with_hand, make_arm_control_plant
from unireflex_drake.models.panda import READY_POSITIONS, TORQUE_LIMIT
from unireflex_drake.pose import pose_from_transform
from unireflex_drake.systems.variable_impedance_controller import (VariableImpedanceController,
                                                                   VicParams)

X_BASE = RigidTransform([0.0, -0.35, 0.0])


def make_vic(**params):
    plant, tcp = make_arm_control_plant(X_BASE)
    vic = VariableImpedanceController(plant, tcp, VicParams(**params), READY_POSITIONS)
    return vic, vic.CreateDefaultContext()


def fix(vic, context, state, target, reflex, F_ref, Phi_K, g, contact=(0.0, 0.0, 0.0)):
    for name, value in (("state", state), ("pose_target", target), ("x_reflex", reflex),
                        ("F_ref", F_ref), ("Phi_K", Phi_K), ("gate", [g]),
                        ("contact_force", contact)):
        vic.GetInputPort(name).FixValue(context, value)
    return vic.GetOutputPort("torque").Eval(context)


def sqrtm_spd(A):
    w, V = np.linalg.eigh(A)
    return (V * np.sqrt(w)) @ V.T


def axis_angle_error(R_desired, R):
    aa = RotationMatrix(R_desired @ R.T).ToAngleAxis()
    return aa.axis() * aa.angle()


def independent_torque(state, X_chunk, X_reflex, F_ref, Phi_K, g, p: VicParams,
                       contact=(0.0, 0.0, 0.0)):
    """τ = Jᵀ(K x̃ + D ẋ̃ + F̂) − τ_g, written again from scratch (own plant, own error,
    D = 2ζ Λ^½ (Λ^-½ K Λ^-½)^½ Λ^½, F̂ = g F_ref within the reaction −contact ± g·margin)."""
    plant, tcp = make_arm_control_plant(X_BASE)
    ctx = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(ctx, state)
    X = tcp.CalcPoseInWorld(ctx)
    J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, tcp, np.zeros(3),
                                          plant.world_frame(), plant.world_frame())
    M = plant.CalcMassMatrix(ctx)
    Lam = np.linalg.inv(J @ np.linalg.inv(M) @ J.T)
    err = np.zeros(6)
    for weight, X_t in ((1 - g, X_chunk), (g, X_reflex)):
        err[:3] += weight * axis_angle_error(X_t.rotation().matrix(), X.rotation().matrix())
        err[3:] += weight * (X_t.translation() - X.translation())
    k_trans = (1 - g) * np.array(p.k_base) + g * (p.k_min + (p.k_max - p.k_min) * Phi_K)
    K = np.diag(np.r_[p.k_rotational, k_trans])
    L_half = sqrtm_spd(Lam)
    L_minus_half = np.linalg.inv(L_half)
    D = 2 * p.damping_ratio * L_half @ sqrtm_spd(L_minus_half @ K @ L_minus_half) @ L_half
    reaction = -np.asarray(contact, float)
    F_hat = np.clip(g * np.asarray(F_ref), np.minimum(reaction, 0) - g * p.reflex_force_margin,
                    np.maximum(reaction, 0) + g * p.reflex_force_margin)
    wrench = K @ err + D @ (-J @ state[7:]) + np.r_[np.zeros(3), F_hat]
    return J.T @ wrench - plant.CalcGravityGeneralizedForces(ctx), J, M


def random_case(rng):
    state = np.r_[READY_POSITIONS + rng.uniform(-0.3, 0.3, 7), rng.uniform(-0.5, 0.5, 7)]
    plant, tcp = make_arm_control_plant(X_BASE)
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, state[:7])
    X = tcp.CalcPoseInWorld(ctx)
    X_chunk = RigidTransform(RollPitchYaw(*rng.uniform(-0.2, 0.2, 3)), rng.uniform(-0.02, 0.02, 3)) @ X
    X_reflex = RigidTransform(RollPitchYaw(*rng.uniform(-0.2, 0.2, 3)), rng.uniform(-0.02, 0.02, 3)) @ X
    return state, X_chunk, X_reflex, rng.uniform(-10, 10, 3), rng.uniform(0, 1, 3), rng.uniform(0, 1)


@pytest.mark.parametrize("seed", range(5))
def test_torque_equals_the_independent_law(seed):
    p = dict(nullspace_stiffness=0.0, nullspace_damping=0.0, coriolis_compensation=False,
             torque_limit_scale=1.0)
    vic, context = make_vic(**p)
    rng = np.random.default_rng(seed)
    state, X_c, X_r, F_ref, Phi_K, g = random_case(rng)
    contact = rng.uniform(-10, 10, 3)  # some axes bound F_ref, some do not
    tau = fix(vic, context, state, pose_from_transform(X_c), pose_from_transform(X_r), F_ref,
              Phi_K, g, contact)
    expected, _, _ = independent_torque(state, X_c, X_r, F_ref, Phi_K, g, VicParams(**p), contact)
    assert np.all(np.abs(expected) < TORQUE_LIMIT)  # unclamped case
    np.testing.assert_allclose(tau, expected, atol=1e-8, rtol=0)


@pytest.mark.parametrize("contact, expected", [
    ((0.0, 0.0, 0.0), (2.0, -2.0, -2.0)),  # free motion: the push is at most the margin
    ((-20.0, 0.0, 0.0), (22.0, -2.0, -2.0)),  # a 20 N reaction along x: 2 N more than it
    ((0.0, 0.0, 30.0), (2.0, -2.0, -12.0)),  # the reaction larger than F_ref: F_ref as it is
])
def test_phase_two_force_leads_the_reaction_by_at_most_the_margin(contact, expected):
    """F_ref = (25, −25, −12) N at g = 1, margin 2 N: the applied force (the torque difference
    to F_ref = 0, mapped back through Jᵀ) is F_ref bounded by the contact's reaction ± 2 N."""
    vic, context = make_vic(coriolis_compensation=False, reflex_force_margin=2.0)
    state, _, _, _, Phi_K, _ = random_case(np.random.default_rng(3))
    state[7:] = 0.0
    plant, tcp = make_arm_control_plant(X_BASE)
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, state[:7])
    X = pose_from_transform(tcp.CalcPoseInWorld(ctx))
    args = (X, X)  # at rest on its targets: only gravity and the force act (no torque clamp)
    base = fix(vic, context, state, *args, np.zeros(3), Phi_K, 1.0, contact).copy()
    tau = fix(vic, context, state, *args, np.array([25.0, -25.0, -12.0]), Phi_K, 1.0, contact)
    assert np.all(np.abs(tau) < TORQUE_LIMIT)
    J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, tcp, np.zeros(3),
                                          plant.world_frame(), plant.world_frame())
    applied = np.linalg.lstsq(J.T, tau - base, rcond=None)[0]
    np.testing.assert_allclose(applied, np.r_[np.zeros(3), expected], atol=1e-6)


def test_an_unbounded_margin_applies_f_ref_whatever_the_contact_force():
    p = dict(coriolis_compensation=False, reflex_force_margin=np.inf, nullspace_stiffness=0.0,
             nullspace_damping=0.0)
    vic, context = make_vic(**p)
    state, X_c, X_r, F_ref, Phi_K, g = random_case(np.random.default_rng(6))
    args = (pose_from_transform(X_c), pose_from_transform(X_r), F_ref, Phi_K, g)
    expected, _, _ = independent_torque(state, X_c, X_r, F_ref, Phi_K, g, VicParams(**p))
    for contact in ((0.0, 0.0, 0.0), (50.0, -50.0, 9.0)):
        np.testing.assert_allclose(fix(vic, context, state, *args, contact), expected, atol=1e-8)


def test_posture_torque_stays_in_the_dynamically_consistent_null_space():
    vic, context = make_vic(coriolis_compensation=False)
    state, X_c, X_r, F_ref, Phi_K, g = random_case(np.random.default_rng(8))
    state[7:] *= 0.1
    tau = fix(vic, context, state, pose_from_transform(X_c), pose_from_transform(X_r), F_ref, Phi_K, g)
    p = VicParams(nullspace_stiffness=0.0, nullspace_damping=0.0, coriolis_compensation=False)
    task, J, M = independent_torque(state, X_c, X_r, F_ref, Phi_K, g, p)
    assert np.all(np.abs(tau) < TORQUE_LIMIT)  # unclamped case
    extra = tau - task
    assert np.linalg.norm(extra) > 0.1  # the posture term is active…
    np.testing.assert_allclose(J @ np.linalg.solve(M, extra), 0.0, atol=1e-9)  # …and task-free


def test_gate_blends_stiffness_and_bounds_hold():
    vic, context = make_vic(k_bounds=[0.0, 1000.0])
    p = VicParams(k_bounds=[0.0, 1000.0])
    np.testing.assert_allclose(vic.stiffness(0.0, np.ones(3))[3:], p.k_base)
    np.testing.assert_allclose(vic.stiffness(1.0, np.zeros(3))[3:], p.k_min)
    np.testing.assert_allclose(vic.stiffness(1.0, np.ones(3))[3:], 1000.0)  # k_max 1500 clamped
    np.testing.assert_allclose(vic.stiffness(1.0, np.full(3, 7.0))[3:], 1000.0)  # Φ_K clipped


def test_force_and_torque_clamps():
    p = dict(nullspace_stiffness=0.0, nullspace_damping=0.0, coriolis_compensation=False,
             force_limit=5.0, reflex_force_margin=np.inf)
    vic, context = make_vic(**p)
    state, X_c, X_r, _, Phi_K, _ = random_case(np.random.default_rng(3))
    state[7:] = 0.0
    F_big = np.array([0.0, 300.0, -400.0])  # 500 N → clamped to 5 N along the same direction
    tau = fix(vic, context, state, pose_from_transform(X_c), pose_from_transform(X_r), F_big, Phi_K, 1.0)
    expected, _, _ = independent_torque(state, X_c, X_r, F_big * 5.0 / 500.0, Phi_K, 1.0, VicParams(**p))
    np.testing.assert_allclose(tau, np.clip(expected, -TORQUE_LIMIT, TORQUE_LIMIT), atol=1e-8)
    # A 1 m error saturates the joints at the Panda's limits, never beyond.
    far = RigidTransform([0.0, 0.0, 1.0]) @ X_c
    tau = fix(vic, context, state, pose_from_transform(far), pose_from_transform(far), F_big, Phi_K, 0.0)
    assert np.all(np.abs(tau) <= TORQUE_LIMIT + 1e-12)
    assert np.any(np.isclose(np.abs(tau), TORQUE_LIMIT))


def test_non_finite_reflex_inputs_fall_back_to_phase_one():
    vic, context = make_vic()
    state, X_c, X_r, F_ref, Phi_K, _ = random_case(np.random.default_rng(4))
    chunk, reflex = pose_from_transform(X_c), pose_from_transform(X_r)
    phase_one = fix(vic, context, state, chunk, reflex, F_ref, Phi_K, 0.0).copy()
    for bad in ("x_reflex", "F_ref", "Phi_K", "gate", "contact"):
        inputs = dict(x_reflex=reflex.copy(), F_ref=F_ref.copy(), Phi_K=Phi_K.copy(), g=0.8,
                      contact=np.zeros(3))
        if bad == "gate":
            inputs["g"] = np.nan
        else:
            inputs[bad][0] = np.nan
        tau = fix(vic, context, state, chunk, inputs["x_reflex"], inputs["F_ref"], inputs["Phi_K"],
                  inputs["g"], inputs["contact"])
        np.testing.assert_allclose(tau, phase_one, atol=1e-12)


@pytest.mark.parametrize("port", ["state", "pose_target"])
def test_non_finite_state_or_target_raises_naming_the_port(port):
    vic, context = make_vic()
    state, X_c, X_r, F_ref, Phi_K, g = random_case(np.random.default_rng(5))
    values = {"state": state, "pose_target": pose_from_transform(X_c)}
    values[port] = values[port].copy()
    values[port][2] = np.inf
    with pytest.raises(RuntimeError, match=f"'{port}' is not finite"):
        fix(vic, context, values["state"], values["pose_target"], pose_from_transform(X_r), F_ref,
            Phi_K, g)


def test_wrong_sizes_are_refused():
    vic, context = make_vic()
    with pytest.raises(RuntimeError, match="size=9"):
        vic.GetInputPort("pose_target").FixValue(context, np.zeros(7))
    with pytest.raises(ValueError, match="vic.k_min/k_max"):
        VicParams(k_min=2000.0, k_max=1000.0)


def test_tracks_a_free_space_target():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.001), builder)
    arm, _, _ = add_arm_with_hand(plant, "arm", X_BASE)
    plant.Finalize()
    control_plant, tcp = make_arm_control_plant(X_BASE)
    vic = builder.AddSystem(VariableImpedanceController(control_plant, tcp, VicParams(), READY_POSITIONS))
    builder.Connect(plant.get_state_output_port(arm), vic.GetInputPort("state"))
    builder.Connect(vic.GetOutputPort("torque"), plant.get_actuation_input_port(arm))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), arm, READY_POSITIONS)
    ctx = control_plant.CreateDefaultContext()
    control_plant.SetPositions(ctx, READY_POSITIONS)
    X0 = tcp.CalcPoseInWorld(ctx)
    target = RigidTransform(RollPitchYaw(0.2, 0.0, 0.1).ToRotationMatrix() @ X0.rotation(),
                            X0.translation() + [0.05, 0.05, -0.05])
    vic_context = vic.GetMyMutableContextFromRoot(context)
    fix_inputs = dict(pose_target=pose_from_transform(target), x_reflex=pose_from_transform(target),
                      F_ref=np.zeros(3), Phi_K=np.zeros(3), gate=[0.0])
    for name, value in fix_inputs.items():
        vic.GetInputPort(name).FixValue(vic_context, value)
    Simulator(diagram, context).AdvanceTo(2.0)
    control_plant.SetPositions(ctx, plant.GetPositions(plant.GetMyContextFromRoot(context), arm))
    X = tcp.CalcPoseInWorld(ctx)
    assert np.linalg.norm(X.translation() - target.translation()) < 1e-3
    assert np.linalg.norm(axis_angle_error(target.rotation().matrix(), X.rotation().matrix())) < 1e-3
