"""The demonstrations' own closed-loop F-err: paper Eq. 8 against each task's target force, scored
exactly as an evaluated episode is (``evaluation.task_force_error``), on the demonstrations the
reflex imitates — the floor an imitation of them reaches, beside which UniReflex's F-err reads.

    python benchmarks/demonstration_force_error.py [--data data/demos.zarr] [--episodes 20]

A task's target force is the mean force its demonstrations exert while the contact is engaged,
so their F-err is the spread of that force about its own mean: the wipes' press rises and falls
with each stroke, Flip's push dies as the box tips over. Prints per task the mean F-err and its
range over the first `--episodes` demonstrations, and their mean engaged force.
"""

import argparse

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from unireflex_drake.dataset.loader import load
from unireflex_drake.evaluation import task_force_error
from unireflex_drake.scenario import Scenario
from unireflex_drake.station.bimanual_station import ARMS
from unireflex_drake.tasks import TASKS, make_task_layout
from unireflex_drake.training.stage2_data import held_masses

FIELDS = ("time", "wrench", "gripper", "object_contact_forces", "keypoints_true", "task_state")


def demonstration_force_errors(data: str, task: str, episodes: int) -> list[dict[str, float]]:
    """``task_force_error`` of each of the first `episodes` demonstrations of `task` in `data`."""
    dataset = load(data, task, fields=FIELDS)
    if not dataset.episodes:
        raise ValueError(f"{data} [{task}] has no complete demonstration")
    scores = []
    for episode in dataset.episodes[:episodes]:
        scenario = yaml_load_typed(schema=Scenario, data=episode.scenario_yaml, defaults=Scenario())
        layout = make_task_layout(task, getattr(scenario, task), episode.seed)
        arrays = dict(episode.arrays)
        arrays.update({f"{arm}.wrench": arrays["wrench"][:, a] for a, arm in enumerate(ARMS)})
        scores.append(task_force_error(scenario, arrays, layout, held_masses(task)))
    return scores


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/demos.zarr")
    parser.add_argument("--episodes", type=int, default=20, help="demonstrations per task (the first N)")
    parser.add_argument("--tasks", nargs="+", default=sorted(TASKS), choices=sorted(TASKS))
    args = parser.parse_args(argv)
    print("| task | demonstrations | F-err mean [min, max] | mean engaged force [N] | target [N] |")
    print("|---|---|---|---|---|")
    for task in args.tasks:
        scores = demonstration_force_errors(args.data, task, args.episodes)
        err = np.array([s["F_err"] for s in scores])
        target = getattr(Scenario(), task).target_force
        print(f"| {task} | {len(scores)} | {np.nanmean(err):.2f} [{np.nanmin(err):.2f}, {np.nanmax(err):.2f}] "
              f"| {np.nanmean([s['contact_force_N'] for s in scores]):.1f} | {target} |")


if __name__ == "__main__":
    main()
