"""Does every block fire at its declared period and offset (and at the configured one)?

``check_schedule(record, expected)`` compares, per block and event:

- a Python block's firings of each declared event (matched by the callback's code object where
  the declarations were captured, else all its discrete updates against the one unique timing)
  with the ticks its (period, offset) predicts in the recorded window [t_start, t_end) — the
  sets must be equal;
- a C++ block's observed state changes with its declared grid: every change must lie on the
  grid; ticks where the state did not change are counted, not failed;
- the declared timing (or, where pydrake cannot read it, the recovered one) with `expected`, the
  configuration's {block: [(period, offset), …]}.

Recovered timing: the period is the common interval of the firings (their gcd for state changes,
which may skip ticks) and the offset the first firing; both exact on the nanosecond grid.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np

from .declared import DeclaredEvent, to_ns
from .timing import TimingRecord

PERIODIC_KINDS = ("discrete", "unrestricted", "publish")


def fmt_s(t: float | None) -> str:
    """A time in the unit that reads best (s, ms, µs)."""
    if t is None or (isinstance(t, float) and math.isnan(t)):
        return "—"
    a = abs(t)
    if a == 0:
        return "0"
    if a >= 1:
        return f"{t:g} s"
    if a >= 1e-3:
        return f"{t * 1e3:g} ms"
    return f"{t * 1e6:g} µs"


@dataclasses.dataclass
class ScheduleRow:
    """One block's event: what it declares, what the configuration expects, what it did."""

    block: str
    event: str  # the callback, "discrete updates" or "state change"
    kind: str
    declared: list[tuple[float, float]]  # (period, offset) grids this row is held to
    source: str  # where `declared` comes from
    expected: list[tuple[float, float]] | None
    firings: int
    period: float | None  # recovered
    offset: float | None  # recovered (first firing)
    status: str  # "ok", "mismatch", "config mismatch", "not reached", "unverified"
    message: str = ""

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class ScheduleCheck:
    rows: list[ScheduleRow]
    t_start: float
    t_end: float

    @property
    def ok(self) -> bool:
        return not self.problems()

    def problems(self) -> list[ScheduleRow]:
        return [r for r in self.rows if r.status in ("mismatch", "config mismatch")]

    def row(self, block: str, event: str | None = None) -> ScheduleRow:
        rows = [r for r in self.rows if r.block == block and (event is None or event in r.event)]
        if len(rows) != 1:
            raise KeyError(f"{len(rows)} schedule rows for block {block!r}, event {event!r}")
        return rows[0]

    def markdown(self) -> str:
        lines = [f"Window [{self.t_start:g}, {self.t_end:g}) s. "
                 + ("Every block fires at its declared period and offset."
                    if self.ok else f"**{len(self.problems())} problem(s).**"), "",
                 "| block | event | declared (period, offset) | configured | firings | "
                 "recovered (period, first) | status |", "|---|---|---|---|---|---|---|"]
        for r in self.rows:
            grids = ", ".join(p if isinstance(p, str) else f"({fmt_s(p)}, {fmt_s(o)})"
                              for p, o in r.declared) or "—"
            expected = ("—" if r.expected is None else
                        ", ".join(f"({fmt_s(p)}, {fmt_s(o)})" for p, o in r.expected))
            status = r.status + (f": {r.message}" if r.message else "")
            lines.append(f"| {r.block} | {r.event} | {grids} [{r.source}] | {expected} | "
                         f"{r.firings} | ({fmt_s(r.period)}, {fmt_s(r.offset)}) | {status} |")
        return "\n".join(lines)


