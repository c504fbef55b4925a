"""DP-style backbone: a 1-D conv U-Net over the chunk's time axis, FiLM-conditioned, ε-prediction.

    cond = [obs_encoder(o) ⊕ Emb(task) ⊕ step_encoder(k)]            (B, D)
    ε_θ(x_k, o, task, k) = W_out Φ_dec(x_k, cond)                    Eq. (2)

Φ_dec is the U-Net up to and including ``final_conv[0]`` (a Conv1dBlock), channel-first
(B, H, T) with H = down_dims[0]; W_out = ``final_conv[1]``, a 1×1 Conv1d(H, A) — the layout of
diffusion_policy's ``ConditionalUnet1D``. Trained with the DDPM loss, sampled with K DDIM steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import torch
from torch import Tensor, nn

from unireflex_drake.networks.ddim import DDIMSchedule
from unireflex_drake.networks.embeddings import sinusoidal_embedding
from unireflex_drake.networks.generative_backbone import BackboneConfig, GenerativeBackbone, masked_mse


@dataclass(frozen=True)
class DiffusionUnetConfig(BackboneConfig):
    down_dims: tuple[int, ...] = (64, 128)  # channels per U-Net level; H = down_dims[0]
    kernel_size: int = 5
    n_groups: int = 8  # GroupNorm groups (divides every down_dims entry)
    obs_embed_dim: int = 128
    task_embed_dim: int = 32
    step_embed_dim: int = 64
    num_train_timesteps: int = 100
    num_inference_steps: int = 20  # K (DDIM)
    clip_sample: float = 5.0  # |x̂₀| bound in normalised units

    @property
    def latent_dim(self) -> int:
        return self.down_dims[0]

    def validate(self) -> None:
        super().validate()
        bad = [d for d in self.down_dims if d % self.n_groups]
        if bad:
            raise ValueError(f"n_groups {self.n_groups} must divide every down_dims entry; {bad} do not")
        if self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd (same-length conv), got {self.kernel_size}")
        if self.horizon % 2 ** (len(self.down_dims) - 1):
            raise ValueError(f"horizon {self.horizon} must be divisible by 2^(levels-1) = "
                             f"{2 ** (len(self.down_dims) - 1)} (down_dims {self.down_dims})")
        if self.num_inference_steps > self.num_train_timesteps:
            raise ValueError(f"num_inference_steps {self.num_inference_steps} > num_train_timesteps "
                             f"{self.num_train_timesteps}")
        if not self.clip_sample > 0:
            raise ValueError(f"clip_sample must be > 0, got {self.clip_sample}")


class Conv1dBlock(nn.Sequential):
    """Conv1d (same length) -> GroupNorm -> Mish, on (B, C, T)."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int):
        super().__init__(nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
                         nn.GroupNorm(n_groups, c_out), nn.Mish())


class FiLMResBlock1d(nn.Module):
    """Two Conv1dBlocks with FiLM (scale, bias from the condition) between them, plus a residual."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(c_in, c_out, kernel_size, n_groups),
                                     Conv1dBlock(c_out, c_out, kernel_size, n_groups)])
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual_conv = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor, film: Tensor) -> Tensor:
        """x (B, C_in, T), film = cond_encoder(cond) (B, 2·C_out) -> (B, C_out, T)."""
        out = self.blocks[0](x)
        scale, bias = film.unsqueeze(-1).chunk(2, dim=1)  # (B, C_out, 1) each
        out = self.blocks[1](scale * out + bias)
        return out + self.residual_conv(x)


class ConditionalUnet1d(nn.Module):
    """ε-predictor: x_k (B, T, A), k (B,), cond (B, D) -> ε (B, T, A); skips at every level.

    ``films(k, cond)`` computes every block's FiLM input once, so a sampler can do it for all K
    steps in one batch and call ``denoise`` per step (the condition does not change in a chunk)."""

    def __init__(self, action_dim: int, cond_dim: int, down_dims: tuple[int, ...], kernel_size: int,
                 n_groups: int, step_embed_dim: int):
        super().__init__()
        self.step_embed_dim = step_embed_dim
        self.step_encoder = nn.Sequential(nn.Linear(step_embed_dim, 4 * step_embed_dim), nn.Mish(),
                                          nn.Linear(4 * step_embed_dim, step_embed_dim))
        d = cond_dim + step_embed_dim
        res = lambda c_in, c_out: FiLMResBlock1d(c_in, c_out, d, kernel_size, n_groups)  # noqa: E731
        dims = (action_dim, *down_dims)
        levels = len(down_dims)
        self.down = nn.ModuleList(nn.ModuleList([
            res(dims[i], dims[i + 1]), res(dims[i + 1], dims[i + 1]),
            nn.Conv1d(dims[i + 1], dims[i + 1], 3, stride=2, padding=1) if i < levels - 1 else nn.Identity()])
            for i in range(levels))
        self.mid = nn.ModuleList([res(down_dims[-1], down_dims[-1]), res(down_dims[-1], down_dims[-1])])
        self.up = nn.ModuleList()
        for i in reversed(range(levels)):  # input: the coarser level's output (or mid) ⊕ skip_i
            c_in = (down_dims[i + 1] if i < levels - 1 else down_dims[-1]) + down_dims[i]
            self.up.append(nn.ModuleList([
                res(c_in, down_dims[i]), res(down_dims[i], down_dims[i]),
                nn.ConvTranspose1d(down_dims[i], down_dims[i], 4, stride=2, padding=1)
                if i > 0 else nn.Identity()]))
        h = down_dims[0]
        self.final_conv = nn.Sequential(Conv1dBlock(h, h, kernel_size, n_groups),  # ends Φ_dec
                                        nn.Conv1d(h, action_dim, 1))  # W_out
        self.res_blocks = [m for m in self.modules() if isinstance(m, FiLMResBlock1d)]  # forward order

    def films(self, k: Tensor, cond: Tensor) -> list[Tensor]:
        """k (N,), cond (N, D) -> each block's FiLM input (N, 2·C), in forward order."""
        emb = self.step_encoder(sinusoidal_embedding(k, self.step_embed_dim, 2 * torch.pi,
                                                     2 * torch.pi * 1e4))  # (N, E)
        c = torch.cat([cond, emb], dim=-1)  # (N, D + E)
        return [block.cond_encoder(c) for block in self.res_blocks]

    def denoise(self, x: Tensor, films: list[Tensor]) -> Tensor:
        """x_k (B, T, A), films from ``films`` -> ε (B, T, A)."""
        film = iter(films)
        h = x.transpose(1, 2)  # (B, A, T)
        skips = []
        for res1, res2, down in self.down:
            h = res2(res1(h, next(film)), next(film))
            skips.append(h)  # (B, C_i, T_i)
            h = down(h)
        for block in self.mid:
            h = block(h, next(film))
        for res1, res2, up in self.up:
            h = torch.cat([h, skips.pop()], dim=1)
            h = up(res2(res1(h, next(film)), next(film)))
        return self.final_conv(h).transpose(1, 2)  # (B, H, T) -> W_out -> (B, T, A)

    def forward(self, x: Tensor, k: Tensor, cond: Tensor) -> Tensor:
        return self.denoise(x, self.films(k, cond))


