"""Per-chunk inference time of each shipped backbone kind (CPU, batch 1, one torch thread).

    python benchmarks/backbone_latency.py [--checkpoints DIR] [--repeats 50]

Prints, per kind: parameters, K (calls of the final projection per chunk), median / p90 time
per sampled chunk, and its ratio to the scenario's latency L (the time ChunkPolicy assumes a
chunk takes; a ratio below 1 means the assumed latency covers the measured one). Untrained
default-width models are timed where no checkpoint is found (the time does not depend on the
weights).
"""

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from unireflex_drake.checkpoints import checkpoint_path
from unireflex_drake.controllers_config import ChunkPolicyConfig
from unireflex_drake.networks.checkpoint import load_checkpoint
from unireflex_drake.networks.registry import BACKBONES, make_backbone


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoints", default=None,
                        help="folder of {kind}.safetensors (default: the shipped checkpoints)")
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(1)
    latency = ChunkPolicyConfig().latency
    print(f"{'kind':8s} {'source':22s} {'params':>8s} {'K':>3s} {'median ms':>10s} {'p90 ms':>8s} "
          f"{'/ L':>6s}")
    for kind in BACKBONES:
        path = (checkpoint_path(kind) if args.checkpoints is None
                else Path(args.checkpoints) / f"{kind}.safetensors")
        model = (load_checkpoint(path, kind=kind, default_task=0) if path.exists()
                 else make_backbone(kind, default_task=0).eval())
        obs = torch.zeros(1, model.obs_dim)
        times = []
        with torch.inference_mode():
            for i in range(args.repeats + 3):
                start = time.perf_counter()
                model.sample_chunk(obs, torch.Generator().manual_seed(i))
                times.append(time.perf_counter() - start)
        times = np.array(times[3:]) * 1e3  # the first calls warm up
        params = sum(p.numel() for p in model.parameters())
        source = path.name if path.exists() else "untrained (defaults)"
        print(f"{kind:8s} {source:22s} {params / 1e6:7.2f}M {model.num_steps:3d} "
              f"{np.median(times):10.1f} {np.percentile(times, 90):8.1f} "
              f"{np.median(times) / 1e3 / latency:6.2f}")


if __name__ == "__main__":
    main()
