"""One held-out episode twice — the frozen backbone alone, then with UniReflex — on the same seed,
recorded and drawn side by side (``unireflex demo``).

    comparison = compare_episode("wipe_curve", seed=2513, kind="dp")
    plot_comparison(comparison, "out/wipe_curve_2513.png")

Each run records the contact arm's force along the task's contact axis (its wrist, the held
load taken out) against the task's target force, the engaged contact, and — with the reflex —
both gates, the reflex's F_ref along the axis and the VIC's stiffness.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .evaluation import contact_force, episode_override, evaluate_episode_log, score_episode
from .station.bimanual_station import ARMS
from .tasks import TASKS

REFLEX_PORTS = tuple(f"{arm}_gate/{port}" for arm in ARMS for port in ("gate", "filtered_force")) + tuple(
    f"gru_reflex/{arm}.{name}" for arm in ARMS for name in ("F_ref", "Phi_K", "delta_x")) + tuple(
    f"{arm}_vic/stiffness" for arm in ARMS)


def run_one(scenario, backbone, reflex=None, progress: bool = False, ports=()) -> dict:
    """{"result": ``evaluation.score_episode`` and the wall time, "arrays": the record (with
    REFLEX_PORTS when there is a reflex, and `ports`), "events", "safety", "contact": (force,
    engaged, target), "contact_arm", "axis", "band": the force band [N] a wipe's Phase II asks
    for (None for the other tasks)} of one episode."""
    start = time.perf_counter()
    log = evaluate_episode_log(scenario, backbone, reflex, progress=progress,
                               ports=(REFLEX_PORTS if reflex is not None else ()) + tuple(ports))
    result = {**score_episode(scenario, log), "wall_s": time.perf_counter() - start}
    arrays = log.arrays
    script = TASKS[scenario.task].teleop_script(log.layout, getattr(scenario, scenario.task),
                                                 scenario.teleop)
    return {"result": result, "arrays": arrays, "events": log.events, "safety": log.safety,
            "contact": contact_force(scenario, arrays, log.layout, log.held_masses),
            "contact_arm": script.contact_arm, "axis": script.contact_axis,
            "band": _force_band(scenario)}


def _force_band(scenario) -> tuple[float, float] | None:
    """(low, high) [N]: a wipe's Phase II band (``strip.force_band_N``)."""
    cfg = getattr(scenario, scenario.task)
    strip = getattr(cfg, "strip", None)
    return None if strip is None else strip.force_band_N(cfg.target_force)


def compare_episode(task: str, seed: int, kind: str = "dp", duration: float | None = None,
                    backbone_path: str | Path | None = None, reflex_path: str | Path | None = None,
                    progress: bool = False) -> dict:
    """{"frozen": run, "unireflex": run, "task", "seed", "kind"} of the shipped backbone `kind`
    and its shipped reflex (or the checkpoints at `backbone_path`, `reflex_path`)."""
    import torch

    from .checkpoints import checkpoint_path, reflex_checkpoint_path
    from .networks.checkpoint import load_checkpoint
    from .networks.reflex_checkpoint import load_reflex
    from .scenario import load_scenario

    torch.set_num_threads(1)
    backbone = load_checkpoint(backbone_path or checkpoint_path(kind))
    reflex = load_reflex(reflex_path or reflex_checkpoint_path(kind), backbone)
    scenario = load_scenario(f"{task}_demo", override=episode_override(seed, duration))
    return {"task": task, "seed": int(seed), "kind": kind,
            "frozen": run_one(scenario, backbone, None, progress),
            "unireflex": run_one(scenario, backbone, reflex, progress)}


def _outcome(result: dict) -> str:
    phase = lambda key: "✓" if result.get(key, 0.0) >= 0.5 else "✗"  # noqa: E731
    stops = f", {int(result['safety_stops'])} safe stop" if result.get("safety_stops") else ""
    return f"Phase I {phase('phase_I')}  Phase II {phase('phase_II')}{stops}"


