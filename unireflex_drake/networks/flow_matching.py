"""Flow matching as π0 uses it: x_t = t·ε + (1 − t)·x₀, velocity target u = ε − x₀, t ~ Beta(α, 1)
(noise at t = 1, data at t = 0), integrated by Euler steps from t = 1 to t = 0."""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

T_MIN, T_MAX = 0.001, 0.999  # π0 keeps t away from both ends during training


def sample_time(batch: int, alpha: float, generator: torch.Generator | None, like: Tensor) -> Tensor:
    """(B,) t ~ Beta(alpha, 1) scaled into [T_MIN, T_MAX] (inverse CDF: u^(1/alpha))."""
    u = torch.rand(batch, generator=generator, dtype=like.dtype, device=like.device)
    return T_MIN + (T_MAX - T_MIN) * u ** (1.0 / alpha)


def interpolate(x0: Tensor, noise: Tensor, t: Tensor) -> tuple[Tensor, Tensor]:
    """x0, noise (B, ..., D), t (B,) -> (x_t, u) with x_t = t ε + (1 − t) x₀ and u = ε − x₀."""
    tt = t.reshape(-1, *([1] * (x0.ndim - 1)))
    return tt * noise + (1 - tt) * x0, noise - x0


def euler(velocity: Callable[[Tensor, float], Tensor], x: Tensor, steps: int) -> Tensor:
    """Integrate dx/dt = velocity(x, t) from t = 1 (x = noise) to t = 0 in `steps` Euler steps."""
    dt = 1.0 / steps
    for i in range(steps):
        t = 1.0 - i * dt  # 1, 1 − dt, …, dt: the last step is the one closest to the data (k → 0)
        x = x - dt * velocity(x, t)
    return x
