"""The multirate timing analysis of a UniReflex scenario (``unireflex timing``).

The diagram is ``MakeUniReflexDiagram`` with an untrained ``MlpChunkBackbone`` (default widths,
≈2.4 M parameters) and an untrained ``ReflexGRU`` of the scenario's hidden size: timing depends on
the blocks' rates and sizes, not on their weights. Their output statistics are set to the start
pose (the benchmark's trick), so the arms hold still and the run measures compute, not skill.
It is built under ``capture_event_declarations`` so that every Python block's events are known
exactly, and analysed in four parts: the schedule check (declared vs configured vs what fired),
the compute budget, the latency chain of three paths, and the event timeline.

The latency paths (``latency_paths``), per arm:

- reflex, gate: ``{arm}_gate.wrench`` held at zero (free), stepped into contact → the gate (filter, debounce, ramp) → g at the
  VIC → the plant applies the torque;
- reflex, GRU: the arm's wrench in the GRU's feedback held at zero, stepped (``reflex_feedback`` input), with
  the VIC's gate held at a small g > 0 so that the reflex outputs reach the torque → the GRU →
  the plant;
- slow policy: ``chunk_policy.observation`` stepped → sampled at the next k·P → active at
  k·P + L → the plant.

The record run also steps ``{arm}_gate.wrench`` into contact (``contact_at``) so that the
timeline shows the gate's switch and the budget covers both phases.
"""

from __future__ import annotations

import copy

import math
from pathlib import Path

import numpy as np
import torch

from ..diagram import MakeUniReflexDiagram, holding_networks
from ..networks.reflex_feedback import FEEDBACK
from ..io import atomic_write_bytes, atomic_write_json
from ..pose import pose_from_transform
from ..scenario import Scenario, load_scenario
from ..station.bimanual_station import ARMS, MakeBimanualStation
from ..systems.contact_gate import IN_CONTACT, RAMP_PHASE, smoothstep
from .budget import compute_budget
from .declared import Schedule, capture_event_declarations, to_ns
from .latency import LatencyPath, Stage, analyze_latency, next_tick_ns
from .schedule_check import check_schedule, fmt_s, grid_ticks
from .timeline_plot import plot_timeline
from .timing import Stimulus, record_timing


def prepare_unireflex(diagram, context) -> None:
    """Readies a fresh root context of a UniReflex diagram: the station's start grasps."""
    diagram.GetSubsystemByName("station").initialize_grasps(context)


def make_timing_diagram(scenario: Scenario, reflex: bool = True, backbone=None):
    """(diagram, declarations, backbone): the UniReflex diagram (``reflex=False``: the frozen
    policy alone), built under ``capture_event_declarations``, with an untrained ReflexGRU and
    an untrained ``MlpChunkBackbone`` — or `backbone`, left as it is — whose outputs hold the
    start pose. The gates are armed from t = 0 (``controllers.gate.arm_after = 0``: holding a gate
    off at start-up is a condition of an episode, not a rate, and the record is short)."""
    scenario = copy.deepcopy(scenario)
    scenario.controllers.gate.arm_after = 0.0
    station = MakeBimanualStation(scenario)  # for the observation size and the start poses
    layout = station.layout
    torch.manual_seed(scenario.seed)
    poses = {arm: pose_from_transform(layout.initial_tcp_poses[arm]) for arm in ARMS}
    grip = {arm: float(any(g.arm == arm and g.active_at_start for g in layout.grasps))
            for arm in ARMS}
    backbone, network = holding_networks(scenario, poses, grip, station.observation_size, reflex,
                                         pose_std=1e-4, force_std=1e-3, backbone=backbone)
    with capture_event_declarations() as declarations:
        diagram = MakeUniReflexDiagram(scenario, backbone, network)
    return diagram, declarations, backbone


def chunk_timing(scenario: Scenario, backbone) -> tuple[float, float]:
    """(chunk period P, latency L) the scenario gives ChunkPolicy with this backbone."""
    policy = scenario.controllers.policy
    return policy.resolved_execute_steps(backbone) * float(policy.action_period), policy.latency


