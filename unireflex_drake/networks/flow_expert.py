"""π0-style backbone: a small transformer action expert, trained by flow matching, Euler-integrated.

    prefix  = PrefixBlock([Emb(task), obs_proj(o) (obs_tokens)])          (B, P, H), once per chunk
    tokens  = action_time_mlp([action_in_proj(x_t) ⊕ sin(t)]) + pos       (B, T, H)
    v_θ(x_t, o, task, t) = W_out Φ_dec(x_t, prefix, t)                    Eq. (2)

Φ_dec: ``depth`` ExpertBlocks (action tokens attend to the prefix's keys/values and to each
other; the prefix never attends to actions, so its keys/values are computed once per chunk, as
π0's KV cache) and a final LayerNorm; W_out = ``action_out_proj`` = Linear(H, A), laid out as
LeRobot's π0. z = action_out_proj's input, (B, T, H).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from unireflex_drake.networks.embeddings import sinusoidal_embedding
from unireflex_drake.networks.flow_matching import euler, interpolate, sample_time
from unireflex_drake.networks.generative_backbone import BackboneConfig, GenerativeBackbone, masked_mse


@dataclass(frozen=True)
class FlowTransformerConfig(BackboneConfig):
    """What the two flow-matching transformers (π0-style expert, world-action model) share."""

    width: int = 128  # H
    depth: int = 4  # transformer blocks
    heads: int = 4
    mlp_ratio: int = 4
    obs_tokens: int = 4  # tokens from the observation
    time_alpha: float = 1.5  # t ~ Beta(time_alpha, 1) in training (π0)

    @property
    def latent_dim(self) -> int:
        return self.width

    def validate(self) -> None:
        super().validate()
        if self.width % self.heads:
            raise ValueError(f"width {self.width} must be divisible by heads {self.heads}")
        if not self.time_alpha > 0:
            raise ValueError(f"time_alpha must be > 0, got {self.time_alpha}")


@dataclass(frozen=True)
class FlowExpertConfig(FlowTransformerConfig):
    num_inference_steps: int = 10  # K (Euler); obs_tokens: the prefix (plus one task token)


def _split_heads(x: Tensor, heads: int) -> Tensor:
    """(B, L, W) -> (B, heads, L, W / heads)."""
    B, L, W = x.shape
    return x.view(B, L, heads, W // heads).transpose(1, 2)


class ExpertBlock(nn.Module):
    """Pre-norm block: tokens x attend to [context keys/values; their own], then an MLP."""

    def __init__(self, width: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.heads = heads
        self.norm1, self.norm2, self.norm_ctx = nn.LayerNorm(width), nn.LayerNorm(width), nn.LayerNorm(width)
        self.q, self.kv, self.out = nn.Linear(width, width), nn.Linear(width, 2 * width), nn.Linear(width, width)
        self.ctx_kv = nn.Linear(width, 2 * width)  # the context's own projection (π0: the VLM's)
        self.mlp = nn.Sequential(nn.Linear(width, mlp_ratio * width), nn.GELU(approximate="tanh"),
                                 nn.Linear(mlp_ratio * width, width))

    def context_kv(self, ctx: Tensor) -> tuple[Tensor, Tensor]:
        """ctx (B, P, W) -> keys, values (B, heads, P, W / heads)."""
        k, v = self.ctx_kv(self.norm_ctx(ctx)).chunk(2, dim=-1)
        return _split_heads(k, self.heads), _split_heads(v, self.heads)

    def forward(self, x: Tensor, ctx_kv: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """x (B, L, W), ctx_kv from ``context_kv`` (or None: self-attention only) -> (B, L, W)."""
        h = self.norm1(x)
        q = _split_heads(self.q(h), self.heads)
        k, v = (_split_heads(y, self.heads) for y in self.kv(h).chunk(2, dim=-1))
        if ctx_kv is not None:
            k, v = torch.cat([ctx_kv[0], k], dim=2), torch.cat([ctx_kv[1], v], dim=2)
        a = F.scaled_dot_product_attention(q, k, v)  # (B, heads, L, W / heads)
        x = x + self.out(a.transpose(1, 2).reshape(x.shape))
        return x + self.mlp(self.norm2(x))


class FlowExpertBackbone(GenerativeBackbone):
    """π0-style backbone (see the module docstring); z = action_out_proj's input (B, T, H)."""

    kind = "flow"
    config_class = FlowExpertConfig
    latent_layout = "BTH"

    def __init__(self, config: FlowExpertConfig | None = None, default_task: int | None = None):
        super().__init__(config or FlowExpertConfig(), default_task)
        c, W = self.config, self.config.width
        self.obs_proj = nn.Sequential(nn.Linear(self.base_obs_dim, W), nn.SiLU(),
                                      nn.Linear(W, c.obs_tokens * W))
        self.task_embedding = nn.Embedding(self.num_tasks, W)
        self.prefix_pos = nn.Parameter(0.02 * torch.randn(self.prefix_length, W))
        self.prefix_block = ExpertBlock(W, c.heads, c.mlp_ratio)
        self.action_in_proj = nn.Linear(c.action_dim, W)
        self.action_time_mlp_in = nn.Linear(2 * W, W)
        self.action_time_mlp_out = nn.Linear(W, W)
        self.action_pos = nn.Parameter(0.02 * torch.randn(c.horizon, W))
        self.blocks = nn.ModuleList(ExpertBlock(W, c.heads, c.mlp_ratio) for _ in range(c.depth))
        self.final_norm = nn.LayerNorm(W)  # ends Φ_dec
        self.action_out_proj = nn.Linear(W, c.action_dim)  # W_out

    @property
    def final_projection(self) -> nn.Module:
        return self.action_out_proj

    @property
    def base_obs_dim(self) -> int:
        """The observation entries ``obs_proj`` reads (all of them; a force-aware kind reads its
        force history apart, ``force_aware.py``)."""
        return self.config.obs_dim

    @property
    def prefix_length(self) -> int:
        """P: the task token and the observation's tokens."""
        return self.config.obs_tokens + 1

    def _prefix_tokens(self, obs: Tensor, task: Tensor) -> Tensor:
        """Normalised obs (B, obs_dim), task (B,) -> the prefix tokens (B, P, W): the task's,
        then the observation's."""
        B = obs.shape[0]
        return torch.cat([self.task_embedding(task)[:, None],
                          self.obs_proj(obs[:, :self.base_obs_dim]).view(B, self.config.obs_tokens, -1)],
                         dim=1)

    def _context(self, obs: Tensor, task: Tensor) -> list[tuple[Tensor, Tensor]]:
        """Per block, the prefix's keys/values (computed once per chunk)."""
        prefix = self.prefix_block(self._prefix_tokens(obs, task) + self.prefix_pos)
        return [block.context_kv(prefix) for block in self.blocks]

    def _features(self, x: Tensor, t: Tensor, ctx: list[tuple[Tensor, Tensor]]) -> Tensor:
        """x_t (B, T, A), t (B,) -> Φ_dec's output (B, T, W): W_out's input, z at the last step."""
        te = sinusoidal_embedding(t, self.config.width, 4e-3, 4.0).to(x.dtype)  # (B, W)
        h = torch.cat([self.action_in_proj(x), te[:, None].expand(-1, x.shape[1], -1)], dim=-1)
        h = self.action_time_mlp_out(F.silu(self.action_time_mlp_in(h))) + self.action_pos  # (B, T, W)
        for block, kv in zip(self.blocks, ctx):
            h = block(h, kv)
        return self.final_norm(h)

    def _velocity(self, x: Tensor, t: Tensor, ctx: list[tuple[Tensor, Tensor]]) -> Tensor:
        """x_t (B, T, A), t (B,) -> v (B, T, A)."""
        return self.action_out_proj(self._features(x, t, ctx))

    def _sample(self, obs, task, generator):
        ctx = self._context(obs, task)
        B = obs.shape[0]
        x = self.noise((B, self.horizon, self.action_dim), obs, generator)  # (B, T, A) at t = 1
        return euler(lambda x, t: self._velocity(x, x.new_full((B,), t), ctx), x, self.num_steps)

    def _loss(self, obs, task, action, mask, generator, batch: Mapping[str, Tensor]):
        return self._flow_loss(obs, task, action, mask, generator)[0]

    def _flow_loss(self, obs, task, action, mask, generator) -> tuple[Tensor, Tensor]:
        """The flow-matching loss and the features (B, T, W) it was computed from."""
        noise = self.noise(action.shape, action, generator)
        t = sample_time(action.shape[0], self.config.time_alpha, generator, action)
        x_t, u = interpolate(action, noise, t)
        h = self._features(x_t, t, self._context(obs, task))
        return masked_mse(self.action_out_proj(h), u, mask), h
