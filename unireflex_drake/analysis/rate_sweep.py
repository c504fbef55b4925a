"""Rate sweep (the paper's Q4): does the reflex rate, not the chunk rate, set recovery time?

On a disturbed sustained-contact task (default Wipe (Curve) with its Table 3 press on the board),
each *point* is a reflex rate (or none: the frozen policy alone, i.e. chunk-rate control only)
and a slow-policy inference latency L; each trial is one held-out seed, rolled out closed loop
with the disturbance on. Per trial, on the contact arm:

- the onset: the first sample where the station's ``disturbance_scale`` is > 0 (trials where
  the task never reaches contact, so never gets disturbed, are counted as "undisturbed");
- T_rec (``force_metrics.recovery_time``): from the onset until ‖F_meas‖ is back within ±20 %
  of the reference and stays there 0.2 s; NaN (not recovered) if that never happens. The
  reference is the reflex's F_ref, and — without a reflex, which has none — the force the arm
  exerted over the 0.3 s before the onset;
- F-err (paper Eq. 8) over the samples where the gate is engaged (g > 0.5), against F_ref.

A reflex of rate r is a checkpoint trained at that rate (``reflex_paths[r]``: Stage II on
demonstrations logged at least that fast); its period replaces ``controllers.reflex.period``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..force_metrics import exerted_force, force_error, recovery_time
from ..io import atomic_write_bytes, atomic_write_json

PRE_ONSET_WINDOW = 0.3  # [s] the reference of a trial without a reflex


@dataclass(frozen=True)
class Trial:
    task: str
    seed: int
    rate: float | None  # reflex rate [Hz]; None: no reflex (chunk only)
    latency: float  # [s]
    backbone: str  # checkpoint path
    reflex: str | None  # checkpoint path (None with rate None)
    duration: float
    arm: str = "right"

    @property
    def label(self) -> str:
        return "none" if self.rate is None else f"{self.rate:g} Hz"


def trial_scenario_override(trial: Trial) -> str:
    """The YAML override of a trial's scenario: seed, duration, disturbance on, L, reflex period."""
    controllers = f"policy: {{latency: {trial.latency}}}"
    if trial.rate is not None:
        controllers += f", reflex: {{period: {1.0 / trial.rate!r}}}"
    return (f"{{seed: {trial.seed}, duration: {trial.duration}, "
            f"{trial.task}: {{disturbance: {{enabled: true}}}}, controllers: {{{controllers}}}}}")


def score_trial(log: Mapping[str, np.ndarray], arm: str, has_reflex: bool) -> dict:
    """T_rec, F-err and the onset of one recorded trial (module docstring)."""
    t = log["time"]
    scale = log["disturbance_scale"][:, 0]
    if not (scale > 0).any():
        return {"disturbed": False, "T_rec": math.nan, "F_err": math.nan, "onset": math.nan}
    onset = float(t[np.argmax(scale > 0)])
    measured = exerted_force(log[f"{arm}.wrench"])
    gate = log[f"{arm}_vic/gate"][:, 0]
    if has_reflex:
        reference = log[f"gru_reflex/{arm}.F_ref"]
        engaged = gate > 0.5
        f_err = force_error(measured, reference, engaged) if engaged.any() else math.nan
    else:
        before = (t >= onset - PRE_ONSET_WINDOW) & (t < onset)
        reference = np.tile(measured[before].mean(0) if before.any() else np.zeros(3), (len(t), 1))
        f_err = math.nan
    return {"disturbed": True, "onset": onset, "F_err": f_err,
            "T_rec": recovery_time(t, measured, reference, onset)}


