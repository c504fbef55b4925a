"""What each block of a built diagram *declares* about its timing: its periodic (and per-step,
initialization) events, read without touching the systems.

pydrake 1.51 binds no ``System.GetPeriodicEvents()``: the only post-hoc reader is
``GetUniquePeriodicDiscreteUpdateAttribute()``, which answers for a system whose periodic
discrete updates share one (period, offset) and answers None otherwise (ChunkPolicy has two
offsets; MultibodyPlant's step, with its sampled output ports, is not a plain discrete update).
So the declarations come from, in this order:

1. ``capture_event_declarations()``: a context manager to *build* the diagram in. While it is
   active it wraps pydrake's ``LeafSystem.Declare*Event`` and ``Declare*OutputPort`` methods
   (class attributes, restored on exit) so that every Python LeafSystem's declarations are
   recorded: trigger, kind, period, offset and the callback's code object (which is how the
   recorder later matches a firing to its event). C++ systems declare inside C++ and are not
   seen by it.
2. ``GetUniquePeriodicDiscreteUpdateAttribute()`` for every other leaf.
3. ``MultibodyPlant.time_step()`` for a discrete plant: its step is the periodic event at
   (time_step, 0).

A leaf with state that none of these describe (e.g. a C++ ``RandomSource``, whose periodic
unrestricted update pydrake cannot read) is listed in ``Schedule.unreadable``: its firings are
still observed (as state changes) and checked against the configuration where one is given.
"""

from __future__ import annotations

import contextlib
import dataclasses
from types import CodeType

from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import (DiscreteUpdateEvent, LeafSystem, PublishEvent,
                                       UnrestrictedUpdateEvent)

NS = 1_000_000_000  # times are compared as integer nanoseconds: float ticks are exact on that grid


def to_ns(t: float) -> int:
    """Seconds -> integer nanoseconds (Drake's tick times are k·period in floating point)."""
    return int(round(float(t) * NS))


@dataclasses.dataclass(frozen=True)
class DeclaredEvent:
    """One declared event of one block."""

    block: str  # the leaf's path below the root, "::"-joined: "chunk_policy", "station::plant"
    trigger: str  # "periodic", "per_step" or "initialization"
    kind: str  # "discrete", "unrestricted" or "publish"
    period: float | None  # [s]; None unless periodic
    offset: float | None  # [s]; None unless periodic
    callback: str  # the callback's qualified name ("" where unknown)
    source: str  # "captured", "unique_attribute" or "time_step"
    code: CodeType | None = dataclasses.field(default=None, compare=False, repr=False)

    @property
    def grid_ns(self) -> tuple[int, int]:
        """(period, offset) in nanoseconds."""
        return to_ns(self.period), to_ns(self.offset)


@dataclasses.dataclass
class Schedule:
    """The declared events of every leaf of a diagram, and the stateful leaves left unread."""

    events: list[DeclaredEvent]
    unreadable: list[str]  # leaves with state whose timing could not be read
    systems: dict[str, object]  # every leaf by block name
    output_names: dict[CodeType, list[str]]  # captured output-port calc code -> port names

    def of(self, block: str) -> list[DeclaredEvent]:
        return [e for e in self.events if e.block == block]

    def periodic(self, block: str, kind: str | None = None) -> list[DeclaredEvent]:
        """The block's periodic events (of `kind`), by offset."""
        return sorted((e for e in self.of(block) if e.trigger == "periodic"
                       and (kind is None or e.kind == kind)), key=lambda e: e.offset)

    @property
    def periods(self) -> list[float]:
        """Every distinct declared period, shortest first."""
        return sorted({e.period for e in self.events if e.trigger == "periodic"})


# --- 1. capturing declarations while a diagram is built -------------------------------------
# name -> (trigger, kind, index of the period argument or None, index of the callback argument,
#          its keyword). Kind None: read from the Event object passed.
_EVENT_METHODS = {
    "DeclarePeriodicDiscreteUpdateEvent": ("periodic", "discrete", 0, 2, "update"),
    "DeclarePeriodicUnrestrictedUpdateEvent": ("periodic", "unrestricted", 0, 2, "update"),
    "DeclarePeriodicPublishEvent": ("periodic", "publish", 0, 2, "publish"),
    "DeclarePeriodicEvent": ("periodic", None, 0, 2, "event"),
    "DeclarePerStepDiscreteUpdateEvent": ("per_step", "discrete", None, 0, "update"),
    "DeclarePerStepUnrestrictedUpdateEvent": ("per_step", "unrestricted", None, 0, "update"),
    "DeclarePerStepPublishEvent": ("per_step", "publish", None, 0, "publish"),
    "DeclarePerStepEvent": ("per_step", None, None, 0, "event"),
    "DeclareInitializationDiscreteUpdateEvent": ("initialization", "discrete", None, 0, "update"),
    "DeclareInitializationUnrestrictedUpdateEvent": ("initialization", "unrestricted", None, 0,
                                                     "update"),
    "DeclareInitializationPublishEvent": ("initialization", "publish", None, 0, "publish"),
    "DeclareInitializationEvent": ("initialization", None, None, 0, "event"),
}
_OUTPUT_METHODS = {"DeclareVectorOutputPort": 2, "DeclareAbstractOutputPort": 2}  # calc index


