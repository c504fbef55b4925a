"""The monolithic force-aware baselines of paper Table 1: π0-style experts with force in their
input, trained end to end on the demonstrations and run under fixed impedance (no reflex).

- ForceVLA-style (``forcevla``): the wrist wrench history becomes one *force token* of the
  prefix, beside the task's and the observation's tokens.
- TA-VLA-style (``tavla``): the joint-torque history becomes that token, and an auxiliary head
  on the action tokens predicts the torque after each action step (the future torque).

Observation (obs_dim = OBS_DIM + force_history·C)::

    [padded observation (OBS_DIM, conditioning.py), s(t − (n−1)·Δ) (C), …, s(t − Δ) (C), s(t) (C)]

with n = ``force_history`` samples Δ = ``force_period`` apart, oldest first, of the signal s
named by ``force_signal`` (``FORCE_SIGNALS``: its C channels):

- ``wrench`` (12): [left, right] compensated wrist wrench [τ(3); f(3)], world frame, about the
  flange point (the station's ``{arm}.wrench``);
- ``joint_torque`` (14): [left, right] external joint torque τ_ext = J(q)ᵀ·wrench (7 each): what
  an arm's joint torque sensors read once its own dynamics are taken out.

Everything else (flow matching, K = 10 Euler steps, z = W_out's input) is ``flow_expert``'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, NamedTuple

import torch
from torch import Tensor, nn

from unireflex_drake.networks.conditioning import OBS_DIM
from unireflex_drake.networks.flow_expert import FlowExpertBackbone, FlowExpertConfig
from unireflex_drake.networks.generative_backbone import masked_mse

FORCE_SIGNALS = {"wrench": 12, "joint_torque": 14}  # name -> channels C per sample (both arms)


class ForceInput(NamedTuple):
    """What a force-aware backbone's observation ends with: `history` samples of `signal`,
    `period` seconds apart."""

    signal: str
    history: int
    period: float

    @property
    def size(self) -> int:
        return self.history * FORCE_SIGNALS[self.signal]


def force_input(backbone) -> ForceInput | None:
    """The force input `backbone` observes (a config with ``force_signal``, ``force_history``,
    ``force_period``: these baselines and ``reactive_diffusion``'s), or None (a vision-only
    backbone)."""
    config = getattr(backbone, "config", None)
    if getattr(config, "force_signal", None) is None:
        return None
    return ForceInput(config.force_signal, config.force_history, config.force_period)


def validate_force_fields(config) -> None:
    """Raise ValueError naming the value unless `config`'s force input is a known signal, its
    observation ends with it (obs_dim = OBS_DIM + force_history·C) and force_period > 0."""
    if config.force_signal not in FORCE_SIGNALS:
        raise ValueError(f"force_signal must be one of {sorted(FORCE_SIGNALS)}, got "
                         f"{config.force_signal!r}")
    C = FORCE_SIGNALS[config.force_signal]
    if config.obs_dim != OBS_DIM + config.force_history * C:
        raise ValueError(f"obs_dim = {config.obs_dim} must be OBS_DIM + force_history·C = "
                         f"{OBS_DIM} + {config.force_history}·{C} = "
                         f"{OBS_DIM + config.force_history * C} for force_signal {config.force_signal!r}")
    if not config.force_period > 0:
        raise ValueError(f"force_period must be > 0 s, got {config.force_period}")


@dataclass(frozen=True)
class ForceAwareConfig(FlowExpertConfig):
    """A π0-style expert's settings plus its force input (module docstring)."""

    force_signal: str = "wrench"
    force_history: int = 5  # n samples
    force_period: float = 0.02  # Δ [s] between them (a whole number of the 10 ms log period)
    future_force_weight: float = 0.0  # weight of the future-signal loss (0: no auxiliary head)
    obs_dim: int = OBS_DIM + 5 * FORCE_SIGNALS["wrench"]

    @property
    def force_dim(self) -> int:
        """The force history's entries at the end of the observation: n·C."""
        return self.force_history * FORCE_SIGNALS[self.force_signal]

    def validate(self) -> None:
        super().validate()
        validate_force_fields(self)
        if not self.future_force_weight >= 0:
            raise ValueError(f"future_force_weight must be >= 0, got {self.future_force_weight}")


@dataclass(frozen=True)
class TaVlaConfig(ForceAwareConfig):
    force_signal: str = "joint_torque"
    future_force_weight: float = 0.1
    obs_dim: int = OBS_DIM + 5 * FORCE_SIGNALS["joint_torque"]


class ForceVlaBackbone(FlowExpertBackbone):
    """ForceVLA-style: a π0-style expert with a force token (module docstring); z as π0's,
    (B, T, H). ``force_input(self)``: what the diagram must feed it."""

    kind = "forcevla"
    config_class = ForceAwareConfig

    def __init__(self, config: ForceAwareConfig | None = None, default_task: int | None = None):
        super().__init__(config or self.config_class(), default_task)
        c, W = self.config, self.config.width
        self.channels = FORCE_SIGNALS[c.force_signal]
        self.force_proj = nn.Sequential(nn.Linear(c.force_dim, W), nn.SiLU(), nn.Linear(W, W))
        # the signal after each action step, from that step's action token (the future torque)
        self.future_force_proj = nn.Linear(W, self.channels) if c.future_force_weight > 0 else None

    @property
    def base_obs_dim(self) -> int:
        return self.config.obs_dim - self.config.force_dim

    @property
    def prefix_length(self) -> int:
        return self.config.obs_tokens + 2  # task, observation, force

    def _prefix_tokens(self, obs: Tensor, task: Tensor) -> Tensor:
        force = self.force_proj(obs[:, self.base_obs_dim:])  # (B, W): the force token
        return torch.cat([super()._prefix_tokens(obs, task), force[:, None]], dim=1)  # (B, P, W)

    def future_obs_offsets(self) -> tuple[int, ...]:
        """With the auxiliary head: the observation 1..T action steps ahead (its last C
        entries are the signal there)."""
        return tuple(range(1, self.horizon + 1)) if self.future_force_proj is not None else ()

    def _loss(self, obs, task, action, mask, generator, batch: Mapping[str, Tensor]):
        loss, h = self._flow_loss(obs, task, action, mask, generator)
        if self.future_force_proj is None:
            return loss
        C = self.channels
        future = (batch["future_obs"][..., -C:] - self.obs_mean[-C:]) / self.obs_std[-C:]  # (B, T, C)
        aux = masked_mse(self.future_force_proj(h), future, batch["future_obs_mask"])
        return loss + self.config.future_force_weight * aux


class TaVlaBackbone(ForceVlaBackbone):
    """TA-VLA-style: the joint-torque history as the force token and the future torque as an
    auxiliary output (module docstring)."""

    kind = "tavla"
    config_class = TaVlaConfig
