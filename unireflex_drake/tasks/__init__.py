"""Contact-rich bimanual tasks. Each task module gives a config dataclass, a layout sampler,
its teleoperation script and its physical success tests; TASKS registers them by name (the
scenario has one config field per task, named as the task)."""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import wipe_incline
from .layout import FreeObject, GraspSpec, Keypoint, TaskLayout
from .wipe_incline import WipeInclineConfig


@dataclass(frozen=True)
class TaskSpec:
    """make_layout(config, rng) → TaskLayout; teleop_script(layout, config, teleop_config) →
    TeleopScript; success(config, episode arrays, layout) → {"phase_I", "phase_II", …}."""

    make_layout: Callable
    teleop_script: Callable
    success: Callable


TASKS = {"wipe_incline": TaskSpec(wipe_incline.make_wipe_incline_layout, wipe_incline.teleop_script,
                                  wipe_incline.success)}


def make_task_layout(task: str, config, seed: int) -> TaskLayout:
    """The layout of `task` drawn from `seed` (the same seed gives the same layout)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known tasks: {sorted(TASKS)}")
    return TASKS[task].make_layout(config, np.random.default_rng([seed, 0]))


__all__ = ["FreeObject", "GraspSpec", "Keypoint", "TASKS", "TaskLayout", "TaskSpec",
           "WipeInclineConfig", "make_task_layout"]
