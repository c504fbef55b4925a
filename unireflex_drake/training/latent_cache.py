"""The frozen backbone's latent z for every Stage II window, sampled once and cached on disk.

``sample_latents`` runs the backbone (eval mode, no gradients) on each window's observation and
keeps the hooked z (B, T_slow, H) of the final denoising/integration step (networks.latent_hook),
in batches whose noise depends only on (seed, batch index). ``cached_latents`` stores the result
in a safetensors file whose name carries a key over everything z depends on (the backbone's
weights digest, the windows' observations and tasks, the seed and batch size), so Stage II epochs
never run the backbone again and a changed input never reuses a stale cache. The file also
holds the sha256 of z (``z_sha256``): a cache damaged since it was written is refused, naming
both digests; one written before the digest existed is a cache miss (sampled again).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import safetensors
import safetensors.torch
import torch
from tqdm import tqdm

from unireflex_drake.dataset.store import array_digest
from unireflex_drake.io import atomic_write_bytes
from unireflex_drake.networks.reflex_checkpoint import backbone_digest
from unireflex_drake.training.seeds import derive_seed

CACHE_KEY = "unireflex_latents"
DIGEST_KEY = "z_sha256"


def sample_latents(backbone: torch.nn.Module, obs: np.ndarray, task: np.ndarray, seed: int = 0,
                   batch_size: int = 256, progress: bool = True) -> np.ndarray:
    """obs (W, obs_dim), task (W,) -> z (W, T_slow, H) float32, the backbone left untouched."""
    backbone.eval()
    out = np.empty((len(obs), backbone.horizon, backbone.latent_dim), dtype=np.float32)
    starts = range(0, len(obs), batch_size)
    with torch.inference_mode():
        for b, s in enumerate(tqdm(starts, disable=not progress, desc=f"latents {backbone.kind}",
                                   unit="batch", dynamic_ncols=True)):
            x = torch.from_numpy(np.ascontiguousarray(obs[s:s + batch_size], dtype=np.float32))
            t = torch.from_numpy(np.ascontiguousarray(task[s:s + batch_size], dtype=np.int64))
            _, z = backbone.sample_chunk(x, torch.Generator().manual_seed(derive_seed(seed, b)), task=t)
            out[s:s + len(x)] = z.to(torch.float32).numpy()
    return out


def cache_key(backbone: torch.nn.Module, obs: np.ndarray, task: np.ndarray, seed: int,
              batch_size: int) -> str:
    h = hashlib.sha256(json.dumps({"backbone": backbone_digest(backbone), "obs": array_digest(obs),
                                   "task": array_digest(task), "seed": int(seed),
                                   "batch_size": int(batch_size)}, sort_keys=True).encode())
    return h.hexdigest()


def cached_latents(backbone: torch.nn.Module, obs: np.ndarray, task: np.ndarray, cache_dir: str | Path,
                   seed: int = 0, batch_size: int = 256, progress: bool = True) -> tuple[np.ndarray, Path]:
    """(z (W, T, H), the cache file): read from `cache_dir` when a file of this key exists, else
    sampled and written there atomically."""
    key = cache_key(backbone, obs, task, seed, batch_size)
    path = Path(cache_dir) / f"latents-{backbone.kind}-{key[:16]}.safetensors"
    shape = (len(obs), backbone.horizon, backbone.latent_dim)
    if path.is_file():
        try:
            with safetensors.safe_open(str(path), framework="pt") as f:
                meta = f.metadata() or {}
                z = f.get_tensor("z").numpy()
        except safetensors.SafetensorError as error:
            raise ValueError(f"{path} is not a readable latent cache ({error}); delete it to "
                             f"resample") from None
        if meta.get(CACHE_KEY) != key or tuple(z.shape) != shape or z.dtype != np.float32:
            raise ValueError(f"{path} holds latents of another key, shape or dtype ({tuple(z.shape)} "
                             f"{z.dtype} vs {shape} float32); delete it to resample")
        if DIGEST_KEY in meta:
            actual = array_digest(z)
            if actual != meta[DIGEST_KEY]:
                raise ValueError(f"{path} is damaged: the sha256 of its latents is {actual}, the "
                                 f"digest it was written with is {meta[DIGEST_KEY]}; delete it to "
                                 f"resample")
            return z, path
    z = sample_latents(backbone, obs, task, seed, batch_size, progress)
    atomic_write_bytes(path, safetensors.torch.save(
        {"z": torch.from_numpy(z)}, metadata={CACHE_KEY: key, DIGEST_KEY: array_digest(z)}))
    return z, path
