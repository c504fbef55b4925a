"""The compute budget of a recorded simulation: wall µs per simulated second of every block and
callback, and the real-time margin of each rate.

- Each callback stream is assigned the rate it runs at: its declared period (a periodic event),
  else the longest declared period not above the shortest interval between the ticks it ran at
  (an output port's calc runs when what it depends on changes and a consumer asks).
- The Python callbacks' exclusive, overhead-corrected times come from the instrumented pass; the
  rest of the plain pass's wall time — the C++ plant step, C++ systems and the framework — is
  charged to the plant's rate as ``station (C++ and framework)``.
- The margin of a rate is period / (compute per tick of that rate): how many times faster than
  real time that rate alone would run on this core. All rates share the core, so the real-time
  factor is 1 / Σ loads (load = wall s per simulated s).
- A block that samples at one event and makes the result effective at a later one of the same
  period (ChunkPolicy: sample at k·P, promote at k·P + L) has a deadline: its sampling must end
  within the gap (L) for the modelled latency to be real; its margin is gap / slowest sample.
- Per tick of the fastest rate: the compute of everything at that tick (plus the mean C++ share)
  against the period, the worst tick and how many ticks overrun.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .declared import to_ns
from .schedule_check import PERIODIC_KINDS, fmt_s
from .timing import TimingRecord

CPP = "station (C++ and framework)"


@dataclasses.dataclass
class CallbackCost:
    block: str
    callback: str
    kind: str
    period: float  # the rate it is charged to [s]
    calls: int
    mean_us: float
    p95_us: float
    max_us: float
    us_per_sim_s: float


@dataclasses.dataclass
class RateBudget:
    period: float
    callbacks: list[str]
    per_tick_us: float
    load: float  # wall s per simulated s
    margin: float  # period / per_tick


@dataclasses.dataclass
class Deadline:
    block: str
    callback: str
    deadline: float  # [s]
    mean_us: float
    max_us: float
    margin: float  # deadline / max


@dataclasses.dataclass
class ComputeBudget:
    duration: float
    wall_plain_s: float
    real_time_factor: float
    callbacks: list[CallbackCost]
    rates: list[RateBudget]
    deadlines: list[Deadline]
    tick_period: float
    ticks: int
    ticks_over: int
    worst_tick_us: float
    worst_tick_t: float
    worst_tick_top: list[tuple[str, float]]
    overhead_us_per_event: float
    residual_us_per_sim_s: float | None  # profiler overhead left in the Python times, at most

    @property
    def blocks(self) -> dict[str, float]:
        """µs of wall time per simulated second, per block (largest first)."""
        totals: dict[str, float] = {}
        for c in self.callbacks:
            totals[c.block] = totals.get(c.block, 0.0) + c.us_per_sim_s
        return dict(sorted(totals.items(), key=lambda kv: -kv[1]))

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["blocks_us_per_sim_s"] = self.blocks
        return d

    def markdown(self) -> str:
        lines = [f"{fmt_s(self.duration)} simulated in {self.wall_plain_s:.3f} s of wall time "
                 f"(plain pass): real-time factor **{self.real_time_factor:.2f}**. Python callback "
                 f"times are exclusive and corrected for the profile hook's calibrated cost "
                 f"({self.overhead_us_per_event:.2f} µs per interpreter event)"
                 + ("." if self.residual_us_per_sim_s is None else
                    f"; the instrumented pass ran a further "
                    f"{self.residual_us_per_sim_s:,.0f} µs per simulated s slower (per-bytecode "
                    f"and cache effects of profiling), not attributed: some of it stays in the "
                    f"Python times (a wrapper timing the VIC in a plain pass found it ~25 % lower) "
                    f"and the C++ share is low by as much."), "",
                 "| block | wall µs per simulated s | share |", "|---|---|---|"]
        total = sum(self.blocks.values())
        for block, us in self.blocks.items():
            lines.append(f"| {block} | {us:,.0f} | {us / total:.1%} |")
        lines += ["", "| block | callback | kind | rate | calls | mean µs | p95 µs | max µs | "
                  "µs per sim s |", "|---|---|---|---|---|---|---|---|---|"]
        for c in self.callbacks:
            lines.append(f"| {c.block} | {c.callback} | {c.kind} | {fmt_s(c.period)} | {c.calls} | "
                         f"{c.mean_us:.1f} | {c.p95_us:.1f} | {c.max_us:.1f} | {c.us_per_sim_s:,.0f} |")
        lines += ["", "| rate (period) | compute per tick | load (wall s / sim s) | margin | what |",
                  "|---|---|---|---|---|"]
        for r in self.rates:
            lines.append(f"| {fmt_s(r.period)} | {r.per_tick_us:,.1f} µs | {r.load:.3f} | "
                         f"{r.margin:.2f}× | {', '.join(r.callbacks)} |")
        for d in self.deadlines:
            lines.append(f"\nDeadline: {d.block} `{d.callback}` must finish within "
                         f"{fmt_s(d.deadline)} (the gap to the event that makes it effective): "
                         f"mean {d.mean_us / 1e3:.2f} ms, max {d.max_us / 1e3:.2f} ms → margin "
                         f"**{d.margin:.1f}×**.")
        top = ", ".join(f"{name} {us:,.0f} µs" for name, us in self.worst_tick_top)
        lines.append(f"\nPer {fmt_s(self.tick_period)} tick: {self.ticks_over} of {self.ticks} "
                     f"ticks need more than the period; the worst, at t = {self.worst_tick_t:g} s, "
                     f"needs {self.worst_tick_us:,.0f} µs ({top}).")
        return "\n".join(lines)


def _rate_of(record: TimingRecord, block: str, code, kind: str, times_ns) -> float:
    """The declared period of a periodic callback; else the shortest interval between the
    distinct ticks it ran at (an output's calc runs once per change of what it depends on),
    snapped to a declared period within 1 %."""
    schedule = record.schedule
    if kind in PERIODIC_KINDS:
        periodic = [e for e in schedule.periodic(block, kind) if e.code is None or e.code is code]
        if periodic:
            return min(e.period for e in periodic)
    ticks = np.unique(np.asarray(times_ns, dtype=np.int64))
    interval = float(np.diff(ticks).min()) / 1e9 if ticks.size > 1 else record.duration
    slower = [p for p in schedule.periods if p <= interval * 1.01]
    return max(slower) if slower else interval


def compute_budget(record: TimingRecord) -> ComputeBudget:
    """The compute budget of `record` (see the module docstring)."""
    if record.wall_plain_s is None:
        raise ValueError("the record has no plain pass (record_timing(..., plain_pass=True))")
    duration = record.duration
    firings = [f for f in record.firings if f.phase == "advance" and f.kind != "state_change"]
    streams: dict[tuple, list] = {}
    for f in firings:
        streams.setdefault((f.block, f.callback, f.kind), []).append(f)
    schedule = record.schedule
    plant = [e for e in schedule.events if e.source == "time_step"]
    tick_period = plant[0].period if plant else (schedule.periods[0] if schedule.periods
                                                  else duration)
    costs = []
    for (block, callback, kind), group in streams.items():
        us = np.array([f.wall_us for f in group])
        costs.append(CallbackCost(block, callback, kind,
                                  _rate_of(record, block, group[0].code, kind,
                                           [f.t_ns for f in group]),
                                  len(group), float(us.mean()), float(np.percentile(us, 95)),
                                  float(us.max()), float(us.sum() / duration)))
    python_s = sum(c.us_per_sim_s for c in costs) * duration / 1e6
    remainder = record.wall_plain_s - python_s
    steps = int(np.sum((record.steps_ns >= record.t_start_ns) & (record.steps_ns < record.t_end_ns)))
    costs.append(CallbackCost(CPP, "plain-pass wall time − Python callbacks", "C++", tick_period,
                              steps, remainder / max(1, steps) * 1e6, float("nan"), float("nan"),
                              remainder / duration * 1e6))
    costs.sort(key=lambda c: -c.us_per_sim_s)

    rates = []
    for period in sorted({c.period for c in costs}):
        group = [c for c in costs if c.period == period]
        load = sum(c.us_per_sim_s for c in group) / 1e6
        rates.append(RateBudget(period, [f"{c.block}: {c.callback}" for c in group],
                                load * period * 1e6, load, 1.0 / load if load > 0 else float("inf")))

    deadlines = []
    for block in sorted({e.block for e in schedule.events}):
        events = schedule.periodic(block)
        for first, second in zip(events, events[1:]):
            if first.code is None or to_ns(first.period) != to_ns(second.period):
                continue
            gap = second.offset - first.offset
            us = np.array([f.wall_us for f in firings if f.block == block and f.code is first.code])
            if us.size and gap > 0:
                deadlines.append(Deadline(block, first.callback, gap, float(us.mean()),
                                          float(us.max()), gap * 1e6 / max(float(us.max()), 1e-9)))

    per_tick: dict[int, float] = {}
    parts: dict[int, dict[str, float]] = {}
    cpp_per_tick = remainder / max(1, steps) * 1e6
    for f in firings:
        per_tick[f.t_ns] = per_tick.get(f.t_ns, cpp_per_tick) + f.wall_us
        name = f"{f.block}: {f.callback}"
        parts.setdefault(f.t_ns, {})[name] = parts.get(f.t_ns, {}).get(name, 0.0) + f.wall_us
    ticks = np.array(list(per_tick.values())) if per_tick else np.zeros(1)
    worst_t = max(per_tick, key=per_tick.get) if per_tick else record.t_start_ns
    top = sorted(parts.get(worst_t, {}).items(), key=lambda kv: -kv[1])[:3]
    return ComputeBudget(duration, record.wall_plain_s, duration / record.wall_plain_s, costs,
                         rates, deadlines, tick_period, len(per_tick),
                         int(np.sum(ticks > tick_period * 1e6)), float(ticks.max()),
                         worst_t / 1e9, top, record.overhead_us_per_event,
                         None if record.residual_overhead_s is None
                         else record.residual_overhead_s / duration * 1e6)