def run_trial(trial: Trial) -> dict:
    """Roll one trial out (a process-pool job: loads its own networks) and score it."""
    import torch

    from ..diagram import MakeUniReflexDiagram
    from ..networks.checkpoint import load_checkpoint
    from ..networks.reflex_checkpoint import load_reflex
    from ..rollout import run_episode
    from ..scenario import load_scenario

    torch.set_num_threads(1)
    scenario = load_scenario(f"{trial.task}_demo", override=trial_scenario_override(trial))
    backbone = load_checkpoint(trial.backbone)
    reflex = None if trial.reflex is None else load_reflex(
        trial.reflex, backbone, fast_steps_per_action=scenario.controllers.policy.action_period * trial.rate)
    signals = [f"{trial.arm}.wrench", f"{trial.arm}_vic/gate", "disturbance_scale"]
    if reflex is not None:
        signals.append(f"gru_reflex/{trial.arm}.F_ref")
    # The latency axis deploys each rate's reflex at latencies it was not trained at, on purpose.
    log = run_episode(MakeUniReflexDiagram(scenario, backbone, reflex, allow_contract=("latency",)),
                      trial.duration, signals, faults=scenario.faults, seed=scenario.seed)
    record = {**asdict(trial), "status": log.status, "events": log.events}
    if log.status != "ok":  # a rollout that fails is reported, never lost
        return {**record, "disturbed": False, "T_rec": math.nan, "F_err": math.nan,
                "onset": math.nan, "error": log.message}
    return {**record, **score_trial(log.arrays, trial.arm, reflex is not None)}


def summarize(results: Sequence[dict]) -> list[dict]:
    """One row per (rate, latency): trials, disturbed, recovered, T_rec median and IQR over the
    recovered, F-err mean over the disturbed."""
    rows = {}
    for r in results:
        rows.setdefault((r["rate"], r["latency"]), []).append(r)
    table = []
    for (rate, latency), trials in sorted(rows.items(), key=lambda kv: (kv[0][0] or 0.0, kv[0][1])):
        disturbed = [r for r in trials if r["disturbed"]]
        recovered = [r["T_rec"] for r in disturbed if np.isfinite(r["T_rec"])]
        f_errs = [r["F_err"] for r in disturbed if np.isfinite(r["F_err"])]
        q = np.percentile(recovered, [25, 50, 75]) if recovered else [math.nan] * 3
        table.append({"rate": rate, "latency": latency, "trials": len(trials),
                      "disturbed": len(disturbed), "recovered": len(recovered),
                      "T_rec_median": float(q[1]), "T_rec_q25": float(q[0]), "T_rec_q75": float(q[2]),
                      "F_err_mean": float(np.mean(f_errs)) if f_errs else math.nan,
                      "errors": sum("error" in r for r in trials)})
    return table


def markdown_table(table: Sequence[dict]) -> str:
    lines = ["| reflex rate | L [s] | trials | disturbed | recovered | T_rec median [s] (IQR) | F-err |",
             "|---|---|---|---|---|---|---|"]
    for row in table:
        rate = "none (chunk only)" if row["rate"] is None else f"{row['rate']:g} Hz"
        t = (f"{row['T_rec_median']:.2f} ({row['T_rec_q25']:.2f}–{row['T_rec_q75']:.2f})"
             if np.isfinite(row["T_rec_median"]) else "—")
        f = f"{row['F_err_mean']:.3f}" if np.isfinite(row["F_err_mean"]) else "—"
        lines.append(f"| {rate} | {row['latency']:g} | {row['trials']} | {row['disturbed']} | "
                     f"{row['recovered']} | {t} | {f} |")
    return "\n".join(lines)