def code_of(callback) -> CodeType | None:
    """The code object a callable runs (bound methods, functions, lambdas, functools.partial)."""
    while hasattr(callback, "func") and not hasattr(callback, "__code__"):  # functools.partial
        callback = callback.func
    callback = getattr(callback, "__func__", callback)
    return getattr(callback, "__code__", None)


def _arg(args, kwargs, index, keyword):
    return args[index] if index is not None and len(args) > index else kwargs.get(keyword)


def _event_kind(event) -> str:
    for cls, kind in ((DiscreteUpdateEvent, "discrete"), (UnrestrictedUpdateEvent, "unrestricted"),
                      (PublishEvent, "publish")):
        if isinstance(event, cls):
            return kind
    return "unknown"


class EventDeclarations:
    """What ``capture_event_declarations`` saw: per system, its declared events and the names of
    its output ports' calc functions. Holds the systems (strong references)."""

    def __init__(self):
        self._events: dict[int, tuple[object, list[dict]]] = {}
        self.output_names: dict[CodeType, list[str]] = {}  # one calc may serve several ports

    def _add(self, system, entry: dict | None = None):
        entries = self._events.setdefault(id(system), (system, []))[1]
        if entry is not None:
            entries.append(entry)

    def of(self, system) -> list[dict] | None:
        """The events captured for `system` ([] for one seen declaring only output ports; None:
        not built under the capture)."""
        found = self._events.get(id(system))
        return None if found is None or found[0] is not system else found[1]


@contextlib.contextmanager
def capture_event_declarations():
    """Record the event and output-port declarations of every Python LeafSystem constructed
    inside the ``with`` block; yields an ``EventDeclarations``. Not thread-safe (it patches
    pydrake's LeafSystem class for the duration)."""
    record = EventDeclarations()
    originals = {name: LeafSystem.__dict__[name] for name in (*_EVENT_METHODS, *_OUTPUT_METHODS)}

    def event_wrapper(name, original):
        trigger, kind, period_index, callback_index, keyword = _EVENT_METHODS[name]

        def wrapper(self, *args, **kwargs):
            result = original(self, *args, **kwargs)
            callback = _arg(args, kwargs, callback_index, keyword)
            period = _arg(args, kwargs, period_index, "period_sec")
            offset = _arg(args, kwargs, None if period_index is None else period_index + 1,
                          "offset_sec")
            code = None if kind is None else code_of(callback)
            record._add(self, dict(trigger=trigger, kind=kind or _event_kind(callback),
                                   period=None if period is None else float(period),
                                   offset=None if offset is None else float(offset),
                                   callback=getattr(code, "co_qualname", "") if code else "",
                                   code=code))
            return result
        return wrapper

    def output_wrapper(name, original):
        calc_index = _OUTPUT_METHODS[name]

        def wrapper(self, *args, **kwargs):
            record._add(self)
            code = code_of(_arg(args, kwargs, calc_index, "calc"))
            port_name = _arg(args, kwargs, 0, "name")
            if code is not None and port_name is not None:
                record.output_names.setdefault(code, []).append(str(port_name))
            return original(self, *args, **kwargs)
        return wrapper

    try:
        for name, original in originals.items():
            wrap = event_wrapper if name in _EVENT_METHODS else output_wrapper
            setattr(LeafSystem, name, wrap(name, original))
        yield record
    finally:
        for name, original in originals.items():
            setattr(LeafSystem, name, original)


# --- 2./3. reading a built diagram ----------------------------------------------------------
def leaf_systems(diagram) -> dict[str, object]:
    """Every leaf below `diagram` by its path relative to it ("station::plant")."""
    root = diagram.GetSystemPathname()
    out: dict[str, object] = {}

    def visit(system):
        if hasattr(system, "GetSystems"):  # a Diagram
            for child in system.GetSystems():
                visit(child)
        else:
            out[system.GetSystemPathname()[len(root) + 2:]] = system
    visit(diagram)
    return out


def is_python_system(system) -> bool:
    """A LeafSystem subclass written in Python (its callbacks are Python code)."""
    return not type(system).__module__.startswith("pydrake")


def has_state(system) -> bool:
    return system.num_discrete_state_groups() > 0 or system.num_abstract_states() > 0


def read_schedule(diagram, declarations: EventDeclarations | None = None) -> Schedule:
    """The declared events of every leaf of `diagram` (see the module docstring for the sources)."""
    systems = leaf_systems(diagram)
    events, unreadable = [], []
    for block, system in systems.items():
        captured = declarations.of(system) if declarations is not None else None
        if captured is not None:
            events += [DeclaredEvent(block, source="captured", **entry) for entry in captured]
            continue
        unique = system.GetUniquePeriodicDiscreteUpdateAttribute()
        if unique is not None:
            events.append(DeclaredEvent(block, "periodic", "discrete", unique.period_sec(),
                                        unique.offset_sec(), "", "unique_attribute"))
        elif isinstance(system, MultibodyPlant) and system.time_step() > 0:
            events.append(DeclaredEvent(block, "periodic", "discrete", system.time_step(), 0.0,
                                        "MultibodyPlant discrete step", "time_step"))
        elif has_state(system):
            unreadable.append(block)
    names = ({code: list(v) for code, v in declarations.output_names.items()}
             if declarations is not None else {})
    return Schedule(events, unreadable, systems, names)
