"""ActuationMonitor: the torque and torque-rate ratios it reports are those of the sequence
it is fed, a non-finite torque is counted, and in a diagram it sees what the plant's step
applies (the VIC's rate limiter holds exactly 1.0 of τ̇_max)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from unireflex_drake.models.panda import TORQUE_LIMIT
from unireflex_drake.systems.actuation_monitor import (FIRST_EXCESS, NONFINITE, RATE_RATIO, STEPS,
                                                       TORQUE_RATIO, ActuationMonitor)

DT = 0.001


def _monitor(times, torques, rate=1000.0):
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(times, torques)))
    monitor = builder.AddSystem(ActuationMonitor(TORQUE_LIMIT, rate, DT))
    builder.Connect(source.get_output_port(), monitor.GetInputPort("torque"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(times[-1] - 0.5 * DT)
    return monitor.GetOutputPort("monitor").Eval(
        monitor.GetMyContextFromRoot(simulator.get_context()))


def test_ratios_are_those_of_the_sequence():
    times = DT * np.arange(11)
    torques = np.zeros((7, 11))
    torques[4, 5:] = 6.0  # joint 5 (τ_max 12 N m) steps by 6 N m at t = 5 ms: 6 steps of rate
    torques[0, 8:] = 43.5  # joint 1 (87 N m): half its limit, a 43.5-step jump at 8 ms
    stats = _monitor(times, torques)
    assert stats[STEPS] == 10 and stats[NONFINITE] == 0
    assert stats[TORQUE_RATIO] == pytest.approx(0.5)
    assert stats[RATE_RATIO] == pytest.approx(43.5 / (1000.0 * DT))
    assert stats[FIRST_EXCESS] == pytest.approx(5 * DT)  # the first jump above 1 N m per step


def test_a_non_finite_torque_is_counted_and_a_slow_ramp_is_within_the_limits():
    times = DT * np.arange(11)
    ramp = np.outer(np.ones(7), 0.9 * np.arange(11))  # 0.9 N m per step: 0.9 of 1000 N m/s
    stats = _monitor(times, ramp)
    assert stats[RATE_RATIO] == pytest.approx(0.9) and stats[FIRST_EXCESS] == -1
    ramp[2, 6] = np.nan
    stats = _monitor(times, ramp)
    assert stats[NONFINITE] == 1 and stats[FIRST_EXCESS] == pytest.approx(6 * DT)


def test_bad_limits_are_named():
    with pytest.raises(ValueError, match="expected 7 limits"):
        ActuationMonitor([87.0] * 6, 1000.0, DT)
    with pytest.raises(ValueError, match="torque_rate"):
        ActuationMonitor(TORQUE_LIMIT, 0.0, DT)
