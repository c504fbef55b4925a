"""Phase I / Phase II success of each shipped frozen backbone on held-out seeds of every task,
closed loop: under fixed impedance (the frozen policy alone), with UniReflex (``--reflex``), or
both on the same seeds (``--compare``).

    python benchmarks/frozen_policy_success.py [--compare | --reflex] [--seeds 50] [--seed0 2000]
        [--kinds dp flow wam] [--tasks ...] [--duration 12] [--workers 2] [--override YAML]
        [--ablations NAME ...] [--checkpoints DIR] [--json OUT.json] [--markdown OUT.md]
    python benchmarks/frozen_policy_success.py --load A.json B.json ... [--markdown OUT.md]

Seeds start at 2000 (the demonstrations use 0…, the demonstrator table 1000…, validation
2500…). Per (backbone, task) and diagram: Phase I and Phase II counts with 95 % Wilson
intervals (Phase II counts a Phase I failure as a failure), safe stops per episode and their
limits, F-err against the task's target force (paper Eq. 8 over the engaged contact: mean ±
95 % interval over the episodes), and the wall time per episode; with ``--compare`` the change
in Phase II. ``--override`` is a scenario override for every episode (disturbances, ranges,
``{controllers: {vic: {k_max: 2000}}}``); ``--ablations`` adds a diagram per named
``controllers.ablation`` (paper Table 2; Δ Phase II then against full UniReflex). ``--json`` saves every episode as it finishes (a
killed run resumes from the same command: finished episodes are kept, never rerun; a killed
worker costs only its episode's attempt) and writes
the whole run at the end, never over an existing file; ``--load`` prints saved runs.
"""

import argparse
import json
import math
import os
import sys
import time
from collections import defaultdict
from functools import lru_cache
from pathlib import Path

import numpy as np
from tqdm import tqdm

from unireflex_drake.checkpoints import checkpoint_path, reflex_checkpoint_path
from unireflex_drake.controllers_config import ABLATIONS
from unireflex_drake.io import append_jsonl, read_jsonl
from unireflex_drake.jobs import run_jobs
from unireflex_drake.tasks import TASKS

DIAGRAMS = ("frozen", "unireflex")
ABLATION = "ablation:"  # diagram name prefix of an ablation's rows


@lru_cache(maxsize=None)
def _backbone(path: str):
    from unireflex_drake.networks.checkpoint import load_checkpoint
    return load_checkpoint(path)


@lru_cache(maxsize=None)
def _reflex(path: str, backbone_path: str):
    from unireflex_drake.networks.reflex_checkpoint import load_reflex
    return load_reflex(path, _backbone(backbone_path))


def _one(job: dict) -> dict:
    import torch
    torch.set_num_threads(1)
    from unireflex_drake.evaluation import episode_override, evaluate_episode
    from unireflex_drake.scenario import load_scenario

    start = time.perf_counter()
    try:
        diagram = job["diagram"]
        ablation = diagram[len(ABLATION):] if diagram.startswith(ABLATION) else "none"
        scenario = load_scenario(f"{job['task']}_demo", override=episode_override(
            job["seed"], job["duration"], job["override"], ablation))
        reflex = None if job["diagram"] == "frozen" else _reflex(job["reflex"], job["backbone"])
        result = evaluate_episode(scenario, _backbone(job["backbone"]), reflex)
    except Exception as error:  # noqa: BLE001 - a failed rollout is a failed episode, reported
        result = {"phase_I": 0.0, "phase_II": 0.0, "error": repr(error)[:300],
                  "wall_s": time.perf_counter() - start}
    return {**{k: job[k] for k in ("kind", "task", "seed", "diagram")}, "result": result}


def _mean_interval(values) -> str:
    values = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    if not len(values):
        return "—"
    half = 1.96 * values.std(ddof=1) / math.sqrt(len(values)) if len(values) > 1 else float("nan")
    return f"{values.mean():.2f} ± {half:.2f}"


