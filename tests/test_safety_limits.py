"""Safety limits and the safe stop of the VIC: one test per limit (the latched name, time and
value), the stop's behaviour in closed loop (hold pose, g ramps to 0), property tests of the
torque bounds, and the ungated-at-t=0 case."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from unireflex_drake.models.arm_plant import add_arm_with_hand, make_arm_control_plant
from unireflex_drake.models.panda import READY_POSITIONS, TORQUE_LIMIT
from unireflex_drake.pose import pose_from_transform
from unireflex_drake.systems.contact_gate import ContactGate, ContactGateParams
from unireflex_drake.systems.safety_limits import LIMITS, SafetyLimits, decode_status
from unireflex_drake.systems.variable_impedance_controller import (
    COMMAND, VariableImpedanceController, VicParams)

X_BASE = RigidTransform([0.0, -0.35, 0.0])
DT = 0.001
PLANT, TCP = make_arm_control_plant(X_BASE)


def tcp_pose(q, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    ctx = PLANT.CreateDefaultContext()
    PLANT.SetPositions(ctx, q)
    X = TCP.CalcPoseInWorld(ctx)
    return pose_from_transform(RigidTransform(X.rotation(), X.translation() + offset))


def make_vic(vic=None, **limits):
    return VariableImpedanceController(PLANT, TCP, vic or VicParams(), READY_POSITIONS,
                                       safety=SafetyLimits(**limits), period=DT)


def run_fixed(vic, duration=0.1, state=None, target_offset=(0, 0, 0), g=0.0, Phi_K=(0, 0, 0),
              F_ref=(0, 0, 0), x_reflex=None, wrench=None):
    """Steps a standalone supervised VIC with fixed inputs; returns its context."""
    context = vic.CreateDefaultContext()
    state = np.r_[READY_POSITIONS, np.zeros(7)] if state is None else state
    target = tcp_pose(state[:7], target_offset)
    values = dict(state=state, pose_target=target,
                  x_reflex=target if x_reflex is None else x_reflex, F_ref=F_ref, Phi_K=Phi_K,
                  gate=[g], wrench=np.zeros(6) if wrench is None else wrench,
                  contact_force=np.zeros(3))
    for name, value in values.items():
        vic.GetInputPort(name).FixValue(context, np.asarray(value, float))
    Simulator(vic, context).AdvanceTo(duration)
    return context


def trip_of(vic, context):
    return decode_status(vic.GetOutputPort("safety_status").Eval(context))


def test_limits_default_to_the_pandas_published_values():
    s = SafetyLimits()
    assert s.joint_torque == TORQUE_LIMIT.tolist() == [87, 87, 87, 87, 12, 12, 12]
    assert (s.torque_rate, s.ee_velocity, s.stiffness) == (1000.0, [1.7, 2.5], [3000.0, 300.0])


def test_no_trip_when_holding_still():
    vic = make_vic()
    context = run_fixed(vic, 0.2, target_offset=(0.01, 0, 0))
    assert trip_of(vic, context) is None
    assert vic.GetOutputPort("safe_stop").Eval(context)[0] == 0.0


def test_joint_torque_trips_after_the_saturation_window_and_the_output_stays_bounded():
    vic = make_vic(VicParams(k_base=[3000.0] * 3))
    context = run_fixed(vic, 0.1, target_offset=(0.6, 0.0, -0.3))  # ~2 kN at the TCP
    trip = trip_of(vic, context)
    assert trip.limit == "joint_torque"
    assert 0.049 <= trip.time <= 0.052  # saturated from t = 0, window 0.05 s
    assert trip.value > trip.threshold == TORQUE_LIMIT[trip.index]
    assert np.all(np.abs(vic.GetOutputPort("torque").Eval(context)) <= TORQUE_LIMIT + 1e-12)


class StepTarget(LeafSystem):
    """A pose target that steps by `offset` at `t_step`."""

    def __init__(self, pose, offset, t_step):
        super().__init__()
        self._pose, self._offset, self._t = np.asarray(pose, float), offset, t_step
        self.DeclareVectorOutputPort("pose", 9, self._calc)

    def _calc(self, context, output):
        pose = self._pose.copy()
        if context.get_time() >= self._t:
            pose[:3] += self._offset
        output.SetFromVector(pose)


@pytest.mark.parametrize("offset, trips", [(0.02, False), (0.6, True)])
def test_torque_rate_is_limited_and_a_large_lag_trips(offset, trips):
    """A 2 cm step of the target is rate limited (1 N m per step) and absorbed; a 60 cm one asks
    for more than 50 ms (saturation_window) of the rate limit at once and trips."""
    builder = DiagramBuilder()
    vic = builder.AddSystem(make_vic(joint_torque=[1e3] * 7))  # only the rate trips here
    square = builder.AddSystem(StepTarget(tcp_pose(READY_POSITIONS), [offset, 0, 0], 0.02))
    builder.Connect(square.get_output_port(), vic.GetInputPort("pose_target"))
    for name, value in dict(state=np.r_[READY_POSITIONS, np.zeros(7)], x_reflex=np.zeros(9),
                            F_ref=np.zeros(3), Phi_K=np.zeros(3), gate=[0.0],
                            wrench=np.zeros(6)).items():
        source = builder.AddSystem(ConstantVectorSource(np.asarray(value, float)))
        builder.Connect(source.get_output_port(), vic.GetInputPort(name))
    logger = LogVectorOutput(vic.GetOutputPort("torque"), builder, publish_period=DT)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.1)
    tau = logger.FindLog(simulator.get_context()).data().T
    steps = np.abs(np.diff(tau[1:], axis=0))  # from the first update on (t = 0 is unlimited)
    assert steps.max() <= 1000.0 * DT + 1e-9  # 1 N m per 1 ms step
    assert steps[18:22].max() == pytest.approx(1000.0 * DT)  # the step is spread, not applied
    trip = trip_of(vic, vic.GetMyContextFromRoot(simulator.get_context()))
    if not trips:
        assert trip is None
        return
    assert trip.limit == "torque_rate" and trip.time == pytest.approx(0.02)
    assert trip.value > 5e4 and trip.threshold == 1000.0


@pytest.mark.parametrize("force, expected, when", [(150.0, 150.0, 0.02), (np.nan, np.nan, 0.0)])
def test_cartesian_force_trips_on_a_sustained_or_non_finite_reading(force, expected, when):
    """Above the bound for the measurement window (20 ms) trips; a non-finite reading at once."""
    vic = make_vic()
    context = run_fixed(vic, 0.03, wrench=[0, 0, 0, 0, 0, force])
    trip = trip_of(vic, context)
    assert trip.limit == "cartesian_force" and trip.threshold == 100.0
    assert trip.time == pytest.approx(when, abs=1.5e-3)
    np.testing.assert_equal(trip.value, expected)


def test_a_grasp_impulse_does_not_trip_the_force_limit():
    """A 600 N reading for 5 ms (what a grasp closing on its tool reads) is not a collision;
    the same force held past the window is."""
    for duration, trips in ((0.005, False), (0.025, True)):
        builder = DiagramBuilder()
        vic = builder.AddSystem(make_vic())
        wrench = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
            [0.0, 0.01, 0.01 + duration, 1.0], np.array([[0, 0, 0, 0, 0, f] for f in (0, 600, 0, 0)]).T)))
        builder.Connect(wrench.get_output_port(), vic.GetInputPort("wrench"))
        state = np.r_[READY_POSITIONS, np.zeros(7)]
        target = tcp_pose(READY_POSITIONS)
        for name, value in dict(state=state, pose_target=target, x_reflex=target, F_ref=np.zeros(3),
                                Phi_K=np.zeros(3), gate=[0.0]).items():
            source = builder.AddSystem(ConstantVectorSource(np.asarray(value, float)))
            builder.Connect(source.get_output_port(), vic.GetInputPort(name))
        diagram = builder.Build()
        simulator = Simulator(diagram)
        simulator.AdvanceTo(0.06)
        trip = trip_of(vic, vic.GetMyContextFromRoot(simulator.get_context()))
        assert (trip is not None) == trips, duration


def test_cartesian_force_below_the_limit_does_not_trip():
    vic = make_vic()
    assert trip_of(vic, run_fixed(vic, 0.02, wrench=[0, 0, 0, 0, 0, 99.0])) is None


@pytest.mark.parametrize("v, index", [([0, 0, 0, -5, 0, 5, 0], 0),  # elbow and wrist cancel ω
                                      ([0, 0, 0, 0, 0, 0, 4], 1)])  # flange spin: ω only
def test_ee_velocity_trips_on_the_measured_tcp_speed(v, index):
    vic = make_vic()
    assert trip_of(vic, run_fixed(vic, 0.015, state=np.r_[READY_POSITIONS, v])) is None  # < window
    vic = make_vic()
    trip = trip_of(vic, run_fixed(vic, 0.03, state=np.r_[READY_POSITIONS, v]))
    assert (trip.limit, trip.index) == ("ee_velocity", index)
    assert trip.time == pytest.approx(0.02, abs=1.5e-3)
    assert trip.value > trip.threshold == [1.7, 2.5][index]


def test_stiffness_request_above_the_bound_trips_and_is_clamped():
    vic = make_vic(stiffness=[1000.0, 300.0])
    context = run_fixed(vic, 0.01, g=1.0, Phi_K=[1.0, 0.0, 0.0])  # k_max = 1500 on x
    trip = trip_of(vic, context)
    assert (trip.limit, trip.index, trip.value, trip.threshold) == ("stiffness", 3, 1500.0, 1000.0)
    assert vic.GetOutputPort("command").Eval(context)[COMMAND.k][3] == 1000.0


def test_damping_above_the_bound_trips():
    vic = make_vic(damping=[20.0, 25.0])  # 2√(800·Λ) is well above 20 N s/m
    trip = trip_of(vic, run_fixed(vic, 0.01))
    assert trip.limit == "damping" and trip.index >= 3 and trip.value > 20.0


@pytest.mark.parametrize("case", ["nan", "phi", "force"])
def test_bad_reflex_output_trips_while_the_gate_is_open(case):
    vic = make_vic()
    kwargs = {"nan": dict(F_ref=[np.nan, 0, 0]), "phi": dict(Phi_K=[0.5, 3.0, 0.5]),
              "force": dict(F_ref=[0.0, 0.0, -500.0])}[case]
    trip = trip_of(vic, run_fixed(vic, 0.01, g=1.0, **kwargs))
    assert trip.limit == "reflex_output" and trip.time == 0.0
    if case == "phi":
        assert (trip.value, trip.threshold) == (3.0, 1.0)
    if case == "force":
        assert (trip.value, trip.threshold) == (500.0, 100.0)
    # With the gate closed the reflex is not read: nothing trips.
    assert trip_of(vic, run_fixed(vic, 0.01, g=0.0, **kwargs)) is None


def test_the_stop_is_latched_and_holds_the_pose_at_the_trip():
    vic = make_vic()
    context = run_fixed(vic, 0.025, target_offset=(0.05, 0, 0), wrench=[0, 0, 0, 0, 0, 150.0])
    assert trip_of(vic, context).limit == "cartesian_force"
    vic.GetInputPort("wrench").FixValue(context, np.zeros(6))  # the cause goes away
    Simulator(vic, context).AdvanceTo(0.05)
    trip = trip_of(vic, context)
    assert trip.limit == "cartesian_force" and trip.time == pytest.approx(0.02, abs=1.5e-3)
    # The target is the pose at the trip (here: where the arm is), not the 5 cm offset.
    hold = vic.GetOutputPort("torque").Eval(context)
    free = make_vic()
    still = run_fixed(free, 0.0, target_offset=(0.0, 0, 0))
    np.testing.assert_allclose(hold, free.GetOutputPort("torque").Eval(still), atol=1e-9)


def test_disabled_safety_is_the_plain_controller():
    vic = VariableImpedanceController(PLANT, TCP, VicParams(), READY_POSITIONS,
                                      safety=SafetyLimits(enabled=False), period=DT)
    assert not vic.supervised and not vic.HasInputPort("wrench")


def test_limits_are_named_in_errors():
    with pytest.raises(ValueError, match=r"controllers\.safety\.torque_rate = -1.*> 0"):
        SafetyLimits(torque_rate=-1)
    with pytest.raises(ValueError, match=r"controllers\.safety\.joint_torque = \[1, 2\].*7 values"):
        SafetyLimits(joint_torque=[1, 2])
    with pytest.raises(ValueError, match=r"period = the plant step"):
        VariableImpedanceController(PLANT, TCP, VicParams(), READY_POSITIONS,
                                    safety=SafetyLimits())
    assert set(LIMITS) == {"joint_torque", "torque_rate", "cartesian_force", "ee_velocity",
                           "stiffness", "damping", "reflex_output"}


# --- the safe stop in closed loop ----------------------------------------------------------------
class StepWrench(LeafSystem):
    """Force along −z (a press): `before` N until `t_step`, then `after` N."""

    def __init__(self, before, after, t_step):
        super().__init__()
        self._v = (before, after, t_step)
        self.DeclareVectorOutputPort("wrench", 6, self._calc)

    def _calc(self, context, output):
        before, after, t_step = self._v
        output.SetFromVector([0, 0, 0, 0, 0, before if context.get_time() < t_step else after])


def test_safe_stop_ramps_the_gate_to_zero_and_holds_the_pose():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=DT), builder)
    arm, _, _ = add_arm_with_hand(plant, "arm", X_BASE)
    plant.Finalize()
    vic = builder.AddSystem(make_vic())
    gate_params = ContactGateParams()
    gate = builder.AddSystem(ContactGate(gate_params))
    wrench = builder.AddSystem(StepWrench(20.0, 150.0, 0.4))  # contact, then over the limit
    builder.Connect(plant.get_state_output_port(arm), vic.GetInputPort("state"))
    builder.Connect(vic.GetOutputPort("torque"), plant.get_actuation_input_port(arm))
    builder.Connect(wrench.get_output_port(), gate.GetInputPort("wrench"))
    builder.Connect(wrench.get_output_port(), vic.GetInputPort("wrench"))
    builder.Connect(gate.GetOutputPort("gate"), vic.GetInputPort("gate"))
    builder.Connect(gate.GetOutputPort("contact_force"), vic.GetInputPort("contact_force"))
    builder.Connect(vic.GetOutputPort("safe_stop"), gate.GetInputPort("inhibit"))
    start = tcp_pose(READY_POSITIONS)
    away = tcp_pose(READY_POSITIONS, (0.0, 0.0, 0.08))  # the reflex pulls 8 cm up
    for name, value in dict(pose_target=start, x_reflex=away, F_ref=np.zeros(3),
                            Phi_K=np.full(3, 0.5)).items():
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), vic.GetInputPort(name))
    g_log = LogVectorOutput(gate.GetOutputPort("gate"), builder, publish_period=DT)
    tcp_log = LogVectorOutput(vic.GetOutputPort("command"), builder, publish_period=DT)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), arm, READY_POSITIONS)
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(1.0)
    trip = trip_of(vic, vic.GetMyContextFromRoot(context))
    assert trip.limit == "cartesian_force" and trip.time == pytest.approx(0.42, abs=1.5e-3)
    t, g = g_log.FindLog(context).sample_times(), g_log.FindLog(context).data()[0]
    assert g[np.searchsorted(t, 0.39)] == 1.0  # Phase II before the trip
    assert np.all(g[t >= trip.time + gate_params.ramp_time + 2 * DT] == 0.0)  # ramped to 0 ...
    assert np.abs(np.diff(g)).max() <= gate_params.max_gate_step + 1e-12  # ... without a step
    z = tcp_log.FindLog(context).data()[COMMAND.offset("pose") + 2]  # TCP z
    z_trip = z[np.searchsorted(t, trip.time)]
    assert z[np.searchsorted(t, 0.39)] - z[0] > 0.03  # the reflex had lifted it
    assert np.abs(z[t > trip.time] - z_trip).max() < 0.01  # held where it was at the trip


# --- property tests ------------------------------------------------------------------------------
finite = dict(allow_nan=False, allow_infinity=False)
vec = lambda n, lo, hi: st.lists(st.floats(lo, hi, **finite), min_size=n, max_size=n)  # noqa: E731


@settings(max_examples=60, deadline=None)
@given(dq=vec(7, -0.5, 0.5), v=vec(7, -1.0, 1.0), offset=vec(3, -0.3, 0.3), g=st.floats(0, 1),
       phi=vec(3, -1.0, 2.0), F=vec(3, -200.0, 200.0), reflex_offset=vec(3, -0.3, 0.3),
       wrench=vec(6, -200.0, 200.0))
def test_property_torques_finite_within_limits_and_rate(dq, v, offset, g, phi, F, reflex_offset,
                                                        wrench):
    vic = make_vic()
    state = np.r_[READY_POSITIONS + dq, v]
    context = run_fixed(vic, 0.003, state=state, target_offset=offset, g=g, Phi_K=phi, F_ref=F,
                        x_reflex=tcp_pose(state[:7], reflex_offset), wrench=wrench)
    tau = vic.GetOutputPort("torque").Eval(context)
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= TORQUE_LIMIT + 1e-12)
    before = np.array(tau)
    Simulator(vic, context).AdvanceTo(0.004)
    after = vic.GetOutputPort("torque").Eval(context)
    assert np.abs(after - before).max() <= 1000.0 * DT + 1e-9
    k = vic.GetOutputPort("stiffness").Eval(context)
    assert np.all(k[3:] <= 3000.0) and np.all(k[:3] <= 300.0) and np.all(k >= 0)


@settings(max_examples=40, deadline=None)
@given(g=st.floats(0.0, 1.0), bad=st.sampled_from([np.nan, np.inf, 1e300]))
def test_property_unsupervised_vic_never_outputs_non_finite_torque(g, bad):
    vic = VariableImpedanceController(PLANT, TCP, VicParams(), READY_POSITIONS)
    context = vic.CreateDefaultContext()
    target = tcp_pose(READY_POSITIONS, (0.02, 0, 0))
    for name, value in dict(state=np.r_[READY_POSITIONS, np.zeros(7)], pose_target=target,
                            x_reflex=target, F_ref=[bad, 0, 0], Phi_K=[0.5, bad, 0.5],
                            gate=[g], contact_force=np.zeros(3)).items():
        vic.GetInputPort(name).FixValue(context, np.asarray(value, float))
    tau = vic.GetOutputPort("torque").Eval(context)
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= TORQUE_LIMIT)


# --- the reflex before its first update ----------------------------------------------------------
@pytest.mark.parametrize("supervised", [False, True])
def test_zero_x_reflex_with_an_open_gate_runs_on_the_pose_target(supervised):
    """An ungated variant (g = 1 from t = 0) meets the GRU's all-zero outputs before its first
    update: the VIC must not raise, and uses the pose target in place of x_reflex."""
    vic = make_vic() if supervised else VariableImpedanceController(PLANT, TCP, VicParams(),
                                                                    READY_POSITIONS)
    context = vic.CreateDefaultContext()
    target = tcp_pose(READY_POSITIONS, (0.02, 0, 0))
    inputs = dict(state=np.r_[READY_POSITIONS, np.zeros(7)], pose_target=target,
                  x_reflex=np.zeros(9), F_ref=np.zeros(3), Phi_K=np.zeros(3), gate=[1.0],
                  contact_force=np.zeros(3))
    for name, value in inputs.items():
        vic.GetInputPort(name).FixValue(context, value)
    if supervised:
        vic.GetInputPort("wrench").FixValue(context, np.zeros(6))
    tau = vic.GetOutputPort("torque").Eval(context)
    vic.GetInputPort("x_reflex").FixValue(context, target)
    np.testing.assert_allclose(tau, vic.GetOutputPort("torque").Eval(context), atol=1e-12)
    assert math.isfinite(tau.sum())
