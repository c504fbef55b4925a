"""Stage II: train the reflex, plug-and-play, on top of one frozen backbone (paper §4.2).

The recipe (``train_stage2``):

1. backbone: loaded from its checkpoint, eval mode, every parameter ``requires_grad=False``; it
   only ever runs to give z, and is checked bit-identical at the end;
2. data: every task's reflex windows (stage2_data.ReflexWindows) for the scenario's rates,
   split by episode into train / validation / test;
3. latents: the backbone's hooked z for every window, sampled once and cached on disk
   (latent_cache.py) — epochs never run the backbone;
4. model: a ReflexGRU sized from the backbone and the rates, its normaliser from the train split
   (or, with ``init``, a reflex checkpoint continued: a DAgger round's learner);
5. optimise: AdamW over the reflex's parameters only; each window is one teacher-forced
   sequence from its chunk start with the hidden state carried step to step
   (``ReflexGRU.forward_sequence``: h₀ from z and the pose, then one GRU step per fast sample —
   never re-run over a sliding window); loss = w_pose·MSE(Δx) + w_force·L1(F_ref) (both
   normalised; over every sample: their labels are zero where the gate is off) +
   w_stiffness·BCE(Φ_K) weighted by the gate g (the stiffness matters only where it is on);
6. select: the epoch with the lowest validation loss; save it (networks/reflex_checkpoint.py)
   with its deployment contract (``diagram.reflex_contract``: the rates, latency, chunk
   refresh, feedback and gate it was trained for — from the scenario's ``controllers``, the
   settings ``MakeUniReflexDiagram`` then checks), the config, the data split and the test
   metrics (reflex_eval.py).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from unireflex_drake.io import file_sha256
from unireflex_drake.networks.checkpoint import load_checkpoint
from unireflex_drake.networks.reflex_checkpoint import backbone_digest, save_reflex
from unireflex_drake.networks.reflex_gru import REFLEX_OUTPUT_DIM, REFLEX_SLICES, ReflexGRU
from unireflex_drake.training.latent_cache import cached_latents
from unireflex_drake.training.stage2_data import (MIN_POSITION_STD, MIN_ROTATION_STD, TEST, TRAIN,
                                                  VAL, ReflexWindows)



def _columns(field_name: str) -> torch.Tensor:
    return torch.tensor([i for arm in REFLEX_SLICES.values()
                         for i in range(REFLEX_OUTPUT_DIM)[arm[field_name]]])


POSE_COLUMNS, FORCE_COLUMNS, PHI_COLUMNS = _columns("delta_x"), _columns("F_ref"), _columns("Phi_K")


@dataclass
class Stage2Config:
    """Stage II settings. The rates, latency, chunk refresh, reflex width and gate are the
    scenario's ``controllers`` (``override``, a scenario YAML override, e.g. ``{controllers:
    {reflex: {period: 0.02}}}``): what the reflex will run with."""

    backbone: str = ""  # the frozen backbone's checkpoint (.safetensors)
    data: str = ""  # the dataset store
    # DAgger stores (training/dagger.py: closed-loop rollouts labelled by the contact expert), one
    # per round — DAgger aggregates every round's — trained on beside `data` (every rollout in
    # the train split); empty for none.
    dagger: list = field(default_factory=list)
    # How many times each DAgger window is trained on per epoch: the loop's states are few
    # beside the demonstrations' (20 rollouts of a task against up to 200 demonstrations).
    dagger_repeat: int = 2
    # A reflex checkpoint to continue from (a DAgger round: the learner trained on, its
    # normaliser and contract kept; it must fit `backbone` and the scenario), or "" for a fresh
    # reflex.
    init: str = ""
    out: str = ""  # the reflex checkpoint to write (.safetensors)
    cache_dir: str = ""  # where the latents are cached (default: beside `out`)
    override: str = ""  # scenario override for the controllers the reflex will run with
    epochs: int = 30
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    seed: int = 0
    loss_weights: dict = field(default_factory=lambda: {"pose": 1.0, "force": 2.0, "stiffness": 0.5})
    window_margin: float = 0.2  # fast steps past a chunk's execution to train on [s] (stage2_data)
    val_fraction: float = 0.1
    test_fraction: float = 0.1
    latent_batch_size: int = 256
    half: bool = False  # store the parameters in float16
    tasks: list = field(default_factory=list)  # default: every task of the store
    # Floors of the pose inputs' normaliser std, (position [m], 6-D rotation entries). The
    # default suits the five tasks' spread (the shipped reflexes). One task's poses barely
    # vary (Wipe (Curve): 0.017 m, rotations at the 0.05 floor), so the loop's small drift off
    # the demonstrated poses reads as several std and the reflex's output leaves its range
    # (the rate sweep's reflexes: a safe stop per episode, 0/20 recovered); the rate sweep
    # floors at the five tasks' scale (stage2_data.MIN_POSE_STD_ONE_TASK).
    min_pose_std: tuple = (MIN_POSITION_STD, MIN_ROTATION_STD)

    def validate(self) -> None:
        for name in ("epochs", "batch_size", "latent_batch_size", "dagger_repeat"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"Stage2Config.{name} must be >= 1, got {getattr(self, name)}")
        if not (self.lr > 0 and self.grad_clip > 0 and self.window_margin >= 0):
            raise ValueError(f"need lr, grad_clip > 0 and window_margin >= 0; got {self.lr}, "
                             f"{self.grad_clip}, {self.window_margin}")
        floors = np.asarray(self.min_pose_std, dtype=float)
        if floors.shape != (2,) or not (np.isfinite(floors).all() and (floors > 0).all()):
            raise ValueError(f"Stage2Config.min_pose_std must be (position [m], rotation) floors "
                             f"> 0, got {self.min_pose_std!r}")
        unknown = sorted(set(self.loss_weights) - {"pose", "force", "stiffness"})
        if unknown or any(float(w) < 0 for w in self.loss_weights.values()):
            raise ValueError(f"loss_weights takes pose, force, stiffness >= 0; got {self.loss_weights}")
        for name in ("backbone", "out"):
            if not getattr(self, name):
                raise ValueError(f"Stage2Config.{name} is empty")
        controllers = self.controllers()
        if controllers.reflex.period > controllers.policy.action_period:
            raise ValueError(f"controllers.reflex.period = {controllers.reflex.period} s must not "
                             f"exceed controllers.policy.action_period = "
                             f"{controllers.policy.action_period} s")

    def scenario(self):
        """The scenario whose ``controllers`` the reflex is trained for."""
        from unireflex_drake.scenario import load_scenario

        return load_scenario("wipe_incline_demo", override=self.override or None)

    def controllers(self):
        return self.scenario().controllers

    @property
    def fast_steps_per_action(self) -> float:
        """Reflex steps per action (2.5 for a 25 Hz reflex under 10 Hz actions)."""
        c = self.controllers()
        ratio = c.policy.action_period / c.reflex.period
        return float(round(ratio)) if abs(ratio - round(ratio)) < 1e-9 else ratio


@dataclass
class Stage2Result:
    out: Path
    best_epoch: int
    train_losses: list[float]  # per epoch
    val_losses: list[float]
    metrics: dict[str, Any]  # reflex_eval.reflex_metrics on the test split
    num_parameters: int
    backbone_parameters: int
    wall_s: float


def freeze(backbone: torch.nn.Module) -> torch.nn.Module:
    """Eval mode and ``requires_grad=False`` on every parameter (the backbone never trains)."""
    backbone.eval()
    for p in backbone.parameters():
        p.requires_grad_(False)
    return backbone


def windows_for(config: Stage2Config, backbone: torch.nn.Module) -> ReflexWindows:
    """The reflex windows of ``config.data`` for `backbone` at the scenario's rates and gate."""
    c = config.controllers()
    common = dict(horizon=backbone.horizon, action_period=c.policy.action_period,
                  execute_steps=c.policy.resolved_execute_steps(backbone),
                  reflex_period=c.reflex.period, latency=c.policy.latency, seed=config.seed,
                  margin=config.window_margin, task_names=backbone.task_names)
    demos = ReflexWindows.from_store(config.data, c.gate, tasks=config.tasks or None,
                                     val_fraction=config.val_fraction,
                                     test_fraction=config.test_fraction, **common)
    if isinstance(config.dagger, str):
        raise TypeError(f"Stage2Config.dagger is a list of stores, got the string {config.dagger!r}")
    from unireflex_drake.dataset import EpisodeStore

    rounds = []
    for store in config.dagger:
        tasks = [t for t in EpisodeStore(store, mode="r").tasks()
                 if not config.tasks or t in config.tasks]
        rounds.append(ReflexWindows.from_store(store, c.gate, tasks=tasks, val_fraction=0.0,
                                               test_fraction=0.0, **common))
    return ReflexWindows.concatenate([demos] + rounds * config.dagger_repeat) if rounds else demos


