"""Contact-rich bimanual tasks. Each task module gives a config dataclass, a layout sampler,
its teleoperation script and its physical success tests; TASKS registers them by name (the
scenario has one config field per task, named as the task)."""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import flip_chip_box, peel_note, plug_charger, wipe_curve, wipe_incline
from .flip_chip_box import FlipChipBoxConfig
from .layout import FreeObject, GraspSpec, Keypoint, TaskLayout
from .peel_note import PeelNoteConfig
from .plug_charger import PlugChargerConfig
from .wipe_curve import WipeCurveConfig
from .wipe_incline import WipeInclineConfig


@dataclass(frozen=True)
class TaskSpec:
    """make_layout(config, rng) → TaskLayout; teleop_script(layout, config, teleop_config) →
    TeleopScript; success(config, episode arrays, layout) → {"phase_I", "phase_II", …}."""

    make_layout: Callable
    teleop_script: Callable
    success: Callable


TASKS = {
    "plug_charger": TaskSpec(plug_charger.make_plug_charger_layout, plug_charger.teleop_script,
                             plug_charger.success),
    "wipe_incline": TaskSpec(wipe_incline.make_wipe_incline_layout, wipe_incline.teleop_script,
                             wipe_incline.success),
    "wipe_curve": TaskSpec(wipe_curve.make_wipe_curve_layout, wipe_curve.teleop_script,
                           wipe_curve.success),
    "peel_note": TaskSpec(peel_note.make_peel_note_layout, peel_note.teleop_script,
                          peel_note.success),
    "flip_chip_box": TaskSpec(flip_chip_box.make_flip_chip_box_layout, flip_chip_box.teleop_script,
                              flip_chip_box.success),
}


def make_task_layout(task: str, config, seed: int) -> TaskLayout:
    """The layout of `task` drawn from `seed` (the same seed gives the same layout)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known tasks: {sorted(TASKS)}")
    return TASKS[task].make_layout(config, np.random.default_rng([seed, 0]))


__all__ = ["FlipChipBoxConfig", "FreeObject", "GraspSpec", "Keypoint", "TASKS", "TaskLayout", "TaskSpec",
           "PeelNoteConfig", "PlugChargerConfig", "WipeCurveConfig", "WipeInclineConfig",
           "make_task_layout"]
