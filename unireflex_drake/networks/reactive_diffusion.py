"""RDP-style baseline (Reactive Diffusion Policy's slow-fast split): a slow latent-diffusion
policy and a fast force-conditioned GRU decoder of its latent, co-trained end to end on the
demonstrations, pose output only, run under fixed impedance (paper Table 1's passive rows).

    encoder   E: chunk a (B, T, A) -> 1-D convs, stride 2 twice -> LayerNorm -> ℓ (B, T/4, d)
    decoder   D: u_j = Lin(ℓ_⌊j/4⌋) + pos_j;  h_j = GRU([u_j, Lin(f_j)], h_{j−1});  a_j = W_out h_j
    slow      ε_θ(ℓ_k, o, task, k): DP's conditional U-Net over the latent's time axis, DDIM

Losses: reconstruction ‖D(E(a), f) − a‖² + ``latent_weight`` · the DDPM loss of ε_θ on E(a)
(detached: the slow policy learns the tokenizer's latents, it does not shape them).

Observation (obs_dim = OBS_DIM + 12): ``[padded observation (44), wrist wrench now (12)]``,
the station's compensated [left, right] [τ; f] (``force_aware.FORCE_SIGNALS["wrench"]``). The slow
policy reads the padded observation only; force enters through the decoder. f_j, the wrench the
decoder gets for action j, is the one measured j action periods after the observation — in the
loop, when the arm reaches waypoint j − 1 (``systems.reactive_chunk_policy``: with the default
latency of one action period, the time action j − 1 starts); in training the window's
``future_obs`` j steps ahead. ``sample_chunk`` decodes open loop, holding the observation's
wrench for every step; the diagram's ``ReactiveChunkPolicy`` re-decodes each next waypoint with
the wrench of the moment (``decoder_inputs`` / ``decode``).

z = W_out's input (the GRU's outputs), (B, T, H): the ChunkBackbone contract; this baseline
takes no reflex.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from unireflex_drake.networks.conditioning import OBS_DIM
from unireflex_drake.networks.ddim import DDIMSchedule
from unireflex_drake.networks.diffusion_unet import (ConditionalUnet1d, ddim_sample, ddpm_loss,
                                                     observation_encoder)
from unireflex_drake.networks.force_aware import FORCE_SIGNALS, validate_force_fields
from unireflex_drake.networks.generative_backbone import BackboneConfig, GenerativeBackbone, masked_mse

WRENCH = FORCE_SIGNALS["wrench"]  # 12: both wrists' [τ; f]
LATENT_STRIDE = 4  # the encoder's two stride-2 convs: T/4 latent steps


@dataclass(frozen=True)
class ReactiveDiffusionConfig(BackboneConfig):
    """The RDP-style baseline's settings (module docstring)."""

    obs_dim: int = OBS_DIM + WRENCH
    force_signal: str = "wrench"  # what ends the observation (force_aware.ForceInput)
    force_history: int = 1  # the wrench now only: the decoder gets the rest step by step
    force_period: float = 0.02  # unused with one sample; kept valid for ForceInput
    latent_channels: int = 16  # d
    encoder_width: int = 128
    decoder_width: int = 128  # H: the GRU's hidden size, W_out's input
    obs_embed_dim: int = 128
    task_embed_dim: int = 32
    step_embed_dim: int = 64
    down_dims: tuple[int, ...] = (64, 128)  # the slow U-Net over the T/4 latent steps
    kernel_size: int = 3
    n_groups: int = 8
    num_train_timesteps: int = 100
    ddim_steps: int = 16  # the slow policy's DDIM steps
    clip_sample: float = 5.0  # |ℓ̂₀| bound (the latents are layer-normed: unit scale)
    latent_weight: float = 1.0  # weight of the latent diffusion loss beside the reconstruction
    num_inference_steps: int = 1  # K: the decoder's W_out runs once per chunk (over all T steps)

    @property
    def latent_dim(self) -> int:
        return self.decoder_width

    @property
    def latent_steps(self) -> int:
        return self.horizon // LATENT_STRIDE

    def validate(self) -> None:
        super().validate()
        validate_force_fields(self)
        if self.force_signal != "wrench" or self.force_history != 1:
            raise ValueError(f"the RDP-style decoder takes the wrench now (force_signal 'wrench', "
                             f"force_history 1), got {self.force_signal!r}, {self.force_history}")
        if self.num_inference_steps != 1:
            raise ValueError(f"num_inference_steps counts W_out's calls per chunk: 1 for the "
                             f"decoder, got {self.num_inference_steps} (the DDIM steps are "
                             f"ddim_steps)")
        levels = 2 ** (len(self.down_dims) - 1)
        if self.horizon % LATENT_STRIDE or self.latent_steps % levels:
            raise ValueError(f"horizon {self.horizon} must be divisible by {LATENT_STRIDE} (the "
                             f"encoder's stride) and horizon/{LATENT_STRIDE} by {levels} (the U-Net's "
                             f"levels, down_dims {self.down_dims})")
        if any(d % self.n_groups for d in self.down_dims):
            raise ValueError(f"n_groups {self.n_groups} must divide every down_dims entry {self.down_dims}")
        if self.ddim_steps > self.num_train_timesteps:
            raise ValueError(f"ddim_steps {self.ddim_steps} > num_train_timesteps {self.num_train_timesteps}")
        if not (self.clip_sample > 0 and self.latent_weight >= 0):
            raise ValueError(f"need clip_sample > 0 and latent_weight >= 0, got {self.clip_sample}, "
                             f"{self.latent_weight}")