def make_reflex(backbone: torch.nn.Module, windows: ReflexWindows, config: Stage2Config) -> ReflexGRU:
    """A ReflexGRU sized for `backbone` and the rates, normaliser from the train split, its
    contract the scenario's."""
    from unireflex_drake.diagram import reflex_contract

    if config.init:
        from unireflex_drake.networks.reflex_checkpoint import load_reflex

        reflex = load_reflex(config.init, backbone, fast_steps_per_action=config.fast_steps_per_action)
        contract = reflex_contract(config.scenario(), backbone)
        if reflex.contract != contract:
            raise ValueError(f"{config.init} was trained for the contract {reflex.contract}, not "
                             f"the scenario's {contract}")
        if reflex.max_fast_steps < windows.steps:
            raise ValueError(f"{config.init} runs {reflex.max_fast_steps} fast steps per chunk, "
                             f"the windows {windows.steps}")
        return reflex.train()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        reflex = ReflexGRU(latent_dim=backbone.latent_dim, horizon=backbone.horizon,
                           feedback_dim=windows.feedback.shape[-1], pose_dim=windows.pose0.shape[-1],
                           hidden_dim=config.controllers().reflex.hidden_dim,
                           fast_steps_per_action=config.fast_steps_per_action,
                           max_fast_steps=max(windows.steps, math.ceil(backbone.horizon * config.fast_steps_per_action)))
    reflex.set_normalizer(**windows.normalizer_stats(*config.min_pose_std))
    reflex.contract = reflex_contract(config.scenario(), backbone)
    return reflex


