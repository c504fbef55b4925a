"""Analyses of built diagrams. ``timing``: record every event of every block without editing the
systems; ``schedule_check``: fired at the declared period and offset?; ``latency``: the latency
chain per path, analytic and measured; ``budget``: wall µs per simulated second and real-time
margins; ``timeline_plot``: the event timeline; ``unireflex_timing``: all of it for a UniReflex
scenario (``unireflex timing``)."""

from .budget import ComputeBudget, compute_budget
from .declared import (DeclaredEvent, EventDeclarations, Schedule, capture_event_declarations,
                       read_schedule)
from .latency import (LatencyPath, PathLatency, Stage, analyze_latency, chain_latency,
                      latency_bounds, measure_latency)
from .schedule_check import ScheduleCheck, check_schedule
from .timeline_plot import plot_timeline
from .timing import Firing, Stimulus, TimingRecord, record_timing, simulate

__all__ = ["ComputeBudget", "DeclaredEvent", "EventDeclarations", "Firing", "LatencyPath",
           "PathLatency", "Schedule", "ScheduleCheck", "Stage", "Stimulus", "TimingRecord",
           "analyze_latency", "capture_event_declarations", "chain_latency", "check_schedule",
           "compute_budget", "latency_bounds", "measure_latency", "plot_timeline",
           "read_schedule", "record_timing", "simulate"]
