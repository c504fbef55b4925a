"""The latency chain: the simulated delay from a step at one input (a wrist wrench, the policy's
observation) to the first change of the output a sampler applies (the VIC torque the plant
samples), per path — analytically from the declared periods and measured by injecting the step.

Analytic (Drake's semantics). A discrete stage samples its inputs at its ticks and its update
is seen strictly after the tick (events at one time all read the state from before it). So for
a step that inputs see from t_s on and a chain of stages S_1 … S_n (S_n: the sampler):

    t_1 = first tick of S_1 at or after t_s,   t_i = first tick of S_i strictly after t_{i-1},

each plus (updates_i − 1)·period_i where a stage's own algorithm needs several updates before
its output moves (the contact gate's filter and debounce). Feedthrough blocks (the VIC's output
law, multiplexers) add nothing and are not stages. On one grid, every stage after the first adds
exactly one period — the one-period-per-stage delay; a slower stage adds up to its period of
waiting for its next tick.

Measured. Two simulations of the same diagram from the same initial context: both with the
stimulus port held (``FixValue`` overrides the connection) at ``base`` or at its initial value,
one of them stepped by ``delta`` at t_s. The probe output is evaluated by a monitor at every tick of the
sampler — at a step's end the context is the one the sampler's update at that time reads — and
the first tick at which the two runs differ is the moment the step takes effect. The runs must
agree before t_s (the diagram must be deterministic); they are checked to.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from .declared import to_ns
from .schedule_check import fmt_s
from .timing import Stimulus, simulate, subsystem


@dataclasses.dataclass(frozen=True)
class Stage:
    """A discrete stage of a path: its block, tick grid and the updates before its output moves."""

    block: str
    period: float
    offset: float
    updates: int = 1
    role: str = ""  # what it does on the path ("samples the wrench", "applies the torque")

    @property
    def grid_ns(self) -> tuple[int, int]:
        return to_ns(self.period), to_ns(self.offset)


def next_tick_ns(stage: Stage, t_ns: int, strict: bool) -> int:
    """The stage's first tick at or after (strict: after) t."""
    period, offset = stage.grid_ns
    k = (t_ns - offset) // period + 1 if strict else -(-(t_ns - offset) // period)
    return offset + max(k, 0) * period


def chain_times_ns(stages: Sequence[Stage], t_step_ns: int) -> list[int]:
    """When each stage's output first reflects a step seen from t_step on (the last: when the
    sampler applies it)."""
    times, t, strict = [], t_step_ns, False
    for stage in stages:
        t = next_tick_ns(stage, t, strict) + (stage.updates - 1) * stage.grid_ns[0]
        times.append(t)
        strict = True
    return times


def chain_latency(stages: Sequence[Stage], t_step: float) -> float:
    """Simulated delay [s] from a step at `t_step` to the sampler applying its effect."""
    t_step_ns = to_ns(t_step)
    return (chain_times_ns(stages, t_step_ns)[-1] - t_step_ns) / 1e9


def latency_bounds(stages: Sequence[Stage], t_from: float, step_grid: Stage | None = None,
                   max_ticks: int = 100_000) -> tuple[float, float, float]:
    """(min, max, the earliest step time giving the max) over step times on `step_grid` (default:
    the sampler's ticks, where a plant output changes) in (t_from, t_from + hyperperiod]."""
    grid = step_grid or stages[-1]
    hyper = 1
    for stage in (*stages, grid):
        hyper = math.lcm(hyper, stage.grid_ns[0])
    period = grid.grid_ns[0]
    first = next_tick_ns(grid, to_ns(t_from), strict=True)
    ticks = range(first, first + min(hyper, max_ticks * period), period)
    delays = [(chain_times_ns(stages, t)[-1] - t, t) for t in ticks]
    worst = max(delays, key=lambda d: (d[0], -d[1]))
    return min(d for d, _ in delays) / 1e9, worst[0] / 1e9, worst[1] / 1e9


@dataclasses.dataclass(frozen=True)
class LatencyPath:
    """A path from a stepped input to a sampled output, through discrete `stages`."""

    name: str
    stimulus: tuple[str, str | int]  # (block, input port) that is stepped
    delta: np.ndarray  # added to the port's held value at the step
    probe: tuple[str, str]  # (block, output port) the sampler applies
    stages: tuple[Stage, ...]  # in order; the last is the sampler
    holds: tuple[Stimulus, ...] = ()  # other inputs fixed in both runs
    description: str = ""
    base: np.ndarray | None = None  # the stimulus port's value before the step (None: frozen
    #                                 at its initial value)


