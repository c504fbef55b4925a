"""Phase I / Phase II success of each shipped frozen backbone, closed loop under fixed impedance
(no reflex) — or, with ``--reflex``, the full UniReflex diagram with the reflex trained on it —
on held-out seeds of every task.

    python benchmarks/frozen_policy_success.py [--checkpoints DIR] [--seeds 50] [--reflex]
        [--seed0 2000] [--kinds dp flow wam] [--tasks ...] [--duration 12] [--workers 2]
        [--json OUT.json]
    python benchmarks/frozen_policy_success.py --load A.json B.json ...  # the table of saved runs

Seeds start at 2000 (the demonstrations use 0… and the demonstrator table 1000…). Prints the
success counts with 95 % Wilson intervals, and per task the mean of the task's diagnostics
(e.g. peak contact force, coverage) that show how Phase II goes wrong. ``--json`` also saves
every episode's result (never over an existing file); ``--load`` prints the table of saved runs
(e.g. seeds 2000–2024 and 2025–2049 of the same code), refusing an episode saved twice.
"""

import argparse
import json
import os
import sys
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from functools import lru_cache
from pathlib import Path

import numpy as np
from tqdm import tqdm

from unireflex_drake.checkpoints import checkpoint_path, reflex_checkpoint_path
from unireflex_drake.tasks import TASKS


@lru_cache(maxsize=None)
def _backbone(path: str):
    from unireflex_drake.networks.checkpoint import load_checkpoint
    return load_checkpoint(path)


@lru_cache(maxsize=None)
def _reflex(path: str, backbone_path: str):
    from unireflex_drake.networks.reflex_checkpoint import load_reflex
    return load_reflex(path, _backbone(backbone_path))


def _one(job):
    kind, path, reflex_path, task, seed, duration = job
    import torch
    torch.set_num_threads(1)
    from unireflex_drake.evaluation import evaluate_episode
    from unireflex_drake.scenario import load_scenario
    scenario = load_scenario(f"{task}_demo", override=f"{{seed: {seed}, duration: {duration}}}")
    try:
        reflex = None if reflex_path is None else _reflex(reflex_path, path)
        return kind, task, seed, evaluate_episode(scenario, _backbone(path), reflex)
    except Exception as error:  # noqa: BLE001 - a failed rollout is a failed episode, reported
        return kind, task, seed, {"phase_I": 0.0, "phase_II": 0.0, "error": repr(error)[:200]}


def print_table(results: dict, title: str) -> None:
    """results: {(kind, task): [(seed, result dict), ...]} -> the success table on stdout."""
    from unireflex_drake.evaluation import wilson_interval

    print(f"\n{title}")
    print(f"{'backbone':8s} {'task':14s} {'n':>3s} {'Phase I':>22s} {'Phase II':>22s}  diagnostics")
    for (kind, task), rows in results.items():
        n = len(rows)
        cells = []
        for phase in ("phase_I", "phase_II"):
            k = int(sum(r[phase] for _, r in rows))
            lo, hi = wilson_interval(k, n)
            cells.append(f"{k:3d}/{n} {100 * k / n:5.1f}% [{100 * lo:3.0f},{100 * hi:3.0f}]")
        keys = [key for key in rows[0][1] if key not in ("phase_I", "phase_II", "error")]
        diagnostics = ", ".join(f"{key} {np.mean([r.get(key, np.nan) for _, r in rows]):.3g}"
                                for key in keys)
        print(f"{kind:8s} {task:14s} {n:3d} {cells[0]:>22s} {cells[1]:>22s}  {diagnostics}")
    for (kind, task), rows in results.items():
        for seed, r in rows:
            if "error" in r:
                print(f"error: {kind} {task} seed {seed}: {r['error']}")


def load_runs(paths: list[str]) -> tuple[dict, str]:
    """The union of saved runs (``--json`` files) and their title; raises ValueError naming an
    episode that two files hold, or files of different titles (frozen vs UniReflex)."""
    results, seen, titles = defaultdict(list), {}, set()
    for path in paths:
        run = json.loads(Path(path).read_text())
        titles.add(run["title"])
        for e in run["episodes"]:
            key = (e["kind"], e["task"], e["seed"])
            if key in seen:
                raise ValueError(f"{key} is in both {seen[key]} and {path}")
            seen[key] = path
            results[e["kind"], e["task"]].append((e["seed"], e["result"]))
    if len(titles) > 1:
        raise ValueError(f"the runs are of different diagrams: {sorted(titles)}")
    for rows in results.values():
        rows.sort(key=lambda row: row[0])
    return dict(results), titles.pop()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoints", default=None,
                        help="folder of {kind}.safetensors (default: the shipped checkpoints)")
    parser.add_argument("--reflex", action="store_true",
                        help="UniReflex: add the reflex trained on each backbone (reflex_{kind}.safetensors)")
    parser.add_argument("--kinds", nargs="+", default=["dp", "flow", "wam"])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--seed0", type=int, default=2000)
    parser.add_argument("--duration", type=float, default=12.0)
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--json", default=None, help="also save every episode's result here")
    parser.add_argument("--load", nargs="+", default=None, metavar="JSON",
                        help="print the table of saved runs instead of running")
    args = parser.parse_args()
    if args.load:
        print_table(*load_runs(args.load))
        return
    if args.json and Path(args.json).exists():
        parser.error(f"{args.json} exists; choose another --json path")
    paths = {k: str(checkpoint_path(k) if args.checkpoints is None
                    else Path(args.checkpoints) / f"{k}.safetensors") for k in args.kinds}
    reflexes = {k: (str(reflex_checkpoint_path(k) if args.checkpoints is None
                        else Path(args.checkpoints) / f"reflex_{k}.safetensors") if args.reflex else None)
                for k in args.kinds}
    missing = [p for p in [*paths.values(), *reflexes.values()] if p and not Path(p).exists()]
    if missing:
        parser.error(f"no checkpoint at {missing} (python -m unireflex_drake.checkpoints.regenerate, "
                     f"regenerate_reflex)")
    jobs = [(k, paths[k], reflexes[k], t, args.seed0 + i, args.duration) for k in args.kinds
            for t in args.tasks for i in range(args.seeds)]
    results = defaultdict(list)
    with ProcessPoolExecutor(args.workers) as pool:
        for kind, task, seed, result in tqdm(pool.map(_one, jobs), total=len(jobs),
                                             desc="rollouts"):
            results[kind, task].append((seed, result))
    title = "UniReflex" if args.reflex else "frozen backbone under fixed impedance"
    if args.json:
        from unireflex_drake.io import atomic_write_json
        atomic_write_json(args.json, {"title": title, "command": sys.argv, "episodes": [
            {"kind": kind, "task": task, "seed": seed, "result": result}
            for (kind, task), rows in results.items() for seed, result in rows]})
    print_table(results, title)


if __name__ == "__main__":
    main()
