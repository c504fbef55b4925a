"""Adds the content digest to checkpoints written before it existed, changing no tensor.

    python -m unireflex_drake.networks.upgrade_checkpoint FILE [FILE ...]

For each backbone or reflex checkpoint without ``content_sha256`` (checkpoint_digest.py): the
digest of its metadata and tensors is added to its metadata, the new file is read back and
its tensors compared with the old ones byte for byte (names, dtypes, shapes, bytes) and its
other metadata entry for entry, and only then does it replace the old file (atomically). A file
that already has a digest is verified instead. The digest vouches for the file as it is now:
upgrade only files you trust (it cannot tell whether they were damaged before).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import safetensors
import safetensors.torch
import torch

from unireflex_drake.io import atomic_write_bytes
from unireflex_drake.networks import checkpoint, reflex_checkpoint
from unireflex_drake.networks.checkpoint import CheckpointError
from unireflex_drake.networks.checkpoint_digest import DIGEST_KEY, with_digest

FORMATS = {checkpoint.FORMAT_KEY: checkpoint.FORMAT_VERSION,
           reflex_checkpoint.FORMAT_KEY: reflex_checkpoint.FORMAT_VERSION}


def _bits(tensors: dict[str, torch.Tensor]) -> dict[str, tuple]:
    return {n: (str(t.dtype), tuple(t.shape), t.contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
            for n, t in tensors.items()}


def upgrade(path: str | Path) -> str:
    """Add the digest to `path` (see the module docstring); returns what was done."""
    path = Path(path)
    with safetensors.safe_open(str(path), framework="pt") as f:
        table = dict(f.metadata() or {})
        tensors = {name: f.get_tensor(name) for name in f.keys()}
    key = next((k for k in FORMATS if k in table), None)
    if key is None:
        raise CheckpointError(f"{path} is not a unireflex checkpoint (no {sorted(FORMATS)} metadata)")
    meta = json.loads(table[key])
    if meta.get("format_version") != FORMATS[key]:
        raise CheckpointError(f"{path} has {key} format version {meta.get('format_version')!r}; "
                              f"this code upgrades version {FORMATS[key]}")
    if DIGEST_KEY in meta:
        checkpoint.read_safetensors(path, key, FORMATS[key], key)  # raises if it does not match
        return f"{path}: has a content digest already, and it matches"
    table[key] = json.dumps(with_digest(meta, tensors), sort_keys=True)
    data = safetensors.torch.save(tensors, metadata=table)
    again = safetensors.torch.load(data)
    new_meta = json.loads(_metadata(data)[key])
    if _bits(again) != _bits(tensors) or {k: v for k, v in new_meta.items() if k != DIGEST_KEY} != meta:
        raise CheckpointError(f"{path}: the re-serialised file differs from the original; left unchanged")
    atomic_write_bytes(path, data)
    checkpoint.read_safetensors(path, key, FORMATS[key], key)  # the digest verifies on a real read
    return f"{path}: added {DIGEST_KEY} {new_meta[DIGEST_KEY][:16]}…; {len(tensors)} tensors bit-identical"


def _metadata(data: bytes) -> dict[str, str]:
    """The metadata table of a serialised safetensors file (its JSON header's __metadata__)."""
    size = int.from_bytes(data[:8], "little")
    return json.loads(data[8:8 + size]).get("__metadata__", {})


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+")
    args = parser.parse_args(argv)
    for name in args.files:
        try:
            print(upgrade(name))
        except (CheckpointError, OSError, ValueError, safetensors.SafetensorError) as error:
            print(f"upgrade_checkpoint: error: {error}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