def ddim_sample(unet: ConditionalUnet1d, schedule: DDIMSchedule, x: Tensor, cond: Tensor) -> Tensor:
    """x_N (B, L, C) noise, cond (B, D) -> x_0 after `schedule`'s DDIM steps. The condition is
    fixed within a chunk: every step's FiLM inputs are computed in one batch (K·B, 2C)."""
    B, ks = x.shape[0], schedule.timesteps  # (K,) descending; the last is k = 0
    films = unet.films(ks.repeat_interleave(B), cond.repeat(len(ks), 1))
    for i, k in enumerate(ks.tolist()):
        x = schedule.step(unet.denoise(x, [f[i * B:(i + 1) * B] for f in films]), k, x)
    return x


def ddpm_loss(unet: ConditionalUnet1d, schedule: DDIMSchedule, x0: Tensor, cond: Tensor,
              generator: torch.Generator | None, mask: Tensor | None = None) -> Tensor:
    """The ε-prediction loss of x0 (B, L, C) under cond (B, D): noise, then a timestep per
    sample, drawn from `generator`; `mask` (B, L) as ``masked_mse``."""
    noise = torch.randn(x0.shape, generator=generator, dtype=x0.dtype, device=x0.device)
    k = torch.randint(0, schedule.num_train_timesteps, (x0.shape[0],), generator=generator)
    return masked_mse(unet(schedule.add_noise(x0, noise, k), k, cond), noise, mask)


def observation_encoder(obs_dim: int, embed_dim: int) -> nn.Sequential:
    """The observation MLP the U-Net is conditioned on: (B, obs_dim) -> (B, embed_dim)."""
    return nn.Sequential(nn.Linear(obs_dim, 2 * embed_dim), nn.Mish(), nn.Linear(2 * embed_dim, embed_dim))


class DiffusionUnetBackbone(GenerativeBackbone):
    """DP-style backbone (see the module docstring); z = final_conv[1]'s input, (B, H, T) -> (B, T, H)."""

    kind = "dp"
    config_class = DiffusionUnetConfig
    latent_layout = "BHT"

    def __init__(self, config: DiffusionUnetConfig | None = None, default_task: int | None = None):
        super().__init__(config or DiffusionUnetConfig(), default_task)
        c = self.config
        self.obs_encoder = observation_encoder(c.obs_dim, c.obs_embed_dim)
        self.task_embedding = nn.Embedding(self.num_tasks, c.task_embed_dim)
        self.unet = ConditionalUnet1d(c.action_dim, c.obs_embed_dim + c.task_embed_dim, c.down_dims,
                                      c.kernel_size, c.n_groups, c.step_embed_dim)
        self.schedule = DDIMSchedule(c.num_train_timesteps, c.num_inference_steps, c.clip_sample)

    @property
    def final_projection(self) -> nn.Module:
        return self.unet.final_conv[1]

    def _cond(self, obs: Tensor, task: Tensor) -> Tensor:
        return torch.cat([self.obs_encoder(obs), self.task_embedding(task)], dim=-1)  # (B, D)

    def _sample(self, obs, task, generator):
        x = self.noise((obs.shape[0], self.horizon, self.action_dim), obs, generator)  # (B, T, A) x_N
        return ddim_sample(self.unet, self.schedule, x, self._cond(obs, task))

    def _loss(self, obs, task, action, mask, generator, batch: Mapping[str, Tensor]):
        return ddpm_loss(self.unet, self.schedule, action, self._cond(obs, task), generator, mask)
