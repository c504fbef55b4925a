"""Reads a demonstration store: finds partial or corrupted episodes, and cuts training windows.

Everything here is numpy (no torch, no pydrake): a window set has ``__len__`` and
``__getitem__`` returning a dict of numpy arrays, so ``torch.utils.data.DataLoader`` takes it as is.

**Observation** (what ChunkPolicy's ``observation`` port carries, BimanualStation's layout) at fast
sample t: ``[keypoints[t] (3K), x_slave[t, left] (9), x_slave[t, right] (9), gripper[t] (2)]`` —
the noisy object keypoints, both *slave* (robot) TCP poses and whether each hand holds its object
(the grasp status); never force.

**Action** (``networks.chunk_backbone``'s 20-dim layout) at fast sample t:
``[x_master[t, left] (9), gripper[t, left] (1), x_master[t, right] (9), gripper[t, right] (1)]``
— the demonstrator's *master* pose is what the policy is taught to command; gripper is 1 while the
grasp is closed (a rollout closes it above 0.5).

With P = action_period / dt fast samples per action (dt = the episode's log period):

- Stage I window at t: ``obs`` (n_obs, 3K+20) at t − (n_obs−1−j)·P for j = 0..n_obs−1 (oldest
  first; before the start the first sample repeats), ``action`` (T_slow, 20) at t + j·P for
  j = 0..T_slow−1 (past the end the last sample repeats, ``action_mask`` False there).
- Stage II window at each chunk start s = k·C, C = execute_steps·P: the fast samples
  s .. s + T_slow·P − 1 (what the reflex runs over while that chunk's z is current): feedback
  signals (default ``x_slave``), label fields ``delta_x`` (x_master − x_slave), ``F_intent``,
  ``K_label``, plus ``obs`` (the Stage I observation history at s − D, D the inference latency
  in samples: a chunk that takes effect at s was sampled from what the policy saw L earlier,
  from which the frozen backbone gives z) and ``pose0`` = x_slave[s] (both arms, 18: h₀'s pose).
"""

from __future__ import annotations

import warnings
import abc
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import zarr

from .store import MAX_SAMPLES, DatasetError, EpisodeStore, array_digest, dtype_problem, shape_problem

ARMS = ("left", "right")  # axis 1 of every per-arm field (station.bimanual_station.ARMS)
# Defaults of controllers.policy (ChunkPolicyConfig) and the backbones' horizon T_slow.
ACTION_PERIOD, EXECUTE_STEPS, HORIZON = 0.1, 8, 16
# The logged signals Stage II windows carry by default (its feedback is built from them).
STAGE2_FEEDBACK = ("x_slave",)


class CorruptEpisodeError(DatasetError):
    """Raised by ``load(strict=True)``: names each bad episode and why."""


class DatasetWarning(UserWarning):
    """Issued by ``load`` when it skips partial or corrupted episodes."""


@dataclass
class Episode:
    """One checked episode: ``arrays`` (the requested fields, each (N, ...)) and its ``attrs``."""

    task: str
    id: str
    arrays: dict[str, np.ndarray]
    attrs: dict

    @property
    def seed(self) -> int:
        return int(self.attrs["seed"])

    @property
    def n(self) -> int:
        return int(self.attrs["N"])

    @property
    def scenario_yaml(self) -> str:
        return self.attrs["scenario_yaml"]

    def segment(self) -> np.ndarray:
        """(N,) the master script segment of each sample (from the stored runs)."""
        out = np.empty(self.n, dtype=object)
        for name, start, stop in self.attrs.get("segments", []):
            out[start:stop] = name
        return out


def episode_seeds(episodes: Sequence[Episode]) -> list[int]:
    """The sorted scenario seeds of `episodes` (those that record one): what a model trained on
    them has seen, which an evaluation must not reuse."""
    return sorted(int(e.attrs["seed"]) for e in episodes if "seed" in e.attrs)


