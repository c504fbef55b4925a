"""The multirate timing analysis: recovered schedules, the latency chain, the budget, the plot.

Synthetic diagrams of LeafSystems with known periods and offsets first, then one small real
UniReflex diagram through ``unireflex timing`` (every simulation ≤ 0.3 s simulated)."""

import json
import math
import time

import numpy as np
import pytest
import torch
from pydrake.common import RandomDistribution
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, Gain, RandomSource, Sine, ZeroOrderHold

from unireflex_drake.analysis import (LatencyPath, Stage, analyze_latency, capture_event_declarations,
                                      chain_latency, check_schedule, compute_budget, plot_timeline,
                                      record_timing)
from unireflex_drake.cli import main
from unireflex_drake.systems.contact_gate import ContactGateParams
from unireflex_drake.scenario import load_scenario

torch.set_num_threads(1)
PNG = b"\x89PNG\r\n\x1a\n"


class Sampler(LeafSystem):
    """Samples input u into its state at (period, offset); y = the state. With `promote_at`
    it samples into a pending slot and a second event of the same period makes it active (as
    ChunkPolicy does with its latency). `sleep` / `output_sleep`: seconds of wall time its
    update / its output calc takes."""

    def __init__(self, name, period, offset, promote_at=None, sleep=0.0, output_sleep=0.0):
        super().__init__()
        self.set_name(name)
        self._sleep, self._output_sleep = sleep, output_sleep
        self.u = self.DeclareVectorInputPort("u", 1)
        self._active = self.DeclareDiscreteState(1)
        self._pending = self.DeclareDiscreteState(1)
        self.DeclareVectorOutputPort("y", 1, self._out, {self.discrete_state_ticket(self._active)})
        if promote_at is None:
            self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._sample)
        else:
            self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._sample_pending)
            self.DeclarePeriodicDiscreteUpdateEvent(period, promote_at, self._promote)

    def _sample(self, context, state):
        if self._sleep:
            time.sleep(self._sleep)
        state.set_value(self._active, self.u.Eval(context))

    def _sample_pending(self, context, state):
        state.set_value(self._pending, self.u.Eval(context))

    def _promote(self, context, state):
        state.set_value(self._active, context.get_discrete_state(self._pending).value())

    def _out(self, context, output):
        if self._output_sleep:
            time.sleep(self._output_sleep)
        output.SetFromVector(context.get_discrete_state(self._active).value())


class DeclaresOneFiresAnother(Sampler):
    """Declares a 5 ms periodic update, but also updates at every simulator step."""

    def __init__(self):
        super().__init__("sneaky", 0.005, 0.0)
        self.DeclarePerStepDiscreteUpdateEvent(self._sample)


KNOWN = {"a": (0.002, 0.0), "b": (0.005, 0.001), "busy": (0.010, 0.0), "zoh": (0.003, 0.0005)}


def build_known(capture=True):
    """src → a (2 ms) → b (5 ms, +1 ms) → two_phase (sample 4 ms at 1 ms, promote at 3 ms);
    a → busy (10 ms, 2 ms of work); a C++ ZeroOrderHold (3 ms, +0.5 ms) of a sine; a C++
    RandomSource (4 ms, not readable in pydrake)."""
    def build():
        b = DiagramBuilder()
        src = b.AddNamedSystem("src", ConstantVectorSource([1.0]))
        a = b.AddSystem(Sampler("a", *KNOWN["a"]))
        s = b.AddSystem(Sampler("b", *KNOWN["b"]))
        two = b.AddSystem(Sampler("two_phase", 0.004, 0.001, promote_at=0.003))
        busy = b.AddSystem(Sampler("busy", *KNOWN["busy"], sleep=0.002))
        sine = b.AddNamedSystem("sine", Sine(1.0, 50.0, 0.0, 1))
        zoh = b.AddNamedSystem("zoh", ZeroOrderHold(KNOWN["zoh"][0], 1, KNOWN["zoh"][1]))
        b.AddNamedSystem("noise", RandomSource(RandomDistribution.kGaussian, 1, 0.004))
        b.Connect(src.get_output_port(), a.u)
        b.Connect(a.get_output_port(), s.u)
        b.Connect(s.get_output_port(), two.u)
        b.Connect(a.get_output_port(), busy.u)
        b.Connect(sine.get_output_port(0), zoh.get_input_port())
        return b.Build()
    if not capture:
        return build(), None
    with capture_event_declarations() as declarations:
        diagram = build()
    return diagram, declarations


@pytest.fixture(scope="module")
def known():
    diagram, declarations = build_known()
    return record_timing(diagram, 0.05, declarations=declarations)


