"""Stage II data: every demonstration's reflex windows as dense arrays, split by episode.

``ReflexWindows`` stacks ``dataset.Stage2Windows`` of every task (one window per chunk start, the
T_slow·P fast samples the reflex runs over while that chunk's z is current) into:

- ``obs`` (W, OBS_DIM) padded, ``task`` (W,): the frozen backbone's input (gives z);
- ``pose0`` (W, 18): both arms' TCP pose at the chunk start (h₀'s pose input);
- ``feedback`` (W, N, F): e_t in ``networks.reflex_feedback.FEEDBACK`` order — both arms' TCP
  pose (``x_slave``), then both gates g: the diagram's ``ContactGate`` (its parameters:
  `gate`) run over the episode's logged wrench and grasp status, the weight of what each hand
  holds taken out (``gate_trajectory``) — what the deployed gate would have said;
- ``target`` (W, N, 18): the reflex output layout (``networks.reflex_gru``): per arm
  [Δx = g·(x_master − x_slave) (3), F_ref = g·F_intent (3), Φ_K = diag(K_label) clipped to
  [0, 1] (3)] — the intent where the gate hands the arm to the reflex, zero where it does not
  (in free motion the demonstrations' Δx is the servo's lag, not an intent);
- ``gate`` (W, N, 2): g per arm, the Φ_K loss's weight; ``phase`` (W, N) int8, ``mask`` (W, N)
  bool (False past the episode's end);
- ``split`` (W,): TRAIN / VAL / TEST, whole episodes drawn per task from the seed, so the test
  demonstrations are never seen in training or model selection;
- ``force_scale`` (W,): the mean |F_ref label| component over the contact samples (g ≥ ½) of
  the window's task in the train split [N] — the force loss is relative to it, so a task of
  gentle forces (Peel Note's pull) weighs as much as one of firm forces (a wipe).

N = min(T_slow·P, C + margin) / stride fast steps per window: the C = execute_steps·P samples a
chunk is executed for before the next replaces it, plus `margin` [s] (a late chunk), at most the
whole chunk; with a reflex period `stride` times the log period, every stride-th sample.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from unireflex_drake.dataset import ACTION_PERIOD, HORIZON, EpisodeStore, Stage2Windows, load
from unireflex_drake.dataset.loader import ARMS, Episode, episode_seeds, samples_per
from unireflex_drake.dataset.store import array_digest
from unireflex_drake.networks.conditioning import TASK_NAMES, pad_observation, task_index
from unireflex_drake.networks.reflex_feedback import FEEDBACK
from unireflex_drake.networks.reflex_gru import REFLEX_OUTPUT_DIM, REFLEX_SLICES

TRAIN, VAL, TEST = 0, 1, 2
SPLIT_NAMES = ("train", "val", "test")
STAGE2_FIELDS = ("time", "phase", "keypoints", "x_slave", "x_master", "gripper", "wrench",
                 "delta_x", "F_intent", "K_label")
GRAVITY = np.array([0.0, 0.0, -9.81])
# Normaliser floors (finding 5 of the closed-loop review: a holding arm's logged pose barely
# moves, and a normaliser of its std blows a millimetre of sag under the VIC up to many std).
# The pose floors are the default of Stage2Config.min_pose_std, which can widen them.
MIN_POSITION_STD, MIN_ROTATION_STD = 0.01, 0.05  # [m], [1] (6-D rotation entries)
# Wider pose floors for a one-task store: about the five tasks' spread (the shipped dp
# reflex's pose std: positions 0.016-0.076 m, rotation entries 0.05-0.43).
MIN_POSE_STD_ONE_TASK = (0.05, 0.4)  # [m], [1]
MIN_DELTA_X_STD, MIN_FORCE_STD = 0.001, 1.0  # [m], [N]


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


def held_masses(task: str) -> dict[str, float]:
    """{arm: mass [kg] of the object it grasps in `task`} (the station's ``held_object_mass``;
    the same for every layout of a task)."""
    from unireflex_drake.scenario import load_scenario
    from unireflex_drake.station.bimanual_station import MakeBimanualStation

    station = MakeBimanualStation(load_scenario(f"{task}_demo"))
    return {arm: station.held_object_mass(arm) for arm in ARMS}


def with_gates(episode: Episode, gate, masses: Mapping[str, float]) -> Episode:
    """`episode` with a ``gate`` field (N, 2): each arm's gate (ContactGateParams `gate`, run at
    the episode's log period) over its logged wrench, the held object's weight taken out."""
    from unireflex_drake.systems.contact_gate import gate_trajectory

    t = episode.arrays["time"]
    params = dataclasses.replace(gate, period=float(np.median(np.diff(t))))
    g = np.stack([gate_trajectory(params, episode.arrays["wrench"][:, a], episode.arrays["gripper"][:, a],
                                  masses[arm] * GRAVITY, t0=float(t[0]))
                  for a, arm in enumerate(ARMS)], axis=1)
    return dataclasses.replace(episode, arrays={**episode.arrays, "gate": g})


def _feedback(item: Mapping[str, np.ndarray]) -> np.ndarray:
    """(N, F) e_t of one Stage2Windows item, in FEEDBACK order."""
    columns = []
    for name, _ in FEEDBACK:
        arm, signal = name.split(".")
        a = ARMS.index(arm)
        columns.append(item["x_slave"][:, a] if signal == "tcp_pose" else item["gate"][:, a, None])
    return np.concatenate(columns, axis=-1)


def _target(item: Mapping[str, np.ndarray]) -> np.ndarray:
    """(N, 18) the reflex output layout of one item's labels (module docstring)."""
    out = np.empty((len(item["mask"]), REFLEX_OUTPUT_DIM))
    phi = phi_label(item["K_label"])  # (N, 2, 3)
    g = item["gate"]  # (N, 2)
    for a, arm in enumerate(ARMS):
        sl = REFLEX_SLICES[arm]
        out[:, sl["delta_x"]] = g[:, a, None] * item["delta_x"][:, a]
        out[:, sl["F_ref"]] = g[:, a, None] * item["F_intent"][:, a]
        out[:, sl["Phi_K"]] = phi[:, a]
    return out


