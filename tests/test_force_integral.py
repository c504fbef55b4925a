"""The VIC's optional Phase II force integral (``kernels.impedance_law.force_integral``): its
step against a hand computation, and in a closed loop against a wall with the target past it,
where the spring alone presses far more than F_ref (Plug Charger's press on the socket's face)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import (AddMultibodyPlant, ExternallyAppliedSpatialForce,
                                     MultibodyPlantConfig)
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from unireflex_drake.kernels.impedance_law import FORCE_DIRECTION_FLOOR, LAW, force_integral
from unireflex_drake.kernels.supervisor import SUPERVISOR
from unireflex_drake.models.arm_plant import add_arm_with_hand, make_arm_control_plant
from unireflex_drake.models.panda import READY_POSITIONS
from unireflex_drake.pose import pose_from_transform
from unireflex_drake.systems.safety_limits import SafetyLimits
from unireflex_drake.systems.variable_impedance_controller import (VariableImpedanceController,
                                                                   VicParams)

X_BASE = RigidTransform([0.0, -0.35, 0.0])
DT = 0.001


def law(k_I=10.0, margin=2.0, force_limit=40.0):
    v = np.zeros(LAW.size)
    for name, value in dict(period=DT, force_integral_gain=k_I, force_margin=margin,
                            force_limit=force_limit).items():
        v[LAW.at(name)] = value
    return v


def step(vector, g, F_ref, F_hat, contact, xi):
    applied, xi_next = np.empty(3), np.empty(3)
    error = force_integral(vector, g, np.asarray(F_ref, float), np.asarray(F_hat, float),
                           np.asarray(contact, float), np.asarray(xi, float), applied, xi_next)
    return error, applied, xi_next


def test_an_over_press_along_f_ref_is_integrated_away():
    """F_ref 2 N down, the hand pressing 17 N down (the environment pushes it up by 17 N):
    e = 2 − 17 = −15 N, so ξ grows by DT·k_I·15 N upward; the held ξ is applied as it is."""
    error, applied, xi_next = step(law(), 1.0, [0, 0, -2], [0, 0, -2], [0, 0, 17], [0, 0, 1.0])
    assert error == pytest.approx(-15.0)
    np.testing.assert_allclose(applied, [0, 0, 1.0])
    np.testing.assert_allclose(xi_next, [0, 0, 1.0 + DT * 10.0 * 15.0])
    half = step(law(), 0.5, [0, 0, -2], [0, 0, -1], [0, 0, 17], np.zeros(3))[0]
    assert half == pytest.approx(0.5 * 2 - 17)  # the target press is g·‖F_ref‖


def test_off_and_below_the_direction_floor():
    _, applied, xi_next = step(law(k_I=0.0), 1.0, [0, 0, -5], [0, 0, -5], [0, 0, 17], [0, 0, 3])
    np.testing.assert_array_equal(np.r_[applied, xi_next], np.zeros(6))  # the paper's law
    small = [0, 0, -0.9 * FORCE_DIRECTION_FLOOR]  # no press asked: ξ fades, still applied
    _, applied, xi_next = step(law(), 1.0, small, small, [0, 0, 17], [1.0, 0, -2.0])
    np.testing.assert_allclose(applied, [1.0, 0, -2.0])
    np.testing.assert_allclose(xi_next, (1 - DT * 10.0) * np.array([1.0, 0, -2.0]))


def test_an_added_press_never_leads_the_reaction_by_more_than_the_margin():
    """Contact lost (no reaction), F̂ already at the 2 N margin, ξ 5 N more down: none of ξ's
    press is applied, and the positive error is not integrated (anti-windup)."""
    error, applied, xi_next = step(law(), 1.0, [0, 0, -8], [0, 0, -2], [0, 0, 0], [0, 0, -5.0])
    assert error == pytest.approx(8.0)
    np.testing.assert_allclose(applied, np.zeros(3), atol=1e-12)
    np.testing.assert_allclose(xi_next, [0, 0, -5.0])
    # ‖ξ‖ is bounded by force_limit.
    xi_next = step(law(k_I=100.0, force_limit=10.0), 1.0, [0, 0, -2], [0, 0, -2], [0, 0, 200],
                   [0, 0, 9.9])[2]
    assert np.linalg.norm(xi_next) == pytest.approx(10.0)


class PenaltyWall(LeafSystem):
    """A frictionless wall z = z_wall under the TCP: k·depth + b·(approach speed) up on the hand
    at the TCP. Ports: ``state`` (14) in; ``spatial_forces`` (the plant's applied forces),
    ``contact_force`` (3, on the hand) and ``wrench`` (6, [0; contact_force]) out."""

    def __init__(self, hand_body, z_wall, k=2e4, b=200.0):
        super().__init__()
        self._plant, self._tcp = make_arm_control_plant(X_BASE)
        self._ctx = self._plant.CreateDefaultContext()
        self._body, self._z, self._k, self._b = hand_body, z_wall, k, b
        self.DeclareVectorInputPort("state", 14)
        self.DeclareVectorOutputPort("contact_force", 3, self._force)
        self.DeclareVectorOutputPort("wrench", 6, lambda c, o: o.SetFromVector(
            np.r_[np.zeros(3), self._push(c)]))
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._spatial)

    def _push(self, context):
        x = self.get_input_port(0).Eval(context)
        self._plant.SetPositionsAndVelocities(self._ctx, x)
        z = self._tcp.CalcPoseInWorld(self._ctx).translation()[2]
        J = self._plant.CalcJacobianTranslationalVelocity(
            self._ctx, JacobianWrtVariable.kV, self._tcp, np.zeros(3), self._plant.world_frame(),
            self._plant.world_frame())
        depth, approach = self._z - z, -(J @ x[7:])[2]
        return np.array([0.0, 0.0, max(0.0, self._k * depth + self._b * approach)
                         if depth > 0 else 0.0])

    def _force(self, context, output: BasicVector):
        output.SetFromVector(self._push(context))

    def _spatial(self, context, output):
        force = ExternallyAppliedSpatialForce()
        force.body_index = self._body.index()
        force.p_BoBq_B = self._tcp.GetFixedPoseInBodyFrame().translation()
        force.F_Bq_W = SpatialForce(np.zeros(3), self._push(context))
        output.set_value([force])


def press_after(k_I: float, seconds: float = 2.0) -> tuple[float, np.ndarray]:
    """The press on the wall [N] after `seconds` of Phase II (g = 1) with the target 15 mm past
    the wall, K = k_base, F_ref = 3 N into it; and the VIC's ξ then."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=DT), builder)
    arm, hand, _ = add_arm_with_hand(plant, "arm", X_BASE)
    plant.Finalize()
    control, tcp = make_arm_control_plant(X_BASE)
    ctx = control.CreateDefaultContext()
    control.SetPositions(ctx, READY_POSITIONS)
    X0 = tcp.CalcPoseInWorld(ctx)
    params = VicParams(force_integral_gain=k_I)
    vic = builder.AddSystem(VariableImpedanceController(
        control, tcp, params, READY_POSITIONS, safety=SafetyLimits(), period=DT))
    wall = builder.AddSystem(PenaltyWall(plant.GetBodyByName("hand", hand),
                                         X0.translation()[2] - 0.002))
    builder.Connect(plant.get_state_output_port(arm), vic.GetInputPort("state"))
    builder.Connect(plant.get_state_output_port(arm), wall.get_input_port(0))
    builder.Connect(vic.GetOutputPort("torque"), plant.get_actuation_input_port(arm))
    builder.Connect(wall.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port())
    builder.Connect(wall.GetOutputPort("contact_force"), vic.GetInputPort("contact_force"))
    builder.Connect(wall.GetOutputPort("wrench"), vic.GetInputPort("wrench"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), arm, READY_POSITIONS)
    target = RigidTransform(X0.rotation(), X0.translation() - [0.0, 0.0, 0.017])
    vic_context = vic.GetMyMutableContextFromRoot(context)
    for name, value in dict(pose_target=pose_from_transform(target),
                            x_reflex=pose_from_transform(target), F_ref=[0.0, 0.0, -3.0],
                            Phi_K=params.base_phi(), gate=[1.0]).items():
        vic.GetInputPort(name).FixValue(vic_context, value)
    Simulator(diagram, context).AdvanceTo(seconds)
    press = wall.GetOutputPort("contact_force").Eval(wall.GetMyContextFromRoot(context))[2]
    law_context = vic.GetSubsystemByName("law").GetMyContextFromRoot(context)
    xi = law_context.get_discrete_state(0).get_value()[SUPERVISOR.force_integral]
    return press, xi


def test_in_the_loop_the_press_along_f_ref_tends_to_f_ref():
    """Without the integral the spring on a target 15 mm past the wall presses ≈ 800 N/m ×
    15 mm + 3 N = 15 N; with k_I = 10 /s the press is F_ref's 3 N after 2 s (time constant
    ≈ 0.1 s), ξ taking ≈ 12 N of the spring's press away, and nothing along x, y."""
    press, xi = press_after(0.0)
    assert press == pytest.approx(15.0, abs=1.0)
    np.testing.assert_array_equal(xi, np.zeros(3))
    press, xi = press_after(10.0)
    assert press == pytest.approx(3.0, abs=0.2)
    assert xi[2] == pytest.approx(12.0, abs=1.0) and np.all(np.abs(xi[:2]) < 1e-9)


def test_a_positive_gain_needs_a_supervised_vic_and_a_finite_one():
    control, tcp = make_arm_control_plant(X_BASE)
    with pytest.raises(ValueError, match="force_integral_gain = 10.0 1/s needs a supervised VIC"):
        VariableImpedanceController(control, tcp, VicParams(force_integral_gain=10.0), READY_POSITIONS)
    with pytest.raises(ValueError, match="vic.force_integral_gain must be finite and >= 0"):
        VicParams(force_integral_gain=-1.0)