def plot_comparison(comparison: dict, path=None):
    """Two columns (frozen | UniReflex): the contact force along the task's axis against the
    target (and the reflex's F_ref there), the gates, the contact arm's stiffness. Written
    atomically to `path` if given; returns the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import atomic_write_bytes

    fig, axes = plt.subplots(3, 2, figsize=(13, 8.5), sharex=True, sharey="row",
                             gridspec_kw={"height_ratios": [2.2, 1, 1]}, constrained_layout=True)
    label = {"frozen": f"frozen {comparison['kind'].upper()} (fixed impedance)",
             "unireflex": f"UniReflex + {comparison['kind'].upper()}"}
    for col, name in enumerate(("frozen", "unireflex")):
        run = comparison[name]
        t, arrays = run["arrays"]["time"], run["arrays"]
        force, engaged, target = run["contact"]
        arm, axis = run["contact_arm"], run["axis"]
        ax = axes[0, col]
        ax.fill_between(t, 0, 1, where=engaged, color="tab:orange", alpha=0.12, lw=0,
                        transform=ax.get_xaxis_transform(), label="contact engaged")
        ax.plot(t, force, color="tab:blue", lw=1.2, label=f"measured ({arm} wrist, along the task axis)")
        ax.axhline(target, color="k", ls="--", lw=1.0, label=f"task target {target:g} N")
        if run.get("band") is not None:
            low, high = run["band"]
            ax.axhspan(low, high, color="tab:green", alpha=0.08, lw=0,
                       label=f"Phase II force band {low:.3g}–{high:.3g} N")
        if name == "unireflex":
            push = -(arrays[f"gru_reflex/{arm}.F_ref"] @ axis) * arrays[f"{arm}_gate/gate"][:, 0]
            ax.plot(t, push, color="tab:red", lw=1.0,
                    label="g·F_ref along the axis (the reflex's output; the VIC bounds it to the contact)")
        r = run["result"]
        ax.set_title(f"{label[name]}: {_outcome(r)}\nF-err {r.get('F_err', float('nan')):.2f}",
                     fontsize=10, loc="left")
        ax.legend(loc="upper left", fontsize=7)
        ax.set_ylabel("force [N]")
        ax = axes[1, col]
        if name == "unireflex":
            for a in ARMS:
                ax.plot(t, arrays[f"{a}_gate/gate"][:, 0], lw=1.1, label=f"{a} gate g")
            ax.legend(loc="upper left", fontsize=7)
        else:
            ax.text(0.5, 0.5, "no gate: Phase I law throughout", ha="center", va="center",
                    transform=ax.transAxes, fontsize=9, color="0.4")
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("gate")
        ax = axes[2, col]
        if name == "unireflex":
            k = arrays[f"{arm}_vic/stiffness"][:, 3:]
            for i, c in enumerate("xyz"):
                ax.plot(t, k[:, i], lw=1.0, label=f"K{c}")
            ax.legend(loc="upper left", fontsize=7, ncol=3)
        else:
            ax.text(0.5, 0.5, "K = k_base", ha="center", va="center", transform=ax.transAxes,
                    fontsize=9, color="0.4")
        ax.set_ylabel(f"{arm} stiffness [N/m]")
        ax.set_xlabel("time [s]")
    fig.suptitle(f"{comparison['task']}, seed {comparison['seed']}: the same episode without and "
                 f"with the reflex", fontsize=12)
    if path is not None:
        import io
        buffer = io.BytesIO()
        fig.savefig(buffer, format=Path(path).suffix.lstrip(".") or "png", dpi=110)
        atomic_write_bytes(path, buffer.getvalue())
    return fig


def summary(comparison: dict) -> dict:
    """The JSON summary: both runs' results and events, and a wipe's Phase II force band [N]."""
    def plain(value):
        if isinstance(value, (np.floating, np.integer)):
            return value.item()
        return value
    band = comparison["frozen"].get("band")
    return {"task": comparison["task"], "seed": comparison["seed"], "kind": comparison["kind"],
            "force_band_N": None if band is None else [float(b) for b in band],
            **{name: {"result": {k: plain(v) for k, v in comparison[name]["result"].items()},
                      "events": comparison[name]["events"], "safety": comparison[name]["safety"]}
               for name in ("frozen", "unireflex")}}
