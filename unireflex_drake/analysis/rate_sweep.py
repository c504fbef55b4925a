"""Rate sweep (the paper's Q4): does the reflex rate, not the chunk rate, set recovery time?

On a disturbed sustained-contact task (default Wipe (Curve) with its Table 3 press on the board),
each *point* is a reflex rate (or none: the frozen policy alone, i.e. chunk-rate control only)
and a slow-policy inference latency L; each trial is one held-out seed, rolled out closed loop
with the disturbance on (``evaluate.suites``, suite ``rates``). Per trial, on the contact arm
(``evaluate.episode``):

- the onset: the first sample where the station's ``disturbance_scale`` is > 0 (trials where
  the task never reaches contact, so never gets disturbed, are counted as "undisturbed");
- T_rec: from the onset until the force along the task's contact axis is back within ±20 % of
  the task's target force and stays there 0.2 s; NaN (not recovered) if that never happens —
  the same target with and without a reflex (never a reflex's own F_ref);
- F-err (paper Eq. 8) over the engaged contact, against the same target.

A reflex of rate r is a checkpoint trained at that rate (Stage II on demonstrations logged at
least that fast: ``benchmarks/rate_sweep.py``); its period replaces ``controllers.reflex.period``.
This module summarises, tabulates and plots the trials.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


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
    axes[1, 0].set_ylabel("F-err vs the task's target (mean)")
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