def expected_schedule(scenario: Scenario, backbone, reflex: bool = True) -> dict:
    """{block: [(period, offset), …]} as the scenario configures the diagram."""
    c, station = scenario.controllers, scenario.station
    P, L = chunk_timing(scenario, backbone)
    expected = {"station::plant": [(station.time_step, 0.0)],
                "station::keypoint_noise": [(station.keypoint_noise_period, 0.0)],
                "chunk_policy": [(P, P)] + ([(P, P + L)] if L > 0 else [])}
    if reflex:
        expected["gru_reflex"] = [(c.reflex.period, 0.0)]
        expected.update({f"{arm}_gate": [(c.gate.period, 0.0)] for arm in ARMS})
    return expected


def _stage(schedule: Schedule, block: str, role: str, index: int = 0, updates: int = 1) -> Stage:
    events = schedule.periodic(block)
    if len(events) <= index:
        raise ValueError(f"{block} declares {len(events)} periodic event(s) readable here; build "
                         f"the diagram under capture_event_declarations() to read them all")
    e = events[index]
    return Stage(block, e.period, e.offset, updates, role)


def _step_gate(gate, context) -> None:
    context.get_mutable_discrete_state().SetFrom(gate.EvalUniquePeriodicDiscreteUpdate(context))


def gate_updates_to_respond(gate, before: np.ndarray, after: np.ndarray, updates_before: int,
                            limit: int = 100_000) -> int | None:
    """How many updates of `gate` after a step of its wrench from `before` to `after` (held
    for `updates_before` updates first) until its ``gate`` output differs from the unstepped
    gate's — the gate's own algorithm, run open loop on a standalone context of it (an armed
    gate at its arming time, holding nothing: armed from its first update)."""
    base = gate.CreateDefaultContext()
    if gate.HasInputPort("held"):
        gate.GetInputPort("held").FixValue(base, [0.0])
        base.SetTime(gate.params.arm_after)
    port, out = gate.GetInputPort("wrench"), gate.GetOutputPort("gate")
    port.FixValue(base, before)
    for _ in range(updates_before):
        _step_gate(gate, base)
    stepped = base.Clone()
    port.FixValue(stepped, after)
    for n in range(1, limit + 1):
        _step_gate(gate, base)
        _step_gate(gate, stepped)
        if out.Eval(base)[0] != out.Eval(stepped)[0]:
            return n
    return None


def contact_wrench_step(gate) -> np.ndarray:
    """A 6-D wrench step of 4·force_on along the gate's most weighted force axis."""
    params = gate.params
    delta = np.zeros(6)
    delta[3 + int(np.argmax(params.axis_weights))] = 4.0 * params.force_on
    return delta