def test_capture_restores_pydrake_and_records_every_declaration():
    original = LeafSystem.DeclarePeriodicDiscreteUpdateEvent
    with capture_event_declarations() as declarations:
        system = Sampler("x", 0.004, 0.001, promote_at=0.003)
    assert LeafSystem.DeclarePeriodicDiscreteUpdateEvent is original
    events = declarations.of(system)
    assert [(e["period"], e["offset"], e["callback"]) for e in events] == [
        (0.004, 0.001, "Sampler._sample_pending"), (0.004, 0.003, "Sampler._promote")]
    assert declarations.of(Sampler("y", 0.01, 0.0)) is None  # built outside the capture


def test_recovers_every_period_and_offset_exactly(known):
    check = check_schedule(known, {name: [grid] for name, grid in KNOWN.items()}
                           | {"noise": [(0.004, 0.0)],
                              "two_phase": [(0.004, 0.001), (0.004, 0.003)]})
    assert check.ok, check.markdown()
    for name, (period, offset) in KNOWN.items():
        row = check.row(name)
        assert (row.period, row.offset) == (period, offset), row  # exact, on the ns grid
        assert row.status == "ok"
    sample, promote = check.row("two_phase", "_sample_pending"), check.row("two_phase", "_promote")
    assert (sample.period, sample.offset, promote.period, promote.offset) == (0.004, 0.001,
                                                                              0.004, 0.003)
    noise = check.row("noise")  # C++, no readable declaration: what it did, vs the config
    assert (noise.period, noise.offset, noise.source) == (0.004, 0.0, "not readable in pydrake")
    # every firing at its tick: a fires at 0, 2, … 48 ms (the update at t_end is not applied)
    assert [f.t_ns for f in known.of("a", kind="discrete")] == list(range(0, 50_000_000, 2_000_000))


def test_a_block_firing_off_its_declared_period_is_reported():
    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource([1.0]))
    clock = builder.AddSystem(Sampler("clock", 0.001, 0.0))  # makes the simulator step at 1 ms
    sneaky = builder.AddSystem(DeclaresOneFiresAnother())
    builder.Connect(src.get_output_port(), clock.u)
    builder.Connect(clock.get_output_port(), sneaky.u)
    diagram = builder.Build()  # not captured: pydrake reports its one periodic timing only
    record = record_timing(diagram, 0.02, plain_pass=False)
    check = check_schedule(record)
    assert not check.ok
    row = check.row("sneaky")
    assert row.status == "mismatch" and row.declared == [(0.005, 0.0)]
    assert "16 firing(s) off the declared grid" in row.message and "every 1 ms from 0" in row.message
    assert row.period == 0.001
    assert check.row("clock").status == "ok"


def test_the_window_end_is_exclusive_on_the_nanosecond_grid():
    diagram = chain_diagram([(0.001, 0.0)])
    record = record_timing(diagram, 3 * 0.01, plain_pass=False)  # 0.030000000000000002 s
    assert record.t_end_ns == 30_000_000 and check_schedule(record).ok
    assert len(record.of("s0", kind="discrete")) == 30


def test_a_block_declared_at_another_period_than_configured_is_reported(known):
    check = check_schedule(known, {"a": [(0.001, 0.0)], "missing": [(0.01, 0.0)]})
    row = check.row("a")
    assert row.status == "config mismatch"
    assert "declared (2 ms, 0) but the configuration says (1 ms, 0)" in row.message
    assert check.row("missing").status == "config mismatch"
    assert {r.block for r in check.problems()} == {"a", "missing"}


def test_budget_charges_each_callback_to_its_own_block():
    with capture_event_declarations() as declarations:
        builder = DiagramBuilder()
        src = builder.AddSystem(ConstantVectorSource([1.0]))
        slow_output = builder.AddSystem(Sampler("slow_output", 0.002, 0.0, output_sleep=0.001))
        reader = builder.AddSystem(Sampler("reader", 0.004, 0.0))  # evaluates slow_output.y
        builder.Connect(src.get_output_port(), slow_output.u)
        builder.Connect(slow_output.get_output_port(), reader.u)
        diagram = builder.Build()
    record = record_timing(diagram, 0.04, declarations=declarations)
    budget = compute_budget(record)
    cost = {(c.block, c.callback): c for c in budget.callbacks}
    output = cost[("slow_output", "output y")]
    assert output.mean_us >= 1000 and output.calls == 10  # evaluated at the reader's ticks
    assert cost[("reader", "Sampler._sample")].mean_us < 500  # its nested calc is not its own
    assert cost[("reader", "Sampler._sample")].period == 0.004 and output.period == 0.004
    assert budget.blocks["slow_output"] > 0.25e6  # ≥ 10 × 1 ms per 40 ms simulated


