"""The backbone kinds by name (what ``--kind`` and a checkpoint's ``kind`` refer to)."""

from __future__ import annotations

from typing import Any, Mapping

from unireflex_drake.networks.diffusion_unet import DiffusionUnetBackbone
from unireflex_drake.networks.flow_expert import FlowExpertBackbone
from unireflex_drake.networks.force_aware import ForceVlaBackbone, TaVlaBackbone
from unireflex_drake.networks.generative_backbone import BackboneConfig, GenerativeBackbone
from unireflex_drake.networks.reactive_diffusion import ReactiveDiffusionBackbone
from unireflex_drake.networks.world_action import WorldActionBackbone

BACKBONES: dict[str, type[GenerativeBackbone]] = {
    "dp": DiffusionUnetBackbone,  # DP-style: 1-D conv U-Net, ε-prediction, DDIM (K = 20)
    "flow": FlowExpertBackbone,  # π0-style: transformer action expert, flow matching (K = 10)
    "wam": WorldActionBackbone,  # DreamZero-style world-action model, flow matching (K = 8)
    # the monolithic force-aware baselines (Table 1's passive rows; no reflex, fixed impedance)
    "forcevla": ForceVlaBackbone,  # π0-style + a wrist-wrench-history token
    "tavla": TaVlaBackbone,  # π0-style + a joint-torque-history token, future torque auxiliary
    "rdp": ReactiveDiffusionBackbone,  # latent diffusion + a force-conditioned GRU decoder
}
# The kinds that take force in their observation (``force_aware.force_input``): run without a
# reflex.
FORCE_AWARE = tuple(k for k, cls in BACKBONES.items() if hasattr(cls.config_class, "force_signal"))


def backbone_class(kind: str) -> type[GenerativeBackbone]:
    if kind not in BACKBONES:
        raise ValueError(f"unknown backbone kind {kind!r}; known kinds: {sorted(BACKBONES)}")
    return BACKBONES[kind]


def make_config(kind: str, overrides: Mapping[str, Any] | None = None) -> BackboneConfig:
    """The default config of `kind` with `overrides` (unknown fields raise, naming them)."""
    cls = backbone_class(kind).config_class
    return cls.from_dict({**cls().to_dict(), **(overrides or {})})


def make_backbone(kind: str, overrides: Mapping[str, Any] | None = None,
                  default_task: int | None = None) -> GenerativeBackbone:
    """A freshly initialised backbone of `kind` (widths etc. from `overrides`)."""
    return backbone_class(kind)(make_config(kind, overrides), default_task=default_task)
