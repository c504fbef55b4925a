"""Gate arming: the gate is held off at start-up, around grasp changes and on a safe stop."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from unireflex_drake.systems.contact_gate import ContactGate, ContactGateParams


def _simulate(gripper_breaks, gripper_values, force, duration, stop_at=None, **params):
    """Grasp status (ZOH), a constant wrist force, a safe stop from `stop_at`: g(t), held off(t)."""
    p = ContactGateParams(**params)
    builder = DiagramBuilder()
    gate = builder.AddSystem(ContactGate(p, arming=True))
    grip = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        gripper_breaks, np.atleast_2d(gripper_values))))
    wrench = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        [0.0, duration + 1.0], np.array([[0, 0, 0, 0, 0, force]] * 2).T)))
    stop = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        [0.0, stop_at or duration + 1.0, duration + 2.0], np.array([[0.0, 1.0 if stop_at else 0.0, 1.0]]))))
    builder.Connect(grip.get_output_port(), gate.GetInputPort("held"))
    builder.Connect(stop.get_output_port(), gate.GetInputPort("inhibit"))
    builder.Connect(wrench.get_output_port(), gate.GetInputPort("wrench"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    times, g, inhibit = np.arange(0.0, duration, 0.01), [], []
    for t in times:
        simulator.AdvanceTo(t)
        g.append(gate.GetOutputPort("gate").Eval(gate.GetMyContextFromRoot(context))[0])
        inhibit.append(gate.GetOutputPort("held_off").Eval(gate.GetMyContextFromRoot(context))[0])
    return times, np.array(g), np.array(inhibit)


def test_start_up_and_grasp_changes_hold_the_gate_off():
    # 20 N throughout; the grasp closes at 1.5 s and opens at 2.5 s.
    t, g, inhibit = _simulate([0.0, 1.5, 2.5, 10.0], [[0.0, 1.0, 0.0, 0.0]], 20.0, 3.5,
                              arm_after=1.0, grasp_settle=0.3)
    expected = (t < 1.0) | ((t >= 1.5) & (t < 1.8)) | ((t >= 2.5) & (t < 2.8))
    mismatch = np.flatnonzero((inhibit > 0.5) != expected)
    assert np.all(np.abs(t[mismatch] - np.round(t[mismatch], 1)) < 0.0015), t[mismatch]  # at edges only
    assert np.all(g[t < 1.0] == 0.0)  # 20 N from t = 0, yet no contact before arming
    assert g[np.searchsorted(t, 1.45)] > 0.99  # armed at 1.0 s: contact, ramp 0.2 s
    assert g[np.searchsorted(t, 1.75)] < g[np.searchsorted(t, 1.5)]  # ramps down after the grasp
    assert g[np.searchsorted(t, 2.45)] > 0.99


def test_a_grasp_held_from_the_start_is_not_a_change():
    t, g, inhibit = _simulate([0.0, 10.0], [[1.0, 1.0]], 20.0, 1.5, arm_after=0.2, grasp_settle=0.3)
    assert np.all(inhibit[t >= 0.21] == 0.0) and g[-1] == 1.0


def test_safe_stop_inhibits_for_good():
    t, g, inhibit = _simulate([0.0, 10.0], [[0.0, 0.0]], 20.0, 2.5, stop_at=1.6, arm_after=0.5)
    assert g[np.searchsorted(t, 1.55)] > 0.99
    assert np.all(inhibit[t >= 1.62] == 1.0) and g[-1] == 0.0


def test_arming_times_are_validated():
    with pytest.raises(ValueError, match="arm_after"):
        ContactGateParams(arm_after=-1.0)
    with pytest.raises(ValueError, match="grasp_settle"):
        ContactGateParams(grasp_settle=float("nan"))


def test_contact_force_output_is_the_low_passed_force_with_the_held_load_taken_out():
    """The VIC's bound on F_ref reads this port: while held, the 4.9 N of a held 0.5 kg object is
    not contact; y_k = y_{k-1} + α(f_k − y_{k-1}) reaches f·(1 − (1 − α)^k) after k updates."""
    p = ContactGateParams(filter_time_constant=0.01)
    held_weight = (0.0, 0.0, -4.905)
    gate = ContactGate(p, arming=True, held_weight=held_weight)
    context = gate.CreateDefaultContext()
    force = np.array([3.0, -1.0, -4.905 + 2.0])  # 2 N of contact on top of the held weight
    gate.GetInputPort("wrench").FixValue(context, np.r_[np.zeros(3), force])
    gate.GetInputPort("held").FixValue(context, [1.0])
    simulator = Simulator(gate, context)
    simulator.AdvanceTo(0.0205)  # updates at 0, 1, …, 20 ms: 21 of them
    alpha = -np.expm1(-p.period / p.filter_time_constant)
    expected = (force - held_weight) * (1.0 - (1.0 - alpha) ** 21)
    np.testing.assert_allclose(gate.GetOutputPort("contact_force").Eval(context), expected,
                               rtol=1e-12)
    gate.GetInputPort("held").FixValue(context, [0.0])  # released: the whole reading is contact
    simulator.AdvanceTo(0.5)
    np.testing.assert_allclose(gate.GetOutputPort("contact_force").Eval(context), force, atol=1e-9)