def latency_paths(diagram, schedule: Schedule, arm: str = "right", *, gate_step_at: float = 0.02,
                  obs_step: float = 0.05, gate_hold: float = 0.01
                  ) -> list[tuple[LatencyPath, float | None]]:
    """[(path, step time or None for the worst case)] of the diagram's three paths (one without
    a reflex), for `arm`: the gate's step at `gate_step_at`, the observation's by `obs_step` on
    every entry, the GRU's with the VIC's gate held at `gate_hold`."""
    plant = _stage(schedule, "station::plant", "applies the VIC torque")
    probe = (f"{arm}_vic", "torque")
    paths = []
    if diagram.HasSubsystemNamed(f"{arm}_gate"):
        gate = diagram.GetSubsystemByName(f"{arm}_gate")
        t0 = diagram.CreateDefaultContext().get_time()
        w0, delta = np.zeros(6), contact_wrench_step(gate)  # free, then a contact
        g = _stage(schedule, f"{arm}_gate", "filters, debounces, ramps g")
        before = len(grid_ticks(*g.grid_ns, to_ns(t0), to_ns(gate_step_at)))
        updates = gate_updates_to_respond(gate, w0, w0 + delta, before)
        if updates is None:
            raise ValueError(f"{arm}_gate never responds to a wrench step of {delta.tolist()}")
        params = gate.params
        paths.append((LatencyPath(
            "reflex (gate)", (f"{arm}_gate", "wrench"), delta, probe,
            (Stage(g.block, g.period, g.offset, updates, g.role), plant), base=w0,
            description=f"wrist wrench step of {np.abs(delta).max():g} N → {arm}_gate → g at "
                        f"{arm}_vic → torque (gate: filter τ = {fmt_s(params.filter_time_constant)}, "
                        f"debounce_on = {fmt_s(params.debounce_on)})"), gate_step_at))
        index = [name for name, _ in FEEDBACK].index(f"{arm}.gate")
        gru = _stage(schedule, "gru_reflex", "one GRU step on the feedback")
        # g > 0 only once the GRU has updated: its outputs are all zero before
        g_on = next_tick_ns(plant, next_tick_ns(gru, to_ns(t0), False), True) / 1e9
        paths.append((LatencyPath(
            "reflex (GRU)", ("reflex_feedback", index), np.ones(1), probe, (gru, plant),
            holds=(Stimulus(f"{arm}_vic", "gate", np.zeros(1)),
                   Stimulus(f"{arm}_vic", "gate", np.array([gate_hold]), g_on)), base=np.zeros(1),
            description=f"the {arm} gate in the GRU's feedback stepped 0 → 1 → gru_reflex → "
                        f"Δx, F_ref, Φ_K at {arm}_vic (its gate held at g = {gate_hold:g}) "
                        f"→ torque"), None))
    chunk = [_stage(schedule, "chunk_policy", "samples the observation, infers a chunk")]
    if len(schedule.periodic("chunk_policy")) > 1:
        chunk.append(_stage(schedule, "chunk_policy", "makes the chunk active (latency L)", 1))
    size = diagram.GetSubsystemByName("chunk_policy").GetInputPort("observation").size()
    paths.append((LatencyPath(
        "slow policy", ("chunk_policy", "observation"), np.full(size, obs_step), probe,
        (*chunk, plant),
        description="observation step → sampled at the next k·P → chunk active at k·P + L → "
                    "pose target at the VIC → torque"), None))
    return paths


def _timeline_marks(record, arm_gates):
    """Chunk boundaries, gate switches and g(t) from the record."""
    schedule = record.schedule
    markers, traces = {}, {}
    events = schedule.periodic("chunk_policy")
    if events:
        first = [f.t for f in record.of("chunk_policy", kind="discrete") if f.code is events[0].code]
        last = [f.t for f in record.of("chunk_policy", kind="discrete") if f.code is events[-1].code]
        markers["chunk active (promotion)" if len(events) > 1 else "chunk sampled and active"] = last
        if len(events) > 1:
            markers["chunk sampled"] = first
    for block in arm_gates:
        firings = [f for f in record.of(block, kind="discrete") if f.state is not None]
        if not firings:
            continue
        contact = np.array([f.state[IN_CONTACT] for f in firings])
        flips = np.flatnonzero(np.diff(contact) != 0) + 1
        markers[f"{block} switch"] = [firings[i].t for i in flips]
        traces[f"g ({block})"] = ([f.t for f in firings],
                                  [smoothstep(f.state[RAMP_PHASE]) for f in firings])
    return markers, traces


