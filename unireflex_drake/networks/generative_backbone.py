"""What the three task-conditioned generative backbones share: config, normaliser, checks, hook.

A subclass defines ``kind``, ``config_class``, ``latent_layout``, the ``final_projection`` module
(W_out of Eq. 2), ``_sample`` (the K-step denoising / integration loop, in normalised units) and
``_loss`` (its training objective). ``sample_chunk`` wraps ``_sample`` in a ``LatentHook`` on
``final_projection``, so z is always that module's input at the last step (one mechanism for all).
"""

from __future__ import annotations

import abc
import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping

import torch
from torch import Tensor, nn

from unireflex_drake.networks.chunk_backbone import ACTION_DIM, NormalizerMixin
from unireflex_drake.networks.conditioning import OBS_DIM, TASK_NAMES, resolve_task
from unireflex_drake.networks.latent_hook import LatentHook


@dataclass(frozen=True)
class BackboneConfig(abc.ABC):
    """Fields every backbone has; subclasses add their widths and sampler settings."""

    obs_dim: int = OBS_DIM  # padded observation width (conditioning.py)
    action_dim: int = ACTION_DIM
    horizon: int = 16  # T_slow
    task_names: tuple[str, ...] = TASK_NAMES  # task index i is task_names[i]
    num_inference_steps: int = 1  # K: calls of the final projection per chunk
    # integer fields exempt from the ">= 1" check of validate (e.g. a seed)
    ANY_INT_FIELDS: ClassVar[tuple[str, ...]] = ()

    @property
    @abc.abstractmethod
    def latent_dim(self) -> int:  # H
        """The latent width H (each kind derives it from its widths)."""

    def validate(self) -> None:
        """Raise ValueError naming the field and value of any bad setting (integers >= 1)."""
        for f in dataclasses.fields(self):
            if f.name in self.ANY_INT_FIELDS:
                continue
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if all(isinstance(v, int) and not isinstance(v, bool) for v in values) and any(v < 1 for v in values):
                raise ValueError(f"{type(self).__name__}.{f.name} must be >= 1, got {value}")
        if not self.task_names or len(set(self.task_names)) != len(self.task_names):
            raise ValueError(f"task_names must be non-empty and unique, got {self.task_names}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "BackboneConfig":
        """The config of `values` (lists become tuples); unknown keys raise ValueError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; known: {sorted(names)}")
        config = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
        config.validate()
        return config


def masked_mse(pred: Tensor, target: Tensor, mask: Tensor | None) -> Tensor:
    """Mean squared error over the entries of (B, T, D) where mask (B, T) is True."""
    err = (pred - target).square()  # (B, T, D)
    if mask is None:
        return err.mean()
    m = mask.to(err.dtype).unsqueeze(-1)  # (B, T, 1)
    return (err * m).sum() / (m.sum() * err.shape[-1]).clamp_min(1.0)


class GenerativeBackbone(NormalizerMixin, nn.Module, metaclass=abc.ABCMeta):
    """Base of the task-conditioned backbones; satisfies ``chunk_backbone.ChunkBackbone``.

    Buffers: obs_mean/obs_std (obs_dim,), action_mean/action_std (action_dim,) (identity by
    default; ``set_normalizer``). ``default_task`` is used when ``sample_chunk`` gets task=None.
    """

    kind: ClassVar[str]
    config_class: ClassVar[type[BackboneConfig]]
    latent_layout: ClassVar[str] = "BTH"  # layout of final_projection's input
    execute_steps: ClassVar[int] = 8  # recommended ChunkPolicy execute_steps (chunk refresh)

    def __init__(self, config: BackboneConfig, default_task: int | None = None):
        super().__init__()
        if not isinstance(config, self.config_class):
            raise TypeError(f"{type(self).__name__} needs a {self.config_class.__name__}, got "
                            f"{type(config).__name__}")
        config.validate()
        self.config = config
        self.obs_dim, self.action_dim = config.obs_dim, config.action_dim
        self.horizon, self.latent_dim = config.horizon, config.latent_dim
        self.task_names = tuple(config.task_names)
        self.num_tasks = len(self.task_names)
        self.num_steps = config.num_inference_steps  # K
        if default_task is not None:
            resolve_task(default_task, None, self.num_tasks, 1, self.task_names)
        self.default_task = default_task
        self.register_normalizer()

    # ---- to be defined by each kind -----------------------------------------------------------
    @property
    @abc.abstractmethod
    def final_projection(self) -> nn.Module:
        """W_out of Eq. (2); z is its input at the last step."""

    @abc.abstractmethod
    def _sample(self, obs: Tensor, task: Tensor, generator: torch.Generator | None):
        """Normalised obs (B, obs_dim), task (B,) -> normalised actions (B, T, A), or a tuple
        (those actions, a dict of extra predictions)."""

    @abc.abstractmethod
    def _loss(self, obs: Tensor, task: Tensor, action: Tensor, mask: Tensor,
              generator: torch.Generator | None, batch: Mapping[str, Tensor]) -> Tensor:
        """Normalised obs (B, obs_dim), task (B,), action (B, T, A), mask (B, T) -> scalar loss."""

    def future_obs_offsets(self) -> tuple[int, ...]:
        """Action steps ahead at which ``loss`` needs batch["future_obs"] (none by default)."""
        return ()

    # ---- shared -------------------------------------------------------------------------------
    def config_dict(self) -> dict[str, Any]:
        """{"kind": ..., **config} (JSON-able): what a checkpoint stores to rebuild the model."""
        return {"kind": self.kind, **self.config.to_dict()}

    def normalize_obs(self, obs: Tensor) -> Tensor:
        """Check obs (B, obs_dim) (shape, finite) and normalise it."""
        if not isinstance(obs, Tensor):
            raise TypeError(f"obs must be a torch.Tensor, got {type(obs).__name__}")
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            hint = (" (pad a task's observation with networks.conditioning.pad_observation)"
                    if obs.ndim >= 1 and obs.shape[-1] != self.obs_dim else "")
            raise ValueError(f"obs has shape {tuple(obs.shape)}, expected (B, {self.obs_dim}){hint}")
        bad = ~torch.isfinite(obs)
        if bad.any():
            where = bad.nonzero()[:8].tolist()
            raise ValueError(f"obs has {int(bad.sum())} non-finite entries, e.g. at (row, column) {where}")
        return (obs - self.obs_mean) / self.obs_std  # (B, obs_dim)

    def resolve_task(self, task, batch: int) -> Tensor:
        """(B,) int64 task indices (see conditioning.resolve_task)."""
        return resolve_task(task, self.default_task, self.num_tasks, batch, self.task_names).to(
            self.obs_mean.device)

    def noise(self, shape: tuple[int, ...], like: Tensor, generator: torch.Generator | None) -> Tensor:
        """Standard normal noise of `shape`, dtype/device of `like`, drawn from `generator`."""
        return torch.randn(shape, generator=generator, dtype=like.dtype, device=like.device)

    @torch.no_grad()
    def sample(self, obs: Tensor, generator: torch.Generator | None = None,
               task=None) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """obs (B, obs_dim) padded, task (B,) / int / name / None -> (actions (B, T, A)
        unnormalised, z (B, T, H): final_projection's input at the last of the K steps, extras
        (what else the kind predicts, e.g. the world model's future observation latents))."""
        x = self.normalize_obs(obs)  # (B, obs_dim)
        task_t = self.resolve_task(task, x.shape[0])  # (B,)
        with LatentHook(self.final_projection, self.latent_layout, horizon=self.horizon,
                        latent_dim=self.latent_dim) as hook:
            out = self._sample(x, task_t, generator)  # (B, T, A) normalised [, extras]
        if hook.calls != self.num_steps:
            raise RuntimeError(f"{type(self).__name__}: the final projection ran {hook.calls} times "
                               f"for K = {self.num_steps} steps")
        action, extras = out if isinstance(out, tuple) else (out, {})
        return action * self.action_std + self.action_mean, hook.latent(), extras

    def sample_chunk(self, obs: Tensor, generator: torch.Generator | None = None,
                     task=None) -> tuple[Tensor, Tensor]:
        """``sample`` without the extras: (actions (B, T, A), z (B, T, H)) as ChunkPolicy wants."""
        actions, z, _ = self.sample(obs, generator, task)
        return actions, z

    forward = sample_chunk

    def loss(self, batch: Mapping[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        """Training loss of a batch: obs (B, obs_dim) padded, action (B, T, A) unnormalised,
        task (B,) int64 (default_task if absent), action_mask (B, T) bool (optional), and
        future_obs (B, F, obs_dim) + future_obs_mask (B, F) where future_obs_offsets() asks."""
        x = self.normalize_obs(batch["obs"])
        B = x.shape[0]
        action = batch["action"]
        if tuple(action.shape) != (B, self.horizon, self.action_dim):
            raise ValueError(f"action has shape {tuple(action.shape)}, expected "
                             f"({B}, {self.horizon}, {self.action_dim})")
        if not torch.isfinite(action).all():
            raise ValueError("action has non-finite entries")
        mask = batch.get("action_mask")
        if mask is not None and tuple(mask.shape) != (B, self.horizon):
            raise ValueError(f"action_mask has shape {tuple(mask.shape)}, expected ({B}, {self.horizon})")
        task = self.resolve_task(batch.get("task"), B)
        a = (action - self.action_mean) / self.action_std  # (B, T, A)
        return self._loss(x, task, a, mask, generator, batch)
