"""A checkpoint's content digest: sha256 of its metadata and of every tensor, stored in the file.

safetensors checks a file's structure (a truncated file, offsets that do not add up) but not its
values: a flipped bit in a weight loads as a wrong weight. ``content_digest`` hashes the
metadata (less the digest itself, as canonical JSON) and each tensor in name order (name, dtype,
shape, bytes); the writer stores it under DIGEST_KEY and the reader recomputes and compares it,
so a change to any value since the file was written is found on load.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Mapping

import torch

DIGEST_KEY = "content_sha256"


def content_digest(meta: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]) -> str:
    """sha256 (hex) of `meta` without DIGEST_KEY and of `tensors` (sorted names, dtype, shape,
    bytes)."""
    h = hashlib.sha256(json.dumps({k: v for k, v in meta.items() if k != DIGEST_KEY},
                                  sort_keys=True).encode())
    for name in sorted(tensors):
        value = tensors[name].detach().to("cpu").contiguous()
        h.update(f"\0{name}\0{value.dtype}\0{tuple(value.shape)}\0".encode())
        h.update(value.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def with_digest(meta: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]) -> dict[str, Any]:
    """`meta` as JSON reads it back (tuples as lists), with its content digest added."""
    plain = json.loads(json.dumps({k: v for k, v in meta.items() if k != DIGEST_KEY}))
    return {**plain, DIGEST_KEY: content_digest(plain, tensors)}
