"""The evaluation report: Markdown tables (every rate with its trial count and 95 % Wilson
interval), PNG figures, and every episode as CSV, from the records of ``evaluate.runner``.

``write_report(records, out, header)`` writes ``OUT/report.md``, ``OUT/episodes.csv`` and the
figures of the suites the records hold: ``success.png`` (Phase II per backbone and task,
frozen vs UniReflex), ``recovery.png``, ``rate_sweep.png``, ``force_tracking.png``.
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from pathlib import Path
from typing import Sequence

import numpy as np

from .episode import ABLATION, DIAGRAMS
from .suites import ALL_TASKS, BACKBONES, RECOVERY_CONDITIONS, SUSTAINED_TASKS


def wilson(k: int, n: int) -> str:
    """'k/n p % [lo, hi]' with the 95 % Wilson interval."""
    from ..evaluation import wilson_interval

    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} {100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]" if n else "—"


def mean_interval(values) -> str:
    """'mean ± 95 % half-width' of the finite `values` ('—' if none)."""
    values = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    if not len(values):
        return "—"
    if len(values) == 1:
        return f"{values[0]:.2f} (n = 1)"
    return f"{values.mean():.2f} ± {1.96 * values.std(ddof=1) / math.sqrt(len(values)):.2f}"


def _count(rows, field: str) -> int:
    return int(sum(bool(r.get(field, 0.0)) for r in rows))


def phase_ii_matrix(records: Sequence[dict]) -> str:
    """Table 1 at a glance: Phase II (k/n, %) per task (rows) and policy (columns: each
    backbone frozen, then + UniReflex; each baseline as it runs), the best of a row in bold."""
    cells = defaultdict(list)
    for e in records:
        cells[(e["kind"], e["diagram"], e["task"])].append(e["result"])
    columns = list(dict.fromkeys((e["kind"], d) for e in records for d in DIAGRAMS
                                 if (e["kind"], d, e["task"]) in cells))
    tasks = [t for t in ALL_TASKS if any(e["task"] == t for e in records)]
    name = lambda kind, d: (f"{kind} + UniReflex" if d == "unireflex"
                            else kind if kind in BACKBONES else f"{kind} (baseline)")
    lines = ["| task | " + " | ".join(name(*c) for c in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for task in tasks:
        rates = {c: (_count(cells[(*c, task)], "phase_II"), len(cells[(*c, task)]))
                 for c in columns if cells.get((*c, task))}
        best = max((k / n for k, n in rates.values()), default=None)
        row = []
        for c in columns:
            if c not in rates:
                row.append("—")
                continue
            k, n = rates[c]
            text = f"{k}/{n} ({100 * k / n:.0f} %)"
            row.append(f"**{text}**" if k / n == best else text)
        lines.append(f"| {task} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def success_table(records: Sequence[dict]) -> str:
    """Per backbone, task and diagram: Phase I and Phase II (Wilson 95 %; Phase II counts a
    Phase I failure as a failure), Δ Phase II (against frozen; an ablation against UniReflex),
    safe stops per episode with their limits, F-err and the contact force against the task's
    target (mean ± 95 %), wall s per episode."""
    cells = defaultdict(list)
    for e in records:
        cells[(e["kind"], e["task"], e["diagram"])].append(e["result"])
    kinds = list(dict.fromkeys(e["kind"] for e in records))
    tasks = [t for t in ALL_TASKS if any(e["task"] == t for e in records)]
    diagrams = [*DIAGRAMS, *sorted({e["diagram"] for e in records} - set(DIAGRAMS))]
    lines = ["| backbone | task | diagram | n | Phase I | Phase II | Δ Phase II (vs frozen; "
             "an ablation vs UniReflex) | safe stops / ep. (limits) | F-err | contact force [N] "
             "| wall s / ep. |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind in kinds:
        for task in tasks:
            rates = {}
            for diagram in diagrams:
                rows = cells.get((kind, task, diagram))
                if not rows:
                    continue
                n = len(rows)
                for phase in ("phase_I", "phase_II"):
                    rates[(diagram, phase)] = _count(rows, phase) / n
                reference = "unireflex" if diagram.startswith(ABLATION) else "frozen"
                delta = (f"{100 * (rates[(diagram, 'phase_II')] - rates[(reference, 'phase_II')]):+.0f}"
                         if diagram != reference and (reference, "phase_II") in rates else "")
                errors = sum("error" in r for r in rows)
                lines.append(
                    f"| {kind} | {task} | {diagram} | {n} | {wilson(_count(rows, 'phase_I'), n)} | "
                    f"{wilson(_count(rows, 'phase_II'), n)} | {delta} | {safe_stops(rows)} | "
                    f"{mean_interval(r.get('F_err') for r in rows)} | "
                    f"{mean_interval(r.get('contact_force_N') for r in rows)} | "
                    f"{np.mean([r.get('wall_s', np.nan) for r in rows]):.1f}"
                    f"{f' ({errors} errors)' if errors else ''} |")
    return "\n".join(lines)


def safe_stops(rows: Sequence[dict]) -> str:
    """Safe stops per episode of the results `rows`, with the trips per limit, e.g.
    ``0.28 (ee_velocity 19)``."""
    limits = defaultdict(int)
    for r in rows:
        for trip in r.get("trips", []):
            limits[trip.split(":")[1]] += 1
    named = ", ".join(f"{limit} {count}" for limit, count in sorted(limits.items()))
    return f"{sum(r.get('safety_stops', 0.0) for r in rows) / len(rows):.2f}" + (f" ({named})" if named else "")


def ablation_table(records: Sequence[dict]) -> str:
    """Paper Table 2: per diagram (rows) and sustained-contact task (columns), Phase II
    (Wilson 95 %) / F-err against the task's target; safe stops per episode (``safe_stops``)."""
    cells = defaultdict(list)
    for e in records:
        cells[(e["diagram"], e["task"])].append(e["result"])
    tasks = [t for t in SUSTAINED_TASKS
             if any(e["task"] == t and e["diagram"].startswith(ABLATION) for e in records)]
    diagrams = ["unireflex", *sorted({e["diagram"] for e in records} - set(DIAGRAMS)), "frozen"]
    lines = ["| diagram | " + " | ".join(tasks) + " | safe stops / ep. (limits) |",
             "|---|" + "---|" * (len(tasks) + 1)]
    for d in diagrams:
        rows = [r for t in tasks for r in cells.get((d, t), [])]
        if not rows:
            continue
        out = []
        for t in tasks:
            rs = cells.get((d, t), [])
            f = [r.get("F_err") for r in rs if r.get("F_err") is not None and math.isfinite(r["F_err"])]
            out.append(f"{wilson(_count(rs, 'phase_II'), len(rs))} / "
                       f"{np.mean(f):.2f}" if rs and f else wilson(_count(rs, "phase_II"), len(rs)))
        name = d[len(ABLATION):] if d.startswith(ABLATION) else ("full UniReflex" if d == "unireflex"
                                                                  else "frozen (no reflex)")
        lines.append(f"| {name} | " + " | ".join(out) + f" | {safe_stops(rows)} |")
    return "\n".join(lines)


