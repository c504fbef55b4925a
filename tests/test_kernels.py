"""The compiled kernels against independent references: the arm's kinematics and dynamics
against its MultibodyPlant, the small linear algebra against numpy, the reflex step against
torch, the rotation kernels against Drake."""

import numpy as np
import pytest
import torch
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, PrismaticJoint, SpatialInertia

from unireflex_drake.kernels import rotations
from unireflex_drake.kernels.layout import Layout
from unireflex_drake.kernels.reflex_step import ReflexStepWeights, reflex_step
from unireflex_drake.kernels.serial_chain import arm_dynamics, serial_chain, tool_kinematics
from unireflex_drake.kernels.small_linalg import cholesky, spd_inverse, symmetric_eigen
from unireflex_drake.models.arm_plant import make_arm_control_plant
from unireflex_drake.networks import ReflexGRU
from unireflex_drake.pose import pose_from_transform

BASE = RigidTransform(RollPitchYaw(0.0, 0.0, 0.3), [0.05, -0.35, 0.1])


@pytest.mark.parametrize("payload", [None, (1.2, np.array([0.01, -0.02, 0.06]))])
def test_chain_matches_the_plant(payload):
    plant, tcp = make_arm_control_plant(BASE, payload=payload)
    chain = serial_chain(plant, tcp).packed()
    context = plant.CreateDefaultContext()
    world = plant.world_frame()
    rng = np.random.default_rng(1)
    for _ in range(5):
        q, v = rng.uniform(-2.5, 2.5, 7), rng.uniform(-2.0, 2.0, 7)
        plant.SetPositionsAndVelocities(context, np.r_[q, v])
        R, p, J, M, tau_g, bias = arm_dynamics(chain, q, v, True)
        X = tcp.CalcPoseInWorld(context)
        J_drake = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, tcp,
                                                    np.zeros(3), world, world)
        np.testing.assert_allclose(R, X.rotation().matrix(), atol=1e-12)
        np.testing.assert_allclose(p, X.translation(), atol=1e-12)
        np.testing.assert_allclose(J, J_drake, atol=1e-12)
        np.testing.assert_allclose(M, plant.CalcMassMatrix(context), atol=1e-9)
        np.testing.assert_allclose(tau_g, plant.CalcGravityGeneralizedForces(context), atol=1e-9)
        np.testing.assert_allclose(bias, plant.CalcBiasTerm(context), atol=1e-9)
        assert np.all(arm_dynamics(chain, q, v, False)[5] == 0.0)  # no bias unless asked
        R2, p2, J2 = tool_kinematics(chain, q)
        np.testing.assert_array_equal(R2, R)
        np.testing.assert_array_equal(J2, J)
    if payload is not None:  # the load setting is in the gravity term, not only in M
        bare, bare_tcp = make_arm_control_plant(BASE)
        bare_chain = serial_chain(bare, bare_tcp).packed()
        assert np.abs(arm_dynamics(chain, q, v, False)[4]
                      - arm_dynamics(bare_chain, q, v, False)[4]).max() > 0.5


