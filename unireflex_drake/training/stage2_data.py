"""Stage II data: every demonstration's reflex windows as dense arrays, split by episode.

``ReflexWindows`` stacks ``dataset.Stage2Windows`` of every task (one window per chunk start, the
T_slow·P fast samples the reflex runs over while that chunk's z is current) into:

- ``obs`` (W, OBS_DIM) padded, ``task`` (W,): the frozen backbone's input (gives z);
- ``pose0`` (W, 18): both arms' TCP pose at the chunk start (h₀'s pose input);
- ``feedback`` (W, N, 42): e_t in ``diagram.FEEDBACK_PORTS`` order — per field of
  ``FEEDBACK_FIELDS`` (wrench, TCP pose, TCP velocity), left arm then right arm;
- ``target`` (W, N, 30): the reflex output layout (``networks.reflex_gru``): per arm
  [x_reflex (9), F_ref = F_intent (3), Φ_K (3)], Φ_K = diag(K_label) clipped to [0, 1] (the
  label's per-axis stiffness share: |n_i| + ε, or n_i² + ε for the outer-product label);
- ``phase`` (W, N) int8 and ``mask`` (W, N) bool (False past the episode's end);
- ``split`` (W,): TRAIN / VAL / TEST, whole episodes drawn per task from the seed, so the test
  demonstrations are never seen in training or model selection;
- ``force_scale`` (W,): the mean |F_intent| component over the Phase II samples of the window's
  task in the train split [N] — the force loss is relative to it, so a task of gentle forces
  (Peel Note's pull) weighs as much as one of firm forces (a wipe), as the per-task relative
  error the reflex is judged by does.

N = min(T_slow·P, C + margin) / stride fast steps per window: the C = execute_steps·P samples a
chunk is executed for before the next replaces it, plus `margin` [s] (a late chunk), at most the
whole chunk; with a reflex period `stride` times the log period, every stride-th sample.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from unireflex_drake.dataset import ACTION_PERIOD, HORIZON, EpisodeStore, Stage2Windows, load
from unireflex_drake.dataset.loader import ARMS, STAGE2_FEEDBACK, Episode, samples_per
from unireflex_drake.dataset.store import array_digest
from unireflex_drake.networks.conditioning import TASK_NAMES, pad_observation, task_index
from unireflex_drake.networks.reflex_gru import REFLEX_OUTPUT_DIM, REFLEX_SLICES

TRAIN, VAL, TEST = 0, 1, 2
SPLIT_NAMES = ("train", "val", "test")
FEEDBACK_FIELDS = STAGE2_FEEDBACK  # dataset field -> station port: wrench, tcp_pose, tcp_velocity
FEEDBACK_PORT_OF_FIELD = {"wrench": "wrench", "x_slave": "tcp_pose", "tcp_velocity": "tcp_velocity"}
# The feedback columns of each arm's measured TCP pose (x_slave), left then right (18).
FEEDBACK_WIDTHS = {"wrench": 6, "x_slave": 9, "tcp_velocity": 6}  # per arm
_POSE_OFFSET = sum(2 * FEEDBACK_WIDTHS[f] for f in FEEDBACK_FIELDS[:FEEDBACK_FIELDS.index("x_slave")])
POSE_FEEDBACK_COLUMNS = [_POSE_OFFSET + 9 * a + i for a in range(2) for i in range(9)]
STAGE2_FIELDS = ("time", "phase", "keypoints", "x_slave", "x_master", "gripper", "wrench", "tcp_velocity",
                 "F_intent", "K_label")


def phi_label(K_label: np.ndarray) -> np.ndarray:
    """(..., 3, 3) K_label -> (..., 3) the Φ_K target: its diagonal, clipped to [0, 1]."""
    return np.clip(np.diagonal(K_label, axis1=-2, axis2=-1), 0.0, 1.0)


def split_episodes(n: int, seed: int, task: int, val_fraction: float,
                   test_fraction: float) -> np.ndarray:
    """(n,) TRAIN/VAL/TEST per episode position, drawn from (seed, task); at least one test and
    one validation episode when n >= 3, the rest train."""
    if not (0 <= val_fraction < 1 and 0 <= test_fraction < 1 and val_fraction + test_fraction < 1):
        raise ValueError(f"need val_fraction, test_fraction >= 0 with a sum < 1, got "
                         f"{val_fraction}, {test_fraction}")
    out = np.full(n, TRAIN, dtype=np.int8)
    if n < 3:
        return out
    n_test = max(1, int(round(test_fraction * n))) if test_fraction > 0 else 0
    n_val = max(1, int(round(val_fraction * n))) if val_fraction > 0 else 0
    order = np.random.default_rng([seed, task]).permutation(n)
    out[order[:n_test]] = TEST
    out[order[n_test:n_test + n_val]] = VAL
    return out


def _feedback(item: Mapping[str, np.ndarray]) -> np.ndarray:
    """(N, 42) e_t of one Stage2Windows item (FEEDBACK_PORTS order: field-major, arm-minor)."""
    return np.concatenate([item[f][:, a] for f in FEEDBACK_FIELDS for a in range(len(ARMS))], axis=-1)


def _target(item: Mapping[str, np.ndarray]) -> np.ndarray:
    """(N, 30) the reflex output layout of one item's targets."""
    out = np.empty((len(item["mask"]), REFLEX_OUTPUT_DIM))
    phi = phi_label(item["K_label"])  # (N, 2, 3)
    for a, arm in enumerate(ARMS):
        sl = REFLEX_SLICES[arm]
        out[:, sl["x_reflex"]] = item["x_reflex"][:, a]
        out[:, sl["F_ref"]] = item["F_ref"][:, a]
        out[:, sl["Phi_K"]] = phi[:, a]
    return out


