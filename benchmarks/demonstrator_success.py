"""Success of the teleoperation demonstrator: Phase I and Phase II over many seeds per task.

    python benchmarks/demonstrator_success.py [--tasks T ...] [--seeds 100] [--workers 2]
        [--override "{flip_chip_box: {pivot_angle_deg: 95.0}}"]

Seeds start at 1000 (held out from the demonstration seeds 0…); a demonstration that raises
(e.g. an unreachable layout) counts as a failure and is listed with its error. Runs on
``jobs.run_jobs`` (a killed worker costs only its demonstration's attempt); rates with their
95 % Wilson intervals.
"""

import argparse
import os
import sys

from tqdm import tqdm

from unireflex_drake.evaluate.report import wilson
from unireflex_drake.jobs import run_jobs, worker_init
from unireflex_drake.tasks import TASKS


def _one(task_seed, override=None):
    import torch
    import yaml

    torch.set_num_threads(1)
    from unireflex_drake.scenario import load_scenario
    from unireflex_drake.teleop import run_demonstration

    task, seed = task_seed
    try:
        settings = {**(yaml.safe_load(override or "") or {}), "seed": seed}
        demo = run_demonstration(load_scenario(f"{task}_demo", override=yaml.safe_dump(settings)),
                                 progress=False)
    except RuntimeError as error:  # e.g. an unreachable layout: a failed demonstration
        return task, seed, {"phase_I": 0.0, "phase_II": 0.0, "error": str(error)}
    return task, seed, demo.success


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--seed0", type=int, default=1000, help="first seed (held out from 0..)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--override", default=None,
                        help='YAML override of every demonstration\'s scenario, e.g. '
                             '"{flip_chip_box: {pivot_angle_deg: 95.0}}"')
    args = parser.parse_args()
    jobs = [((t, args.seed0 + i), ((t, args.seed0 + i), args.override)) for t in args.tasks
            for i in range(args.seeds)]
    results = {t: [] for t in args.tasks}
    failures, lost = [], []
    with tqdm(total=len(jobs), desc="demos") as bar:
        for outcome in run_jobs(_one, jobs, args.workers, initializer=worker_init):
            if not outcome.ok:
                lost.append(f"{outcome.key}: {outcome.crashed or outcome.error}")
                continue
            task, seed, success = outcome.value
            results[task].append(success)
            if not success["phase_II"]:
                failures.append((task, seed, success))
            bar.update()
    print(f"\n| task | demonstrations | Phase I | Phase II |\n|---|---|---|---|")
    for task, rows in results.items():
        count = lambda phase: int(sum(bool(r[phase]) for r in rows))
        print(f"| {task} | {len(rows)} | {wilson(count('phase_I'), len(rows))} | "
              f"{wilson(count('phase_II'), len(rows))} |")
    for task, seed, success in failures:
        print(f"failed: {task} seed {seed}: {success}")
    if lost:
        sys.exit(f"{len(lost)} demonstration(s) lost to dead workers: {lost[:3]}")


if __name__ == "__main__":
    main()