def batch_tensors(windows: ReflexWindows, z: np.ndarray, ids: np.ndarray) -> dict[str, torch.Tensor]:
    """Windows `ids` (B,) -> z (B, T, H), pose0 (B, 18), feedback (B, N, F), target (B, N, 18),
    mask (B, N) bool, gate (B, N, 2) (g per arm), force_scale (B,) [N]."""
    return {"z": torch.from_numpy(z[ids]), "pose0": torch.from_numpy(windows.pose0[ids]),
            "force_scale": torch.from_numpy(windows.force_scale[ids]),
            "feedback": torch.from_numpy(windows.feedback[ids]),
            "target": torch.from_numpy(windows.target[ids]),
            "mask": torch.from_numpy(windows.mask[ids]),
            "gate": torch.from_numpy(windows.gate[ids])}


def teacher_forced(reflex: ReflexGRU, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """(B, N, 18) the reflex's outputs over each window from its chunk start, fed the recorded
    feedback (what GruReflex computes in the diagram on the same inputs)."""
    return reflex.forward_sequence(batch["z"], batch["pose0"], batch["feedback"])


def reflex_loss(reflex: ReflexGRU, out: torch.Tensor, batch: dict[str, torch.Tensor],
                weights: dict[str, float]) -> tuple[torch.Tensor, dict[str, float]]:
    """(total, parts) for outputs `out` (B, N, 18) against ``batch["target"]``: Δx in units of
    its normaliser's std and F_ref relative to ``batch["force_scale"]`` (B,) (the window's
    task's force level) over every valid sample, Φ_K's BCE weighted by each arm's gate."""
    target, mask = batch["target"], batch["mask"]
    std = reflex.out_std
    pose = ((out[..., POSE_COLUMNS] - target[..., POSE_COLUMNS]) / std[POSE_COLUMNS]).pow(2)
    force = ((out[..., FORCE_COLUMNS] - target[..., FORCE_COLUMNS])
             / batch["force_scale"][:, None, None]).abs()
    phi = F.binary_cross_entropy(out[..., PHI_COLUMNS].clamp(1e-6, 1 - 1e-6), target[..., PHI_COLUMNS],
                                 reduction="none")
    m = mask.to(out.dtype)[..., None]
    g = batch["gate"].repeat_interleave(3, dim=-1) * m  # (B, N, 6): each arm's g on its 3 axes
    parts = {"pose": (pose * m).sum() / (m.sum() * pose.shape[-1]).clamp(min=1),
             "force": (force * m).sum() / (m.sum() * force.shape[-1]).clamp(min=1),
             "stiffness": (phi * g).sum() / g.sum().clamp(min=1)}
    total = sum(float(weights.get(k, 0.0)) * v for k, v in parts.items())
    return total, {k: float(v.detach()) for k, v in parts.items()}


def _epoch_loss(reflex, windows, z, ids, weights, batch_size) -> float:
    reflex.eval()
    total, count = 0.0, 0
    with torch.no_grad():
        for s in range(0, len(ids), batch_size):
            chunk = ids[s:s + batch_size]
            batch = batch_tensors(windows, z, chunk)
            loss, _ = reflex_loss(reflex, teacher_forced(reflex, batch), batch, weights)
            total, count = total + float(loss) * len(chunk), count + len(chunk)
    return total / max(count, 1)


def train_stage2(config: Stage2Config, windows: ReflexWindows | None = None, progress: bool = True,
                 overwrite: bool = False, backbone: torch.nn.Module | None = None) -> Stage2Result:
    """Train the reflex of `config` (module docstring); `windows` defaults to the store's and
    `backbone` (already loaded, e.g. to inspect it afterwards) to ``config.backbone``'s."""
    from unireflex_drake.training.reflex_eval import reflex_metrics  # it imports this module

    config.validate()
    t0 = time.perf_counter()
    out = Path(config.out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite to replace it")

    # 1. the frozen backbone
    backbone = freeze(backbone if backbone is not None else load_checkpoint(config.backbone))
    before = backbone_digest(backbone)

    # 2. data, 3. latents
    if windows is None:
        windows = windows_for(config, backbone)
    z, cache = cached_latents(backbone, windows.obs, windows.task, config.cache_dir or out.parent,
                              config.seed, config.latent_batch_size, progress)

    # 4. model
    reflex = make_reflex(backbone, windows, config)
    # the learner continued is named by content: regenerate_reflex replaces the file at its path
    init_sha256 = file_sha256(config.init) if config.init else ""
    trainable = [p for p in reflex.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=config.lr, weight_decay=config.weight_decay)
    train_ids, val_ids = windows.indices(TRAIN), windows.indices(VAL)
    if not len(val_ids):
        val_ids = train_ids  # too few episodes to hold some out: select on the training loss
    steps_per_epoch = int(np.ceil(len(train_ids) / config.batch_size))
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimizer, config.lr, total_steps=config.epochs * steps_per_epoch,
                                                   pct_start=0.1)

    # 5. optimise, 6. select
    weights = {k: float(v) for k, v in config.loss_weights.items()}
    best, best_epoch, train_losses, val_losses = None, -1, [], []
    bar = tqdm(range(config.epochs), disable=not progress, desc=f"stage II {backbone.kind}",
               unit="epoch", dynamic_ncols=True)
    for epoch in bar:
        reflex.train()
        order = np.random.default_rng([config.seed, epoch]).permutation(train_ids)
        running = []
        for s in range(0, len(order), config.batch_size):
            batch = batch_tensors(windows, z, order[s:s + config.batch_size])
            loss, _ = reflex_loss(reflex, teacher_forced(reflex, batch), batch, weights)
            if not torch.isfinite(loss):
                raise RuntimeError(f"stage II: loss is {loss.item()} in epoch {epoch}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(trainable, config.grad_clip)
            optimizer.step()
            schedule.step()
            running.append(float(loss.detach()))
        train_losses.append(float(np.mean(running)))
        val_losses.append(_epoch_loss(reflex, windows, z, val_ids, weights, config.batch_size))
        if best is None or val_losses[-1] < val_losses[best_epoch]:
            best, best_epoch = copy.deepcopy(reflex.state_dict()), epoch
        bar.set_postfix(train=f"{train_losses[-1]:.4f}", val=f"{val_losses[-1]:.4f}", best=best_epoch)
    bar.close()
    reflex.load_state_dict(best)
    reflex.eval()

    if backbone_digest(backbone) != before or any(p.grad is not None for p in backbone.parameters()):
        raise RuntimeError("stage II changed the frozen backbone")  # cannot happen: it is never optimised
    test_ids = windows.indices(TEST)
    metrics = reflex_metrics(reflex, windows, z, test_ids if len(test_ids) else val_ids)
    info = {"stage2": {k: v for k, v in dataclasses.asdict(config).items()}, "init_sha256": init_sha256,
            "data": windows.describe(), "latent_cache": str(cache), "best_epoch": best_epoch,
            "train_losses": train_losses, "val_losses": val_losses, "test_metrics": metrics}
    save_reflex(reflex, backbone, out, half=config.half, overwrite=True, info=info)
    return Stage2Result(out, best_epoch, train_losses, val_losses, metrics,
                        sum(p.numel() for p in reflex.parameters()),
                        sum(p.numel() for p in backbone.parameters()), time.perf_counter() - t0)