def test_budget_rates_and_margins(known):
    budget = compute_budget(known)
    busy = next(c for c in budget.callbacks if c.block == "busy" and c.kind == "discrete")
    assert busy.calls == 5 and 2000 <= busy.mean_us < 20000
    rate = next(r for r in budget.rates if r.period == 0.010)
    assert rate.margin <= 10_000 / 2000 and rate.load == pytest.approx(1 / rate.margin)
    two = next(d for d in budget.deadlines if d.block == "two_phase")
    assert two.deadline == pytest.approx(0.002)  # sample at 1 ms, promote at 3 ms
    assert sum(r.load for r in budget.rates) == pytest.approx(1 / budget.real_time_factor)


def test_timeline_plot_is_written(known, tmp_path):
    path = plot_timeline(known, tmp_path / "timeline.png", (0.0, 0.02),
                         markers={"boundary": [0.003, 0.007]},
                         traces={"y": ([0.0, 0.01], [0.0, 1.0])})
    data = path.read_bytes()
    assert data[:8] == PNG and len(data) > 10_000


# --- the latency chain ----------------------------------------------------------------------
def chain_diagram(grids, feedthrough_after_first=False):
    """src → s0 → [gain] → s1 → … → sink: Samplers on the given (period, offset) grids."""
    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource([1.0]))
    previous = src.get_output_port()
    for i, (period, offset) in enumerate(grids):
        stage = builder.AddSystem(Sampler(f"s{i}", period, offset))
        builder.Connect(previous, stage.u)
        previous = stage.get_output_port()
        if i == 0 and feedthrough_after_first:
            gain = builder.AddNamedSystem("gain", Gain(2.0, 1))
            builder.Connect(previous, gain.get_input_port())
            previous = gain.get_output_port()
    return builder.Build()


def chain_path(grids, probe_block):
    stages = tuple(Stage(f"s{i}", p, o) for i, (p, o) in enumerate(grids))
    return LatencyPath("chain", ("s0", "u"), np.array([1.0]), (probe_block, "y"), stages)


def test_latency_of_one_grid_is_one_period_per_stage():
    """Three samplers and a sink on one 4 ms grid: a step at a tick reaches the sink three
    periods later (each stage after the first sees the one before strictly after its update);
    a step just after a tick waits up to one more period."""
    grids = [(0.004, 0.0)] * 4  # s0, s1, s2 and the sink s3
    diagram = chain_diagram(grids)
    path = chain_path(grids, "s2")  # the sink samples s2's output
    aligned = analyze_latency(diagram, path, 0.008)
    assert aligned.analytic == pytest.approx(3 * 0.004) and aligned.matches
    late = analyze_latency(diagram, path, 0.009)
    assert late.analytic == pytest.approx(4 * 0.004 - 0.001) and late.matches
    assert aligned.bounds == pytest.approx((0.012, 0.012))  # steps only happen at 4 ms ticks


def test_latency_across_grids_and_feedthrough_matches_the_measurement():
    grids = [(0.002, 0.0), (0.005, 0.001), (0.001, 0.0)]  # s0, s1, sink s2
    diagram = chain_diagram(grids, feedthrough_after_first=True)
    path = chain_path(grids, "s1")
    # by hand: step at 4 ms → s0 at 4 → s1 at 6 (its first tick after 4) → sink at 7: 3 ms;
    # at 5 ms → s0 at 6 → s1 at 11 → sink at 12: 7 ms (the worst); at 10.1 ms: 16.9 − 10.1
    for t_step, by_hand in ((0.004, 0.003), (0.005, 0.007), (0.0101, 0.0069)):
        result = analyze_latency(diagram, path, t_step)
        assert result.analytic == pytest.approx(by_hand, abs=1e-12)
        assert result.measured == pytest.approx(by_hand, abs=1e-12), result.markdown()
    worst = analyze_latency(diagram, path, measure=False)
    assert worst.bounds == pytest.approx((0.002, 0.007)) and worst.t_step == pytest.approx(0.005)
    assert chain_latency(path.stages, 0.005) == pytest.approx(0.007)


