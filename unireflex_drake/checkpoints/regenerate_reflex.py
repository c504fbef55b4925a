"""Regenerates the shipped reflex checkpoints (Stage II on each shipped backbone).

    python -m unireflex_drake.checkpoints.regenerate_reflex [--data data/demos.zarr]
        [--epochs 20] [--kinds dp flow wam] [--threads 2] [--overwrite]

For each kind: Stage II (training/stage2.py, seeded) on every task of `data` — the dataset the
backbones were trained on (``regenerate`` collects it) — on top of the frozen shipped backbone,
written in half precision as ``reflex_{kind}.safetensors`` beside it (refused if one is there
already, unless `--overwrite`). The latents are cached in ``data/cache``. Prints each reflex's
test-split metrics.
"""

import argparse
import json
import os
from pathlib import Path

from unireflex_drake.checkpoints import HERE, checkpoint_path, reflex_checkpoint_path


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/demos.zarr")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--kinds", nargs="+", default=["dp", "flow", "wam"])
    parser.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--overwrite", action="store_true", help="replace existing checkpoints")
    args = parser.parse_args(argv)

    import torch

    from unireflex_drake.training.stage2 import Stage2Config, train_stage2

    existing = [str(reflex_checkpoint_path(k)) for k in args.kinds if reflex_checkpoint_path(k).exists()]
    if existing and not args.overwrite:
        parser.error(f"{existing} exist; pass --overwrite to replace them")
    torch.set_num_threads(args.threads)
    for kind in args.kinds:
        out = HERE / f"reflex_{kind}.training.safetensors"
        config = Stage2Config(backbone=str(checkpoint_path(kind)), data=args.data, out=str(out),
                              cache_dir=str(Path(args.data).parent / "cache"), epochs=args.epochs,
                              half=True)
        result = train_stage2(config, overwrite=True)
        out.replace(reflex_checkpoint_path(kind))
        print(f"wrote {reflex_checkpoint_path(kind)}: best epoch {result.best_epoch}, "
              f"{result.num_parameters} parameters ({100 * result.num_parameters / result.backbone_parameters:.1f} % "
              f"of the backbone's), {result.wall_s:.0f} s")
        print(json.dumps(result.metrics, indent=1))


if __name__ == "__main__":
    main()
