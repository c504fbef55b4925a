"""Contact-rich bimanual tasks: each turns its scenario config and a seed into a TaskLayout."""

import numpy as np

from .layout import FreeObject, GraspSpec, Keypoint, TaskLayout
from .wipe_incline import WipeInclineConfig, make_wipe_incline_layout

# Task name → layout function (config, rng) → TaskLayout. The scenario has one config field
# per task, named as the task.
TASKS = {"wipe_incline": make_wipe_incline_layout}


def make_task_layout(task: str, config, seed: int) -> TaskLayout:
    """The layout of `task` drawn from `seed` (the same seed gives the same layout)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known tasks: {sorted(TASKS)}")
    return TASKS[task](config, np.random.default_rng([seed, 0]))


__all__ = ["FreeObject", "GraspSpec", "Keypoint", "TASKS", "TaskLayout", "WipeInclineConfig",
           "make_task_layout", "make_wipe_incline_layout"]