def _force_scales(arrays: Mapping[str, np.ndarray], floor: float = 0.1) -> np.ndarray:
    """(W,) per window, its task's mean |F_ref label| component over train-split contact
    samples (g ≥ ½; the mean over all tasks where a task has none), at least `floor` N."""
    scale = np.empty(len(arrays["task"]), dtype=np.float32)
    train = (arrays["split"] == TRAIN)[:, None] & arrays["mask"]
    magnitudes, contacts = [], []
    for arm in ARMS:
        magnitudes.append(np.abs(arrays["target"][..., REFLEX_SLICES[arm]["F_ref"]]).mean(-1))
        contacts.append((arrays["gate"][..., ARMS.index(arm)] >= 0.5) & train)
    magnitude, contact = np.concatenate(magnitudes, 1), np.concatenate(contacts, 1)
    overall = magnitude[contact].mean() if contact.any() else 1.0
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
    gate: np.ndarray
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
    seeds: dict = dataclasses.field(default_factory=dict)  # task -> its episodes' scenario seeds

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def steps(self) -> int:
        return self.feedback.shape[1]

    @classmethod
    def build(cls, episodes: Mapping[str, Sequence[Episode]], gate, horizon: int = HORIZON,
              action_period: float = ACTION_PERIOD, execute_steps: int = 8,
              reflex_period: float = 0.01, latency: float = 0.0, seed: int = 0,
              val_fraction: float = 0.1, test_fraction: float = 0.1, margin: float = 0.2,
              task_names: Sequence[str] = TASK_NAMES,
              masses: Mapping[str, Mapping[str, float]] | None = None) -> "ReflexWindows":
        """Windows of `episodes` (task name -> episodes) for a reflex of `reflex_period` beside
        gates of ContactGateParams `gate`, a backbone of `horizon` run with `execute_steps` and
        inference `latency` [s]. `masses`: task -> arm -> held mass [kg] (``held_masses``)."""
        parts: dict[str, list] = {k: [] for k in ("obs", "task", "pose0", "feedback", "target", "gate",
                                                   "phase", "mask", "split", "episode", "start", "time")}
        strides, seeds = set(), {}
        for name in sorted(episodes, key=lambda n: task_index(n, task_names)):
            task_masses = (masses or {}).get(name) or held_masses(name)
            eps = [with_gates(e, gate, task_masses) for e in episodes[name]]
            if not eps:
                continue
            seeds[name] = episode_seeds(eps)
            ti = task_index(name, task_names)
            windows = Stage2Windows(eps, horizon=horizon, action_period=action_period,
                                    execute_steps=execute_steps, feedback=("x_slave", "gate"),
                                    latency=latency)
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
                parts["gate"].append(item["gate"][take])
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
                      feedback=f32("feedback"), target=f32("target"), gate=f32("gate"),
                      phase=np.stack(parts["phase"]).astype(np.int8), mask=np.stack(parts["mask"]),
                      split=np.asarray(parts["split"], np.int8), episode=np.asarray(parts["episode"]),
                      start=np.asarray(parts["start"], np.int64), time=np.stack(parts["time"]))
        arrays["force_scale"] = _force_scales(arrays)
        h = hashlib.sha256(repr((horizon, action_period, execute_steps, reflex_period, latency,
                                 seed, val_fraction, test_fraction, margin,
                                 dataclasses.asdict(gate))).encode())
        for k in sorted(arrays):
            h.update(array_digest(arrays[k]).encode())
        return cls(**arrays, stride=stride, chunk_samples=C // stride, task_names=tuple(task_names),
                   digest=h.hexdigest(), seeds=seeds)

    @classmethod
    def concatenate(cls, parts: Sequence["ReflexWindows"]) -> "ReflexWindows":
        """The windows of every part, in order (e.g. the demonstrations', then DAgger's:
        ``training/dagger.py``), each keeping its split; ``force_scale`` recomputed over them
        all; parts must share the rates, the window length and the task names."""
        if not parts:
            raise ValueError("nothing to concatenate")
        first = parts[0]
        for part in parts[1:]:
            mine = (part.stride, part.chunk_samples, part.steps, part.task_names)
            theirs = (first.stride, first.chunk_samples, first.steps, first.task_names)
            if mine != theirs:
                raise ValueError(f"windows of (stride, chunk_samples, steps, task_names) {mine} "
                                 f"cannot join windows of {theirs}")
        per_window = [f.name for f in dataclasses.fields(cls) if f.type == "np.ndarray"]
        arrays = {name: np.concatenate([getattr(p, name) for p in parts]) for name in per_window}
        arrays["force_scale"] = _force_scales(arrays)
        seeds: dict = {}
        for part in parts:
            for task, values in part.seeds.items():
                seeds[task] = sorted(set(seeds.get(task, [])) | set(values))
        digest = hashlib.sha256("".join(p.digest for p in parts).encode()).hexdigest()
        return cls(**arrays, stride=first.stride, chunk_samples=first.chunk_samples,
                   task_names=first.task_names, digest=digest, seeds=seeds)

    @classmethod
    def from_store(cls, path: str | Path, gate, tasks: Sequence[str] | None = None,
                   **kwargs) -> "ReflexWindows":
        """The whole episodes of `tasks` (default: every task in the store) at `path`."""
        names = EpisodeStore(path, mode="r").tasks() if tasks is None else list(tasks)
        return cls.build({n: load(path, n, fields=STAGE2_FIELDS).episodes for n in names}, gate,
                         **kwargs)

    def indices(self, split: int) -> np.ndarray:
        return np.flatnonzero(self.split == split)

    def normalizer_stats(self, min_position_std: float = MIN_POSITION_STD,
                         min_rotation_std: float = MIN_ROTATION_STD) -> dict[str, np.ndarray]:
        """ReflexGRU.set_normalizer keyword arguments from the TRAIN windows' valid samples:
        the poses' std floored at `min_position_std` [m] / `min_rotation_std` (the 6-D
        rotation entries; the feedback's and the chunk-start pose's alike), the gates unnormalised
        (0/1 already), Δx's and F_ref's statistics over the contact samples (g ≥ ½, where they
        are not zero), floored at MIN_DELTA_X_STD / MIN_FORCE_STD; Φ_K entries 0/1 (a sigmoid)."""
        train = self.indices(TRAIN)
        if not len(train):
            raise ValueError("no training windows")
        valid = self.mask[train]  # (W, N)

        def stats(x):
            x = x.astype(np.float64)
            return x.mean(0), x.std(0)

        fb_mean, fb_std = stats(self.feedback[train][valid])
        offset = 0
        for name, size in FEEDBACK:
            sl = slice(offset, offset + size)
            if name.endswith(".gate"):
                fb_mean[sl], fb_std[sl] = 0.0, 1.0
            else:
                fb_std[offset:offset + 3] = np.maximum(fb_std[offset:offset + 3], min_position_std)
                fb_std[offset + 3:offset + size] = np.maximum(fb_std[offset + 3:offset + size],
                                                              min_rotation_std)
            offset += size
        out_mean, out_std = np.zeros(REFLEX_OUTPUT_DIM), np.ones(REFLEX_OUTPUT_DIM)
        target, gate = self.target[train], self.gate[train]
        for a, arm in enumerate(ARMS):
            contact = valid & (gate[..., a] >= 0.5)
            for field, floor in (("delta_x", MIN_DELTA_X_STD), ("F_ref", MIN_FORCE_STD)):
                sl = REFLEX_SLICES[arm][field]
                if contact.any():
                    mean, std = stats(target[contact][:, sl])
                    out_mean[sl], out_std[sl] = mean, np.maximum(std, floor)
                else:
                    out_std[sl] = floor
        pose_mean, pose_std = stats(self.pose0[train])
        pose_std[[0, 1, 2, 9, 10, 11]] = np.maximum(pose_std[[0, 1, 2, 9, 10, 11]], min_position_std)
        rotation = [i for i in range(18) if i % 9 >= 3]
        pose_std[rotation] = np.maximum(pose_std[rotation], min_rotation_std)
        f32 = lambda x: np.asarray(x, np.float32)
        return dict(feedback_mean=f32(fb_mean), feedback_std=f32(fb_std), out_mean=f32(out_mean),
                    out_std=f32(out_std), pose_mean=f32(pose_mean), pose_std=f32(pose_std))

    def describe(self) -> dict[str, Any]:
        per_task: dict[str, dict[str, int]] = {}
        for name, split in zip(self.episode, self.split):
            task = str(name).split("/")[0]
            counts = per_task.setdefault(task, {s: 0 for s in SPLIT_NAMES})
            counts[SPLIT_NAMES[split]] += 1
        return {"windows": per_task, "steps": self.steps, "stride": self.stride,
                "digest": self.digest, "seeds": self.seeds}
