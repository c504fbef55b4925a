"""Tests of ContactGate: hysteresis, debounce, filter, slope-bounded ramp, errors, ports."""

import math

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from unireflex_drake.systems.contact_gate import STATE_SIZE, ContactGate, ContactGateParams, smoothstep

H = 0.001  # default period
TOL = 1e-12


def wrenches_from_fz(fz) -> np.ndarray:
    """(N, 6) wrenches with force fz along world z and nothing else."""
    fz = np.asarray(fz, float)
    w = np.zeros((fz.size, 6))
    w[:, 5] = fz
    return w


def step_gate(gate: ContactGate, wrenches, context=None):
    """Runs one periodic update per row of `wrenches` (N, 6); update k happens at t = k·period.

    Returns (context, dict of (N,) arrays of every output after each update). The gate before the
    first update (g = 0) is returned as "g0".
    """
    wrenches = np.atleast_2d(np.asarray(wrenches, float))
    if context is None:
        context = gate.CreateDefaultContext()
    port = gate.GetInputPort("wrench")
    out = {name: gate.GetOutputPort(name) for name in ("gate", "in_contact", "filtered_force")}
    g0 = out["gate"].Eval(context)[0]
    k0 = round(context.get_time() / gate.params.period)
    logs = {name: np.empty(len(wrenches)) for name in out}
    for k, w in enumerate(wrenches):
        context.SetTime((k0 + k) * gate.params.period)
        port.FixValue(context, w)
        context.SetDiscreteState(gate.EvalUniquePeriodicDiscreteUpdate(context))
        for name, o in out.items():
            logs[name][k] = o.Eval(context)[0]
    logs["g0"] = g0
    return context, logs


def transitions(x) -> int:
    return int(np.count_nonzero(np.diff(x)))


def sign_changes(g, g0=0.0) -> int:
    dg = np.diff(np.r_[g0, g])
    s = np.sign(dg[dg != 0.0])
    return int(np.count_nonzero(np.diff(s)))


def slopes(logs) -> np.ndarray:
    return np.abs(np.diff(np.r_[logs["g0"], logs["gate"]]))


# --- chatter -------------------------------------------------------------------------------------
def band_mid(p: ContactGateParams) -> float:
    return 0.5 * (p.force_on + p.force_off)


# (threshold the noise is centred on, noise std [N], start in contact)
CHATTER_CASES = {
    "force_on": (lambda p: p.force_on, 1.0, False),
    "force_off": (lambda p: p.force_off, 1.0, True),
    # Wide noise that crosses both thresholds: hysteresis alone is not enough, debounce is needed.
    "band_mid_wide": (band_mid, 3.0, False),
}


def noisy_run(p: ContactGateParams, case: str, seed: int = 0):
    level, sigma, start_in_contact = CHATTER_CASES[case]
    gate = ContactGate(p)
    noisy = level(p) + np.random.default_rng(seed).normal(0.0, sigma, int(2.0 / H))  # 2 s, 1 kHz
    context, c0 = None, 0.0
    if start_in_contact:  # settle into contact (flag 1, g = 1) first
        context, pre = step_gate(gate, wrenches_from_fz(np.full(500, 20.0)))
        assert pre["in_contact"][-1] == 1.0 and pre["gate"][-1] == 1.0
        c0 = 1.0
    _, logs = step_gate(gate, wrenches_from_fz(noisy), context)
    crossings = int(np.count_nonzero(np.diff(noisy > level(p))))
    return crossings, transitions(np.r_[c0, logs["in_contact"]]), sign_changes(logs["gate"], logs["g0"])


@pytest.mark.parametrize("case", CHATTER_CASES)
def test_no_chatter_on_noisy_wrench_around_threshold(case):
    p = ContactGateParams()
    crossings, flips, g_reversals = noisy_run(p, case)
    assert crossings > 500  # the raw signal really crosses its level: a comparator would chatter
    assert flips <= 1
    assert g_reversals == 0  # at most one flip from a settled s: g moves one way only