def _force_scales(arrays: Mapping[str, np.ndarray], floor: float = 0.1) -> np.ndarray:
    """(W,) per window, its task's mean |F_intent| component over train-split Phase II samples
    (the mean over all tasks where a task has none), at least `floor` N."""
    force_cols = [i for arm in ARMS for i in range(REFLEX_OUTPUT_DIM)[REFLEX_SLICES[arm]["F_ref"]]]
    contact = (arrays["phase"] == 2) & arrays["mask"] & (arrays["split"] == TRAIN)[:, None]  # (W, N)
    magnitude = np.abs(arrays["target"][..., force_cols]).mean(-1)  # (W, N)
    overall = magnitude[contact].mean() if contact.any() else 1.0
    scale = np.empty(len(arrays["task"]), dtype=np.float32)
    for task in np.unique(arrays["task"]):
        rows = arrays["task"] == task
        mine = contact[rows]
        scale[rows] = max(floor, magnitude[rows][mine].mean() if mine.any() else overall)
    return scale


@dataclass
class ReflexWindows:
    """Dense Stage II windows of several tasks (module docstring for the fields)."""

    obs: np.ndarray
    task: np.ndarray
    pose0: np.ndarray
    feedback: np.ndarray
    target: np.ndarray
    phase: np.ndarray
    mask: np.ndarray
    split: np.ndarray
    episode: np.ndarray  # (W,) "task/id" of each window's demonstration
    start: np.ndarray  # (W,) chunk start sample in the episode
    time: np.ndarray  # (W, N) [s]
    force_scale: np.ndarray  # (W,) [N]
    stride: int
    chunk_samples: int  # C / stride: fast steps one chunk is executed for before the next
    task_names: tuple[str, ...]
    digest: str

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def steps(self) -> int:
        return self.feedback.shape[1]

    @classmethod
    def build(cls, episodes: Mapping[str, Sequence[Episode]], horizon: int = HORIZON,
              action_period: float = ACTION_PERIOD, execute_steps: int = 8,
              reflex_period: float = 0.01, latency: float = 0.0, pose_target: str = "x_slave",
              seed: int = 0, val_fraction: float = 0.1, test_fraction: float = 0.1,
              margin: float = 0.2, lookahead: float = 0.0,
              task_names: Sequence[str] = TASK_NAMES) -> "ReflexWindows":
        """Windows of `episodes` (task name -> episodes) for a reflex of `reflex_period`, a
        backbone of `horizon` run with `execute_steps` and inference `latency` [s]."""
        parts: dict[str, list] = {k: [] for k in ("obs", "task", "pose0", "feedback", "target", "phase",
                                                   "mask", "split", "episode", "start", "time")}
        strides = set()
        for name in sorted(episodes, key=lambda n: task_index(n, task_names)):
            eps = list(episodes[name])
            if not eps:
                continue
            ti = task_index(name, task_names)
            windows = Stage2Windows(eps, horizon=horizon, action_period=action_period,
                                    execute_steps=execute_steps, pose_target=pose_target,
                                    latency=latency, lookahead=lookahead)
            split = split_episodes(len(eps), seed, ti, val_fraction, test_fraction)
            for e in eps:
                strides.add(samples_per(reflex_period, e))
            stride = max(strides)
            P = samples_per(action_period, eps[0])
            n = min(horizon * P, execute_steps * P + int(round(margin / reflex_period)) * stride)
            for i in range(len(windows)):
                item = windows[i]
                k = int(item["episode"])
                take = slice(None, n, stride)
                parts["obs"].append(pad_observation(item["obs"][-1]))
                parts["task"].append(ti)
                parts["pose0"].append(item["pose0"])
                parts["feedback"].append(_feedback(item)[take])
                parts["target"].append(_target(item)[take])
                parts["phase"].append(item["phase"][take])
                parts["mask"].append(item["mask"][take])
                parts["split"].append(split[k])
                parts["episode"].append(f"{name}/{eps[k].id}")
                parts["start"].append(int(item["t"]))
                parts["time"].append(item["time"][take])
        if not parts["obs"]:
            raise ValueError("no episodes to build Stage II windows from")
        if len(strides) > 1:
            raise ValueError(f"episodes are logged at different rates (reflex period / log period = "
                             f"{sorted(strides)})")
        lengths = {len(f) for f in parts["feedback"]}
        if len(lengths) > 1:
            raise ValueError(f"windows have different lengths {sorted(lengths)} (log periods differ)")
        stride = strides.pop()
        C = execute_steps * samples_per(action_period, next(e for v in episodes.values() for e in v))
        f32 = lambda k: np.stack(parts[k]).astype(np.float32)
        arrays = dict(obs=f32("obs"), task=np.asarray(parts["task"], np.int64), pose0=f32("pose0"),
                      feedback=f32("feedback"), target=f32("target"),
                      phase=np.stack(parts["phase"]).astype(np.int8), mask=np.stack(parts["mask"]),
                      split=np.asarray(parts["split"], np.int8), episode=np.asarray(parts["episode"]),
                      start=np.asarray(parts["start"], np.int64), time=np.stack(parts["time"]))
        arrays["force_scale"] = _force_scales(arrays)
        h = hashlib.sha256(repr((horizon, action_period, execute_steps, reflex_period, latency,
                                 pose_target, seed, val_fraction, test_fraction, margin,
                                 lookahead)).encode())
        for k in sorted(arrays):
            h.update(array_digest(arrays[k]).encode())
        return cls(**arrays, stride=stride, chunk_samples=C // stride, task_names=tuple(task_names),
                   digest=h.hexdigest())

    @classmethod
    def from_store(cls, path: str | Path, tasks: Sequence[str] | None = None, **kwargs) -> "ReflexWindows":
        """The whole episodes of `tasks` (default: every task in the store) at `path`."""
        names = EpisodeStore(path, mode="r").tasks() if tasks is None else list(tasks)
        return cls.build({n: load(path, n, fields=STAGE2_FIELDS).episodes for n in names}, **kwargs)

    def indices(self, split: int) -> np.ndarray:
        return np.flatnonzero(self.split == split)

    def normalizer_stats(self, min_std: float = 1e-2, residual_pose: bool = False,
                         min_pose_std: float = 1e-3) -> dict[str, np.ndarray]:
        """ReflexGRU.set_normalizer keyword arguments from the TRAIN windows' valid samples
        (std floored at `min_std`; Φ_K entries 0/1, it is a sigmoid). With `residual_pose` the
        x_reflex entries are those of x_reflex − the measured pose (floored at `min_pose_std`)."""
        train = self.indices(TRAIN)
        if not len(train):
            raise ValueError("no training windows")
        valid = self.mask[train]  # (W, N)

        def stats(x, floor=min_std):
            x = x.astype(np.float64)
            return x.mean(0).astype(np.float32), np.maximum(x.std(0), floor).astype(np.float32)

        fb_mean, fb_std = stats(self.feedback[train][valid])
        target = self.target[train][valid]  # (S, 30)
        out_mean, out_std = stats(target)
        if residual_pose:
            cols = [i for arm in ARMS for i in range(REFLEX_OUTPUT_DIM)[REFLEX_SLICES[arm]["x_reflex"]]]
            delta = target[:, cols] - self.feedback[train][valid][:, POSE_FEEDBACK_COLUMNS]
            out_mean[cols], out_std[cols] = stats(delta, min_pose_std)
        for arm in ARMS:
            sl = REFLEX_SLICES[arm]["Phi_K"]
            out_mean[sl], out_std[sl] = 0.0, 1.0
        pose_mean, pose_std = stats(self.pose0[train])
        return dict(feedback_mean=fb_mean, feedback_std=fb_std, out_mean=out_mean, out_std=out_std,
                    pose_mean=pose_mean, pose_std=pose_std)

    def describe(self) -> dict[str, Any]:
        per_task: dict[str, dict[str, int]] = {}
        for name, split in zip(self.episode, self.split):
            task = str(name).split("/")[0]
            counts = per_task.setdefault(task, {s: 0 for s in SPLIT_NAMES})
            counts[SPLIT_NAMES[split]] += 1
        return {"windows": per_task, "steps": self.steps, "stride": self.stride,
                "digest": self.digest}
