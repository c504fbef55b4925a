"""DreamZero-style world-action model: future observation latents and the action chunk, denoised
jointly by one flow-matching transformer (DiT blocks, adaLN-zero), 8 Euler steps, long chunks.

    s_f = E(õ_{t + f·stride·P})     future observation latents, f = 1..F, E a frozen tokenizer
    tokens = [obs_proj(o) (P) ; frame_in_proj(s_t) (F) ; action_in_proj(x_t) (T)] + pos
    c = time_mlp(sin(t)) + Emb(task)                                 (adaLN conditioning)
    [v_s, v_x] = [obs_out_proj, W_out] Φ_dec(tokens, c)              Eq. (2) for the actions

E is a fixed random orthonormal projection of the normalised observation (obs_dim -> obs_latent_dim,
a buffer, saved with the weights), standing in for DreamZero's frozen video autoencoder. Φ_dec:
``depth`` DiT blocks over all tokens (bidirectional) and the adaLN final norm; W_out =
``action_out_proj`` = Linear(H, A) on the action tokens; z = its input (B, T, H). The chunk is
executed whole (``execute_steps`` = horizon): refreshed half as often as the other backbones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from unireflex_drake.networks.embeddings import sinusoidal_embedding
from unireflex_drake.networks.flow_expert import FlowTransformerConfig, _split_heads
from unireflex_drake.networks.flow_matching import euler, interpolate, sample_time
from unireflex_drake.networks.generative_backbone import GenerativeBackbone, masked_mse


@dataclass(frozen=True)
class WorldActionConfig(FlowTransformerConfig):
    # depth: DiT blocks; obs_tokens: clean tokens of the current observation
    future_frames: int = 4  # F predicted observation latents
    frame_stride: int = 4  # action steps between them: +4, +8, +12, +16
    obs_latent_dim: int = 32  # width of E's output
    obs_loss_weight: float = 1.0  # weight of the observation-latent flow loss
    tokenizer_seed: int = 0  # draws E
    num_inference_steps: int = 8  # K (Euler)
    ANY_INT_FIELDS: ClassVar[tuple[str, ...]] = ("tokenizer_seed",)

    def validate(self) -> None:
        super().validate()
        if self.obs_latent_dim > self.obs_dim:
            raise ValueError(f"obs_latent_dim {self.obs_latent_dim} must be <= obs_dim {self.obs_dim}")
        if not self.obs_loss_weight >= 0:
            raise ValueError(f"obs_loss_weight must be >= 0, got {self.obs_loss_weight}")


def _modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    return x * (1 + scale[:, None]) + shift[:, None]


class DiTBlock(nn.Module):
    """Self-attention + MLP, each modulated (shift, scale, gate) by c, gates zero-initialised."""

    def __init__(self, width: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(width, elementwise_affine=False)
        self.norm2 = nn.LayerNorm(width, elementwise_affine=False)
        self.qkv, self.out = nn.Linear(width, 3 * width), nn.Linear(width, width)
        self.mlp = nn.Sequential(nn.Linear(width, mlp_ratio * width), nn.GELU(approximate="tanh"),
                                 nn.Linear(mlp_ratio * width, width))
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 6 * width))
        nn.init.zeros_(self.modulation[1].weight)
        nn.init.zeros_(self.modulation[1].bias)

    def forward(self, x: Tensor, c: Tensor) -> Tensor:
        """x (B, L, W), c (B, W) -> (B, L, W)."""
        shift1, scale1, gate1, shift2, scale2, gate2 = self.modulation(c).chunk(6, dim=-1)  # (B, W) each
        q, k, v = (_split_heads(y, self.heads)
                   for y in self.qkv(_modulate(self.norm1(x), shift1, scale1)).chunk(3, dim=-1))
        a = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(x.shape)  # (B, L, W)
        x = x + gate1[:, None] * self.out(a)
        return x + gate2[:, None] * self.mlp(_modulate(self.norm2(x), shift2, scale2))


class WorldActionBackbone(GenerativeBackbone):
    """DreamZero-style backbone (see the module docstring); z = action_out_proj's input (B, T, H)."""

    kind = "wam"
    config_class = WorldActionConfig
    latent_layout = "BTH"
    execute_steps = 16  # long, slowly refreshed chunks (the whole default horizon)

    def __init__(self, config: WorldActionConfig | None = None, default_task: int | None = None):
        super().__init__(config or WorldActionConfig(), default_task)
        c, W = self.config, self.config.width
        g = torch.Generator().manual_seed(c.tokenizer_seed)
        q, _ = torch.linalg.qr(torch.randn(c.obs_dim, c.obs_latent_dim, generator=g))
        self.register_buffer("obs_tokenizer", q.contiguous())  # (obs_dim, D_s) E, frozen
        self.obs_proj = nn.Sequential(nn.Linear(c.obs_dim, W), nn.SiLU(), nn.Linear(W, c.obs_tokens * W))
        self.frame_in_proj = nn.Linear(c.obs_latent_dim, W)
        self.action_in_proj = nn.Linear(c.action_dim, W)
        self.pos = nn.Parameter(0.02 * torch.randn(c.obs_tokens + c.future_frames + c.horizon, W))
        self.time_mlp = nn.Sequential(nn.Linear(W, W), nn.SiLU(), nn.Linear(W, W))
        self.task_embedding = nn.Embedding(self.num_tasks, W)
        self.blocks = nn.ModuleList(DiTBlock(W, c.heads, c.mlp_ratio) for _ in range(c.depth))
        self.final_norm = nn.LayerNorm(W, elementwise_affine=False)
        self.final_modulation = nn.Sequential(nn.SiLU(), nn.Linear(W, 2 * W))  # ends Φ_dec
        self.obs_out_proj = nn.Linear(W, c.obs_latent_dim)
        self.action_out_proj = nn.Linear(W, c.action_dim)  # W_out

    @property
    def final_projection(self) -> nn.Module:
        return self.action_out_proj

    def future_obs_offsets(self) -> tuple[int, ...]:
        return tuple(self.config.frame_stride * (f + 1) for f in range(self.config.future_frames))

    def encode_obs(self, obs_normalised: Tensor) -> Tensor:
        """E: (..., obs_dim) normalised -> (..., obs_latent_dim)."""
        return obs_normalised @ self.obs_tokenizer

    def _velocity(self, s: Tensor, x: Tensor, t: Tensor, obs_tokens: Tensor, task: Tensor
                  ) -> tuple[Tensor, Tensor]:
        """s_t (B, F, D_s), x_t (B, T, A), t (B,) -> (v_s (B, F, D_s), v_x (B, T, A))."""
        c = self.time_mlp(sinusoidal_embedding(t, self.config.width, 4e-3, 4.0).to(x.dtype))
        c = c + self.task_embedding(task)  # (B, W)
        h = torch.cat([obs_tokens, self.frame_in_proj(s), self.action_in_proj(x)], dim=1) + self.pos
        for block in self.blocks:
            h = block(h, c)
        shift, scale = self.final_modulation(c).chunk(2, dim=-1)
        h = _modulate(self.final_norm(h), shift, scale)  # (B, P + F + T, W)
        P, Fr = self.config.obs_tokens, self.config.future_frames
        return self.obs_out_proj(h[:, P:P + Fr]), self.action_out_proj(h[:, P + Fr:])

    def _obs_tokens(self, obs: Tensor) -> Tensor:
        return self.obs_proj(obs).view(obs.shape[0], self.config.obs_tokens, -1)  # (B, P, W)

    def _sample(self, obs, task, generator):
        B, c = obs.shape[0], self.config
        tokens = self._obs_tokens(obs)
        s = self.noise((B, c.future_frames, c.obs_latent_dim), obs, generator)
        x = self.noise((B, self.horizon, self.action_dim), obs, generator)
        joint = torch.cat([s.flatten(1), x.flatten(1)], dim=1)  # one state for the joint ODE

        def velocity(y: Tensor, t: float) -> Tensor:
            vs, vx = self._velocity(y[:, :s[0].numel()].view_as(s), y[:, s[0].numel():].view_as(x),
                                    y.new_full((B,), t), tokens, task)
            return torch.cat([vs.flatten(1), vx.flatten(1)], dim=1)

        joint = euler(velocity, joint, self.num_steps)
        latents = joint[:, :s[0].numel()].view_as(s)  # (B, F, D_s)
        return joint[:, s[0].numel():].view_as(x), {"future_obs_latents": latents}

    def _loss(self, obs, task, action, mask, generator, batch: Mapping[str, Tensor]):
        B, c = obs.shape[0], self.config
        future = batch.get("future_obs")
        if future is None or tuple(future.shape) != (B, c.future_frames, self.obs_dim):
            got = None if future is None else tuple(future.shape)
            raise ValueError(f"batch['future_obs'] has shape {got}, expected ({B}, {c.future_frames}, "
                             f"{self.obs_dim}) (observations at action steps {self.future_obs_offsets()})")
        s0 = self.encode_obs((future - self.obs_mean) / self.obs_std)  # (B, F, D_s) clean latents
        t = sample_time(B, c.time_alpha, generator, action)  # one flow time for both streams
        s_t, u_s = interpolate(s0, self.noise(s0.shape, s0, generator), t)
        x_t, u_x = interpolate(action, self.noise(action.shape, action, generator), t)
        v_s, v_x = self._velocity(s_t, x_t, t, self._obs_tokens(obs), task)
        return masked_mse(v_x, u_x, mask) + c.obs_loss_weight * masked_mse(
            v_s, u_s, batch.get("future_obs_mask"))
