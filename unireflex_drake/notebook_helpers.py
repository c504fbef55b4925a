"""What the notebooks (``notebooks/*.ipynb``) call beyond the package's own API: the quick flag,
a diagram's SVG and a figure in a cell, a rollout that samples ports inside the diagram (with an
optional live Meshcat view), its plot, the declared-schedule table and a budget comparison.

Signals are named as ``rollout.resolve_port`` takes them: ``"port"`` (an output port of the
diagram) or ``"system/port"`` (``"right_vic/gate"`` is the g the right VIC receives, in the
UniReflex and in the frozen-policy diagram alike).
"""

from __future__ import annotations

import os
import shutil

import numpy as np
from .rollout import run_episode
from .station.bimanual_station import ARMS

QUICK_ENV = "UNIREFLEX_QUICK"


def quick_mode() -> bool:
    """True where the environment sets UNIREFLEX_QUICK to 1 (or yes/true): the notebooks then
    shorten every simulation (the test suite runs them so)."""
    return os.environ.get(QUICK_ENV, "").strip().lower() in ("1", "yes", "true")


def show_diagram(system, max_depth: int = 1):
    """An ``IPython.display.SVG`` of `system`'s Graphviz export (needs graphviz's ``dot``); without
    ``dot``, a Markdown note and the head of the DOT source."""
    from IPython.display import SVG, Markdown

    from .graphviz import normalized_dot, svg_of

    if shutil.which("dot") is None:
        head = "\n".join(normalized_dot(system, max_depth).splitlines()[:25])
        return Markdown("graphviz's `dot` is not installed (`apt-get install graphviz`); the "
                        f"committed SVGs are in `diagrams/`. DOT source (head):\n```\n{head}\n```")
    return SVG(svg_of(system, max_depth))


def show_figure(fig, dpi: int = 100):
    """An ``IPython.display.Image`` (PNG) of a matplotlib figure, which is then closed: it shows
    whatever backend is active (``plots.py`` and the timeline select Agg, under which a bare
    figure in a cell shows only its repr)."""
    import io

    import matplotlib.pyplot as plt
    from IPython.display import Image

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    plt.close(fig)
    return Image(data=buffer.getvalue())


def committed_records(*folders: str) -> list[dict]:
    """The episode records of the committed evaluations ``docs/results/<folder>/episodes.jsonl.gz``
    of this checkout (what ``evaluate.report`` tabulates and plots)."""
    import gzip
    import json
    from pathlib import Path

    results = Path(__file__).resolve().parents[1] / "docs" / "results"
    records = []
    for folder in folders:
        path = results / folder / "episodes.jsonl.gz"
        if not path.exists():
            known = sorted(p.parent.name for p in results.glob("*/episodes.jsonl.gz"))
            raise FileNotFoundError(f"no committed evaluation {folder!r} ({path}); there are {known}")
        with gzip.open(path, "rt") as f:
            records += [json.loads(line) for line in f]
    return records


def subsystem_ports(diagram) -> dict[str, dict[str, list[str]]]:
    """{subsystem name: {"inputs": [...], "outputs": [...]}} of a diagram's direct subsystems."""
    return {s.get_name(): {"inputs": [s.get_input_port(i).get_name()
                                      for i in range(s.num_input_ports())],
                           "outputs": [s.get_output_port(i).get_name()
                                       for i in range(s.num_output_ports())]}
            for s in diagram.GetSystems()}


def default_signals(diagram) -> list[str]:
    """Per arm: the wrist wrench, the TCP pose, the policy's pose target and the g at the VIC."""
    return [f"{arm}.{port}" for arm in ARMS for port in ("wrench", "tcp_pose")] + [
        f"chunk_policy/{arm}.pose_target" for arm in ARMS] + [f"{arm}_vic/gate" for arm in ARMS]


def record_signals(diagram, duration: float, signals=None, check_period: float = 0.01,
                   progress: bool = False, publish=None, seed: int | None = None) -> dict[str, np.ndarray]:
    """A closed-loop rollout (``rollout.run_episode``) sampling `signals` (default
    ``default_signals``; ``rollout.resolve_port`` names) every `check_period`: {"time": (N,),
    "gripper": (N, 2), signal: (N, size)}, plus "events" (grasps, safe stops) and "status".
    `publish(context)` runs after each slice (e.g. a MeshcatView); `seed` (the scenario's)
    seeds the keypoint noise."""
    signals = default_signals(diagram) if signals is None else list(signals)
    log = run_episode(diagram, duration, signals, check_period=check_period, progress=progress,
                      seed=seed, publish=publish)
    return {**log.arrays, "events": log.events, "status": log.status}


