"""The event timeline of a TimingRecord: one row per block over a window of simulated time."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .schedule_check import PERIODIC_KINDS, fmt_s
from .timing import TimingRecord


def _row_period(record: TimingRecord, block: str) -> tuple[float, bool]:
    """(period, declared): the shortest declared period, else the observed gcd interval."""
    periods = [e.period for e in record.schedule.periodic(block)]
    if periods:
        return min(periods), True
    t = np.unique([f.t_ns for f in record.of(block) if f.kind in (*PERIODIC_KINDS, "state_change")])
    return (float(np.gcd.reduce(np.diff(t))) / 1e9 if t.size > 1 else float("inf")), False


def plot_timeline(record: TimingRecord, path: str | Path,
                  window: tuple[float, float] | None = None,
                  markers: Mapping[str, Sequence[float]] | None = None,
                  traces: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None,
                  title: str | None = None) -> Path:
    """Writes the timeline to `path` (any format matplotlib writes) and returns it.

    Top: one row per block, a tick per firing of its discrete/unrestricted/publish events (one
    colour per callback) or per observed state change (C++ blocks); slowest blocks first.
    `markers` ({label: times}) are drawn as vertical lines across every panel (chunk boundaries,
    the gate's switch). Middle (with `traces`, {label: (t, value)}): signals such as g(t), as
    steps. Bottom: the wall time of every Python firing (log scale).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0, t1 = window or (record.t_start_ns / 1e9, record.t_end_ns / 1e9)
    shown = [f for f in record.firings if f.phase == "advance" and t0 <= f.t <= t1]
    events = [f for f in shown if f.kind in (*PERIODIC_KINDS, "state_change")]
    periods = {b: _row_period(record, b) for b in {f.block for f in events}}
    blocks = sorted(periods, key=lambda b: (-periods[b][0], b))
    panels = 2 + bool(traces)
    fig, axes = plt.subplots(panels, 1, sharex=True, figsize=(14, 1.2 + 0.45 * len(blocks) + 2.4 *
                                                             (panels - 1)),
                             gridspec_kw=dict(height_ratios=[max(2, 0.45 * len(blocks))]
                                              + [1.6] * (panels - 1)))
    ax = axes[0]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    legend_done: set[str] = set()
    for row, block in enumerate(blocks):
        mine = [f for f in events if f.block == block]
        callbacks = sorted({f.callback for f in mine})
        for i, callback in enumerate(callbacks):
            times = [f.t for f in mine if f.callback == callback]
            label = callback if len(callbacks) > 1 and callback not in legend_done else None
            legend_done.add(callback)
            ax.eventplot([times], lineoffsets=row, linelengths=0.7, linewidths=0.8,
                         colors=[colours[i % len(colours)]], label=label)
    ax.set_yticks(range(len(blocks)))
    ax.set_yticklabels([f"{b}  ({fmt_s(periods[b][0])}{'' if periods[b][1] else ', observed'})"
                        if np.isfinite(periods[b][0]) else b for b in blocks])
    ax.set_ylim(-0.7, len(blocks) - 0.3)
    ax.invert_yaxis()
    ax.set_title(title or f"{record.diagram}: event timeline")

    styles = ["--", ":", "-.", (0, (5, 1))]
    for i, (label, times) in enumerate((markers or {}).items()):
        times = [t for t in times if t0 <= t <= t1]
        for j, t in enumerate(times):
            for a in axes:
                a.axvline(t, color="k" if i == 0 else colours[(i + 3) % len(colours)],
                          linestyle=styles[i % len(styles)], linewidth=1.0, alpha=0.7,
                          label=label if (j == 0 and a is axes[0]) else None)
    outside = dict(loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0, fontsize=7)
    if ax.get_legend_handles_labels()[1]:
        ax.legend(**outside)

    if traces:
        tax = axes[1]
        for label, (t, v) in traces.items():
            tax.step(t, v, where="post", label=label)
        tax.set_ylabel("signal")
        tax.legend(**outside)

    wax = axes[-1]
    python = [f for f in shown if np.isfinite(f.wall_us) and f.wall_us > 0]
    for i, block in enumerate(sorted({f.block for f in python})):
        mine = [f for f in python if f.block == block]
        wax.scatter([f.t for f in mine], [f.wall_us for f in mine], s=4,
                    color=colours[i % len(colours)], label=block)
    wax.set_yscale("log")
    wax.set_ylabel("wall µs per firing")
    wax.set_xlabel("simulated time [s]")
    wax.set_xlim(t0, t1)
    handles, labels = wax.get_legend_handles_labels()
    if labels:
        wax.legend(markerscale=2, **outside)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
