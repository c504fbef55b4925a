"""Task conditioning shared by every task-conditioned backbone: one checkpoint covers all tasks.

Observation: a task's observation is ``[keypoints (3K), x_slave left (9), x_slave right (9),
grasp status (2)]`` (dataset/loader.py); K differs per task. ``pad_observation`` zero-pads the
keypoint part to ``MAX_KEYPOINTS`` so every task gives an (OBS_DIM,) vector::

    [keypoints (3K), zeros (3·(MAX_KEYPOINTS − K)), x_slave left (9), x_slave right (9), grasp (2)]

Task: an int64 index into ``TASK_NAMES`` (tasks/__init__.py's TASKS order, Flip Chip Box last),
embedded by each backbone. A checkpoint records its ``task_names``; map names with ``task_index``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import Tensor

MAX_KEYPOINTS = 8
PROPRIO_DIM = 20  # both arms' slave TCP pose (9 each), then their grasp status (1 each)
OBS_DIM = 3 * MAX_KEYPOINTS + PROPRIO_DIM  # 44
TASK_NAMES = ("plug_charger", "wipe_incline", "wipe_curve", "peel_note", "flip_chip_box")


def num_keypoints(width: int) -> int:
    """K of an unpadded observation of `width` = 3K + 20 (raises if no such K <= MAX_KEYPOINTS)."""
    k, rest = divmod(int(width) - PROPRIO_DIM, 3)
    if width < PROPRIO_DIM or rest or k > MAX_KEYPOINTS:
        raise ValueError(f"observation width {width} is not 3K + {PROPRIO_DIM} with "
                         f"0 <= K <= MAX_KEYPOINTS = {MAX_KEYPOINTS}")
    return k


def pad_observation(obs):
    """(..., 3K + 20) numpy array or tensor -> (..., OBS_DIM), keypoint part zero-padded."""
    width = obs.shape[-1]
    k = num_keypoints(width)
    keypoints, proprio = obs[..., :3 * k], obs[..., 3 * k:]
    shape = (*obs.shape[:-1], 3 * (MAX_KEYPOINTS - k))
    if isinstance(obs, Tensor):
        return torch.cat([keypoints, obs.new_zeros(shape), proprio], dim=-1)
    obs = np.asarray(obs)
    return np.concatenate([keypoints, np.zeros(shape, obs.dtype), proprio], axis=-1)


def task_index(name: str, task_names: Sequence[str] = TASK_NAMES) -> int:
    """The index of task `name` in `task_names` (a backbone's ``task_names``)."""
    if name not in task_names:
        raise ValueError(f"unknown task {name!r}; the backbone knows {list(task_names)}")
    return list(task_names).index(name)


def resolve_task(task, default_task: int | None, num_tasks: int, batch: int,
                 task_names: Sequence[str] = TASK_NAMES) -> Tensor:
    """The task index per sample (B,) int64 from `task` (None, int, name, or (B,)/(1,)/() ints).

    None uses `default_task`; raises ValueError naming the value if both are None, if a name is
    unknown, or if an index is outside [0, num_tasks)."""
    if task is None:
        if default_task is None:
            raise ValueError("task is None and the backbone has no default_task: pass task= (an index "
                             f"in [0, {num_tasks}) or a name in {list(task_names)}) or set default_task")
        task = default_task
    if isinstance(task, str):
        task = task_index(task, task_names)
    t = torch.as_tensor(task)
    if t.dtype.is_floating_point or t.dtype == torch.bool or t.dtype.is_complex:
        raise ValueError(f"task must be an integer index, got {task!r} of dtype {t.dtype}")
    t = t.to(torch.int64).reshape(-1)
    if t.numel() == 1:
        t = t.expand(batch)
    if t.shape != (batch,):
        raise ValueError(f"task has shape {tuple(torch.as_tensor(task).shape)}, expected ({batch},), (1,) or ()")
    bad = (t < 0) | (t >= num_tasks)
    if bad.any():
        raise ValueError(f"task index {t[bad].unique().tolist()} out of range [0, {num_tasks}) "
                         f"(tasks {list(task_names)})")
    return t