def inspect_episode(group, fields: dict, keep: Iterable[str] | None = None
                    ) -> tuple[dict[str, np.ndarray] | None, str | None]:
    """Checks one episode group; returns (arrays of the `keep` fields, None) when whole, else
    (None, the reason). Whole means: ``complete`` is set, every field is there with N samples
    (0 <= N <= MAX_SAMPLES), its per-sample shape and its dtype (checked from the array's
    metadata, before any data is read), matches its stored digest, and is finite."""
    attrs = dict(group.attrs)
    if attrs.get("complete") is not True:
        return None, "partial: no 'complete' flag (the write was interrupted)"
    for key in ("N", "seed", "digests", "scenario_yaml"):
        if key not in attrs:
            return None, f"metadata has no {key!r}"
    n = attrs["N"]
    if not (isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= MAX_SAMPLES):
        return None, f"metadata N = {n!r} is not a sample count in [0, {MAX_SAMPLES}]"
    if not isinstance(attrs["digests"], dict):
        return None, f"metadata 'digests' is a {type(attrs['digests']).__name__}, expected a mapping"
    opened, missing = {}, []
    for name in fields:
        try:
            opened[name] = group[name]
        except KeyError:
            missing.append(name)
            continue
        except Exception as error:  # a damaged zarr.json, a data type zarr does not know
            return None, f"field {name!r} cannot be opened: {type(error).__name__}: {error}"
        if not isinstance(opened[name], zarr.Array):
            return None, f"field {name!r} is a {type(opened[name]).__name__}, expected an array"
    if missing:
        return None, f"missing field(s) {missing}"
    keep = set(fields if keep is None else keep)
    arrays = {}
    for name, shape in fields.items():
        array = opened[name]
        if array.ndim == 0:
            return None, f"field {name!r} has shape (), expected (N, ...) with N = {n}"
        if array.shape[0] != n:
            return None, f"field {name!r} has {array.shape[0]} samples, the episode has N = {n} (truncated)"
        problem = shape_problem(name, list(array.shape[1:]), shape) or dtype_problem(name, array.dtype)
        if problem:
            return None, problem
        try:
            value = array[...]
        except Exception as error:  # an unreadable chunk
            return None, f"field {name!r} is unreadable: {type(error).__name__}: {error}"
        if array_digest(value) != attrs["digests"].get(name):
            return None, f"field {name!r} does not match its stored digest (corrupted)"
        if value.dtype.kind in "fc" and not np.isfinite(value).all():
            return None, f"field {name!r} has {int(np.count_nonzero(~np.isfinite(value)))} non-finite values"
        if name in keep:
            arrays[name] = value
    return arrays, None


@dataclass
class Dataset:
    """The whole episodes of one task and the problems of the others (id → reason)."""

    path: Path
    task: str
    episodes: list[Episode]
    problems: dict[str, str]

    @property
    def ids(self) -> list[str]:
        return [e.id for e in self.episodes]


def scan(path: str | Path, task: str) -> dict[str, str | None]:
    """Every episode id of `task` → None if whole, else the reason it is not (reads everything)."""
    store = EpisodeStore(path, mode="r")
    out = {}
    for eid in store.episode_ids(task):
        out[eid] = inspect_episode(store.episode_group(task, eid), store.fields, keep=())[1]
    return out


def load(path: str | Path, task: str, strict: bool = False,
         fields: Sequence[str] | None = None) -> Dataset:
    """Loads the whole episodes of `task` (only `fields` kept in memory; default all).

    Partial or corrupted episodes are skipped with one DatasetWarning listing each id and reason;
    with `strict` a CorruptEpisodeError is raised instead."""
    store = EpisodeStore(path, mode="r")
    if task not in store.tasks():
        raise KeyError(f"{path} has no task {task!r}; it has {store.tasks()}")
    unknown = sorted(set(fields or ()) - set(store.fields))
    if unknown:
        raise KeyError(f"unknown field(s) {unknown}; the store has {list(store.fields)}")
    episodes, problems = [], {}
    for eid in store.episode_ids(task):
        group = store.episode_group(task, eid)
        arrays, problem = inspect_episode(group, store.fields, keep=fields)
        if problem is None:
            episodes.append(Episode(task, eid, arrays, dict(group.attrs)))
        else:
            problems[eid] = problem
    if problems:
        listing = "; ".join(f"{eid}: {why}" for eid, why in problems.items())
        message = f"{path} [{task}]: {len(problems)} partial or corrupted episode(s): {listing}"
        if strict:
            raise CorruptEpisodeError(message)
        warnings.warn(message + " (skipped)", DatasetWarning, stacklevel=2)
    return Dataset(Path(path), task, episodes, problems)