def grid_ticks(period_ns: int, offset_ns: int, start_ns: int, end_ns: int) -> np.ndarray:
    """The ticks offset + k·period (k >= 0) in [start, end)."""
    k0 = max(0, -(-(start_ns - offset_ns) // period_ns))
    first = offset_ns + k0 * period_ns
    if first >= end_ns:
        return np.zeros(0, dtype=np.int64)
    return np.arange(first, end_ns, period_ns, dtype=np.int64)


def recover(times_ns: Sequence[int], gcd: bool = False) -> tuple[float | None, float | None, bool]:
    """(period, first firing, regular) of firing times."""
    t = np.unique(np.asarray(times_ns, dtype=np.int64))
    if t.size == 0:
        return None, None, True
    if t.size == 1:
        return None, t[0] / 1e9, True
    d = np.diff(t)
    if gcd:
        return int(np.gcd.reduce(d)) / 1e9, t[0] / 1e9, True
    regular = bool(np.all(d == d[0]))
    return (int(d[0]) if regular else int(np.median(d))) / 1e9, t[0] / 1e9, regular


def _describe_times(times: np.ndarray, limit: int = 3) -> str:
    shown = ", ".join(f"{x / 1e9:g}" for x in times[:limit])
    return shown + (f", … ({len(times)})" if len(times) > limit else "") + " s"


def _compare(predicted: np.ndarray, observed: np.ndarray, subset: bool) -> tuple[str, str]:
    """(status, message) of observed firing times against the predicted ticks."""
    extra = np.setdiff1d(observed, predicted)
    missing = np.setdiff1d(predicted, observed)
    if extra.size:
        return "mismatch", f"{extra.size} firing(s) off the declared grid at {_describe_times(extra)}"
    if missing.size and not subset:
        return "mismatch", f"{missing.size} declared tick(s) without a firing at " \
                           f"{_describe_times(missing)}"
    if predicted.size == 0:
        return "not reached", "no tick of the declared grid in the window"
    if missing.size:
        return "ok", (f"state unchanged at {missing.size} of {predicted.size} ticks "
                      f"(a state-change monitor cannot see those)")
    return "ok", ""


def _grids(events: Sequence[DeclaredEvent]) -> list[tuple[float, float]]:
    return [(e.period, e.offset) for e in events]


def check_schedule(record: TimingRecord,
                   expected: Mapping[str, Sequence[tuple[float, float]]] | None = None
                   ) -> ScheduleCheck:
    """Every block's firings against its declared events, and those against `expected`."""
    schedule, start, end = record.schedule, record.t_start_ns, record.t_end_ns
    expected = dict(expected or {})
    steps = record.steps_ns[(record.steps_ns >= start) & (record.steps_ns < end)]
    rows: list[ScheduleRow] = []

    def predicted_of(events: Sequence[DeclaredEvent]) -> np.ndarray:
        ticks = [steps if e.trigger == "per_step" else grid_ticks(*e.grid_ns, start, end)
                 for e in events]
        return np.unique(np.concatenate(ticks)) if ticks else np.zeros(0, dtype=np.int64)

    def add_row(block, event, kind, events, source, observed, subset):
        # A tick at the very end is applied or not as its floating-point time falls just below
        # or at AdvanceTo's final time: the window is [start, end) on the ns grid, both sides.
        observed = np.unique(np.asarray(observed, dtype=np.int64))
        observed = observed[observed < end]
        status, message = _compare(predicted_of(events), observed, subset)
        period, offset, regular = recover(observed, gcd=subset)
        if status == "mismatch":
            message += (f"; observed: {observed.size} firing(s), " +
                        (f"every {fmt_s(period)} from {fmt_s(offset)}" if regular and period
                         else f"irregular (median interval {fmt_s(period)})" if period
                         else f"at {fmt_s(offset)}" if offset is not None else "none"))
        grids = [("per step", None) if e.trigger == "per_step" else (e.period, e.offset)
                 for e in events]
        rows.append(ScheduleRow(block, event, kind, grids, source, None, int(observed.size),
                                period, offset, status, message))

    blocks = sorted({e.block for e in schedule.events} | set(schedule.unreadable)
                    | {f.block for f in record.firings if f.kind in (*PERIODIC_KINDS, "state_change")})
    for block in blocks:
        events = [e for e in schedule.of(block) if e.trigger in ("periodic", "per_step")]
        firings = [f for f in record.of(block) if f.kind in (*PERIODIC_KINDS, "state_change")]
        inits = [f for f in record.of(block, phase="initialize") if f.kind in PERIODIC_KINDS]
        state_changes = [f.t_ns for f in firings if f.kind == "state_change"]
        python_firings = [f for f in firings if f.kind != "state_change"]
        captured = [e for e in events if e.source == "captured"]
        if captured:  # match each declared callback exactly
            groups: dict = {}
            for e in captured:
                groups.setdefault((e.code, e.kind), []).append(e)
            matched = set()
            for (code, kind), group in groups.items():
                observed = [f.t_ns for f in python_firings if f.code is code and f.kind == kind]
                matched.add((code, kind))
                add_row(block, group[0].callback or "event", kind, group, "captured", observed,
                        subset=False)
            stray = [f for f in python_firings if (f.code, f.kind) not in matched]
            for callback in sorted({f.callback for f in stray}):
                observed = [f.t_ns for f in stray if f.callback == callback]
                add_row(block, callback, stray[0].kind, [], "not declared periodic", observed,
                        subset=False)
        elif events:  # unique attribute (Python or C++) or the plant's time step
            if python_firings:
                kind = events[0].kind
                observed = [f.t_ns for f in python_firings if f.kind == kind]
                add_row(block, f"{kind} updates", kind, events, events[0].source, observed, False)
            else:
                add_row(block, "state change", events[0].kind, events, events[0].source,
                        state_changes, subset=True)
        else:  # nothing readable: what it did, and the configuration below
            observed = [t for t in state_changes or [f.t_ns for f in python_firings] if t < end]
            period, offset, _ = recover(observed, gcd=bool(state_changes))
            rows.append(ScheduleRow(block, "state change" if state_changes else "updates",
                                    "unknown", [], "not readable in pydrake", None,
                                    len(set(observed)), period, offset, "unverified",
                                    "declared timing not readable; recovered from what it did"))
        if inits:
            rows.append(ScheduleRow(block, ", ".join(sorted({f.callback for f in inits})),
                                    inits[0].kind, [], "initialization", None, len(inits), None,
                                    inits[0].t, "ok", "initialization event(s)"))

    for block, grids in expected.items():
        want = sorted((to_ns(p), to_ns(o)) for p, o in grids)
        mine = [r for r in rows if r.block == block and r.source != "initialization"]
        for r in mine:
            r.expected = [tuple(g) for g in grids]
        if block not in schedule.systems:
            rows.append(ScheduleRow(block, "—", "—", [], "—", [tuple(g) for g in grids], 0, None,
                                    None, "config mismatch", "no such block in the diagram"))
            continue
        declared = sorted(e.grid_ns for e in schedule.periodic(block))
        if declared:
            have, what = declared, "declared"
        else:  # unreadable: compare what it did
            have = sorted({(to_ns(r.period), to_ns(r.offset)) for r in mine
                           if r.period is not None and r.offset is not None})
            what = "observed"
        if have == want and what == "observed":
            for r in mine:
                if r.status == "unverified":
                    r.status = "ok"
                    r.message = "declared timing not readable in pydrake; what it did matches " \
                                "the configuration"
        if have != want:
            text = (f"{what} {', '.join(f'({fmt_s(p / 1e9)}, {fmt_s(o / 1e9)})' for p, o in have) or 'nothing'}"
                    f" but the configuration says "
                    f"{', '.join(f'({fmt_s(p / 1e9)}, {fmt_s(o / 1e9)})' for p, o in want)}")
            if not mine:
                rows.append(ScheduleRow(block, "—", "—", [], "—", [tuple(g) for g in grids], 0,
                                        None, None, "config mismatch", text))
            for r in mine:
                r.status, r.message = "config mismatch", (r.message + "; " if r.message else "") + text
    return ScheduleCheck(rows, start / 1e9, end / 1e9)
