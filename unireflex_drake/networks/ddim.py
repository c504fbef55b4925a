"""DDPM noise schedule (training) and deterministic DDIM steps (sampling), ε-prediction.

As diffusion_policy configures diffusers' schedulers: ``squaredcos_cap_v2`` betas over
``num_train_timesteps`` (100), DDIM with ``num_inference_steps`` (K = 20) "leading" timesteps
[95, 90, …, 0], η = 0, the final step to ᾱ = 1. x̂₀ is clipped to ±``clip_sample`` (normalised
units; actions are standardised, not scaled to [-1, 1], so the bound is a few std).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def squaredcos_betas(num_train_timesteps: int, max_beta: float = 0.999) -> Tensor:
    """(N,) float64 betas of the cosine schedule (Nichol & Dhariwal), capped at `max_beta`."""
    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    n = num_train_timesteps
    return torch.tensor([min(1 - alpha_bar((i + 1) / n) / alpha_bar(i / n), max_beta) for i in range(n)],
                        dtype=torch.float64)


class DDIMSchedule:
    """ᾱ_k for k in [0, num_train_timesteps), the DDIM timesteps, and the two update rules."""

    def __init__(self, num_train_timesteps: int = 100, num_inference_steps: int = 20,
                 clip_sample: float | None = 5.0):
        if not 1 <= num_inference_steps <= num_train_timesteps:
            raise ValueError(f"need 1 <= num_inference_steps ({num_inference_steps}) <= "
                             f"num_train_timesteps ({num_train_timesteps})")
        self.num_train_timesteps, self.num_inference_steps = num_train_timesteps, num_inference_steps
        self.clip_sample = clip_sample
        self.alphas_cumprod = torch.cumprod(1.0 - squaredcos_betas(num_train_timesteps), 0)  # (N,) f64
        ratio = num_train_timesteps // num_inference_steps
        self.timesteps = (torch.arange(num_inference_steps) * ratio).flip(0)  # (K,) int64, descending
        self.step_ratio = ratio

    def add_noise(self, x0: Tensor, noise: Tensor, k: Tensor) -> Tensor:
        """Forward process: x0, noise (B, T, A), k (B,) -> x_k = √ᾱ_k x0 + √(1−ᾱ_k) ε."""
        ab = self.alphas_cumprod.to(x0.device)[k].to(x0.dtype)[:, None, None]  # (B, 1, 1)
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def step(self, eps: Tensor, k: int, x: Tensor) -> Tensor:
        """One DDIM step (η = 0) from timestep k with predicted noise eps -> x at k − step_ratio."""
        ab = float(self.alphas_cumprod[k])
        prev = k - self.step_ratio
        ab_prev = float(self.alphas_cumprod[prev]) if prev >= 0 else 1.0
        x0 = (x - math.sqrt(1 - ab) * eps) / math.sqrt(ab)  # (B, T, A)
        if self.clip_sample is not None:
            x0 = x0.clamp(-self.clip_sample, self.clip_sample)
        return math.sqrt(ab_prev) * x0 + math.sqrt(1 - ab_prev) * eps
