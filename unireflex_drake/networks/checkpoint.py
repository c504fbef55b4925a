"""Backbone checkpoints: weights, normaliser and resolved config in one safetensors file.

A safetensors file holds named tensors and a str → str metadata table; nothing is unpickled on
load. The state dict (parameters and buffers: the normaliser, the world model's tokenizer) is
stored under its own names; ``metadata["unireflex_backbone"]`` is JSON::

    {"format_version": 1, "kind": "dp", "config": {...every config field...},
     "parameter_dtype": "float16" | "float32", "num_parameters": N, "info": {...caller's...}}

``half=True`` stores the parameters in float16 (buffers stay float32: the normaliser keeps its
precision) and they are cast back to float32 on load. Files are written atomically (io.py) and
never replace an existing file unless ``overwrite=True``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import safetensors
import safetensors.torch
import torch

from unireflex_drake.io import atomic_write_bytes
from unireflex_drake.networks.generative_backbone import GenerativeBackbone
from unireflex_drake.networks.registry import BACKBONES, backbone_class, make_config

FORMAT_KEY = "unireflex_backbone"
FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that does not fit what is asked of it (kind, config, tensor names or shapes)."""


def _describe(kind: str, config: Mapping[str, Any]) -> str:
    """e.g. "kind 'dp' (latent width H = 64)"."""
    try:
        width = make_config(kind, config).latent_dim
    except ValueError:
        width = "?"
    return f"kind {kind!r} (latent width H = {width})"


def save_checkpoint(backbone: GenerativeBackbone, path: str | Path, half: bool = False,
                    overwrite: bool = False, info: Mapping[str, Any] | None = None) -> Path:
    """Write `backbone` to `path` (.safetensors); `info` (JSON-able) is stored beside the config."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    tensors = half_state_dict(backbone, half)
    meta = {"format_version": FORMAT_VERSION, "kind": backbone.kind,
            "config": backbone.config.to_dict(),
            "parameter_dtype": "float16" if half else "float32",
            "num_parameters": sum(p.numel() for p in backbone.parameters()),
            "info": dict(info or {})}
    data = safetensors.torch.save(tensors, metadata={FORMAT_KEY: json.dumps(meta, sort_keys=True)})
    return atomic_write_bytes(path, data)


def read_safetensors(path: str | Path, key: str, version: int,
                     what: str) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """(metadata[`key`] as JSON, tensors) of a safetensors file written with format `version`;
    `what` names the expected content in errors (e.g. "unireflex backbone checkpoint")."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        with safetensors.safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get(key)
            tensors = {name: f.get_tensor(name) for name in f.keys()}
    except safetensors.SafetensorError as error:
        raise CheckpointError(f"{path} is not a readable safetensors file: {error}") from None
    if raw is None:
        raise CheckpointError(f"{path} is a safetensors file but not a {what} (no {key!r} metadata)")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path}: its {key!r} metadata is not JSON ({error}); the file is "
                              f"damaged") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: its {key!r} metadata is a JSON {type(meta).__name__}, "
                              f"expected an object")
    if meta.get("format_version") != version:
        raise CheckpointError(f"{path} has {what} format version {meta.get('format_version')!r}; "
                              f"this code reads version {version}")
    return meta, tensors


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """(metadata, tensors) of a backbone checkpoint file, without building a model."""
    return read_safetensors(path, FORMAT_KEY, FORMAT_VERSION, "unireflex backbone checkpoint")


def half_state_dict(module: torch.nn.Module, half: bool) -> dict[str, torch.Tensor]:
    """CPU copies of `module`'s state dict; with `half`, floating parameters in float16 (buffers,
    e.g. normalisers, keep their dtype). Raises CheckpointError where float16 overflows."""
    buffers = {name for name, _ in module.named_buffers()}
    tensors = {}
    for name, value in module.state_dict().items():
        value = value.detach().to("cpu").contiguous()
        if half and name not in buffers and value.is_floating_point():
            finite = torch.isfinite(value).all()
            value = value.to(torch.float16)
            if finite and not torch.isfinite(value).all():
                raise CheckpointError(f"tensor {name!r} overflows float16; save with half=False")
        tensors[name] = value.clone()
    return tensors