def run_timing_analysis(scenario_name: str = "wipe_incline_demo", override: str | None = None,
                        out: str | Path = "out/timing", duration: float | None = None,
                        arm: str = "right", window: tuple[float, float] | None = None,
                        contact_at: float | None = math.nan, measure_latency: bool = True) -> dict:
    """The whole analysis of one scenario; writes DIR/timing_report.{json,md} and
    DIR/timeline.png and returns the report. `contact_at` nan: the default time, None: no
    contact step in the record run."""
    scenario = load_scenario(scenario_name, override=override)
    if arm not in ARMS:
        raise ValueError(f"arm must be one of {ARMS}, got {arm!r}")
    diagram, declarations, backbone = make_timing_diagram(scenario)  # 1. build, capturing events
    P, L = chunk_timing(scenario, backbone)
    duration = round(float(duration if duration is not None else 2 * P + L + 0.05), 9)
    if contact_at is not None and math.isnan(contact_at):
        contact_at = P + L / 2 if P + L / 2 < duration else duration / 2
    stimuli = []
    if contact_at is not None:  # 2. record (plain + instrumented), with a contact step
        delta = contact_wrench_step(diagram.GetSubsystemByName(f"{arm}_gate"))
        stimuli.append(Stimulus(f"{arm}_gate", "wrench", lambda v: v + delta, contact_at))
    gates = [f"{a}_gate" for a in ARMS]
    record = record_timing(diagram, duration, prepare=prepare_unireflex,
                           declarations=declarations, stimuli=stimuli, trace=gates)
    check = check_schedule(record, expected_schedule(scenario, backbone))  # 3. the analyses
    budget = compute_budget(record)
    latencies = [analyze_latency(diagram, path, t_step, prepare=prepare_unireflex,
                                 measure=measure_latency)
                 for path, t_step in latency_paths(diagram, record.schedule, arm)]
    out = Path(out)  # 4. the plot and the report
    if window is None:
        window = (max(0.0, P - 0.05), min(duration, P + L + 0.1)) if P < duration else \
            (0.0, min(duration, 0.2))
    markers, traces = _timeline_marks(record, gates)
    if contact_at is not None:
        markers[f"contact step at {arm}_gate"] = [contact_at]
    timeline = plot_timeline(record, out / "timeline.png", window, markers, traces,
                             title=f"{scenario_name}: event timeline")
    n_params = sum(p.numel() for p in backbone.parameters())
    report = {
        "scenario": scenario_name, "override": override, "duration_s": duration, "arm": arm,
        "networks": f"untrained MlpChunkBackbone ({n_params:,} parameters) and ReflexGRU "
                    f"(hidden {scenario.controllers.reflex.hidden_dim}); timing does not depend "
                    f"on weights",
        "chunk_period_s": P, "latency_s": L, "contact_step_at_s": contact_at,
        "schedule_ok": check.ok, "schedule": [r.as_dict() for r in check.rows],
        "latency": [r.as_dict() for r in latencies],
        "budget": budget.as_dict(), "files": {"timeline": str(timeline)},
    }
    atomic_write_json(out / "timing_report.json", _plain(report))
    atomic_write_bytes(out / "timing_report.md", markdown_report(
        report, check.markdown(), [r.markdown() for r in latencies], budget.markdown()).encode())
    report["files"]["json"], report["files"]["markdown"] = (str(out / "timing_report.json"),
                                                            str(out / "timing_report.md"))
    report["_objects"] = dict(record=record, check=check, budget=budget, latency=latencies)
    return report


def markdown_report(report: dict, schedule_md: str, latency_md: list[str], budget_md: str) -> str:
    return "\n".join([
        f"# Timing of `{report['scenario']}`" + (f" with `{report['override']}`"
                                                   if report["override"] else ""), "",
        f"{report['duration_s']:g} s simulated; {report['networks']}. Chunk period P = "
        f"{fmt_s(report['chunk_period_s'])}, latency L = {fmt_s(report['latency_s'])}"
        + (f"; a contact wrench step at {report['arm']}_gate from t = "
           f"{report['contact_step_at_s']:g} s." if report["contact_step_at_s"] is not None
           else "."), "",
        "## Schedule: declared, configured, fired", "", schedule_md, "",
        "## Latency chain (Drake: an update at t is seen strictly after t)", "",
        *[m + "\n" for m in latency_md],
        "## Compute budget", "", budget_md, "",
        f"![timeline]({Path(report['files']['timeline']).name})", ""])


def _plain(obj):
    """JSON-ready: numpy scalars/arrays to Python, NaN to None, no private keys."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return None if not math.isfinite(float(obj)) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
