"""Reflex checkpoints: a ReflexGRU's weights, normaliser and sizes, bound to one frozen backbone.

A reflex reads one backbone's latent z, so its file records which backbone it was trained on:
its kind, latent width H, horizon T_slow and a digest of its weights (``backbone_digest``).
``load_reflex(path, backbone)`` refuses another backbone with a message naming both. The
safetensors metadata ``"unireflex_reflex"`` is JSON::

    {"format_version": 2, "dims": {...ReflexGRU constructor arguments...},
     "backbone": {"kind": "dp", "latent_dim": 64, "horizon": 16, "digest": "…"},
     "contract": {...ReflexGRU.contract: rates, latency, chunk refresh, feedback, gate...},
     "parameter_dtype": "float16" | "float32", "num_parameters": N, "info": {...caller's...},
     "content_sha256": "…"}

As for backbone checkpoints (checkpoint.py), ``content_sha256`` is required and verified on
read, and the sizes in ``dims`` are checked against the tensors before a network is allocated.

Format 2 is the reflex of ``Δx, F_ref, Φ_K`` outputs on the ``reflex_feedback.FEEDBACK``
layout; a format-1 file (x_reflex outputs on a wrench/pose/velocity feedback) is refused,
named, with how to regenerate.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Mapping

import torch

from unireflex_drake.networks.checkpoint import (
    CheckpointError, check_fit_before_building, half_state_dict, load_tensors, read_safetensors,
    write_safetensors)
from unireflex_drake.networks.reflex_gru import ReflexGRU

FORMAT_KEY = "unireflex_reflex"
FORMAT_VERSION = 2


def backbone_digest(backbone: torch.nn.Module) -> str:
    """sha256 of a backbone's state dict as float32 (names, shapes, values): the same for a model
    and for the same weights loaded back from a float16 or float32 checkpoint of it."""
    h = hashlib.sha256()
    for name, value in sorted(backbone.state_dict().items()):
        value = value.detach().to("cpu")
        if value.is_floating_point():
            value = value.to(torch.float32)
        h.update(f"{name}{tuple(value.shape)}{value.dtype}".encode())
        h.update(value.contiguous().numpy().tobytes())
    return h.hexdigest()


def describe_backbone(backbone: torch.nn.Module) -> dict[str, Any]:
    """What a reflex checkpoint records of its backbone."""
    return {"kind": getattr(backbone, "kind", type(backbone).__name__),
            "latent_dim": int(backbone.latent_dim), "horizon": int(backbone.horizon),
            "digest": backbone_digest(backbone)}


def save_reflex(reflex: ReflexGRU, backbone: torch.nn.Module, path: str | Path, half: bool = False,
                overwrite: bool = False, info: Mapping[str, Any] | None = None) -> Path:
    """Write `reflex` (trained on `backbone`'s z) to `path` (.safetensors), atomically; an
    existing file is replaced only with `overwrite`."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    if (reflex.latent_dim, reflex.horizon) != (backbone.latent_dim, backbone.horizon):
        raise CheckpointError(f"reflex (H = {reflex.latent_dim}, T_slow = {reflex.horizon}) does not "
                              f"fit backbone (H = {backbone.latent_dim}, T_slow = {backbone.horizon})")
    meta = {"format_version": FORMAT_VERSION, "dims": reflex.dims,
            "backbone": describe_backbone(backbone), "contract": reflex.contract,
            "parameter_dtype": "float16" if half else "float32",
            "num_parameters": sum(p.numel() for p in reflex.parameters()), "info": dict(info or {})}
    return write_safetensors(path, FORMAT_KEY, meta, half_state_dict(reflex, half))


def read_reflex(path: str | Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """(metadata, tensors) of a reflex checkpoint, without building the network."""
    return read_safetensors(path, FORMAT_KEY, FORMAT_VERSION, "unireflex reflex checkpoint",
                            required={"dims": dict, "backbone": dict, "contract": dict})


def check_reflex_fits(meta: Mapping[str, Any], backbone: torch.nn.Module, path: str | Path,
                      allow_other_weights: bool = False) -> None:
    """Raise CheckpointError unless the reflex of `meta` was trained on `backbone` (kind, H,
    T_slow and, unless `allow_other_weights`, the very weights)."""
    theirs, mine = meta["backbone"], describe_backbone(backbone)
    differ = [f"{k}: trained on {theirs.get(k)!r}, given {mine[k]!r}"
              for k in ("kind", "latent_dim", "horizon") if theirs.get(k) != mine[k]]
    if differ:
        raise CheckpointError(f"{path} is a reflex for a {theirs.get('kind')!r} backbone with H = "
                              f"{theirs.get('latent_dim')}, T_slow = {theirs.get('horizon')}; the given "
                              f"backbone differs: " + "; ".join(differ))
    if not allow_other_weights and theirs.get("digest") != mine["digest"]:
        raise CheckpointError(f"{path} was trained on another {mine['kind']!r} backbone (weights digest "
                              f"{str(theirs.get('digest'))[:12]}…, given {mine['digest'][:12]}…): its z "
                              f"would mean something else; retrain the reflex (Stage II) or pass "
                              f"allow_other_weights=True")


def load_reflex(path: str | Path, backbone: torch.nn.Module | None = None,
                fast_steps_per_action: float | None = None,
                allow_other_weights: bool = False) -> ReflexGRU:
    """Build the ReflexGRU a checkpoint describes and load it (float32, eval mode).

    With `backbone`, the checkpoint must have been trained on it (``check_reflex_fits``); with
    `fast_steps_per_action` (action period / reflex period of the scenario), its rate must match."""
    path = Path(path)
    meta, tensors = read_reflex(path)
    if backbone is not None:
        check_reflex_fits(meta, backbone, path, allow_other_weights)
    dims = meta["dims"]
    check_fit_before_building(lambda: ReflexGRU(**dims), tensors, path,
                              f"ReflexGRU of its metadata's sizes {dims}")
    reflex = ReflexGRU(**dims)
    if fast_steps_per_action is not None and abs(reflex.fast_steps_per_action - fast_steps_per_action) > 1e-9:
        raise CheckpointError(f"{path} was trained with {reflex.fast_steps_per_action:g} reflex steps "
                              f"per action; the scenario's rates give {fast_steps_per_action:g} "
                              f"(controllers.policy.action_period / controllers.reflex.period)")
    load_tensors(reflex, tensors, path)
    reflex.contract = dict(meta["contract"])
    return reflex.eval()