def load_tensors(module: torch.nn.Module, tensors: Mapping[str, torch.Tensor], path: Path) -> None:
    """Copy `tensors` into `module` after checking names and shapes (error lists every difference)."""
    own = module.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    shapes = sorted(f"{n}: checkpoint {tuple(tensors[n].shape)} vs model {tuple(own[n].shape)}"
                    for n in set(own) & set(tensors) if tensors[n].shape != own[n].shape)
    if missing or unexpected or shapes:
        raise CheckpointError(f"{path} does not fit the {type(module).__name__}: missing tensors "
                              f"{missing}, unexpected tensors {unexpected}, shape differences {shapes}")
    with torch.no_grad():
        for name, value in own.items():
            value.copy_(tensors[name].to(value.dtype))


def load_checkpoint(path: str | Path, kind: str | None = None,
                    expect: Mapping[str, Any] | None = None,
                    default_task: int | None = None) -> GenerativeBackbone:
    """Build the backbone a checkpoint describes and load its weights (float32, eval mode).

    `kind` and `expect` (config fields, e.g. {"width": 128}, or "latent_dim") are checked first:
    a mismatch raises CheckpointError naming the expected and the found values."""
    path = Path(path)
    meta, tensors = read_checkpoint(path)
    found_kind, config = meta["kind"], meta["config"]
    if found_kind not in BACKBONES:
        raise CheckpointError(f"{path} has unknown backbone kind {found_kind!r}; known: {sorted(BACKBONES)}")
    if kind is not None and kind != found_kind:
        raise CheckpointError(f"{path} is a checkpoint of {_describe(found_kind, config)}; expected "
                              f"kind {kind!r}")
    try:
        cfg = make_config(found_kind, config)
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: its {found_kind!r} config does not validate: {error}") from None
    differ = [f"{k}: expected {v!r}, found {getattr(cfg, k, config.get(k, 'absent'))!r}"
              for k, v in (expect or {}).items()
              if _plain(getattr(cfg, k, config.get(k, "absent"))) != _plain(v)]
    if differ:
        raise CheckpointError(f"{path} ({_describe(found_kind, config)}) differs from what was "
                              f"expected: " + "; ".join(differ))
    backbone = backbone_class(found_kind)(cfg, default_task=default_task)
    load_tensors(backbone, tensors, path)
    return backbone.eval()


def load_into(backbone: GenerativeBackbone, path: str | Path) -> GenerativeBackbone:
    """Load a checkpoint's weights into an existing `backbone`, refusing another kind or config
    (the message names both: the model's and the checkpoint's)."""
    path = Path(path)
    meta, tensors = read_checkpoint(path)
    if meta["kind"] != backbone.kind:
        raise CheckpointError(f"{path} is a checkpoint of {_describe(meta['kind'], meta['config'])}; "
                              f"the model is {_describe(backbone.kind, backbone.config.to_dict())}")
    mine, theirs = backbone.config.to_dict(), meta["config"]
    differ = sorted(k for k in set(mine) | set(theirs) if mine.get(k, "absent") != theirs.get(k, "absent"))
    if differ:
        raise CheckpointError(
            f"{path} ({_describe(meta['kind'], theirs)}) has another config than the model "
            f"({_describe(backbone.kind, mine)}): " + "; ".join(
                f"{k}: checkpoint {theirs.get(k, 'absent')!r} vs model {mine.get(k, 'absent')!r}"
                for k in differ))
    load_tensors(backbone, tensors, path)
    return backbone


def _plain(value):
    return list(value) if isinstance(value, tuple) else value