@pytest.mark.parametrize("case, changes", [
    ("force_on", dict(force_off=5.0 - 1e-6, debounce_on=0.0, debounce_off=0.0,
                      filter_time_constant=0.0, ramp_time=0.01)),
    ("band_mid_wide", dict(debounce_on=0.0, debounce_off=0.0)),
])
def test_chatter_detector_is_sensitive(case, changes):
    """With the protection removed the same noise does make the flag (and g) chatter."""
    _, flips, g_reversals = noisy_run(ContactGateParams(**changes), case)
    assert flips > 10 and g_reversals > 5


# --- slope bound and range -----------------------------------------------------------------------
@pytest.mark.parametrize("ramp_time", [0.2, 0.01, H])
def test_slope_bound_and_range_on_random_input(ramp_time):
    p = ContactGateParams(ramp_time=ramp_time, debounce_on=0.005, debounce_off=0.005)
    rng = np.random.default_rng(1)
    # Random levels in [0, 40] N held for 1-400 ms, plus noise, with random directions.
    pieces = []
    while sum(len(x) for x in pieces) < 4000:
        pieces.append(np.full(rng.integers(1, 400), rng.uniform(0.0, 40.0)))
    magnitude = np.concatenate(pieces)[:4000] + rng.normal(0.0, 2.0, 4000)
    directions = rng.normal(size=(4000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    wrenches = np.hstack([rng.normal(0.0, 5.0, (4000, 3)), magnitude[:, None] * directions])
    _, logs = step_gate(ContactGate(p), wrenches)
    g = logs["gate"]
    assert np.all(g >= 0.0) and np.all(g <= 1.0)
    assert slopes(logs).max() <= p.max_gate_step + TOL
    assert p.max_gate_step == pytest.approx(1.5 * H / ramp_time)
    # The input exercised the gate: both ends reached, and the bound is nearly attained.
    assert g.min() == 0.0 and g.max() == 1.0
    if ramp_time > H:
        assert slopes(logs).max() > 0.9 * p.max_gate_step


def test_smoothstep_shape():
    s = np.linspace(0.0, 1.0, 100001)
    g = smoothstep(s)
    assert g[0] == 0.0 and g[-1] == 1.0 and np.all(np.diff(g) >= 0.0)
    assert np.max(np.diff(g) / np.diff(s)) == pytest.approx(1.5, rel=1e-6)


# --- hysteresis ----------------------------------------------------------------------------------
@pytest.mark.parametrize("in_band", [2.6, 3.75, 4.9])
def test_hysteresis_force_in_band_keeps_flag(in_band):
    p = ContactGateParams()
    assert p.force_off < in_band < p.force_on
    gate = ContactGate(p)
    # Free: a force inside the band never engages.
    _, free = step_gate(gate, wrenches_from_fz(np.full(1000, in_band)))
    assert np.all(free["in_contact"] == 0.0) and np.all(free["gate"] == 0.0)
    # In contact: dropping into the band never releases.
    context, pre = step_gate(gate, wrenches_from_fz(np.full(300, 20.0)))
    assert pre["in_contact"][-1] == 1.0
    _, held = step_gate(gate, wrenches_from_fz(np.full(1000, in_band)), context)
    assert np.all(held["in_contact"] == 1.0) and held["gate"][-1] == 1.0


def test_leaving_the_band_flips_the_flag():
    p = ContactGateParams()
    gate = ContactGate(p)
    context, on = step_gate(gate, wrenches_from_fz(np.full(300, p.force_on + 0.5)))
    assert on["in_contact"][-1] == 1.0
    _, off = step_gate(gate, wrenches_from_fz(np.full(300, p.force_off - 0.5)), context)
    assert off["in_contact"][-1] == 0.0


# --- debounce ------------------------------------------------------------------------------------
def test_spike_shorter_than_debounce_on_does_not_trigger():
    p = ContactGateParams(filter_time_constant=0.0)
    gate = ContactGate(p)
    n_d = round(p.debounce_on / H)  # 20 updates
    short = np.r_[np.zeros(10), np.full(n_d - 1, 50.0), np.zeros(300)]
    _, logs = step_gate(gate, wrenches_from_fz(short))
    assert np.all(logs["in_contact"] == 0.0) and np.all(logs["gate"] == 0.0)
    # Repeated short spikes with brief gaps restart the timer each time.
    burst = np.tile(np.r_[np.full(n_d - 2, 50.0), 0.0], 20)
    _, logs = step_gate(gate, wrenches_from_fz(burst))
    assert np.all(logs["in_contact"] == 0.0)
    # Sensitivity: a spike spanning debounce_on does trigger.
    long = np.r_[np.zeros(10), np.full(n_d + 1, 50.0), np.zeros(10)]
    _, logs = step_gate(gate, wrenches_from_fz(long))
    assert logs["in_contact"].max() == 1.0


def test_default_filter_rejects_a_10ms_spike():
    _, logs = step_gate(ContactGate(), wrenches_from_fz(np.r_[np.full(10, 50.0), np.zeros(200)]))
    assert logs["filtered_force"].max() > 5.0  # the spike did cross force_on after filtering
    assert np.all(logs["in_contact"] == 0.0)


def test_dip_shorter_than_debounce_off_keeps_contact():
    p = ContactGateParams(filter_time_constant=0.0)
    gate = ContactGate(p)
    context, _ = step_gate(gate, wrenches_from_fz(np.full(300, 20.0)))
    n_d = round(p.debounce_off / H)
    _, logs = step_gate(gate, wrenches_from_fz(np.r_[np.zeros(n_d - 1), np.full(100, 20.0)]),
                        context)
    assert np.all(logs["in_contact"] == 1.0)
    _, logs = step_gate(gate, wrenches_from_fz(np.zeros(n_d + 1)), context)
    assert logs["in_contact"][-1] == 0.0


# --- step response -------------------------------------------------------------------------------
def first_time(x, value, t0=0.0) -> float:
    idx = np.flatnonzero(x >= value)
    assert idx.size, f"never reached {value}"
    return t0 + idx[0] * H


@pytest.mark.parametrize("filter_time_constant", [0.0, 0.005])
def test_step_gives_contact_after_debounce_and_full_gate_after_ramp(filter_time_constant):
    p = ContactGateParams(filter_time_constant=filter_time_constant)
    force, k_step = 20.0, 100
    _, logs = step_gate(ContactGate(p), wrenches_from_fz(np.r_[np.zeros(k_step), np.full(600, force)]))
    t_step = k_step * H
    # The low-pass crosses force_on τ·ln(F / (F − force_on)) after the step.
    t_cross = filter_time_constant * math.log(force / (force - p.force_on))
    t_contact = first_time(logs["in_contact"], 1.0)
    assert t_contact == pytest.approx(t_step + t_cross + p.debounce_on, abs=H + 1e-9)
    assert np.all(logs["in_contact"][round(t_contact / H):] == 1.0)
    assert np.all(logs["gate"][: round(t_contact / H)] == 0.0)
    t_full = first_time(logs["gate"], 1.0)
    assert t_full - t_contact == pytest.approx(p.ramp_time, abs=H + 1e-9)
    assert np.all(logs["gate"][round(t_full / H):] == 1.0)
    # g follows smoothstep of the ramp phase: 1/2 halfway, 0.15625 (not 0.25) a quarter through.
    for frac in (0.25, 0.5):
        k = round((t_contact + frac * p.ramp_time) / H)
        assert logs["gate"][k] == pytest.approx(smoothstep(frac), abs=2 * p.max_gate_step)


def test_step_response_in_a_simulated_diagram():
    """TrajectorySource → ContactGate → VectorLogSink, stepped by the Simulator."""
    p = ContactGateParams(filter_time_constant=0.0)
    t_step, force = 0.1005, 20.0  # between updates: the first update to see it is at 0.101 s
    builder = DiagramBuilder()
    values = np.zeros((6, 3))
    values[5, 1:] = force
    source = builder.AddSystem(TrajectorySource(
        PiecewisePolynomial.ZeroOrderHold([0.0, t_step, 10.0], values)))
    gate = builder.AddSystem(ContactGate(p, name="left.contact_gate"))
    builder.Connect(source.get_output_port(), gate.GetInputPort("wrench"))
    contact_log = LogVectorOutput(gate.GetOutputPort("in_contact"), builder, H)
    gate_log = LogVectorOutput(gate.GetOutputPort("gate"), builder, H)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.5)
    context = simulator.get_context()
    c = contact_log.FindLog(context)
    g = gate_log.FindLog(context)
    t_contact = c.sample_times()[np.flatnonzero(c.data()[0] == 1.0)[0]]
    assert t_contact == pytest.approx(0.101 + p.debounce_on, abs=H + 1e-9)
    t_full = g.sample_times()[np.flatnonzero(g.data()[0] == 1.0)[0]]
    assert t_full - t_contact == pytest.approx(p.ramp_time, abs=H + 1e-9)
    assert np.abs(np.diff(g.data()[0])).max() <= p.max_gate_step + TOL
    assert gate.get_name() == "left.contact_gate"


# --- detection signal ----------------------------------------------------------------------------
def test_axis_weights_select_the_detection_axes():
    p = ContactGateParams(axis_weights=(0.0, 0.0, 1.0))
    lateral = np.zeros((300, 6))
    lateral[:, 3] = 30.0  # f_x
    lateral[:, 0:3] = 30.0  # torques are never used
    _, logs = step_gate(ContactGate(p), lateral)
    assert np.all(logs["filtered_force"] == 0.0) and np.all(logs["in_contact"] == 0.0)
    _, logs = step_gate(ContactGate(p), wrenches_from_fz(np.full(300, -30.0)))
    assert logs["filtered_force"][-1] == pytest.approx(30.0) and logs["in_contact"][-1] == 1.0
    # Weighted norm: ‖diag(1, 2, 0.5)·(3, 4, 12)‖ = ‖(3, 8, 6)‖ = √109.
    w = np.zeros((2000, 6))
    w[:, 3:] = (3.0, 4.0, 12.0)
    _, logs = step_gate(ContactGate(ContactGateParams(axis_weights=[1, 2, 0.5])), w)
    assert logs["filtered_force"][-1] == pytest.approx(math.sqrt(109.0), rel=1e-9)


def test_filter_is_first_order_low_pass():
    p = ContactGateParams(filter_time_constant=0.01)
    _, logs = step_gate(ContactGate(p), wrenches_from_fz(np.full(50, 1.0)))
    k = np.arange(1, 51)
    np.testing.assert_allclose(logs["filtered_force"], 1.0 - np.exp(-k * H / 0.01), rtol=1e-12)


def test_state_lives_in_the_context():
    gate = ContactGate()
    _, logs = step_gate(gate, wrenches_from_fz(np.full(400, 20.0)))
    assert logs["gate"][-1] == 1.0
    fresh = gate.CreateDefaultContext()
    gate.GetInputPort("wrench").FixValue(fresh, wrenches_from_fz([20.0])[0])
    assert gate.GetOutputPort("gate").Eval(fresh)[0] == 0.0  # outputs read the state only
    assert gate.GetOutputPort("in_contact").Eval(fresh)[0] == 0.0
    assert gate.GetOutputPort("filtered_force").Eval(fresh)[0] == 0.0


# --- property test -------------------------------------------------------------------------------
params_strategy = st.builds(
    lambda period, on, off_frac, d_on, d_off, ramp_periods, tau, w: ContactGateParams(
        period=period, force_on=on, force_off=on * off_frac, debounce_on=d_on,
        debounce_off=d_off, ramp_time=period * ramp_periods, filter_time_constant=tau,
        axis_weights=w),
    period=st.sampled_from([0.0005, 0.001, 0.002, 0.01]),
    on=st.floats(0.5, 30.0),
    off_frac=st.floats(0.05, 0.95),
    d_on=st.floats(0.0, 0.01),
    d_off=st.floats(0.0, 0.01),
    ramp_periods=st.floats(1.0, 50.0),
    tau=st.floats(0.0, 0.01),
    w=st.tuples(*[st.floats(0.0, 2.0)] * 2, st.floats(0.1, 2.0)),
)
bounded = st.floats(-200.0, 200.0, allow_nan=False, allow_infinity=False)
held_wrench = st.tuples(st.lists(bounded, min_size=6, max_size=6), st.integers(1, 40))


@settings(max_examples=100, deadline=None)
@given(p=params_strategy, sequence=st.lists(held_wrench, min_size=1, max_size=20))
def test_property_gate_in_range_and_slope_bounded(p, sequence):
    wrenches = np.concatenate([np.tile(w, (n, 1)) for w, n in sequence])
    _, logs = step_gate(ContactGate(p), wrenches)
    g = logs["gate"]
    assert np.all(g >= 0.0) and np.all(g <= 1.0)
    assert slopes(logs).max() <= 1.5 * p.period / p.ramp_time + TOL
    assert set(np.unique(logs["in_contact"])) <= {0.0, 1.0}
    assert np.all(np.isfinite(logs["filtered_force"])) and np.all(logs["filtered_force"] >= 0.0)


@settings(max_examples=60, deadline=None)
@given(p=params_strategy, sequence=st.lists(
    st.tuples(st.lists(bounded, min_size=6, max_size=6), st.integers(1, 40), st.booleans(),
              st.booleans()), min_size=1, max_size=20))
def test_property_gate_with_inhibit_and_dead_sensor_in_range_and_slope_bounded(p, sequence):
    """Hold mode: NaN samples (a dead sensor) and the safe stop's inhibit anywhere in the input
    keep g in [0, 1] with the same slope bound, and inhibit never lets g rise."""
    p.on_nonfinite_wrench = "hold"
    gate = ContactGate(p)
    context = gate.CreateDefaultContext()
    g_prev, k = 0.0, 0
    for w, n, nan, inhibit in sequence:
        gate.GetInputPort("inhibit").FixValue(context, [1.0 if inhibit else 0.0])
        gate.GetInputPort("wrench").FixValue(context, np.full(6, np.nan) if nan else w)
        for _ in range(n):
            context.SetTime(k * p.period)
            context.SetDiscreteState(gate.EvalUniquePeriodicDiscreteUpdate(context))
            g = gate.GetOutputPort("gate").Eval(context)[0]
            assert 0.0 <= g <= 1.0 and abs(g - g_prev) <= p.max_gate_step + TOL
            assert not (inhibit and g > g_prev)
            g_prev, k = g, k + 1


def test_inhibit_ramps_an_open_gate_down_and_keeps_it_shut():
    p = ContactGateParams()
    gate = ContactGate(p)
    context, logs = step_gate(gate, wrenches_from_fz(np.full(400, 20.0)))
    assert logs["gate"][-1] == 1.0
    gate.GetInputPort("inhibit").FixValue(context, [1.0])
    _, logs = step_gate(gate, wrenches_from_fz(np.full(400, 20.0)), context)
    n = int(round(p.ramp_time / p.period))
    assert logs["gate"][n - 2] > 0.0 and np.all(logs["gate"][n:] == 0.0)
    assert np.all(logs["in_contact"] == 0.0)


def test_hold_mode_counts_nonfinite_samples_and_keeps_the_state():
    gate = ContactGate(ContactGateParams(on_nonfinite_wrench="hold"))
    context, logs = step_gate(gate, wrenches_from_fz(np.full(400, 20.0)))
    before = context.get_discrete_state(0).value()[:4].copy()
    context, _ = step_gate(gate, wrenches_from_fz(np.full(30, np.nan)), context)
    x = context.get_discrete_state(0).value()
    np.testing.assert_array_equal(x[:4], before)
    assert x[4] == 30 and x[5] == pytest.approx(0.399)  # step_gate resumes at the last time


# --- errors --------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("index", [0, 5])
def test_nonfinite_wrench_raises(bad, index):
    gate = ContactGate()
    context = gate.CreateDefaultContext()
    context.SetTime(0.123)
    w = np.zeros(6)
    w[index] = bad
    gate.GetInputPort("wrench").FixValue(context, w)
    with pytest.raises(RuntimeError, match=r"'wrench'.*(nan|inf).*t=0\.123"):
        gate.EvalUniquePeriodicDiscreteUpdate(context)


def test_nan_wrench_raises_through_the_simulator():
    gate = ContactGate()
    simulator = Simulator(gate)
    context = simulator.get_mutable_context()
    gate.GetInputPort("wrench").FixValue(context, wrenches_from_fz([1.0])[0])
    simulator.AdvanceTo(0.05)
    gate.GetInputPort("wrench").FixValue(context, wrenches_from_fz([np.nan])[0])
    with pytest.raises(RuntimeError, match=r"contact_gate: input port 'wrench'.*nan.*t=0\.05"):
        simulator.AdvanceTo(0.1)


@pytest.mark.parametrize("field, value", [
    ("period", 0.0), ("period", -0.001), ("period", math.nan), ("period", math.inf),
    ("force_on", 0.0), ("force_on", -1.0), ("force_on", "five"),
    ("force_off", 0.0), ("force_off", 5.0), ("force_off", 6.0),
    ("debounce_on", -0.01), ("debounce_off", math.nan), ("debounce_on", True),
    ("ramp_time", 0.0), ("ramp_time", 0.0005),
    ("filter_time_constant", -0.001),
    ("axis_weights", (1.0, 1.0)), ("axis_weights", (1.0, -1.0, 1.0)), ("axis_weights", (0, 0, 0)),
    ("axis_weights", (1.0, math.nan, 1.0)), ("axis_weights", 1.0),
])
def test_invalid_params_raise_value_error(field, value):
    with pytest.raises(ValueError, match=field) as info:
        ContactGateParams(**{field: value})
    assert f"{field}={value!r}" in str(info.value)  # names the value...
    assert "must" in str(info.value)  # ...and what was expected


def test_conflicting_params_name_both_values():
    with pytest.raises(ValueError, match=r"force_off=6\.0.*5\.0"):
        ContactGateParams(force_on=5.0, force_off=6.0)
    with pytest.raises(ValueError, match=r"ramp_time=0\.001.*period=0\.01"):
        ContactGateParams(period=0.01, ramp_time=0.001)


@pytest.mark.parametrize("size", [0, 3, 5, 7])
def test_wrong_size_input_raises(size):
    gate = ContactGate()
    context = gate.CreateDefaultContext()
    with pytest.raises(RuntimeError, match="wrench"):
        gate.GetInputPort("wrench").FixValue(context, np.zeros(size))


# --- construction, ports, config -----------------------------------------------------------------
def test_ports_names_sizes_and_name():
    gate = ContactGate()
    assert gate.get_name() == "contact_gate"
    assert ContactGate(name="right.contact_gate").get_name() == "right.contact_gate"
    assert gate.num_input_ports() == 2 and gate.GetInputPort("wrench").size() == 6
    assert gate.GetInputPort("inhibit").size() == 1
    assert [(gate.get_output_port(i).get_name(), gate.get_output_port(i).size())
            for i in range(gate.num_output_ports())] == [
        ("gate", 1), ("contact_force", 3), ("in_contact", 1), ("filtered_force", 1)]
    assert not gate.HasAnyDirectFeedthrough()
    context = gate.CreateDefaultContext()
    # the state, g and the low-passed contact force (both state output ports)
    assert context.num_discrete_state_groups() == 3
    assert context.get_discrete_state(0).size() == STATE_SIZE == 6
    assert context.get_discrete_state(1).size() == 1
    assert context.get_discrete_state(2).size() == 3
    assert gate.GetUniquePeriodicDiscreteUpdateAttribute().period_sec() == H
    assert ContactGate(ContactGateParams(period=0.002)).GetUniquePeriodicDiscreteUpdateAttribute(
        ).period_sec() == 0.002
    with pytest.raises(TypeError):
        ContactGate({"force_on": 5.0})


def test_params_are_coerced():
    p = ContactGateParams(force_on=6, axis_weights=[0, 0, 1])
    assert p.force_on == 6.0 and isinstance(p.force_on, float)
    assert p.axis_weights == [0.0, 0.0, 1.0]


def test_params_load_from_yaml_and_are_revalidated_by_the_gate():
    p = yaml_load_typed(schema=ContactGateParams,
                        data="force_on: 8\naxis_weights: [0, 0, 1]\nramp_time: 0.1\n")
    assert p == ContactGateParams(force_on=8.0, axis_weights=[0.0, 0.0, 1.0], ramp_time=0.1)
    with pytest.raises(RuntimeError, match="force_of"):
        yaml_load_typed(schema=ContactGateParams, data="force_of: 1.0\n")
    bad = yaml_load_typed(schema=ContactGateParams, data="force_off: 9.0\n")  # no check yet
    with pytest.raises(ValueError, match="force_off"):
        ContactGate(bad)