def test_a_feedthrough_path_has_no_delay():
    """src → gain → s0: a step at the gain's input at one of s0's ticks is sampled at that
    very tick (the measurement re-reads the probe after the step is applied)."""
    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource([1.0]))
    gain = builder.AddNamedSystem("gain", Gain(2.0, 1))
    sink = builder.AddSystem(Sampler("s0", 0.002, 0.0))
    builder.Connect(src.get_output_port(), gain.get_input_port())
    builder.Connect(gain.get_output_port(), sink.u)
    diagram = builder.Build()
    path = LatencyPath("direct", ("gain", 0), np.array([1.0]), ("gain", "y0"),
                       (Stage("s0", 0.002, 0.0),))
    assert analyze_latency(diagram, path, 0.004).measured == 0.0
    late = analyze_latency(diagram, path, 0.005)
    assert late.analytic == late.measured == pytest.approx(0.001)
    # probing the sampler's own output instead (its state) is one period later: the chain is
    # about what the sampler reads
    own = LatencyPath("own", ("gain", 0), np.array([1.0]), ("s0", "y"), path.stages)
    assert analyze_latency(diagram, own, 0.004).measured == pytest.approx(0.002)


# --- one real UniReflex diagram, through the CLI ----------------------------------------------
OVERRIDE = ("{controllers: {reflex: {hidden_dim: 32}, "
            "policy: {action_period: 0.01, execute_steps: 2, latency: 0.01, "
            "blend_time: 0.005}}}")  # P 20 ms, L 10 ms, a 5 ms cross-fade


def gate_latency_by_hand(params: ContactGateParams, step: float) -> float:
    """Updates until g moves after a step from 0 to `step` N: the filter's crossing of force_on,
    then debounce_on more periods; plus the plant step that applies the torque."""
    alpha = 1.0 - math.exp(-params.period / params.filter_time_constant)
    y, crossing = 0.0, 0
    while y <= params.force_on:
        y, crossing = y + alpha * (step - y), crossing + 1
    updates = crossing + round(params.debounce_on / params.period)
    return (updates - 1) * params.period + 0.001


def test_unireflex_timing_cli_recovers_the_schedule_and_latency_chain(tmp_path, capsys):
    rc = main(["timing", "--override", OVERRIDE, "--duration", "0.06", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    report = json.loads((tmp_path / "timing_report.json").read_text())
    assert report["schedule_ok"]
    rows = {(r["block"], r["event"]): r for r in report["schedule"]}
    recovered = {key: (r["period"], r["offset"]) for key, r in rows.items()}
    assert recovered[("chunk_policy", "ChunkPolicy._on_sample_pending")] == (0.02, 0.02)
    assert recovered[("chunk_policy", "ChunkPolicy._on_promote")] == (0.02, 0.03)
    assert recovered[("gru_reflex", "GruReflex._on_step")] == (0.01, 0.0)
    for arm in ("left", "right"):
        assert recovered[(f"{arm}_gate", "ContactGate._update")] == (0.001, 0.0)
    assert recovered[("station::plant", "state change")] == (0.001, 0.0)
    assert recovered[("station::keypoint_noise", "state change")] == (0.01, 0.0)

    latency = {r["name"]: r for r in report["latency"]}
    gate = load_scenario("wipe_incline_demo", override=OVERRIDE).controllers.gate
    # the analysis steps the wrench by 4·force_on: 3 filter updates to cross 3 N, then 50 ms
    by_hand = {"reflex (gate)": gate_latency_by_hand(gate, 4 * gate.force_on),  # 53 ms
               "reflex (GRU)": 0.01,  # a step just after a GRU tick waits one GRU period
               "slow policy": 0.02 + 0.01}  # sampled at the next k·P, active L later
    for name, expected in by_hand.items():
        assert latency[name]["analytic"] == pytest.approx(expected, abs=1e-12), name
        assert latency[name]["measured"] == pytest.approx(expected, abs=1e-12), name
    slow = [s["adds"] for s in latency["slow policy"]["stages"]]
    assert slow == pytest.approx([0.019, 0.01, 0.001])  # wait for k·P, then L, then one plant step

    budget = report["budget"]
    blocks = budget["blocks_us_per_sim_s"]
    assert {"left_vic::law", "right_vic::law", "gru_reflex", "chunk_policy", "left_gate",
            "station (C++ and framework)"} <= set(blocks)
    assert {r["period"] for r in budget["rates"]} >= {0.001, 0.01, 0.02}
    assert budget["deadlines"][0]["block"] == "chunk_policy"
    assert budget["deadlines"][0]["deadline"] == pytest.approx(0.01)
    assert (tmp_path / "timeline.png").read_bytes()[:8] == PNG
    markdown = (tmp_path / "timing_report.md").read_text()
    assert "## Latency chain" in markdown and "**matches**" in markdown
    assert "wrote" in out and "latency slow policy" in out
