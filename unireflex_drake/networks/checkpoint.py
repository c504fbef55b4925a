"""Backbone checkpoints: weights, normaliser and resolved config in one safetensors file.

A safetensors file holds named tensors and a str → str metadata table; nothing is unpickled on
load. The state dict (parameters and buffers: the normaliser, the world model's tokenizer) is
stored under its own names; ``metadata["unireflex_backbone"]`` is JSON::

    {"format_version": 1, "kind": "dp", "config": {...every config field...},
     "parameter_dtype": "float16" | "float32", "num_parameters": N, "info": {...caller's...},
     "content_sha256": "…"}

``content_sha256`` (checkpoint_digest.py) covers this metadata and every tensor's bytes: a file
damaged since it was written (a flipped bit in a weight, an edited value) is refused on load,
naming both digests. It is required: a file written before it existed is refused, with how to
add it (``python -m unireflex_drake.networks.upgrade_checkpoint``). Before a model is allocated,
its tensor names and shapes are derived from the metadata on the meta device and compared with
the file's, so metadata that lies about the sizes is a CheckpointError, not a huge allocation;
dtypes must match the model's (float16 for float32 storage allowed) and every float be finite.

``half=True`` stores the parameters in float16 (buffers stay float32: the normaliser keeps its
precision) and they are cast back to float32 on load. Files are written atomically (io.py) and
never replace an existing file unless ``overwrite=True``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Mapping

import safetensors
import safetensors.torch
import torch

from unireflex_drake.checkpoints import SHIPPED_CONTENT_DIGESTS
from unireflex_drake.io import atomic_write_bytes
from unireflex_drake.networks.checkpoint_digest import DIGEST_KEY, content_digest, with_digest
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
    except (TypeError, ValueError, AttributeError):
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
    return write_safetensors(path, FORMAT_KEY, meta, tensors)


def write_safetensors(path: Path, key: str, meta: Mapping[str, Any],
                      tensors: Mapping[str, torch.Tensor]) -> Path:
    """Write `tensors` with `meta` (and its content digest) as metadata[`key`], atomically."""
    meta = with_digest(meta, tensors)
    data = safetensors.torch.save(dict(tensors), metadata={key: json.dumps(meta, sort_keys=True)})
    return atomic_write_bytes(path, data)


def read_safetensors(path: str | Path, key: str, version: int, what: str,
                     required: Mapping[str, type] | None = None
                     ) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """(metadata[`key`] as JSON, tensors) of a safetensors file written with format `version`,
    its content digest verified and its `required` metadata entries of their types; `what` names
    the expected content in errors (e.g. "unireflex backbone checkpoint")."""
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
    stored = meta.get(DIGEST_KEY)
    actual = content_digest(meta, tensors)
    if not isinstance(stored, str):
        if actual not in SHIPPED_CONTENT_DIGESTS.values():
            raise CheckpointError(
                f"{path} has no content digest ({DIGEST_KEY!r}) and its content (sha256 "
                f"{actual}) is none of the shipped checkpoints': it was written before "
                f"checkpoints carried one, or it is a shipped file that was changed since. If you "
                f"trust the file, add its digest with "
                f"`python -m unireflex_drake.networks.upgrade_checkpoint {path}`")
    elif actual != stored:
        raise CheckpointError(f"{path} is damaged: the sha256 of its metadata and tensors is "
                              f"{actual}, the digest it was written with is {stored} (a bit or a "
                              f"value changed since it was written); restore or regenerate it")
    wrong = [f"{k} (expected a JSON {t.__name__}, found {type(meta.get(k)).__name__})"
             for k, t in (required or {}).items() if not isinstance(meta.get(k), t)]
    if wrong:
        raise CheckpointError(f"{path}: its {key!r} metadata lacks or mistypes " + ", ".join(wrong))
    return meta, tensors


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """(metadata, tensors) of a backbone checkpoint file, without building a model."""
    return read_safetensors(path, FORMAT_KEY, FORMAT_VERSION, "unireflex backbone checkpoint",
                            required={"kind": str, "config": dict})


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


def check_fit(own: Mapping[str, torch.Tensor], tensors: Mapping[str, torch.Tensor], path: Path,
              what: str) -> None:
    """CheckpointError listing every difference between a model's state `own` and `tensors`:
    names, shapes, dtypes (float16 may stand for float32) and non-finite values."""
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    common = sorted(set(own) & set(tensors))
    shapes = [f"{n}: checkpoint {tuple(tensors[n].shape)} vs model {tuple(own[n].shape)}"
              for n in common if tensors[n].shape != own[n].shape]
    if missing or unexpected or shapes:
        raise CheckpointError(f"{path} does not fit the {what}: missing tensors {_first(missing)}, "
                              f"unexpected tensors {_first(unexpected)}, shape differences "
                              f"{_first(shapes)}")
    dtypes = [f"{n}: checkpoint {tensors[n].dtype} vs model {own[n].dtype}" for n in common
              if tensors[n].dtype != own[n].dtype
              and not (tensors[n].dtype == torch.float16 and own[n].dtype == torch.float32)]
    if dtypes:
        raise CheckpointError(f"{path} does not fit the {what}: dtype differences {_first(dtypes)}")
    nonfinite = [f"{n} ({int((~torch.isfinite(tensors[n])).sum())} of {tensors[n].numel()})"
                 for n in common if tensors[n].is_floating_point() and not torch.isfinite(tensors[n]).all()]
    if nonfinite:
        raise CheckpointError(f"{path} has non-finite values in tensors {_first(nonfinite)}")


def _first(items: list[str], n: int = 6) -> str:
    """The list as text, cut after `n` entries (a lying width changes every tensor)."""
    return str(items) if len(items) <= n else f"{items[:n]} and {len(items) - n} more"


def check_fit_before_building(build: Callable[[], torch.nn.Module],
                              tensors: Mapping[str, torch.Tensor], path: Path, what: str) -> None:
    """check_fit against the module `build()` makes on the meta device (no memory allocated):
    metadata that lies about the sizes is refused before a model of those sizes exists."""
    try:
        with torch.device("meta"):
            shapes = build().state_dict()
    except (TypeError, ValueError, RuntimeError) as error:
        raise CheckpointError(f"{path}: the {what} its metadata describes cannot be built: "
                              f"{error}") from None
    check_fit(shapes, tensors, path, what)


def load_tensors(module: torch.nn.Module, tensors: Mapping[str, torch.Tensor], path: Path) -> None:
    """Copy `tensors` into `module` after check_fit (the error lists every difference)."""
    own = module.state_dict()
    check_fit(own, tensors, path, type(module).__name__)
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

    def build():
        return backbone_class(found_kind)(cfg, default_task=default_task)

    check_fit_before_building(build, tensors, path, _describe(found_kind, config))
    backbone = build()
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