def plot_rollout(log: dict, title: str = ""):
    """Three rows (per arm a column): wrist force (x, y, z and |F|), TCP position vs the
    policy's pose target, and g at the VIC with the grasp status. Returns the figure."""
    import matplotlib.pyplot as plt

    t = log["time"]
    fig, axes = plt.subplots(3, len(ARMS), figsize=(11, 7.5), sharex=True, squeeze=False)
    for col, arm in enumerate(ARMS):
        ax_f, ax_x, ax_g = axes[:, col]
        if f"{arm}.wrench" in log:
            force = log[f"{arm}.wrench"][:, 3:6]  # Drake's spatial force: torque first
            for i, axis in enumerate("xyz"):
                ax_f.plot(t, force[:, i], lw=1, label=f"$F_{axis}$")
            ax_f.plot(t, np.linalg.norm(force, axis=1), "k", lw=1.2, label="$|F|$")
        ax_f.set_title(f"{arm} arm")
        ax_f.set_ylabel("wrist force [N]")
        if f"{arm}.tcp_pose" in log:
            for i, axis in enumerate("xyz"):
                line, = ax_x.plot(t, log[f"{arm}.tcp_pose"][:, i], lw=1.2, label=f"TCP {axis}")
                target = log.get(f"chunk_policy/{arm}.pose_target")
                if target is not None:
                    ax_x.plot(t, target[:, i], ls="--", lw=1, color=line.get_color(),
                              label=f"target {axis}")
        ax_x.set_ylabel("TCP position [m]")
        if f"{arm}_vic/gate" in log:
            ax_g.plot(t, log[f"{arm}_vic/gate"][:, 0], lw=1.4, label="g at the VIC")
        ax_g.step(t, log["gripper"][:, col], where="post", ls=":", color="grey",
                  label="holds an object")
        ax_g.set_ylim(-0.05, 1.05)
        ax_g.set_ylabel("gate g")
        ax_g.set_xlabel("time [s]")
        for ax in (ax_f, ax_x, ax_g):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper right", ncol=2)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def schedule_table(schedule) -> str:
    """The declared events of every block (``analysis.Schedule``) as a Markdown table."""
    fmt = (lambda v: "–" if v is None else f"{1e3 * v:g} ms")
    rows = ["| block | trigger | kind | period | offset | callback | read from |",
            "|---|---|---|---|---|---|---|"]
    rows += [f"| {e.block} | {e.trigger} | {e.kind} | {fmt(e.period)} | {fmt(e.offset)} | "
             f"{e.callback or '–'} | {e.source} |"
             for e in sorted(schedule.events, key=lambda e: (e.period or 0.0, e.block))]
    if schedule.unreadable:
        rows.append(f"\nStateful blocks whose timing pydrake does not expose: "
                    f"{', '.join(schedule.unreadable)}")
    return "\n".join(rows)


def plot_budget_comparison(budgets: dict, title: str = "compute budget"):
    """Horizontal bars of wall µs per simulated second per block, one bar group per budget
    ({label: analysis.ComputeBudget}). Returns the figure."""
    import matplotlib.pyplot as plt

    blocks = sorted({b for budget in budgets.values() for b in budget.blocks})
    fig, ax = plt.subplots(figsize=(9, 0.35 * len(blocks) * len(budgets) + 1.5))
    height = 0.8 / max(1, len(budgets))
    for i, (label, budget) in enumerate(budgets.items()):
        values = [budget.blocks.get(b, 0.0) / 1e3 for b in blocks]
        ax.barh(np.arange(len(blocks)) + i * height, values, height,
                label=f"{label} (real-time factor {budget.real_time_factor:.2f})")
    ax.set_yticks(np.arange(len(blocks)) + 0.4 - height / 2, blocks)
    ax.set_xlabel("wall ms per simulated second")
    ax.set_title(title)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


class MeshcatView:
    """A live Meshcat view of a built diagram through its exported ``query_object`` port, for
    ``record_signals(..., publish=view)``: every `period` seconds of simulated time it publishes
    the current geometry (a copy of the QueryObject is a self-contained "baked" snapshot, so a
    standalone MeshcatVisualizer can draw it). Meshcat serves offline on localhost."""

    def __init__(self, diagram, meshcat=None, period: float = 0.04):
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, StartMeshcat

        self.meshcat = meshcat or StartMeshcat()
        self._port = diagram.GetOutputPort("query_object")
        self._viz = MeshcatVisualizer(self.meshcat, MeshcatVisualizerParams(role=Role.kIllustration))
        self._viz_context = self._viz.CreateDefaultContext()
        self._period, self._last = period, -np.inf

    def __call__(self, context) -> None:
        from pydrake.common.value import AbstractValue

        if context.get_time() - self._last < self._period - 1e-9:
            return
        self._last = context.get_time()
        self._viz.query_object_input_port().FixValue(
            self._viz_context, AbstractValue.Make(self._port.Eval(context)))
        self._viz_context.SetTime(context.get_time())
        self._viz.ForcedPublish(self._viz_context)