@dataclasses.dataclass
class PathLatency:
    """The analytic chain of a path at one step time, its bounds, and the measurement."""

    path: LatencyPath
    t_step: float
    stage_times: list[float]  # analytic: when each stage's output reflects the step
    analytic: float
    bounds: tuple[float, float]  # over step times on the sampler's grid
    measured: float | None  # None: not measured, or no change within the window
    measured_window: float | None = None  # the simulated window of each measuring run

    @property
    def matches(self) -> bool:
        return self.measured is not None and to_ns(self.measured) == to_ns(self.analytic)

    def breakdown(self) -> list[dict]:
        """Per stage: when it fires, what it adds, and why."""
        rows, previous = [], self.t_step
        for i, (stage, t) in enumerate(zip(self.path.stages, self.stage_times)):
            first = t - (stage.updates - 1) * stage.period
            why = ("first tick at or after the step" if i == 0 else
                   "first tick strictly after the previous stage's update")
            if stage.updates > 1:
                why += f", then {stage.updates - 1} more update(s) of its own algorithm"
            rows.append(dict(block=stage.block, role=stage.role, period=stage.period,
                             offset=stage.offset, updates=stage.updates, first_tick=first,
                             effective=t, adds=t - previous, why=why))
            previous = t
        return rows

    def as_dict(self) -> dict:
        return dict(name=self.path.name, description=self.path.description,
                    stimulus=list(map(str, self.path.stimulus)), probe=list(self.path.probe),
                    t_step=self.t_step, analytic=self.analytic, bounds=list(self.bounds),
                    measured=self.measured, matches=self.matches, stages=self.breakdown())

    def markdown(self) -> str:
        head = (f"**{self.path.name}** — {self.path.description}  \nstep of "
                f"`{self.path.stimulus[0]}.{self.path.stimulus[1]}` at t = {fmt_s(self.t_step)}; "
                f"probe `{self.path.probe[0]}.{self.path.probe[1]}`")
        lines = [head, "", "| stage | role | period | offset | updates | fires | adds | why |",
                 "|---|---|---|---|---|---|---|---|"]
        for r in self.breakdown():
            lines.append(f"| {r['block']} | {r['role']} | {fmt_s(r['period'])} | "
                         f"{fmt_s(r['offset'])} | {r['updates']} | {r['effective']:.6g} s | "
                         f"+{fmt_s(r['adds'])} | {r['why']} |")
        measured = ("not measured" if self.measured is None and self.measured_window is None else
                    f"no change within {fmt_s(self.measured_window)}" if self.measured is None
                    else fmt_s(self.measured))
        lines += ["", f"analytic {fmt_s(self.analytic)} (over step times on the sampler's grid: "
                      f"{fmt_s(self.bounds[0])} … {fmt_s(self.bounds[1])}); measured {measured}"
                      + (" — **matches**" if self.matches else
                         "" if self.measured is None and self.measured_window is None
                         else " — **differs**")]
        return "\n".join(lines)


def _on_grid(t_ns: int, stage: Stage) -> bool:
    period, offset = stage.grid_ns
    return t_ns >= offset and (t_ns - offset) % period == 0


def measure_latency(diagram, path: LatencyPath, t_step: float, t_end: float, *,
                    prepare=None) -> float | None:
    """The measured delay [s] from a step of ``path.stimulus`` at `t_step` to the first sampler
    tick at which ``path.probe`` differs from the unstepped run (None: none up to `t_end`)."""
    block, port = path.stimulus
    sampler = path.stages[-1]
    probe_system = subsystem(diagram, path.probe[0])
    probe = probe_system.GetOutputPort(path.probe[1])
    delta = np.asarray(path.delta, float)
    hold = Stimulus(block, port, (lambda v: v) if path.base is None else np.asarray(path.base))
    step = Stimulus(block, port, lambda v: v + delta, t_step)

    def run(stimuli) -> dict[int, np.ndarray]:
        samples: dict[int, np.ndarray] = {}

        def monitor(context):
            t_ns = to_ns(context.get_time())
            if _on_grid(t_ns, sampler):
                samples[t_ns] = np.array(probe.Eval(probe_system.GetMyContextFromRoot(context)),
                                         copy=True)
        simulate(diagram, t_end, prepare=prepare, stimuli=stimuli, monitor=monitor,
                 after_stimulus=monitor)  # a feedthrough path sees the step at t_step itself
        return samples

    base = run([*path.holds, hold])
    stepped = run([*path.holds, hold, step])
    t_step_ns = to_ns(t_step)
    for t_ns in sorted(base):
        if t_ns in stepped and not np.array_equal(base[t_ns], stepped[t_ns]):
            if t_ns < t_step_ns:
                raise RuntimeError(f"{path.name}: the two runs differ at t = {t_ns / 1e9:g} s, "
                                   f"before the step at {t_step:g} s: the diagram is not "
                                   f"deterministic, so its latency cannot be measured this way")
            return (t_ns - t_step_ns) / 1e9
    return None


def analyze_latency(diagram, path: LatencyPath, t_step: float | None = None, *, prepare=None,
                    measure: bool = True) -> PathLatency:
    """The analytic chain of `path` at `t_step` (default: the earliest worst-case step time on
    the sampler's grid after the initial time) and, with `measure`, the measured delay."""
    t0 = diagram.CreateDefaultContext().get_time()
    low, high, worst_at = latency_bounds(path.stages, t0)
    t_step = worst_at if t_step is None else float(t_step)
    times = [t / 1e9 for t in chain_times_ns(path.stages, to_ns(t_step))]
    analytic = (to_ns(times[-1]) - to_ns(t_step)) / 1e9
    result = PathLatency(path, t_step, times, analytic, (low, high), None)
    if measure:
        window = times[-1] + 3 * path.stages[-1].period
        result.measured = measure_latency(diagram, path, t_step, window, prepare=prepare)
        result.measured_window = window - t_step
    return result