class ReactiveDiffusionBackbone(GenerativeBackbone):
    """RDP-style baseline (module docstring). ``decoder_inputs`` + ``decode`` are the fast
    decoder, one action at a time, for ``systems.reactive_chunk_policy.ReactiveChunkPolicy``."""

    kind = "rdp"
    config_class = ReactiveDiffusionConfig
    latent_layout = "BTH"

    def __init__(self, config: ReactiveDiffusionConfig | None = None, default_task: int | None = None):
        super().__init__(config or ReactiveDiffusionConfig(), default_task)
        c = self.config
        W, d, H = c.encoder_width, c.latent_channels, c.decoder_width
        self.encoder = nn.Sequential(
            nn.Conv1d(c.action_dim, W, 5, padding=2), nn.Mish(),
            nn.Conv1d(W, W, 4, stride=2, padding=1), nn.Mish(),
            nn.Conv1d(W, W, 4, stride=2, padding=1), nn.Mish(), nn.Conv1d(W, d, 1))
        self.latent_proj = nn.Linear(d, H)  # ℓ -> the decoder's per-step input
        self.step_pos = nn.Parameter(0.02 * torch.randn(c.horizon, H))
        self.force_proj = nn.Linear(WRENCH, H)
        self.gru = nn.GRU(2 * H, H, batch_first=True)
        self.action_out = nn.Linear(H, c.action_dim)  # W_out
        self.obs_encoder = observation_encoder(self.base_obs_dim, c.obs_embed_dim)
        self.task_embedding = nn.Embedding(self.num_tasks, c.task_embed_dim)
        self.unet = ConditionalUnet1d(d, c.obs_embed_dim + c.task_embed_dim, c.down_dims,
                                      c.kernel_size, c.n_groups, c.step_embed_dim)
        self.schedule = DDIMSchedule(c.num_train_timesteps, c.ddim_steps, c.clip_sample)

    @property
    def final_projection(self) -> nn.Module:
        return self.action_out

    @property
    def base_obs_dim(self) -> int:
        return self.config.obs_dim - WRENCH

    def future_obs_offsets(self) -> tuple[int, ...]:
        """The observations 1..T−1 action steps ahead: their wrench is f_j of the decoder."""
        return tuple(range(1, self.horizon))

    # ---- the tokenizer ------------------------------------------------------------------------
    def encode(self, action: Tensor) -> Tensor:
        """Normalised chunk (B, T, A) -> latent ℓ (B, T/4, d), layer-normed per step."""
        latent = self.encoder(action.transpose(1, 2)).transpose(1, 2)
        return F.layer_norm(latent, latent.shape[-1:])

    def decoder_inputs(self, latent: Tensor) -> Tensor:
        """ℓ (B, T/4, d) -> u (B, T, H): each latent step spread over its 4 action steps."""
        u = self.latent_proj(latent).repeat_interleave(LATENT_STRIDE, dim=1)
        return u + self.step_pos

    def _decode(self, u: Tensor, force: Tensor, h0: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """u (B, L, H), normalised wrench (B, L, 12) -> (W_out's inputs (B, L, H), last state (1, B, H))."""
        return self.gru(torch.cat([u, self.force_proj(force)], dim=-1), h0)

    def normalize_wrench(self, wrench: Tensor) -> Tensor:
        """Raw wrench (..., 12) -> in the units of the observation's last 12 entries."""
        return (wrench - self.obs_mean[-WRENCH:]) / self.obs_std[-WRENCH:]

    @torch.no_grad()
    def decode(self, u: Tensor, wrench: Tensor, h: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """The fast decoder over L steps: u (B, L, H), raw wrench f (B, L, 12), the GRU's state
        before them (B, H) (None: before step 0) -> (actions (B, L, A) unnormalised, W_out's
        inputs y (B, L, H); y[:, −1] is the state after them)."""
        y, _ = self._decode(u, self.normalize_wrench(wrench), None if h is None else h[None].contiguous())
        return self.action_out(y) * self.action_std + self.action_mean, y

    # ---- the slow policy ----------------------------------------------------------------------
    def _cond(self, obs: Tensor, task: Tensor) -> Tensor:
        return torch.cat([self.obs_encoder(obs[:, :self.base_obs_dim]), self.task_embedding(task)], dim=-1)

    @torch.no_grad()
    def sample_latent(self, obs: Tensor, generator: torch.Generator | None = None, task=None) -> Tensor:
        """Raw obs (B, obs_dim) -> the slow policy's latent ℓ (B, T/4, d)."""
        x = self.normalize_obs(obs)
        return self._sample_latent(x, self.resolve_task(task, x.shape[0]), generator)

    def _sample_latent(self, obs: Tensor, task: Tensor, generator) -> Tensor:
        x = self.noise((obs.shape[0], self.config.latent_steps, self.config.latent_channels), obs, generator)
        return ddim_sample(self.unet, self.schedule, x, self._cond(obs, task))

    def _sample(self, obs, task, generator):
        """Open loop: the observation's wrench held for every step."""
        u = self.decoder_inputs(self._sample_latent(obs, task, generator))  # (B, T, H)
        y, _ = self._decode(u, obs[:, None, -WRENCH:].expand(-1, self.horizon, -1))
        return self.action_out(y)

    def _loss(self, obs, task, action, mask, generator, batch: Mapping[str, Tensor]):
        future = self.normalize_wrench(batch["future_obs"][..., -WRENCH:])  # (B, T−1, 12)
        force = torch.cat([obs[:, None, -WRENCH:], future], dim=1)  # (B, T, 12): f_0 … f_{T−1}
        latent = self.encode(action)  # (B, T/4, d)
        y, _ = self._decode(self.decoder_inputs(latent), force)
        reconstruction = masked_mse(self.action_out(y), action, mask)
        diffusion = ddpm_loss(self.unet, self.schedule, latent.detach(), self._cond(obs, task), generator)
        return reconstruction + self.config.latent_weight * diffusion