def plot_sweep(table: Sequence[dict], nominal_latency: float, nominal_rate: float):
    """Left: T_rec and F-err against the reflex rate at the nominal L ("none" at the left);
    right: the same against L at the nominal rate and without a reflex. Each T_rec point is
    annotated recovered/disturbed. Returns the figure."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex="col", sharey="row", constrained_layout=True)
    by_rate = sorted((r for r in table if abs(r["latency"] - nominal_latency) < 1e-9),
                     key=lambda r: -1 if r["rate"] is None else r["rate"])
    x = np.arange(len(by_rate))
    _draw(axes[0, 0], axes[1, 0], by_rate, x)
    axes[1, 0].set_xticks(x, ["none" if r["rate"] is None else f"{r['rate']:g}" for r in by_rate])
    axes[1, 0].set_xlabel("reflex rate [Hz]")
    axes[1, 0].set_xlim(-0.5, len(by_rate) - 0.5)
    for rate, style in ((nominal_rate, "o-"), (None, "s--")):
        rows = sorted((r for r in table if r["rate"] == rate), key=lambda r: r["latency"])
        if rows:
            _draw(axes[0, 1], axes[1, 1], rows, np.array([r["latency"] for r in rows]), style,
                  "no reflex (chunk only)" if rate is None else f"reflex {rate:g} Hz")
    axes[1, 1].set_xlabel("inference latency L [s]")
    latencies = sorted({r["latency"] for r in table})
    pad = 0.1 * (latencies[-1] - latencies[0]) if len(latencies) > 1 else 0.05
    axes[1, 1].set_xlim(latencies[0] - pad, latencies[-1] + pad)
    axes[0, 1].legend(fontsize=8)
    axes[0, 0].set_ylabel("T_rec [s] (median, IQR; recovered only)")
    axes[1, 0].set_ylabel("F-err (mean, g > 0.5)")
    axes[0, 0].set_title(f"reflex rate sweep, L = {nominal_latency:g} s")
    axes[0, 1].set_title("latency sweep")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    return fig


def _draw(ax_t, ax_f, rows, xs, style="o-", label=None):
    med = np.array([r["T_rec_median"] for r in rows])
    lo, hi = np.array([r["T_rec_q25"] for r in rows]), np.array([r["T_rec_q75"] for r in rows])
    line = ax_t.errorbar(xs, med, yerr=[med - lo, hi - med], fmt=style, capsize=3, label=label)
    for xi, r in zip(xs, rows):
        ax_t.annotate(f"{r['recovered']}/{r['disturbed']}", (xi, 0), textcoords="offset points",
                      xytext=(0, 3), ha="center", fontsize=7, xycoords=("data", "axes fraction"))
    ax_f.plot(xs, [r["F_err_mean"] for r in rows], style, color=line[0].get_color())


def write_report(results: Sequence[dict], out: str | Path, nominal_latency: float,
                 nominal_rate: float) -> dict[str, Path]:
    """rate_sweep.json (every trial + the table), rate_sweep.md, rate_sweep.png in `out`."""
    import io

    out = Path(out)
    table = summarize(results)
    paths = {"json": atomic_write_json(out / "rate_sweep.json", {"trials": list(results), "table": table}),
             "md": atomic_write_bytes(out / "rate_sweep.md", (markdown_table(table) + "\n").encode())}
    fig = plot_sweep(table, nominal_latency, nominal_rate)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    paths["png"] = atomic_write_bytes(out / "rate_sweep.png", buffer.getvalue())
    return paths


def sweep_trials(task: str, backbone: str, reflex_paths: Mapping[float, str], rates: Sequence[float | None],
                 latencies: Sequence[float], trials: int, seed0: int, duration: float,
                 nominal_latency: float, nominal_rate: float) -> list[Trial]:
    """Every rate at the nominal latency, every latency at the nominal rate and without a reflex."""
    missing = [r for r in rates if r is not None and r not in reflex_paths]
    if missing:
        raise ValueError(f"no reflex checkpoint for rate(s) {missing} Hz; have {sorted(reflex_paths)}")
    points = {(r, nominal_latency) for r in rates}
    points |= {(r, L) for L in latencies for r in (nominal_rate, None) if r in rates}
    return [Trial(task, seed0 + i, r, L, backbone, None if r is None else str(reflex_paths[r]), duration)
            for r, L in sorted(points, key=lambda p: (p[0] or 0.0, p[1])) for i in range(trials)]


def load_results(path: str | Path) -> list[dict]:
    return json.loads(Path(path).read_text())["trials"]
