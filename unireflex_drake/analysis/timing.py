"""Records every event of every block of a built diagram — simulated time, wall time, duration —
without editing (or rebuilding) a single system.

How, and why this way:

- A Python LeafSystem's periodic callback is bound into a C++ event when it is declared, so it
  cannot be wrapped afterwards. What *can* be watched is the interpreter: every time Drake's C++
  calls back into Python, CPython opens a frame, and a ``sys.setprofile`` hook sees it.
  ``record_timing`` installs such a hook for one instrumented pass. A frame counts as a block's
  callback when its code object belongs to the class (or the captured callbacks) of a Python leaf
  of the diagram *and* its caller is inside a C call (so Python helper methods called by the
  callback are part of it, not firings of their own). The callback's first argument is the
  Context: its time is the firing's simulated time; the argument after it says the kind
  (``DiscreteValues``: discrete update, ``State``: unrestricted update, none: publish, else an
  output port's calc). The same instance is told apart from its sibling (left/right) by
  ``self`` (a bound method's or a lambda's closure).
- Wall time per firing is *exclusive*: a callback's nested callbacks of other blocks (an output
  port it evaluates) are charged to their own blocks, and the C++ work it triggers (the plant's
  reaction forces behind a wrench port) stays with it. The hook costs ~0.2 µs per interpreter
  event (C and Python calls and returns): each callback's events are counted and their cost,
  calibrated on a loop at the start of the pass, is subtracted. Running under a profile
  function also slows every bytecode and shares the caches with the C++ step; what that adds
  (the instrumented pass's wall time beyond the plain pass's, less the monitor and the
  subtracted cost) is reported as ``residual_overhead_s``, not attributed. Some of it stays in
  the Python times: a wrapper timing the VIC's torque calc in a plain pass found it ~25 %
  below what the hook reports; the C++ step absorbs the rest.
- C++ leaves (the MultibodyPlant, a RandomSource) run no Python: a Simulator monitor, called
  after every step, compares their discrete state with the previous step's. A change seen at
  the step ending at t_{n+1} was made by an update at t_n (Drake applies the updates due at t_n
  at the start of the step that leaves t_n). An update that leaves the state unchanged is
  invisible this way; the schedule check says so rather than calling it missed.
- The total wall time comes from a separate *plain* pass (no hook, no monitor) of the same
  simulation; what the Python callbacks do not account for is the C++ plant step, C++ systems
  and the framework (see ``budget.py``).
- ``Stimulus`` fixes an input port (``FixValue`` on the subsystem's context overrides its
  connection) from the start or from a time on — between two ``AdvanceTo`` calls, so the events
  at that time already see the new value. ``latency.py`` drives steps this way.

Simulated times are kept as integer nanoseconds (``to_ns``) so that grids compare exactly.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from types import CodeType

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, DiscreteValues, State

from .declared import EventDeclarations, Schedule, is_python_system, read_schedule, to_ns


@dataclasses.dataclass
class Firing:
    """One callback of one block (or one observed state change of a C++ block)."""

    block: str
    callback: str  # qualified name ("ChunkPolicy._on_promote"); "state change" for C++ blocks
    kind: str  # discrete | unrestricted | publish | output | state_change
    phase: str  # "initialize" (Simulator.Initialize), "advance" (AdvanceTo) or "stimulus"
    t_ns: int  # simulated time [ns]
    wall_s: float  # when it started, from the start of the pass [s] (nan: not measured)
    wall_us: float  # exclusive duration, hook overhead removed [µs] (nan: not measured)
    state: np.ndarray | None = None  # the discrete state it wrote (traced blocks only)
    raw_us: float = float("nan")  # exclusive duration as measured under the hook [µs]
    events: int = 0  # interpreter events inside it (its own, not its nested callbacks')
    code: CodeType | None = dataclasses.field(default=None, repr=False)

    @property
    def t(self) -> float:
        return self.t_ns / 1e9


@dataclasses.dataclass(frozen=True)
class Stimulus:
    """Fix input `port` (name or index) of subsystem `block` to `value` — an array, or a
    callable of the port's value at that moment — from the start (`time` None) or from `time` on
    (events at t >= time see it)."""

    block: str
    port: str | int
    value: object
    time: float | None = None


@dataclasses.dataclass
class TimingRecord:
    """What ``record_timing`` saw over [t_start, t_end)."""

    diagram: str
    t_start_ns: int
    t_end_ns: int
    steps_ns: np.ndarray  # every simulator step time (monitor calls), initial time included
    firings: list[Firing]
    schedule: Schedule
    wall_plain_s: float | None  # AdvanceTo wall time of the plain pass
    wall_instrumented_s: float  # ... of the instrumented pass
    overhead_us_per_event: float  # the hook's calibrated cost per interpreter event, removed
    interpreter_events: int  # inside callbacks
    residual_overhead_s: float | None  # instrumented − plain − monitor − removed hook cost
    stimuli: tuple[Stimulus, ...] = ()

    @property
    def duration(self) -> float:
        return (self.t_end_ns - self.t_start_ns) / 1e9

    def of(self, block: str, phase: str | None = "advance", kind: str | None = None):
        return [f for f in self.firings if f.block == block and (phase is None or f.phase == phase)
                and (kind is None or f.kind == kind)]


# --- the pieces a pass needs ---------------------------------------------------------------
def subsystem(diagram, path: str):
    """The subsystem at "a::b" below `diagram`."""
    system = diagram
    for name in path.split("::"):
        system = system.GetSubsystemByName(name)
    return system


def _port(system, port):
    return system.get_input_port(port) if isinstance(port, int) else system.GetInputPort(port)


def apply_stimulus(diagram, root_context, stimulus: Stimulus) -> None:
    system = subsystem(diagram, stimulus.block)
    context = system.GetMyMutableContextFromRoot(root_context)
    port = _port(system, stimulus.port)
    value = stimulus.value
    if callable(value):
        value = value(np.array(port.Eval(context), copy=True))
    port.FixValue(context, np.asarray(value, float))


def simulate(diagram, t_end: float, *, prepare=None, stimuli: Sequence[Stimulus] = (),
             monitor=None, hook=None, phase: list | None = None,
             after_stimulus: Callable | None = None) -> float:
    """One pass: a fresh Simulator of `diagram`, ``prepare(diagram, context)``, the stimuli
    without a time, Initialize, then AdvanceTo through each timed stimulus to `t_end`.
    Returns the wall time spent in AdvanceTo. `hook` (a profile function) is active during
    Initialize and AdvanceTo; `phase[0]` is set to "initialize" / "advance" for it."""
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    if prepare is not None:
        prepare(diagram, context)
    for stimulus in stimuli:
        if stimulus.time is None:
            apply_stimulus(diagram, context, stimulus)
    if monitor is not None:
        simulator.set_monitor(monitor)
    timed = sorted((s for s in stimuli if s.time is not None), key=lambda s: s.time)
    previous = sys.getprofile()
    wall = 0.0
    try:
        if phase is not None:
            phase[0] = "initialize"
        if hook is not None:
            sys.setprofile(hook)
        simulator.Initialize()
        if phase is not None:
            phase[0] = "advance"
        for stimulus in [*timed, None]:
            target = t_end if stimulus is None else min(stimulus.time, t_end)
            start = time.perf_counter()
            if target > context.get_time():
                simulator.AdvanceTo(target)
            wall += time.perf_counter() - start
            if stimulus is not None and stimulus.time <= t_end:
                if phase is not None:  # what reading the port runs is not the simulation's
                    phase[0] = "stimulus"
                apply_stimulus(diagram, context, stimulus)
                if after_stimulus is not None:
                    after_stimulus(context)
                if phase is not None:
                    phase[0] = "advance"
    finally:
        sys.setprofile(previous)
    return wall


# --- the profile hook -------------------------------------------------------------------------
def _class_codes(cls) -> set[CodeType]:
    """Every code object defined in `cls` and its Python bases (methods, properties, the lambdas
    and inner functions inside them)."""
    codes: set[CodeType] = set()

    def add(code):
        if code in codes:
            return
        codes.add(code)
        for const in code.co_consts:
            if isinstance(const, CodeType):
                add(const)
    for klass in cls.__mro__:
        if klass.__module__.startswith(("pydrake", "builtins")):
            continue
        for value in vars(klass).values():
            for item in ((value.fget, value.fset) if isinstance(value, property) else (value,)):
                code = getattr(getattr(item, "__func__", item), "__code__", None)
                if code is not None:
                    add(code)
    return codes


def _owners(schedule: Schedule, declarations: EventDeclarations | None):
    """code -> [(system, block)] for every Python leaf."""
    owners: dict[CodeType, list] = {}
    for block, system in schedule.systems.items():
        if not is_python_system(system):
            continue
        codes = _class_codes(type(system))
        if declarations is not None:
            codes |= {e["code"] for e in declarations.of(system) or () if e["code"] is not None}
        for code in codes:
            owners.setdefault(code, []).append((system, block))
    return owners


def _label(code: CodeType, kind: str, port_names: dict) -> str:
    """"ChunkPolicy._on_promote"; an output calc: "output left.x_reflex, …" where captured."""
    if kind == "output" and code in port_names:
        names = list(dict.fromkeys(port_names[code]))  # two instances: the same names twice
        return "output " + (", ".join(names) if len(names) <= 3 else
                            f"{', '.join(names[:2])}, … ({len(names)} ports)")
    name = code.co_qualname
    return f"{name}:{code.co_firstlineno}" if "<lambda>" in name else name


def _snapshot(values) -> np.ndarray:
    return np.concatenate([np.array(values.get_vector(i).value(), copy=True)
                           for i in range(values.num_groups())] or [np.zeros(0)])


class _Profiler:
    """The profile hook of one instrumented pass (see the module docstring)."""

    def __init__(self, owners, trace: set[str], phase: list, t0: float, overhead_s: float = 0.0,
                 port_names: dict | None = None):
        self.firings: list[Firing] = []
        self.hook, self._count = self._make_hook(owners, trace, phase, t0, overhead_s,
                                                 port_names or {})

    @property
    def events(self) -> int:
        """Interpreter events the hook has seen."""
        return self._count()

    def _make_hook(self, owners, trace, phase, t0, overhead, port_names):
        firings = self.firings
        in_c: set[int] = set()  # ids of the frames now inside a C call
        stack: list[list] = []  # open callbacks, see `hook`
        perf = time.perf_counter
        count = 0

        def identify(frame, own):
            """(block, kind, time, name of the DiscreteValues argument or None), or None when
            the frame is not a Drake callback of one of our systems."""
            f_locals = frame.f_locals
            if len(own) == 1:
                system, block = own[0]
            else:
                me = f_locals.get("self")
                match = [(s, b) for s, b in own if s is me]
                if not match:
                    return None
                system, block = match[0]
            code = frame.f_code
            names = [n for n in code.co_varnames[:code.co_argcount]
                     if f_locals.get(n) is not system]
            if not names or not isinstance(f_locals.get(names[0]), Context):
                return None
            extra = f_locals.get(names[1]) if len(names) > 1 else None
            kind = ("discrete" if isinstance(extra, DiscreteValues) else
                    "unrestricted" if isinstance(extra, State) else
                    "publish" if len(names) == 1 else "output")
            values = names[1] if kind == "discrete" and block in trace else None
            return block, kind, f_locals[names[0]].get_time(), values

        def hook(frame, event, arg):
            nonlocal count
            count += 1
            if event == "c_call":
                in_c.add(id(frame))
            elif event == "c_return" or event == "c_exception":
                in_c.discard(id(frame))
            elif event == "call":
                own = owners.get(frame.f_code)
                if own is None:
                    return
                back = frame.f_back
                if back is not None and id(back) not in in_c:
                    return  # a helper called from Python: part of its caller
                t_hook = perf()
                found = identify(frame, own)
                if found is None:
                    return
                block, kind, t, values = found
                firing = Firing(block, _label(frame.f_code, kind, port_names), kind, phase[0],
                                to_ns(t), 0.0, 0.0, code=frame.f_code)
                start = perf()
                firing.wall_s = start - t0
                # [frame, firing, values arg, start, hook start, child wall, count, child events]
                stack.append([frame, firing, values, start, t_hook, 0.0, count, 0])
            elif event == "return":
                if not stack or stack[-1][0] is not frame:
                    return
                end = perf()
                _, firing, values, start, t_hook, child_s, at_call, child_events = stack.pop()
                firing.events = count - at_call - 1 - child_events
                firing.raw_us = (end - start - child_s) * 1e6
                firing.wall_us = max(0.0, firing.raw_us - firing.events * overhead * 1e6)
                if values is not None:
                    firing.state = _snapshot(frame.f_locals[values])
                firings.append(firing)
                if stack:  # the parent pays neither for this callback nor for the hook around it
                    parent = stack[-1]
                    parent[5] += perf() - t_hook
                    parent[7] += count - at_call + 1

        return hook, lambda: count


def _calibration_load(n: int) -> None:
    fabs, nop = math.fabs, _nop
    for _ in range(n):
        fabs(1.0)
        nop()


def _nop():
    return None


def calibrate_hook_overhead(n: int = 20000, repeats: int = 3) -> float:
    """Seconds the profile hook adds per interpreter event (its common path), measured."""
    costs = []
    for _ in range(repeats):
        start = time.perf_counter()
        _calibration_load(n)
        plain = time.perf_counter() - start
        profiler = _Profiler({}, set(), ["advance"], 0.0)
        previous = sys.getprofile()
        sys.setprofile(profiler.hook)
        start = time.perf_counter()
        try:
            _calibration_load(n)
        finally:
            sys.setprofile(previous)
        hooked = time.perf_counter() - start
        costs.append(max(0.0, hooked - plain) / max(1, profiler.events))
    return float(np.median(costs))


# --- the record -------------------------------------------------------------------------------
def record_timing(diagram, duration: float, *, prepare=None,
                  declarations: EventDeclarations | None = None,
                  stimuli: Sequence[Stimulus] = (), trace: Iterable[str] = (),
                  plain_pass: bool = True) -> TimingRecord:
    """Simulates `diagram` from its initial time for `duration` seconds twice — a plain pass
    (its AdvanceTo wall time) and an instrumented pass (the profile hook and the state-change
    monitor) — and returns what the instrumented pass saw.

    `prepare(diagram, context)` readies each fresh context (e.g. the station's grasps);
    `declarations` (from ``capture_event_declarations`` around the build) gives each Python
    block's exact events; `stimuli` are applied in both passes; the blocks in `trace` have the
    discrete state each of their discrete updates writes recorded in ``Firing.state``.
    """
    schedule = read_schedule(diagram, declarations)
    t_start = diagram.CreateDefaultContext().get_time()
    t_end = (to_ns(t_start) + to_ns(duration)) / 1e9  # on the ns grid: 1.75, not 1.7500000000000002
    wall_plain = (simulate(diagram, t_end, prepare=prepare, stimuli=stimuli)
                  if plain_pass else None)

    overhead = calibrate_hook_overhead()
    phase = ["initialize"]
    t0 = time.perf_counter()
    profiler = _Profiler(_owners(schedule, declarations), set(trace), phase, t0, overhead,
                         schedule.output_names)
    watched = [(block, system) for block, system in schedule.systems.items()
               if not is_python_system(system) and system.num_discrete_state_groups() > 0]
    steps: list[int] = []
    previous: dict[str, np.ndarray] = {}
    changes: list[Firing] = []

    monitor_s = [0.0]  # the monitor's own wall time during AdvanceTo

    def monitor(root_context):
        start = time.perf_counter()
        t_ns = to_ns(root_context.get_time())
        for block, system in watched:
            now = _snapshot(system.GetMyContextFromRoot(root_context).get_discrete_state())
            before = previous.get(block)
            if before is not None and steps and not np.array_equal(now, before):
                changes.append(Firing(block, "state change", "state_change", phase[0], steps[-1],
                                      math.nan, math.nan))
            previous[block] = now
        steps.append(t_ns)
        if phase[0] == "advance":  # AdvanceTo's wall time holds these calls, not Initialize's
            monitor_s[0] += time.perf_counter() - start

    wall = simulate(diagram, t_end, prepare=prepare, stimuli=stimuli, monitor=monitor,
                    hook=profiler.hook, phase=phase)
    inside = sum(f.events for f in profiler.firings if f.phase == "advance")
    # Beyond the calibrated cost per event, running under a profile function slows the rest too
    # (each bytecode; the caches the hook shares with the C++ step): what the instrumented pass
    # took beyond the plain one, less the monitor and the events' calibrated cost, is reported,
    # not attributed — the Python times may be high by up to that much in total.
    residual = (None if wall_plain is None else
                wall - wall_plain - monitor_s[0] - inside * overhead)
    firings = sorted(profiler.firings + changes, key=lambda f: (f.t_ns, f.block))
    return TimingRecord(diagram.get_name(), to_ns(t_start), to_ns(t_end),
                        np.array(steps, dtype=np.int64), firings, schedule, wall_plain, wall,
                        overhead * 1e6, inside, residual, tuple(stimuli))
