"""Regenerates the shipped reflex checkpoints (Stage II on each shipped backbone).

    python -m unireflex_drake.checkpoints.regenerate_reflex [--data data/demos.zarr]
        [--dagger data/dagger_{kind}.zarr ... [--dagger-repeat 2] [--continue]] [--epochs 20] [--lr 1e-3]
        [--kinds dp flow wam] [--threads 2] [--overwrite]

For each kind: Stage II (training/stage2.py, seeded) on every task of `data` — the dataset the
backbones were trained on (``regenerate`` collects it) — on top of the frozen shipped backbone,
written in half precision as ``reflex_{kind}.safetensors`` beside it (refused if one is there
already, unless `--overwrite`). With `--dagger` (paths with ``{kind}``, one store per round), also
on each kind's DAgger stores (``training/dagger.py``: the loop's states, rolled out with the
reflex shipped before, labelled by the contact expert), each window `--dagger-repeat` times per
epoch. The latents are cached in ``data/cache``. Prints each
reflex's test-split metrics.

The shipped reflexes are one DAgger round (the store records the sha256 of the reflex it was
rolled out with; each checkpoint records the demonstration seeds per task it saw):

1. ``regenerate_reflex --overwrite`` on 200 demonstrations per task — the learner (git history:
   the reflexes before the DAgger round);
2. ``python -m unireflex_drake.training.dagger --kind K --tasks flip_chip_box --episodes 20``
   for each kind, with that learner shipped;
3. ``regenerate_reflex --dagger data/dagger_{kind}.zarr --continue --epochs 6 --lr 3e-4
   --overwrite``: the learner continued on the demonstrations and its rollouts. The shipped
   round continued on a store of 200 Plug, 124 Wipe (Incline) and 40 demonstrations of each
   other task (seeds 0…N−1; ``unireflex collect --episodes N`` per task).
"""

import argparse
import json
import os
from pathlib import Path

from unireflex_drake.checkpoints import HERE, checkpoint_path, reflex_checkpoint_path


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/demos.zarr")
    parser.add_argument("--dagger", nargs="+", default=[], help="DAgger stores per kind, one per "
                        "round, e.g. data/dagger_{kind}.zarr (default: the demonstrations only)")
    parser.add_argument("--dagger-repeat", type=int, default=2,
                        help="times per epoch each DAgger window is trained on (Stage2Config.dagger_repeat)")
    parser.add_argument("--continue", dest="resume", action="store_true",
                        help="continue each kind's shipped reflex (a DAgger round) instead of a fresh one")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--lr", type=float, default=1e-3)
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
                              dagger=[p.format(kind=kind) for p in args.dagger],
                              dagger_repeat=args.dagger_repeat, lr=args.lr,
                              init=str(reflex_checkpoint_path(kind)) if args.resume else "",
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
