"""Exponential moving average of a model's weights (what Stage I saves and the policy runs).

The decay follows diffusion_policy's EMAModel: decay(step) = 1 − (1 + step)^(−power), capped at
max_decay, so the average forgets its random start quickly in short runs and slowly in long ones.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


class EMA:
    """``model`` is the averaged copy (eval mode, no gradients); ``update`` after each step."""

    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999):
        if not (power > 0 and 0 <= max_decay < 1):
            raise ValueError(f"need power > 0 and 0 <= max_decay < 1, got {power}, {max_decay}")
        self.power, self.max_decay = float(power), float(max_decay)
        self.model = copy.deepcopy(model).eval().requires_grad_(False)

    def decay(self, step: int) -> float:
        """The decay applied by the update after optimiser step `step` (0-based)."""
        return min(self.max_decay, max(0.0, 1.0 - (1.0 + step) ** -self.power))

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> None:
        d = self.decay(step)
        for avg, p in zip(self.model.parameters(), model.parameters()):
            avg.lerp_(p.detach(), 1.0 - d)
        for avg, b in zip(self.model.buffers(), model.buffers()):
            avg.copy_(b)  # buffers (normaliser, tokenizer) are not averaged
