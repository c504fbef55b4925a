"""Success of the teleoperation demonstrator: Phase I and Phase II over many seeds per task.

    python benchmarks/demonstrator_success.py [--tasks T ...] [--seeds 100] [--workers 2]

Seeds start at 1000 (held out from the demonstration seeds 0…); a demonstration that raises
(e.g. an unreachable layout) counts as a failure and is listed with its error.
"""

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

from tqdm import tqdm

from unireflex_drake.tasks import TASKS


def _one(task_seed):
    import torch

    torch.set_num_threads(1)
    from unireflex_drake.scenario import load_scenario
    from unireflex_drake.teleop import run_demonstration

    task, seed = task_seed
    try:
        demo = run_demonstration(load_scenario(f"{task}_demo", override=f"{{seed: {seed}}}"),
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
    args = parser.parse_args()
    jobs = [(t, args.seed0 + i) for t in args.tasks for i in range(args.seeds)]
    results = {t: [] for t in args.tasks}
    failures = []
    with ProcessPoolExecutor(args.workers) as pool:
        for task, seed, success in tqdm(pool.map(_one, jobs), total=len(jobs), desc="demos"):
            results[task].append(success)
            if not success["phase_II"]:
                failures.append((task, seed, success))
    print(f"\n{'task':16s} {'episodes':>8s} {'Phase I':>9s} {'Phase II':>9s}")
    for task, rows in results.items():
        p1 = sum(r["phase_I"] for r in rows) / len(rows)
        p2 = sum(r["phase_II"] for r in rows) / len(rows)
        print(f"{task:16s} {len(rows):8d} {100 * p1:8.1f}% {100 * p2:8.1f}%")
    for task, seed, success in failures:
        print(f"failed: {task} seed {seed}: {success}")


if __name__ == "__main__":
    main()