def observation(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """(N, 3K + 20) the policy observation of every sample (module docstring)."""
    x_slave = arrays["x_slave"]  # (N, 2, 9)
    return np.concatenate([arrays["keypoints"], x_slave[:, 0], x_slave[:, 1], arrays["gripper"]],
                          axis=1)


def action(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """(N, 20) the action of every sample: [left pose, left gripper, right pose, right gripper]."""
    x_master, gripper = arrays["x_master"], arrays["gripper"]  # (N, 2, 9), (N, 2)
    return np.concatenate([x_master[:, 0], gripper[:, :1], x_master[:, 1], gripper[:, 1:]], axis=1)


def samples_per(period: float, episode: Episode) -> int:
    """How many fast samples one `period` spans in `episode` (must be a whole number)."""
    t = episode.arrays["time"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else float("nan")
    ratio = period / dt
    if not (np.isfinite(ratio) and round(ratio) >= 1 and abs(ratio - round(ratio)) < 1e-6):
        raise ValueError(f"period {period} s is not a whole number of episode {episode.id}'s "
                         f"sample period {dt} s")
    return int(round(ratio))


def _require(episodes: Sequence[Episode], names: Iterable[str]) -> None:
    for e in episodes:
        missing = sorted(set(names) - set(e.arrays))
        if missing:
            raise KeyError(f"episode {e.id} was loaded without field(s) {missing} (load(fields=...))")


class _Windows(abc.ABC):
    """Shared indexing: ``index`` (W, 2) rows of (episode position, start sample)."""

    index: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    @abc.abstractmethod
    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        """Window `i` as a dict of arrays."""

    def stack(self, indices: Sequence[int] | None = None) -> dict[str, np.ndarray]:
        """The windows `indices` (default all) stacked along a new first axis."""
        items = [self[i] for i in (range(len(self)) if indices is None else indices)]
        return {k: np.stack([item[k] for item in items]) for k in items[0]}


class Stage1Windows(_Windows):
    """Stage I windows (obs history → pose chunk), one per `stride` fast samples of each episode.

    Item: ``obs`` (n_obs, 3K+20), ``action`` (T_slow, 20), ``action_mask`` (T_slow,) bool,
    ``episode`` (position in `episodes`), ``t`` (start sample)."""

    def __init__(self, episodes: Sequence[Episode], n_obs: int = 1, horizon: int = HORIZON,
                 action_period: float = ACTION_PERIOD, stride: int = 1):
        if n_obs < 1 or horizon < 1 or stride < 1:
            raise ValueError(f"need n_obs, horizon, stride >= 1, got {n_obs}, {horizon}, {stride}")
        _require(episodes, ("keypoints", "x_slave", "x_master", "gripper", "time"))
        self.n_obs, self.horizon = int(n_obs), int(horizon)
        self.period = [samples_per(action_period, e) for e in episodes]  # P per episode
        self.obs = [observation(e.arrays) for e in episodes]
        self.actions = [action(e.arrays) for e in episodes]
        widths = {o.shape[1] for o in self.obs}
        if len(widths) > 1:
            raise ValueError(f"episodes have observations of different widths {sorted(widths)}")
        self.index = np.array([(k, t) for k, e in enumerate(episodes)
                               for t in range(0, e.n, stride)], dtype=np.int64).reshape(-1, 2)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        k, t = self.index[i]
        P, obs, act = self.period[k], self.obs[k], self.actions[k]
        obs_idx = np.maximum(t - P * np.arange(self.n_obs - 1, -1, -1), 0)  # oldest first
        act_idx = t + P * np.arange(self.horizon)
        mask = act_idx < len(act)
        return {"obs": obs[obs_idx], "action": act[np.minimum(act_idx, len(act) - 1)],
                "action_mask": mask, "episode": np.int64(k), "t": np.int64(t)}


class Stage2Windows(_Windows):
    """Stage II windows: fast sequences of T_slow·P samples from each chunk start k·C.

    Item: ``obs`` (n_obs, 3K+20) at the chunk start less the latency and ``pose0`` (18,) at the
    chunk start; over the window ``time`` (L,), each `feedback` field (L, 2, ...), the label
    fields ``delta_x`` (L, 2, 3), ``F_intent`` (L, 2, 3), ``K_label`` (L, 2, 3, 3), ``gripper``
    (L, 2), ``phase`` (L,), ``mask`` (L,) bool (False past the episode's end, where the last
    sample repeats); ``episode``, ``t``. `latency` [s] delays ``obs``: the observation a chunk
    taking effect at s was sampled from (a whole number of samples, ≥ 0)."""

    LABELS = ("delta_x", "F_intent", "K_label", "gripper")

    def __init__(self, episodes: Sequence[Episode], horizon: int = HORIZON,
                 action_period: float = ACTION_PERIOD, execute_steps: int = EXECUTE_STEPS,
                 n_obs: int = 1, feedback: Sequence[str] = STAGE2_FEEDBACK, latency: float = 0.0):
        if not 1 <= execute_steps <= horizon or n_obs < 1:
            raise ValueError(f"need 1 <= execute_steps <= horizon and n_obs >= 1, got "
                             f"{execute_steps}, {horizon}, {n_obs}")
        if not (np.isfinite(latency) and latency >= 0):
            raise ValueError(f"latency must be finite and >= 0 s, got {latency}")
        self.feedback = tuple(feedback)
        _require(episodes, {"time", "phase", "x_slave", *self.feedback, *self.LABELS})
        self.stage1 = Stage1Windows(episodes, n_obs=n_obs, horizon=1, action_period=action_period)
        self.episodes = list(episodes)
        self.period = self.stage1.period
        self.delay = [0 if latency == 0 else samples_per(latency, e) for e in episodes]
        self.length = [horizon * P for P in self.period]  # L per episode
        self.index = np.array([(k, s) for k, e in enumerate(episodes)
                               for s in range(0, e.n, execute_steps * self.period[k])],
                              dtype=np.int64).reshape(-1, 2)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        k, s = self.index[i]
        arrays, n = self.episodes[k].arrays, self.episodes[k].n
        idx = s + np.arange(self.length[k])
        mask = idx < n
        idx = np.minimum(idx, n - 1)
        P = self.period[k]
        obs_idx = np.maximum(s - self.delay[k] - P * np.arange(self.stage1.n_obs - 1, -1, -1), 0)
        item = {"obs": self.stage1.obs[k][obs_idx], "pose0": arrays["x_slave"][s].reshape(-1),
                "time": arrays["time"][idx], "phase": arrays["phase"][idx], "mask": mask}
        item.update({name: arrays[name][idx] for name in (*self.feedback, *self.LABELS)})
        item.update(episode=np.int64(k), t=np.int64(s))
        return item
