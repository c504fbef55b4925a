"""Stage I: train one task-conditioned backbone on the pose actions of every task in a store.

The recipe (``train_stage1``):

1. data: every task of the store, Stage I windows (obs at t -> the T_slow actions every action
   period from t), observations padded to OBS_DIM, a task index per window; normaliser
   statistics from the data;
2. model: the backbone of ``kind`` initialised from ``seed``, its normaliser set;
3. optimise: AdamW, linear warm-up then cosine decay, gradient clipping, an EMA of the weights;
   the batch and the noise of step s depend only on (seed, s), so runs are reproducible and a
   resumed run takes exactly the steps an uninterrupted one would;
4. resume: every ``checkpoint_every`` steps the whole training state (model, EMA, optimiser,
   step) is written atomically beside the output; a rerun with the same config and data
   continues from it, a finished one is not redone;
5. save: the EMA weights, normaliser and resolved config (networks/checkpoint.py).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
from pydrake.common.yaml import yaml_load_typed
from tqdm import tqdm

from unireflex_drake.dataset import ACTION_PERIOD, HORIZON, EpisodeStore, Stage1Windows, load
from unireflex_drake.dataset.loader import Episode, episode_seeds, samples_per
from unireflex_drake.dataset.store import array_digest
from unireflex_drake.force_signals import SIGNAL_FIELDS, episode_signal
from unireflex_drake.io import atomic_write_bytes
from unireflex_drake.networks.checkpoint import save_checkpoint
from unireflex_drake.networks.conditioning import TASK_NAMES, pad_observation, task_index
from unireflex_drake.networks.force_aware import ForceInput, force_input
from unireflex_drake.networks.registry import make_backbone
from unireflex_drake.scenario import Scenario
from unireflex_drake.systems.force_history import force_history
from unireflex_drake.training.ema import EMA
from unireflex_drake.training.seeds import derive_seed

STAGE1_FIELDS = ("time", "keypoints", "x_slave", "x_master", "gripper")
STATE_FORMAT, STATE_VERSION = "unireflex_stage1_state", 1


class MultiTaskWindows:
    """Stage I windows of several tasks, gathered in batches (vectorised, no per-item Python).

    `episodes` maps task name -> its episodes; each window's task index is the name's position
    in `task_names`. Window semantics are those of ``dataset.Stage1Windows`` (n_obs = 1), plus
    ``future_obs`` at t + j·P for the action-step offsets j in `future_offsets` (the world model's
    targets; past the episode's end the last sample repeats and ``future_obs_mask`` is False).
    `force` (a force-aware backbone's ``force_aware.force_input``): each observation ends with
    that force history, made from the logged wrench (and state) as the diagram makes it."""

    def __init__(self, episodes: Mapping[str, Sequence[Episode]], horizon: int = HORIZON,
                 action_period: float = ACTION_PERIOD, stride: int = 1,
                 future_offsets: Sequence[int] = (), task_names: Sequence[str] = TASK_NAMES,
                 force: ForceInput | None = None):
        self.horizon, self.future_offsets = int(horizon), tuple(int(j) for j in future_offsets)
        self.task_names, self.force = tuple(task_names), force
        obs, act, start, last, period, task = [], [], [], [], [], []
        self.counts: dict[str, dict[str, int]] = {}
        offset = 0
        for name in sorted(episodes, key=lambda n: task_index(n, self.task_names)):
            if not episodes[name]:
                continue
            windows = Stage1Windows(episodes[name], n_obs=1, horizon=horizon,
                                    action_period=action_period, stride=stride)
            firsts = []
            for e, o, a in zip(episodes[name], windows.obs, windows.actions):
                firsts.append(offset)
                o = pad_observation(o)  # (N, OBS_DIM)
                if force is not None:  # (N, OBS_DIM + n·C)
                    o = np.concatenate([o, _force_history(e, force)], axis=1)
                obs.append(o.astype(np.float32))
                act.append(a.astype(np.float32))  # (N, 20)
                offset += len(o)
            k, t = windows.index[:, 0], windows.index[:, 1]
            firsts, lengths = np.asarray(firsts), np.asarray([len(o) for o in windows.obs])
            start.append(firsts[k] + t)
            last.append(firsts[k] + lengths[k] - 1)
            period.append(np.asarray(windows.period)[k])
            task.append(np.full(len(k), task_index(name, self.task_names)))
            self.counts[name] = {"episodes": len(episodes[name]), "windows": len(k),
                                 "seeds": episode_seeds(episodes[name])}
        if not obs:
            raise ValueError("no episodes to train on")
        self.obs, self.actions = np.concatenate(obs), np.concatenate(act)
        self.start, self.last = np.concatenate(start), np.concatenate(last)
        self.period, self.task = np.concatenate(period), np.concatenate(task).astype(np.int64)
        self.digest = _episodes_digest(episodes, stage1_fields(force))

    @classmethod
    def from_store(cls, path: str | Path, tasks: Sequence[str] | None = None, **kwargs) -> "MultiTaskWindows":
        """The whole episodes of `tasks` (default: every task in the store) at `path`."""
        names = EpisodeStore(path, mode="r").tasks() if tasks is None else list(tasks)
        known = kwargs.get("task_names", TASK_NAMES)
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ValueError(f"{path} has task(s) {unknown} the backbones do not know "
                             f"(conditioning.TASK_NAMES = {list(known)})")
        fields = stage1_fields(kwargs.get("force"))
        episodes = {n: load(path, n, fields=fields).episodes for n in names}
        if not any(episodes.values()):
            raise ValueError(f"{path} has no whole episodes (tasks {names})")
        return cls(episodes, **kwargs)

    def __len__(self) -> int:
        return len(self.start)

    def batch(self, ids: np.ndarray) -> dict[str, torch.Tensor]:
        """Windows `ids` (B,) -> obs (B, OBS_DIM), action (B, T, 20), action_mask (B, T), task
        (B,), and with future offsets future_obs (B, F, OBS_DIM), future_obs_mask (B, F)."""
        s, e, P = self.start[ids], self.last[ids], self.period[ids]
        idx = s[:, None] + P[:, None] * np.arange(self.horizon)  # (B, T)
        out = {"obs": self.obs[s], "action": self.actions[np.minimum(idx, e[:, None])],
               "action_mask": idx <= e[:, None], "task": self.task[ids]}
        if self.future_offsets:
            fidx = s[:, None] + P[:, None] * np.asarray(self.future_offsets)  # (B, F)
            out["future_obs"] = self.obs[np.minimum(fidx, e[:, None])]
            out["future_obs_mask"] = fidx <= e[:, None]
        return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in out.items()}

    def normalizer_stats(self, min_std: float = 1e-2) -> tuple[np.ndarray, ...]:
        """(obs_mean, obs_std, action_mean, action_std) over every sample; std floored at
        `min_std` (padding and constant entries get std = min_std and normalise to 0)."""
        def stats(x):
            x = x.astype(np.float64)
            return x.mean(0).astype(np.float32), np.maximum(x.std(0), min_std).astype(np.float32)
        return (*stats(self.obs), *stats(self.actions))

    def describe(self) -> dict[str, Any]:
        return {"tasks": self.counts, "samples": int(len(self.obs)), "digest": self.digest}


def stage1_fields(force: ForceInput | None) -> tuple[str, ...]:
    """The logged fields Stage I reads: STAGE1_FIELDS, and those `force`'s signal is made of."""
    extra = () if force is None else SIGNAL_FIELDS[force.signal]
    return STAGE1_FIELDS + tuple(f for f in extra if f not in STAGE1_FIELDS)


def _force_history(episode: Episode, force: ForceInput) -> np.ndarray:
    """(N, n·C) the force history of every sample of `episode` (``ForceHistory``'s output)."""
    station = yaml_load_typed(schema=Scenario, data=episode.scenario_yaml, defaults=Scenario()).station
    signal = episode_signal(force.signal, episode.arrays, station)  # (N, C)
    return force_history(signal, force.history, samples_per(force.period, episode))


def _episodes_digest(episodes: Mapping[str, Sequence[Episode]],
                     fields: Sequence[str] = STAGE1_FIELDS) -> str:
    """sha256 over (task, id, each Stage I field's digest): the stored digests where present."""
    h = hashlib.sha256()
    for name in sorted(episodes):
        for e in episodes[name]:
            stored = e.attrs.get("digests", {})
            for f in fields:
                h.update(f"{name}/{e.id}/{f}:{stored.get(f) or array_digest(e.arrays[f])}\n".encode())
    return h.hexdigest()


@dataclass
class Stage1Config:
    """Stage I training settings; every field but the bookkeeping ones must match to resume."""

    kind: str = "dp"  # dp | flow | wam | forcevla | tavla | rdp (networks.registry.BACKBONES)
    data: str = ""  # the dataset store
    out: str = ""  # the checkpoint (.safetensors); the training state goes to OUT.train_state.pt
    steps: int = 20000  # optimiser steps in all
    batch_size: int = 128
    lr: float = 3e-4
    weight_decay: float = 1e-6
    betas: tuple[float, float] = (0.95, 0.999)
    warmup_steps: int = 500  # linear warm-up, then cosine decay to 0
    grad_clip: float = 1.0  # max gradient norm
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    seed: int = 0
    stride: int = 1  # a window every `stride` fast samples
    action_period: float = ACTION_PERIOD
    min_std: float = 1e-2  # normaliser std floor
    backbone: dict = field(default_factory=dict)  # backbone config overrides (widths, horizon, ...)
    # bookkeeping: may change between a run and its resumption
    checkpoint_every: int = 500  # training-state period [steps]
    half: bool = False  # store the final parameters in float16
    BOOKKEEPING = ("data", "out", "checkpoint_every", "half")

    def validate(self) -> None:
        for name in ("steps", "batch_size", "stride", "checkpoint_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"Stage1Config.{name} must be >= 1, got {getattr(self, name)}")
        if not (self.lr > 0 and self.warmup_steps >= 0 and self.grad_clip > 0 and self.min_std > 0):
            raise ValueError(f"need lr > 0, warmup_steps >= 0, grad_clip > 0, min_std > 0; got "
                             f"{self.lr}, {self.warmup_steps}, {self.grad_clip}, {self.min_std}")
        if not self.out:
            raise ValueError("Stage1Config.out (the checkpoint path) is empty")

    def learning_rate(self, step: int) -> float:
        """The learning rate of (0-based) step `step`."""
        warm = min(1.0, (step + 1) / self.warmup_steps) if self.warmup_steps else 1.0
        progress = max(0, step - self.warmup_steps) / max(1, self.steps - self.warmup_steps)
        return self.lr * warm * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))

    def state_path(self) -> Path:
        out = Path(self.out)
        return out.with_name(out.name + ".train_state.pt")

    def fingerprint(self, data: MultiTaskWindows) -> dict[str, Any]:
        """What a resumed run must share with the run that wrote the state."""
        fields = {k: v for k, v in dataclasses.asdict(self).items() if k not in self.BOOKKEEPING}
        return json.loads(json.dumps({**fields, "data_digest": data.digest}))  # tuples -> lists


@dataclass
class Stage1Result:
    out: Path
    start_step: int  # the step this run started from (0, or where a state left off)
    steps: int
    losses: list[float]  # this run's per-step training losses
    num_parameters: int
    skipped: bool = False  # already finished: nothing was trained
    wall_s: float = 0.0


def _save_state(path: Path, step: int, fingerprint: dict, model, ema: EMA, optimizer, losses) -> None:
    buffer = io.BytesIO()
    torch.save({"format": STATE_FORMAT, "version": STATE_VERSION, "step": step,
                "fingerprint": json.dumps(fingerprint, sort_keys=True),
                "model": model.state_dict(), "ema": ema.model.state_dict(),
                "optimizer": optimizer.state_dict(), "losses": torch.tensor(losses, dtype=torch.float64)},
               buffer)
    atomic_write_bytes(path, buffer.getvalue())


def _load_state(path: Path, fingerprint: dict) -> dict:
    """The training state at `path`, refused (ValueError) unless it is this run's. weights_only:
    only tensors and plain containers are rebuilt, never an object that runs code."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # a truncated archive; a pickled object weights_only refuses
        reason = (str(error).strip().splitlines() or [""])[0]
        raise ValueError(f"{path} is not a readable Stage I training state ({type(error).__name__}: "
                         f"{reason}); pass overwrite to start again") from None
    if not isinstance(state, dict) or (state.get("format"), state.get("version")) != (
            STATE_FORMAT, STATE_VERSION):
        raise ValueError(f"{path} is not a Stage I training state of version {STATE_VERSION}")
    theirs = json.loads(state["fingerprint"])
    differ = sorted(k for k in set(theirs) | set(fingerprint) if theirs.get(k) != fingerprint.get(k))
    if differ:
        raise ValueError(f"{path} was made by another run; differing: " + "; ".join(
            f"{k}: state {theirs.get(k)!r} vs now {fingerprint.get(k)!r}" for k in differ)
            + " (pass overwrite to start again)")
    return state


def train_stage1(config: Stage1Config, data: MultiTaskWindows | None = None, progress: bool = True,
                 overwrite: bool = False,
                 callback: Callable[[int, float], None] | None = None) -> Stage1Result:
    """Train (or resume, or find finished) the run of `config` (module docstring); `data`
    defaults to the store ``config.data``; `callback(step, loss)` runs after every step."""
    config.validate()
    t0 = time.perf_counter()
    out, state_path = Path(config.out), config.state_path()
    if overwrite:
        state_path.unlink(missing_ok=True)
    elif out.exists() and not state_path.exists():
        raise FileExistsError(f"{out} exists (and no training state to resume); pass overwrite")

    # 1. model (for its future-observation offsets) and data
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = make_backbone(config.kind, config.backbone)
    if data is None:
        data = MultiTaskWindows.from_store(config.data, horizon=model.horizon,
                                           action_period=config.action_period, stride=config.stride,
                                           future_offsets=model.future_obs_offsets(),
                                           task_names=model.task_names, force=force_input(model))
    if (data.horizon, data.future_offsets, data.task_names, data.force) != (
            model.horizon, model.future_obs_offsets(), model.task_names, force_input(model)):
        raise ValueError(f"data windows (horizon {data.horizon}, future offsets {data.future_offsets}, "
                         f"tasks {data.task_names}, force {data.force}) do not fit the {config.kind} "
                         f"backbone (horizon {model.horizon}, future offsets "
                         f"{model.future_obs_offsets()}, tasks {model.task_names}, force "
                         f"{force_input(model)})")
    model.set_normalizer(*data.normalizer_stats(config.min_std))
    fingerprint = config.fingerprint(data)

    # 2. optimiser, EMA, and the state of an earlier run
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, betas=tuple(config.betas),
                                  weight_decay=config.weight_decay)
    ema = EMA(model, config.ema_power, config.ema_max_decay)
    start, all_losses = 0, []  # all_losses: every step's loss since step 0
    if state_path.exists():
        state = _load_state(state_path, fingerprint)
        model.load_state_dict(state["model"])
        ema.model.load_state_dict(state["ema"])
        optimizer.load_state_dict(state["optimizer"])
        start, all_losses = int(state["step"]), state["losses"].tolist()
        if start >= config.steps and out.exists():
            return Stage1Result(out, start, config.steps, [], _count(model), skipped=True,
                                wall_s=time.perf_counter() - t0)

    # 3. optimise
    model.train()
    bar = tqdm(total=config.steps, initial=start, disable=not progress, desc=f"stage I {config.kind}",
               unit="step", dynamic_ncols=True)
    losses = []  # this run's
    for step in range(start, config.steps):
        ids = np.random.default_rng([config.seed, step]).integers(0, len(data), config.batch_size)
        generator = torch.Generator().manual_seed(derive_seed(config.seed, step, 1))
        loss = model.loss(data.batch(ids), generator)
        if not torch.isfinite(loss):
            raise RuntimeError(f"stage I {config.kind}: loss is {loss.item()} at step {step}")
        for group in optimizer.param_groups:
            group["lr"] = config.learning_rate(step)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        ema.update(model, step)
        losses.append(float(loss.detach()))
        all_losses.append(losses[-1])
        bar.update(1)
        bar.set_postfix(loss=f"{losses[-1]:.4f}", refresh=False)
        if (step + 1) % config.checkpoint_every == 0 or step + 1 == config.steps:
            _save_state(state_path, step + 1, fingerprint, model, ema, optimizer, all_losses)
        if callback is not None:
            callback(step, losses[-1])
    bar.close()

    # 4. save the EMA weights
    tail = all_losses[-min(100, len(all_losses)):] if all_losses else []
    info = {"stage1": {k: v for k, v in fingerprint.items() if k != "backbone"},
            "data": data.describe(), "final_loss": float(np.mean(tail)) if tail else None}
    save_checkpoint(ema.model, out, half=config.half, overwrite=True, info=info)
    return Stage1Result(out, start, config.steps, losses, _count(model), wall_s=time.perf_counter() - t0)


def _count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
