"""Sinusoidal embeddings of a scalar per sample (diffusion step k, flow time t)."""

from __future__ import annotations

import math

import torch
from torch import Tensor


def sinusoidal_embedding(x: Tensor, dim: int, min_period: float, max_period: float) -> Tensor:
    """x (B,) -> (B, dim) = [sin(2π x / p_i), cos(2π x / p_i)], periods p_i geometric in
    [min_period, max_period]. DP steps k ∈ [0, 100) use (2π, 2π·10⁴) as diffusion_policy's
    SinusoidalPosEmb does; flow times t ∈ [0, 1] use (4e-3, 4) as π0 does."""
    if dim < 2 or dim % 2:
        raise ValueError(f"dim must be even and >= 2, got {dim}")
    fraction = torch.linspace(0.0, 1.0, dim // 2, dtype=torch.float32, device=x.device)
    period = min_period * (max_period / min_period) ** fraction  # (dim/2,)
    angle = x.to(torch.float32)[:, None] * (2.0 * math.pi / period)[None]  # (B, dim/2)
    return torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1)
