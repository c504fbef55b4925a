"""The interface every frozen slow backbone offers, and a small deterministic MLP that meets it.

A backbone maps one observation to an action chunk of ``horizon`` (T_slow) steps and returns, beside
it, the latent ``z`` (paper Eq. 2-3): the input of the final projection W_out at the last sampling
step, shaped (B, T_slow, H). Actions are unnormalised; each step is laid out as below.

The latent rule: every backbone names its W_out as ``final_projection`` and the layout of that
module's input as ``latent_layout`` ("BTH", or "BHT" for a channel-first conv head); ``z`` is that
input at the last denoising / integration step, read with ``latent_hook.LatentHook``.
Task-conditioned backbones (``conditioning.py``) take ``task``; this MLP ignores it.
"""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

import torch
from torch import Tensor, nn

from unireflex_drake.networks.latent_hook import LatentHook

# Action layout of one chunk step: [left pose(9), left gripper(1), right pose(9), right gripper(1)].
# A pose is [p(3), r6d(6)] (see unireflex_drake/pose.py).
ACTION_DIM = 20
LEFT_POSE = slice(0, 9)
LEFT_GRIPPER = slice(9, 10)
RIGHT_POSE = slice(10, 19)
RIGHT_GRIPPER = slice(19, 20)


@runtime_checkable
class ChunkBackbone(Protocol):
    """What ChunkPolicy needs of a frozen generative backbone."""

    obs_dim: int
    action_dim: int
    horizon: int  # T_slow
    latent_dim: int  # H

    def sample_chunk(self, obs: Tensor, generator: torch.Generator | None = None,
                     task=None) -> tuple[Tensor, Tensor]:
        """obs (B, obs_dim), task (B,) int64 index, an int, a name or None (the backbone's
        default) -> (actions (B, T_slow, action_dim) unnormalised, z (B, T_slow, H))."""
        ...


def check_stats(name: str, value: Tensor, dim: int, positive: bool) -> Tensor:
    value = torch.as_tensor(value, dtype=torch.float32)
    if value.shape != (dim,):
        raise ValueError(f"{name} has shape {tuple(value.shape)}, expected ({dim},)")
    if not torch.isfinite(value).all():
        raise ValueError(f"{name} has non-finite entries: {value.tolist()}")
    if positive and not (value > 0).all():
        raise ValueError(f"{name} must be > 0 everywhere, got {value.tolist()}")
    return value


class NormalizerMixin:
    """Observation and action statistics as buffers of an nn.Module with ``obs_dim`` and
    ``action_dim``: obs_mean/obs_std (obs_dim,), action_mean/action_std (action_dim,), the
    identity until ``set_normalizer``."""

    def register_normalizer(self) -> None:
        for name, dim, value in (("obs_mean", self.obs_dim, 0.0), ("obs_std", self.obs_dim, 1.0),
                                 ("action_mean", self.action_dim, 0.0),
                                 ("action_std", self.action_dim, 1.0)):
            self.register_buffer(name, torch.full((dim,), value))

    def set_normalizer(self, obs_mean, obs_std, action_mean, action_std) -> None:
        """Set the (obs_dim,) and (action_dim,) statistics; std must be finite and > 0."""
        stats = [("obs_mean", obs_mean, self.obs_dim, False), ("obs_std", obs_std, self.obs_dim, True),
                 ("action_mean", action_mean, self.action_dim, False),
                 ("action_std", action_std, self.action_dim, True)]
        checked = [check_stats(*s) for s in stats]  # validate all before changing any
        for (name, *_), value in zip(stats, checked):
            getattr(self, name).copy_(value)


class MlpChunkBackbone(NormalizerMixin, nn.Module):
    """Deterministic stand-in backbone: obs -> MLP Phi_dec -> z (B, T_slow, H) -> w_out per step.

    The generator and the task are accepted and ignored (there is no sampling, no task
    conditioning). Default widths give about 2.4 M parameters for obs_dim=40, T_slow=16, H=256,
    action_dim=20.
    """

    latent_layout = "BTH"  # w_out's input is (B, T, H)
    num_steps = 1  # one "sampling" pass: the hook fires once

    def __init__(self, obs_dim: int, action_dim: int = ACTION_DIM, horizon: int = 16,
                 latent_dim: int = 256, widths: Sequence[int] = (512, 512)):
        super().__init__()
        for name, v in [("obs_dim", obs_dim), ("action_dim", action_dim), ("horizon", horizon),
                        ("latent_dim", latent_dim), *[(f"widths[{i}]", w) for i, w in enumerate(widths)]]:
            if int(v) < 1:
                raise ValueError(f"{name} must be >= 1, got {v}")
        self.obs_dim, self.action_dim = int(obs_dim), int(action_dim)
        self.horizon, self.latent_dim = int(horizon), int(latent_dim)
        layers: list[nn.Module] = []
        width_in = self.obs_dim
        for w in widths:
            layers += [nn.Linear(width_in, int(w)), nn.SiLU()]
            width_in = int(w)
        layers += [nn.Linear(width_in, self.horizon * self.latent_dim), nn.SiLU()]
        self.phi_dec = nn.Sequential(*layers)
        self.w_out = nn.Linear(self.latent_dim, self.action_dim)
        self.register_normalizer()

    @property
    def final_projection(self) -> nn.Module:
        """W_out of Eq. (2): z is its input."""
        return self.w_out

    def sample_chunk(self, obs: Tensor, generator: torch.Generator | None = None,
                     task=None) -> tuple[Tensor, Tensor]:
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs has shape {tuple(obs.shape)}, expected (B, {self.obs_dim})")
        x = (obs - self.obs_mean) / self.obs_std  # (B, obs_dim)
        with LatentHook(self.w_out, self.latent_layout, horizon=self.horizon,
                        latent_dim=self.latent_dim) as hook:
            h = self.phi_dec(x).view(-1, self.horizon, self.latent_dim)  # (B, T, H)
            a = self.w_out(h)  # (B, T, A), normalised
        return a * self.action_std + self.action_mean, hook.latent()

    forward = sample_chunk