def recovery_table(records: Sequence[dict]) -> str:
    """Paper Table 3: per condition, backbone, task and diagram: trials, how many the
    disturbance reached, recovered (of those, Wilson 95 %), T_rec median [IQR] over the
    recovered, Phase II, safe stops per episode (``safe_stops``)."""
    cells = defaultdict(list)
    for e in records:
        cells[(e["condition"], e["kind"], e["task"], e["diagram"])].append(e["result"])
    lines = ["| condition | backbone | task | diagram | trials | disturbed | recovered (of disturbed) "
             "| T_rec median [IQR] s | Phase II | safe stops / ep. (limits) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for (condition, kind, task, diagram), rows in sorted(cells.items()):
        disturbed = [r for r in rows if r.get("disturbed")]
        t = [r["T_rec"] for r in disturbed if math.isfinite(r.get("T_rec", math.nan))]
        q = np.percentile(t, [25, 50, 75]) if t else None
        lines.append(f"| {condition} | {kind} | {task} | {diagram} | {len(rows)} | {len(disturbed)} | "
                     f"{wilson(len(t), len(disturbed))} | "
                     f"{f'{q[1]:.2f} [{q[0]:.2f}, {q[2]:.2f}]' if q is not None else '—'} | "
                     f"{wilson(_count(rows, 'phase_II'), len(rows))} | {safe_stops(rows)} |")
    return "\n".join(lines)


def generalisation_table(records: Sequence[dict]) -> str:
    """Per task (with the range evaluated and the one trained on), backbone and diagram:
    layouts drawn, unreachable ones, Phase I and Phase II over the reachable (Wilson 95 %)."""
    from .suites import GENERALISATION

    cells = defaultdict(list)
    for e in records:
        cells[(e["task"], e["kind"], e["diagram"])].append(e["result"])
    lines = ["| task | evaluated (trained) | backbone | diagram | drawn | unreachable | Phase I | Phase II |",
             "|---|---|---|---|---|---|---|---|"]
    for task in ALL_TASKS:
        for (t, kind, diagram), rows in cells.items():
            if t != task:
                continue
            reachable = [r for r in rows if "unreachable" not in r]
            _, evaluated, trained = GENERALISATION[task]
            lines.append(f"| {task} | {evaluated} ({trained}) | {kind} | {diagram} | {len(rows)} | "
                         f"{len(rows) - len(reachable)} | {wilson(_count(reachable, 'phase_I'), len(reachable))} | "
                         f"{wilson(_count(reachable, 'phase_II'), len(reachable))} |")
    return "\n".join(lines)


def rate_rows(records: Sequence[dict]) -> list[dict]:
    """The rate sweep's trial rows (``analysis.rate_sweep.summarize`` input) of the records."""
    return [{"rate": e["rate"], "latency": e["latency"], "disturbed": bool(e["result"].get("disturbed")),
             "T_rec": e["result"].get("T_rec", math.nan), "F_err": e["result"].get("F_err", math.nan),
             **({"error": e["result"]["error"]} if "error" in e["result"] else {})} for e in records]


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    return buffer.getvalue()


def plot_success(records: Sequence[dict]):
    """Phase II per task (groups) and backbone (panels), frozen vs UniReflex, with 95 % Wilson
    intervals and n."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..evaluation import wilson_interval

    kinds = list(dict.fromkeys(e["kind"] for e in records))
    tasks = [t for t in ALL_TASKS if any(e["task"] == t for e in records)]
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.2 * len(kinds), 3.6), squeeze=False,
                             sharey=True, constrained_layout=True)
    for ax, kind in zip(axes[0], kinds):
        for j, diagram in enumerate(DIAGRAMS):
            xs, ys, lo, hi = [], [], [], []
            for i, task in enumerate(tasks):
                rows = [e["result"] for e in records if (e["kind"], e["task"], e["diagram"]) == (kind, task, diagram)]
                if not rows:
                    continue
                k, n = _count(rows, "phase_II"), len(rows)
                a, b = wilson_interval(k, n)
                xs.append(i + (j - 0.5) * 0.38)
                ys.append(100 * k / n)
                lo.append(100 * (k / n - a))
                hi.append(100 * (b - k / n))
            if not xs:  # a baseline runs frozen only
                continue
            label = ("UniReflex" if diagram == "unireflex" else "frozen" if kind in BACKBONES
                     else "baseline (fixed impedance)")
            ax.bar(xs, ys, width=0.36, yerr=[lo, hi], capsize=3, label=label, alpha=0.85)
        ax.set_xticks(range(len(tasks)), [t.replace("_", "\n") for t in tasks], fontsize=8)
        ax.set_title(f"{kind}", fontsize=10)
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].set_ylabel("Phase II success [%] (95 % Wilson)")
    axes[0, 0].legend(fontsize=8)
    return fig


def plot_recovery(records: Sequence[dict]):
    """Recovered fraction of the disturbed trials and T_rec per cell, frozen vs UniReflex."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = sorted({(e["condition"], e["kind"], e["task"]) for e in records})
    fig, (ax_r, ax_t) = plt.subplots(2, 1, figsize=(max(6, 0.9 * len(cells) + 2), 6), sharex=True,
                                     constrained_layout=True)
    for j, diagram in enumerate(DIAGRAMS):
        rate, times, counts = [], [], []
        for cell in cells:
            rows = [e["result"] for e in records
                    if (e["condition"], e["kind"], e["task"], e["diagram"]) == (*cell, diagram)]
            disturbed = [r for r in rows if r.get("disturbed")]
            t = [r["T_rec"] for r in disturbed if math.isfinite(r.get("T_rec", math.nan))]
            rate.append(100 * len(t) / len(disturbed) if disturbed else np.nan)
            times.append(t)
            counts.append(len(disturbed))
        x = np.arange(len(cells)) + (j - 0.5) * 0.38
        ax_r.bar(x, np.nan_to_num(rate), width=0.36, label="frozen" if diagram == "frozen" else "UniReflex")
        for xi, t, n in zip(x, times, counts):
            ax_r.annotate(f"{len(t)}/{n}", (xi, 0), textcoords="offset points", xytext=(0, 3),
                          ha="center", fontsize=7)
            if t:
                ax_t.scatter(np.full(len(t), xi), t, s=10, color=f"C{j}")
    ax_t.axhline(1.5, color="k", ls=":", lw=1, label="the paper's T_rec < 1.5 s")
    ax_t.legend(fontsize=8)
    ax_r.set_ylabel("recovered [% of disturbed]\n(recovered/disturbed)")
    ax_r.legend(fontsize=8)
    ax_t.set_ylabel("T_rec [s]")
    ax_t.set_xticks(range(len(cells)), [f"{c}\n{k} {t}" for c, k, t in cells], fontsize=7, rotation=30)
    for ax in (ax_r, ax_t):
        ax.grid(axis="y", alpha=0.3)
    return fig


def plot_force_tracking(traced: Sequence[dict], records: Sequence[dict]):
    """Top: a UniReflex episode's measured Fx, Fy, Fz against its F_ref (gate shaded) and the
    force along the task's axis against the target; bottom: the mean force along Peel Note's
    axis over the engaged contact per backbone and diagram, against the task's target."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = next((e for e in traced if e["diagram"] == "unireflex" and e["task"] != "peel_note"),
                 next((e for e in traced if e["diagram"] == "unireflex"), None))
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), constrained_layout=True)
    if shown is not None:
        tr = shown["trace"]
        t, F, ref = np.asarray(tr["time"]), np.asarray(tr["force"]), np.asarray(tr["F_ref"])
        for i, axis in enumerate("xyz"):
            axes[0].plot(t, F[:, i], color=f"C{i}", label=f"F{axis} measured")
            axes[0].plot(t, ref[:, i], color=f"C{i}", ls="--", label=f"F{axis} F_ref")
        axes[0].fill_between(t, 0, 1, where=np.asarray(tr["gate"]) > 0.5, alpha=0.1, color="k",
                             transform=axes[0].get_xaxis_transform(), label="gate on")
        axes[0].set_ylabel("force on the environment [N]")
        axes[0].legend(fontsize=7, ncol=4)
        axes[0].set_title(f"UniReflex + {shown['kind']}, {shown['task']} seed {shown['seed']} "
                          f"({tr['arm']} arm)", fontsize=10)
        axes[1].plot(t, tr["axis_force"], label="measured, along the task's axis")
        axes[1].axhline(tr["target"], color="k", ls=":", label=f"task target {tr['target']:g} N")
        axes[1].fill_between(t, 0, 1, where=np.asarray(tr["engaged"]) > 0, alpha=0.1, color="g",
                             transform=axes[1].get_xaxis_transform(), label="contact engaged")
        axes[1].set_xlabel("t [s]")
        axes[1].set_ylabel("[N]")
        axes[1].legend(fontsize=7)
    peel = [e for e in records if e["task"] == "peel_note" and e["condition"] == "nominal"]
    labels, means, halves, target = [], [], [], None
    for kind in dict.fromkeys(e["kind"] for e in peel):
        for diagram in dict.fromkeys(e["diagram"] for e in peel):
            f = [e["result"].get("contact_force_N") for e in peel if (e["kind"], e["diagram"]) == (kind, diagram)]
            f = [v for v in f if v is not None and math.isfinite(v)]
            if f:
                labels.append(f"{kind}\n{diagram}")
                means.append(np.mean(f))
                halves.append(1.96 * np.std(f, ddof=1) / math.sqrt(len(f)) if len(f) > 1 else 0.0)
        target = next((e["trace"]["target"] for e in peel if "trace" in e), target)
    axes[2].bar(range(len(labels)), means, yerr=halves, capsize=3)
    axes[2].set_xticks(range(len(labels)), labels, fontsize=8)
    if target is not None:
        axes[2].axhline(target, color="k", ls=":", label=f"Peel Note target {target:g} N")
        axes[2].legend(fontsize=8)
    axes[2].set_ylabel("Peel Note: mean force along the peel [N]")
    for ax in axes:
        ax.grid(alpha=0.3)
    return fig


def write_csv(records: Sequence[dict], path: str | Path) -> Path:
    """Every episode's key fields and scalar results, one row each."""
    from ..io import atomic_write_bytes

    scalar = lambda v: isinstance(v, (int, float, str, bool)) or v is None
    fields = ["kind", "task", "seed", "diagram", "condition", "rate", "latency"]
    result_fields = sorted({k for e in records for k, v in e["result"].items() if scalar(v)})
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(fields + result_fields + ["trips"])
    for e in records:
        writer.writerow([e.get(f, "") for f in fields] + [e["result"].get(k, "") for k in result_fields]
                        + [" ".join(e["result"].get("trips", []))])
    return atomic_write_bytes(path, buffer.getvalue().encode())


def write_report(records: Sequence[dict], out: str | Path, header: str = "") -> dict[str, Path]:
    """OUT/report.md, OUT/episodes.csv and the figures of the suites in `records`."""
    from ..analysis.rate_sweep import markdown_table, plot_sweep, summarize
    from ..io import atomic_write_bytes
    from .suites import NOMINAL_LATENCY, NOMINAL_RATE

    out = Path(out)
    paths = {"csv": write_csv(records, out / "episodes.csv")}
    sections = [header] if header else []
    nominal = [e for e in records if e["condition"] == "nominal"]
    table1 = [e for e in nominal if e["diagram"] in DIAGRAMS]
    if table1:
        paths["success"] = atomic_write_bytes(out / "success.png", _png(plot_success(table1)))
        sections += ["## Table 1 — Phase I / Phase II, frozen vs UniReflex, and the force-aware "
                     "baselines", "", "Phase II (a Phase I failure counts as a failure):", "",
                     phase_ii_matrix(table1), "", success_table(table1), "",
                     "![Phase II](success.png)", ""]
    ablations = [e for e in nominal if e["kind"] == "dp" and e["task"] in SUSTAINED_TASKS]
    if any(e["diagram"].startswith(ABLATION) for e in ablations):
        sections += ["## Table 2 — ablations (DP; Phase II / F-err against the task's target)", "",
                     ablation_table(ablations), ""]
    recovery = [e for e in records if e["condition"] in RECOVERY_CONDITIONS]
    if recovery:
        paths["recovery"] = atomic_write_bytes(out / "recovery.png", _png(plot_recovery(recovery)))
        sections += ["## Table 3 — recovery (T_rec: the force along the task's axis back within "
                     "±20 % of the task's target force for 0.2 s)", "", recovery_table(recovery), "",
                     "![recovery](recovery.png)", ""]
    rates = [e for e in records if e.get("rate") is not None or e["condition"].startswith("rate_")]
    if rates:
        table = summarize(rate_rows(rates))
        paths["rates"] = atomic_write_bytes(out / "rate_sweep.png",
                                            _png(plot_sweep(table, NOMINAL_LATENCY, NOMINAL_RATE)))
        sections += ["## Q4 — the reflex rate and the inference latency (DP, disturbed "
                     "Wipe (Curve); T_rec against the task's target)", "", markdown_table(table), "",
                     "![rate sweep](rate_sweep.png)", ""]
    beyond = [e for e in records if e["condition"] == "generalisation"]
    if beyond:
        sections += ["## Generalisation — layouts outside the demonstrations' ranges", "",
                     generalisation_table(beyond), ""]
    traced = [e for e in records if "trace" in e]
    if traced:
        paths["force_tracking"] = atomic_write_bytes(
            out / "force_tracking.png", _png(plot_force_tracking(traced, records)))
        sections += ["## Force tracking", "", "![force tracking](force_tracking.png)", ""]
    paths["md"] = atomic_write_bytes(out / "report.md", ("\n".join(sections) + "\n").encode())
    return paths