def table(episodes: list[dict]) -> str:
    """The Markdown table of saved episodes (module docstring)."""
    from unireflex_drake.evaluation import wilson_interval

    cells = defaultdict(list)
    for e in episodes:
        cells[(e["kind"], e["task"], e["diagram"])].append(e["result"])
    kinds = list(dict.fromkeys(e["kind"] for e in episodes))
    tasks = [t for t in TASKS if any(e["task"] == t for e in episodes)]
    diagrams = [*DIAGRAMS, *sorted({e["diagram"] for e in episodes} - set(DIAGRAMS))]
    lines = ["| backbone | task | diagram | n | Phase I | Phase II | Δ Phase II (vs frozen; "
             "an ablation vs UniReflex) | safe stops / ep. "
             "(limits) | F-err | contact force [N] | wall s / ep. |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind in kinds:
        for task in tasks:
            rates = {}
            for diagram in diagrams:
                rows = cells.get((kind, task, diagram))
                if not rows:
                    continue
                n = len(rows)
                out = []
                for phase in ("phase_I", "phase_II"):
                    k = int(sum(r.get(phase, 0.0) for r in rows))
                    lo, hi = wilson_interval(k, n)
                    out.append(f"{k}/{n} {100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]")
                    rates[(diagram, phase)] = k / n
                reference = "unireflex" if diagram.startswith(ABLATION) else "frozen"
                delta = (f"{100 * (rates[(diagram, 'phase_II')] - rates[(reference, 'phase_II')]):+.0f}"
                         if diagram != reference and (reference, "phase_II") in rates else "")
                limits = defaultdict(int)
                for r in rows:
                    for trip in r.get("trips", []):
                        limits[trip.split(":")[1]] += 1
                stops = sum(r.get("safety_stops", 0.0) for r in rows) / n
                named = ", ".join(f"{limit} {count}" for limit, count in sorted(limits.items()))
                errors = sum("error" in r for r in rows)
                lines.append(
                    f"| {kind} | {task} | {diagram} | {n} | {out[0]} | {out[1]} | {delta} | "
                    f"{stops:.2f}{f' ({named})' if named else ''} | "
                    f"{_mean_interval(r.get('F_err') for r in rows)} | "
                    f"{_mean_interval(r.get('contact_force_N') for r in rows)} | "
                    f"{np.mean([r.get('wall_s', np.nan) for r in rows]):.1f}"
                    f"{f' ({errors} errors)' if errors else ''} |")
    return "\n".join(lines)


def load_runs(paths: list[str]) -> list[dict]:
    """The union of saved runs; raises ValueError naming an episode two files hold."""
    episodes, seen = [], {}
    for path in paths:
        for e in json.loads(Path(path).read_text())["episodes"]:
            key = (e["kind"], e["task"], e["seed"], e.get("diagram", "frozen"))
            if key in seen:
                raise ValueError(f"{key} is in both {seen[key]} and {path}")
            seen[key] = path
            episodes.append({**e, "diagram": key[3]})
    return episodes


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoints", default=None,
                        help="folder of {kind}.safetensors and reflex_{kind}.safetensors "
                             "(default: the shipped checkpoints)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--reflex", action="store_true", help="UniReflex only")
    mode.add_argument("--compare", action="store_true", help="frozen and UniReflex, same seeds")
    parser.add_argument("--kinds", nargs="+", default=["dp", "flow", "wam"])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--seed0", type=int, default=2000)
    parser.add_argument("--duration", type=float, default=12.0)
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--override", default="", help="a scenario override for every episode")
    parser.add_argument("--ablations", nargs="+", default=[], choices=sorted(ABLATIONS),
                        help="also run UniReflex under each of these controllers.ablation values")
    parser.add_argument("--json", default=None, help="save every episode's result here")
    parser.add_argument("--markdown", default=None, help="also write the table here")
    parser.add_argument("--load", nargs="+", default=None, metavar="JSON",
                        help="print the table of saved runs instead of running")
    args = parser.parse_args()
    if args.load:
        text = table(load_runs(args.load))
        print(text)
        if args.markdown:
            from unireflex_drake.io import atomic_write_bytes
            atomic_write_bytes(args.markdown, (text + "\n").encode())
        return
    if args.json and Path(args.json).exists():
        parser.error(f"{args.json} exists; choose another --json path")
    folder = None if args.checkpoints is None else Path(args.checkpoints)
    paths = {k: str(checkpoint_path(k) if folder is None else folder / f"{k}.safetensors")
             for k in args.kinds}
    diagrams = DIAGRAMS if args.compare else (("unireflex",) if args.reflex else ("frozen",))
    diagrams += tuple(f"{ABLATION}{name}" for name in args.ablations if name != "none")
    reflexes = {k: str(reflex_checkpoint_path(k) if folder is None
                       else folder / f"reflex_{k}.safetensors") for k in args.kinds}
    needed = list(paths.values()) + ([*reflexes.values()] if diagrams != ("frozen",) else [])
    missing = [p for p in needed if not Path(p).exists()]
    if missing:
        parser.error(f"no checkpoint at {missing} (python -m unireflex_drake.checkpoints.regenerate, "
                     f"regenerate_reflex)")
    jobs = [dict(kind=k, backbone=paths[k], reflex=reflexes[k], task=t, seed=args.seed0 + i,
                 duration=args.duration, diagram=d, override=args.override)
            for k in args.kinds for t in args.tasks for i in range(args.seeds) for d in diagrams]
    partial = Path(f"{args.json}.partial.jsonl") if args.json else None
    done = []
    if partial is not None and partial.exists():  # resume: keep what finished
        done = read_jsonl(partial, repair=True)  # a line a kill cut short is not an episode
        finished = {(e["kind"], e["task"], e["seed"], e["diagram"]) for e in done}
        jobs = [j for j in jobs if (j["kind"], j["task"], j["seed"], j["diagram"]) not in finished]
        print(f"resuming: {len(done)} episodes already in {partial}, {len(jobs)} to go")
    start = time.perf_counter()
    episodes, lost = list(done), []
    keyed = [((j["kind"], j["task"], j["seed"], j["diagram"]), (j,)) for j in jobs]
    with tqdm(total=len(jobs), desc="rollouts") as bar:
        for outcome in run_jobs(_one, keyed, args.workers):  # a killed worker's episode reruns
            if not outcome.ok:  # _one never raises: its worker died on every attempt
                lost.append(f"{outcome.key}: {outcome.crashed or outcome.error}")
                continue
            episodes.append(outcome.value)
            if partial is not None:
                append_jsonl(partial, outcome.value)  # one line per finished episode, on disk
            bar.update()
    if lost:
        sys.exit(f"{len(lost)} episode(s) lost to dead workers (not recorded; rerun the same "
                 f"command to retry them): " + "; ".join(lost[:5]))
    wall = time.perf_counter() - start
    episodes.sort(key=lambda e: (e["kind"], e["task"], e["seed"], e["diagram"]))
    text = table(episodes)
    print(text)
    print(f"\n{len(jobs)} episodes in {wall / 60:.1f} min on {args.workers} workers")
    if args.json:
        from unireflex_drake.io import atomic_write_json
        atomic_write_json(args.json, {"command": sys.argv, "wall_s": wall, "episodes": episodes})
        partial.unlink(missing_ok=True)
    if args.markdown:
        from unireflex_drake.io import atomic_write_bytes
        atomic_write_bytes(args.markdown, (text + "\n").encode())


if __name__ == "__main__":
    main()
