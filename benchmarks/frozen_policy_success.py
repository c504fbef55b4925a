"""Phase I / Phase II success of each shipped frozen backbone on held-out seeds of every task,
closed loop: under fixed impedance (the frozen policy alone), with UniReflex (``--reflex``), or
both on the same seeds (``--compare``) — a thin caller of ``unireflex_drake.evaluate`` (its
episodes, runner and table; ``unireflex evaluate --suite success`` is the full Table 1).

    python benchmarks/frozen_policy_success.py [--compare | --reflex] [--seeds 50] [--seed0 2000]
        [--kinds dp flow wam] [--tasks ...] [--duration 12] [--workers 2] [--override YAML]
        [--ablations NAME ...] [--checkpoints DIR] [--ray-address ADDR] --out DIR
        [--markdown OUT.md]
    python benchmarks/frozen_policy_success.py --load DIR_OR_JSON ... [--seeds N --seed0 S]
        [--markdown OUT.md]

Seeds start at 2000 (the demonstrations use 0…79 — refused here, as is any seed a checkpoint
records it trained on —, the demonstrator table 1000…, validation 2500…). Per (backbone, task)
and diagram: Phase I and Phase II counts with 95 % Wilson intervals (Phase II counts a Phase I
failure as a failure), safe stops per episode and their limits, F-err against the task's
target force (paper Eq. 8 over the engaged contact: mean ± 95 % interval over the episodes),
and the wall time per episode; with ``--compare`` the change in Phase II. ``--override`` is a
scenario override for every episode (disturbances, ranges, ``{controllers: {vic: {k_max:
2000}}}``; its episodes are named by the override's digest); ``--ablations`` adds a diagram per
named ``controllers.ablation`` (paper Table 2; Δ Phase II then against full UniReflex).
``DIR/episodes.jsonl`` gets every episode as it finishes (a killed run resumes from the same
command: finished episodes are kept, never rerun; a killed worker costs only its episode's
attempt); ``--load`` prints the table of saved runs (result folders, or the JSON files of
earlier runs in ``benchmarks/results``; only seeds S … S + N − 1 if ``--seeds``/``--seed0`` are
given), preceded by Phase II at a glance (every policy a column). The force-aware baselines
(``--kinds forcevla tavla rdp``) have no reflex: they run frozen only.
"""

import argparse
import hashlib
import json
import os
import sys
from pathlib import Path

from unireflex_drake.controllers_config import ABLATIONS
from unireflex_drake.evaluate.episode import ABLATION, DIAGRAMS
from unireflex_drake.evaluate.heldout import TrainingSeedError, check_heldout
from unireflex_drake.evaluate.report import phase_ii_matrix, success_table as table
from unireflex_drake.evaluate.runner import finished_records, run_specs
from unireflex_drake.evaluate.suites import BASELINES, SuitePlan, episode_spec, networks
from unireflex_drake.tasks import TASKS


def load_runs(paths: list[str]) -> list[dict]:
    """The union of saved runs (result folders or JSON files); raises ValueError naming an
    episode two of them hold."""
    episodes, seen = [], {}
    for path in paths:
        saved = (finished_records(path) if Path(path).is_dir()
                 else json.loads(Path(path).read_text())["episodes"])
        for e in saved:
            key = (e["kind"], e["task"], e["seed"], e.get("diagram", "frozen"), e.get("condition", "nominal"))
            if key in seen:
                raise ValueError(f"{key[:4]} is in both {seen[key]} and {path}")
            seen[key] = path
            episodes.append({**e, "diagram": key[3], "condition": key[4]})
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
    parser.add_argument("--seeds", type=int, default=None, help="seeds per cell (default 50)")
    parser.add_argument("--seed0", type=int, default=2000)
    parser.add_argument("--duration", type=float, default=12.0)
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--ray-address", default=None, help="run the episodes as Ray tasks there")
    parser.add_argument("--override", default="", help="a scenario override for every episode")
    parser.add_argument("--ablations", nargs="+", default=[], choices=sorted(ABLATIONS),
                        help="also run UniReflex under each of these controllers.ablation values")
    parser.add_argument("--out", default=None, help="results folder (episodes.jsonl; resumable)")
    parser.add_argument("--markdown", default=None, help="also write the table here")
    parser.add_argument("--load", nargs="+", default=None, metavar="DIR_OR_JSON",
                        help="print the table of saved runs instead of running")
    args = parser.parse_args()
    if args.load:
        runs = load_runs(args.load)
        if args.seeds is not None:
            runs = [e for e in runs if args.seed0 <= e["seed"] < args.seed0 + args.seeds]
        text = phase_ii_matrix(runs) + "\n\n" + table(runs)
    else:
        args.seeds = 50 if args.seeds is None else args.seeds
        if args.out is None:
            parser.error("--out DIR is required to run (or --load to print saved runs)")
        plan = SuitePlan(trials=args.seeds, seed0=args.seed0, duration=args.duration,
                         kinds=tuple(args.kinds), tasks=tuple(args.tasks), checkpoints=args.checkpoints)
        diagrams = DIAGRAMS if args.compare else (("unireflex",) if args.reflex else ("frozen",))
        diagrams += tuple(f"{ABLATION}{name}" for name in args.ablations if name != "none")
        cannot = sorted(set(args.kinds) & set(BASELINES))
        if cannot and diagrams != ("frozen",):
            parser.error(f"{cannot} have no reflex: run them without --reflex/--compare/--ablations")
        condition = ("nominal" if not args.override else
                     "override:" + hashlib.sha256(args.override.encode()).hexdigest()[:8])
        specs = [episode_spec(plan, k, t, args.seed0 + i, d, override=args.override, condition=condition)
                 for k in args.kinds for t in args.tasks for i in range(args.seeds) for d in diagrams]
        missing = sorted({p for s in specs for p in networks(s) if not Path(p).exists()})
        if missing:
            parser.error(f"no checkpoint at {missing} (python -m unireflex_drake.checkpoints.regenerate, "
                         f"regenerate_reflex)")
        try:
            check_heldout(sorted({(s["task"], s["seed"]) for s in specs}),
                          sorted({p for s in specs for p in networks(s)}))
        except TrainingSeedError as error:
            parser.error(str(error))
        run = run_specs(specs, args.out, workers=args.workers, ray_address=args.ray_address)
        if run["lost"]:
            sys.exit(f"{len(run['lost'])} episode(s) lost to dead workers (not recorded; rerun the "
                     f"same command to retry them): " + "; ".join(run["lost"][:5]))
        text = table(run["records"])
        text += f"\n\n{run['ran']} episodes run in {run['wall_s'] / 60:.1f} min on {args.workers} workers"
    print(text)
    if args.markdown:
        from unireflex_drake.io import atomic_write_bytes
        atomic_write_bytes(args.markdown, (text + "\n").encode())


if __name__ == "__main__":
    main()