def test_chain_refuses_a_joint_it_cannot_model():
    plant = MultibodyPlant(0.0)
    body = plant.AddRigidBody("slider", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.AddJoint(PrismaticJoint("slide", plant.world_frame(), body.body_frame(), [1, 0, 0]))
    plant.Finalize()
    with pytest.raises(ValueError, match="not attached by a revolute or weld joint"):
        serial_chain(plant, body.body_frame())


def test_small_linear_algebra_matches_numpy():
    rng = np.random.default_rng(2)
    for n in (3, 6, 7):
        A = rng.normal(size=(n, n))
        S = A @ A.T + 0.1 * np.eye(n)
        L, ok = cholesky(S)
        assert ok
        np.testing.assert_allclose(L @ L.T, S, atol=1e-12)
        inverse, ok = spd_inverse(S)
        np.testing.assert_allclose(inverse, np.linalg.inv(S), rtol=1e-9, atol=1e-9)
        w, V = symmetric_eigen(S)
        np.testing.assert_allclose(np.sort(w), np.linalg.eigvalsh(S), rtol=1e-12)
        np.testing.assert_allclose(V @ np.diag(w) @ V.T, S, atol=1e-12)
        np.testing.assert_allclose(V.T @ V, np.eye(n), atol=1e-12)
    assert not spd_inverse(-np.eye(3))[1]  # not positive definite: refused


def test_rotation_kernels_match_drake():
    rng = np.random.default_rng(3)
    for _ in range(20):
        R_a = RotationMatrix(RollPitchYaw(*rng.uniform(-3, 3, 3)))
        R_b = RotationMatrix(RollPitchYaw(*rng.uniform(-3, 3, 3)))
        pose = pose_from_transform(RigidTransform(R_a, rng.uniform(-1, 1, 3)))
        R, status = rotations.gram_schmidt(pose[3:] * 2.5)  # an unnormalised 6-D rotation
        assert status == rotations.VALID
        np.testing.assert_allclose(R, R_a.matrix(), atol=1e-12)
        error, status = rotations.pose_error(pose, R_b.matrix(), np.zeros(3))
        angle_axis = (R_a @ R_b.inverse()).ToAngleAxis()
        np.testing.assert_allclose(error[:3], angle_axis.axis() * angle_axis.angle(), atol=1e-9)
        np.testing.assert_allclose(error[3:], pose[:3], atol=1e-15)
    assert rotations.gram_schmidt(np.zeros(6))[1] == rotations.ZERO_FIRST_COLUMN
    assert rotations.gram_schmidt(np.r_[1.0, 0, 0, 2.0, 0, 0])[1] == rotations.PARALLEL_COLUMNS


def test_reflex_step_equals_the_torch_step():
    torch.manual_seed(0)
    net = ReflexGRU(latent_dim=32, horizon=4, feedback_dim=20, hidden_dim=48,
                    fast_steps_per_action=3).eval()
    phi, bounded = net.phi_mask, net.bounded_mask
    net.set_normalizer(torch.randn(20), torch.rand(20) + 0.5,
                       torch.randn(18) * ~phi * torch.where(bounded, 0.01, 1.0),
                       torch.where(phi, torch.ones(18), torch.rand(18) * torch.where(bounded, 0.01, 1.0) + 1e-3))
    weights = ReflexStepWeights(**net.step_weights())
    z, pose = torch.randn(1, 4, 32), torch.randn(1, 18)
    G, D = net.chunk_tables(z)
    assert G.shape == (net.max_fast_steps, 3 * 48) and D.dtype == np.float32
    with torch.no_grad():
        h = net.initial_hidden(z, pose)
        h_kernel = h[0].numpy().astype(np.float64)
        out, h_next = np.empty(18), np.empty(48)
        for t in range(net.max_fast_steps + 3):  # past the tables' last row too
            feedback = torch.randn(1, 20)
            expected, h = net.step(z, feedback, torch.tensor([t]), h)
            reflex_step(weights, G, D, feedback[0].double().numpy(), t, h_kernel, out, h_next)
            np.testing.assert_allclose(out, expected[0].numpy(), atol=1e-5, rtol=1e-5)
            np.testing.assert_allclose(h_next, h[0].numpy(), atol=1e-6)
            h_kernel = h_next.copy()


def test_layout_names_its_fields():
    layout = Layout(primed=1, tau=7, hold=9)
    assert layout.size == 17 and layout.tau == slice(1, 8) and layout.at("primed") == 0
    assert layout.offset("hold") == 8 and layout.names() == ["primed", "tau", "hold"]
    parts = layout.split(np.arange(17.0))
    assert parts["primed"] == 0.0 and parts["hold"].tolist() == list(range(8, 17))
    with pytest.raises(AttributeError, match="no field 'energy'"):
        layout.energy
    with pytest.raises(ValueError, match="'tau' has 7 entries"):
        layout.at("tau")
    with pytest.raises(ValueError, match="size >= 1"):
        Layout(empty=0)
