"""Heads laid out like two third-party policies, written here with random weights (no downloads):

- ``DiffusionPolicyUnet``: diffusion_policy's ``ConditionalUnet1D`` layout — a diffusion step
  encoder, FiLM residual down/mid/up modules, and ``final_conv = Sequential(Conv1dBlock(H, H),
  Conv1d(H, A, 1))`` on a channel-first (B, H, T) tensor; ``forward(sample (B, T, A), timestep,
  global_cond)`` -> (B, T, A). ``ddim_sample`` runs K DDIM-like steps.
- ``Pi0ActionExpert``: LeRobot π0's action-expert layout — ``state_proj``, ``action_in_proj``,
  ``action_time_mlp_in/out``, a transformer over [prefix; action tokens] and ``action_out_proj =
  Linear(H, A)`` on the last T tokens (B, T, H); ``sample_actions`` runs LeRobot's Euler loop.

Neither imports anything from unireflex_drake: the hook must attach to them unchanged.
"""

import math

import torch
from torch import nn


def _sinusoidal(x: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freq = torch.exp(torch.arange(half) * -(math.log(10000) / (half - 1)))
    angle = x.float()[:, None] * freq[None]
    return torch.cat([angle.sin(), angle.cos()], dim=-1)


class _Conv1dBlock(nn.Module):
    def __init__(self, c_in, c_out, k, n_groups=8):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(c_in, c_out, k, padding=k // 2), nn.GroupNorm(n_groups, c_out),
                                   nn.Mish())

    def forward(self, x):
        return self.block(x)


class _CondResBlock(nn.Module):
    def __init__(self, c_in, c_out, cond_dim, k, n_groups=8):
        super().__init__()
        self.blocks = nn.ModuleList([_Conv1dBlock(c_in, c_out, k, n_groups), _Conv1dBlock(c_out, c_out, k, n_groups)])
        self.out_channels = c_out
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual_conv = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        scale, bias = self.cond_encoder(cond).reshape(-1, 2, self.out_channels, 1).unbind(1)
        out = self.blocks[1](scale * out + bias)
        return out + self.residual_conv(x)


class DiffusionPolicyUnet(nn.Module):
    """diffusion_policy ConditionalUnet1D-shaped ε-network (see the module docstring)."""

    def __init__(self, input_dim=20, global_cond_dim=24, down_dims=(32, 64), kernel_size=5, n_groups=8,
                 diffusion_step_embed_dim=32):
        super().__init__()
        dsed = diffusion_step_embed_dim
        self.dsed = dsed
        self.diffusion_step_encoder = nn.Sequential(nn.Linear(dsed, 4 * dsed), nn.Mish(), nn.Linear(4 * dsed, dsed))
        cond_dim = dsed + global_cond_dim
        all_dims = [input_dim, *down_dims]
        in_out = list(zip(all_dims[:-1], all_dims[1:]))
        self.down_modules = nn.ModuleList(nn.ModuleList([
            _CondResBlock(d_in, d_out, cond_dim, kernel_size, n_groups),
            _CondResBlock(d_out, d_out, cond_dim, kernel_size, n_groups),
            nn.Conv1d(d_out, d_out, 3, 2, 1) if i < len(in_out) - 1 else nn.Identity()])
            for i, (d_in, d_out) in enumerate(in_out))
        mid = down_dims[-1]
        self.mid_modules = nn.ModuleList([_CondResBlock(mid, mid, cond_dim, kernel_size, n_groups),
                                          _CondResBlock(mid, mid, cond_dim, kernel_size, n_groups)])
        self.up_modules = nn.ModuleList(nn.ModuleList([
            _CondResBlock(d_out * 2, d_in, cond_dim, kernel_size, n_groups),
            _CondResBlock(d_in, d_in, cond_dim, kernel_size, n_groups),
            nn.ConvTranspose1d(d_in, d_in, 4, 2, 1) if i < len(in_out) - 1 else nn.Identity()])
            for i, (d_in, d_out) in enumerate(reversed(in_out[1:])))
        start_dim = down_dims[0]
        self.final_conv = nn.Sequential(_Conv1dBlock(start_dim, start_dim, kernel_size, n_groups),
                                        nn.Conv1d(start_dim, input_dim, 1))

    def forward(self, sample, timestep, global_cond):
        x = sample.moveaxis(-1, -2)  # (B, A, T)
        t = timestep.expand(sample.shape[0])
        cond = torch.cat([self.diffusion_step_encoder(_sinusoidal(t, self.dsed)), global_cond], dim=-1)
        h = []
        for res1, res2, down in self.down_modules:
            x = res2(res1(x, cond), cond)
            h.append(x)
            x = down(x)
        for m in self.mid_modules:
            x = m(x, cond)
        for res1, res2, up in self.up_modules:
            x = torch.cat([x, h.pop()], dim=1)
            x = up(res2(res1(x, cond), cond))
        return self.final_conv(x).moveaxis(-1, -2)  # (B, T, A)

    @torch.no_grad()
    def ddim_sample(self, global_cond, horizon, steps, generator):
        """A plain η = 0 DDIM loop over a linear-β schedule of 100 train steps."""
        ab = torch.cumprod(1 - torch.linspace(1e-4, 0.02, 100), 0)
        x = torch.randn(global_cond.shape[0], horizon, self.final_conv[1].out_channels, generator=generator)
        ts = list(range(0, 100, 100 // steps))[::-1]
        for i, k in enumerate(ts):
            eps = self(x, torch.tensor([k]), global_cond)
            prev = ab[ts[i + 1]] if i + 1 < len(ts) else torch.tensor(1.0)
            x0 = (x - (1 - ab[k]).sqrt() * eps) / ab[k].sqrt()
            x = prev.sqrt() * x0 + (1 - prev).sqrt() * eps
        return x


class Pi0ActionExpert(nn.Module):
    """LeRobot π0-shaped flow head (see the module docstring)."""

    def __init__(self, state_dim=24, max_action_dim=20, width=32, chunk_size=16, layers=2, heads=4):
        super().__init__()
        self.chunk_size, self.width = chunk_size, width
        self.state_proj = nn.Linear(state_dim, width)
        self.action_in_proj = nn.Linear(max_action_dim, width)
        self.action_time_mlp_in = nn.Linear(2 * width, width)
        self.action_time_mlp_out = nn.Linear(width, width)
        layer = nn.TransformerEncoderLayer(width, heads, 2 * width, dropout=0.0, batch_first=True)
        self.expert = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.action_out_proj = nn.Linear(width, max_action_dim)

    def denoise_step(self, state, x_t, timestep):
        """state (B, S), x_t (B, T, A), timestep (B,) -> v_t (B, T, A)."""
        time_emb = _sinusoidal(timestep * 1000, self.width)[:, None].expand(-1, x_t.shape[1], -1)
        suffix = self.action_time_mlp_out(nn.functional.silu(
            self.action_time_mlp_in(torch.cat([self.action_in_proj(x_t), time_emb], dim=-1))))
        out = self.expert(torch.cat([self.state_proj(state)[:, None], suffix], dim=1))
        suffix_out = out[:, -self.chunk_size:]  # (B, T, H)
        return self.action_out_proj(suffix_out)

    @torch.no_grad()
    def sample_actions(self, state, num_steps, generator):
        x_t = torch.randn(state.shape[0], self.chunk_size, self.action_out_proj.out_features,
                          generator=generator)
        dt = -1.0 / num_steps
        time = torch.tensor(1.0)
        while time >= -dt / 2:
            x_t = x_t + dt * self.denoise_step(state, x_t, time.expand(state.shape[0]))
            time = time + dt
        return x_t
