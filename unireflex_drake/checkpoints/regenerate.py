"""Regenerates the shipped backbone checkpoints from a fresh demonstration dataset.

    python -m unireflex_drake.checkpoints.regenerate [--episodes 200] [--steps 20000 [dp=N ...]]
        [--data data/demos.zarr] [--workers 2] [--kinds dp flow wam forcevla tavla rdp] [--overwrite]
        [--no-collect]

1. collect `episodes` teleoperated demonstrations of every task into `data` (resumable: a
   rerun completes what is missing; seeds 0…episodes−1);
2. train each backbone kind on all of them (Stage I, seeded, resumable), and
3. write its EMA weights in half precision to this folder as ``{kind}.safetensors`` — refused
   if one is there already, unless `--overwrite`.
"""

import argparse
import os

from unireflex_drake.checkpoints import HERE, checkpoint_path
from unireflex_drake.networks.registry import BACKBONES


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200, help="demonstrations per task")
    parser.add_argument("--steps", nargs="+", default=["20000"],
                        help="Stage I optimiser steps: N for every kind, KIND=N for one "
                             "(e.g. 12000 dp=24000)")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--data", default="data/demos.zarr")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--kinds", nargs="+", default=list(BACKBONES), choices=list(BACKBONES))
    parser.add_argument("--overwrite", action="store_true", help="replace existing checkpoints")
    parser.add_argument("--no-collect", action="store_true",
                        help="skip step 1: train on `data` as it is")
    args = parser.parse_args(argv)
    steps = _steps_per_kind(parser, args.steps, args.kinds)

    import torch

    from unireflex_drake.collect import collect
    from unireflex_drake.tasks import TASKS
    from unireflex_drake.training.stage1 import Stage1Config, train_stage1

    existing = [str(checkpoint_path(k)) for k in args.kinds if checkpoint_path(k).exists()]
    if existing and not args.overwrite:
        parser.error(f"{existing} exist; pass --overwrite to replace them")
    if not args.no_collect:  # 1. the demonstrations
        for task in TASKS:
            collect(task, args.data, episodes=args.episodes, workers=args.workers)
    torch.set_num_threads(args.workers)
    for kind in args.kinds:  # 2.–3. Stage I, one checkpoint per kind
        out = HERE / f"{kind}.training.safetensors"  # the training state sits beside it
        config = Stage1Config(kind=kind, data=args.data, out=str(out), steps=steps[kind],
                              batch_size=args.batch_size, half=True)
        train_stage1(config)
        out.replace(checkpoint_path(kind))
        config.state_path().unlink(missing_ok=True)
        print(f"wrote {checkpoint_path(kind)}")


def _steps_per_kind(parser, tokens: list[str], kinds: list[str]) -> dict[str, int]:
    """{kind: steps} from ``--steps`` tokens "N" (every kind) and "KIND=N" (that kind)."""
    default, per_kind = None, {}
    for token in tokens:
        kind, _, value = token.rpartition("=")
        if not value.isdigit() or int(value) < 1:
            parser.error(f"--steps {token!r}: expected a positive integer N or KIND=N")
        if not kind:
            default = int(value)
        elif kind not in kinds:
            parser.error(f"--steps {token!r}: {kind!r} is not one of --kinds {kinds}")
        else:
            per_kind[kind] = int(value)
    missing = [k for k in kinds if k not in per_kind and default is None]
    if missing:
        parser.error(f"--steps gives no N for {missing}")
    return {k: per_kind.get(k, default) for k in kinds}


if __name__ == "__main__":
    main()
