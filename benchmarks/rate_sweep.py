"""Rate sweep (issue: multirate timing, paper Q4): T_rec and F-err against the reflex rate and L.

    python benchmarks/rate_sweep.py [--task wipe_curve] [--rates 25 50 100 200 500]
        [--latencies 0.05 0.1 0.3] [--trials 6] [--episodes 40] [--epochs 20] [--workers 2]
        [--demo-override YAML] [--ray-address ADDR] [--out out/rate_sweep]

A straight recipe (analysis/rate_sweep.py has the definitions):

1. demonstrations of `task` logged at a rate every reflex period is a whole number of samples of
   (``teleop.log_period`` = 1 / lcm of the rates: 1 kHz for 25…500 Hz) in ``OUT/demos.zarr``
   (resumable; seeds 0…episodes−1), with `--demo-override` merged into their scenario (e.g.
   the operator's force feedback, ``teleop/force_feedback.py``, and the task's disturbance);
2. one reflex per rate, Stage II on those demonstrations over the shipped frozen DP backbone,
   the pose normaliser floored at the five tasks' spread (``Stage2Config.min_pose_std``: one
   task's poses barely vary) (``OUT/reflex_{rate}hz.safetensors``; kept if there);
3. the trials — every rate at L = 0.1 s, every latency at 100 Hz and without a reflex — on
   held-out seeds from 2000 (checked against the demonstrations' and checkpoints' seeds) with
   the task's disturbance on: ``unireflex evaluate``'s ``rates`` suite, on a process pool or
   Ray, resumable (``OUT/episodes.jsonl``);
4. ``OUT/report.md``, ``OUT/rate_sweep.png``, ``OUT/episodes.csv``.
"""

import argparse
import math
import os
import sys
from pathlib import Path

import yaml

from unireflex_drake.analysis.rate_sweep import markdown_table, summarize
from unireflex_drake.checkpoints import checkpoint_path
from unireflex_drake.evaluate.heldout import check_heldout
from unireflex_drake.evaluate.report import rate_rows, write_report
from unireflex_drake.evaluate.runner import run_specs
from unireflex_drake.evaluate.suites import NOMINAL_RATE, SuitePlan, as_override, suite_specs


def merged(base: dict, extra: dict) -> dict:
    """`base` with `extra` merged in, nested mappings key by key (`extra` wins)."""
    out = dict(base)
    for key, value in extra.items():
        out[key] = merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) \
            else value
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="wipe_curve")
    parser.add_argument("--rates", type=float, nargs="+", default=[25.0, 50.0, 100.0, 200.0, 500.0])
    parser.add_argument("--latencies", type=float, nargs="+", default=[0.05, 0.1, 0.3])
    parser.add_argument("--trials", type=int, default=6, help="held-out seeds per point")
    parser.add_argument("--seed0", type=int, default=2000)
    parser.add_argument("--episodes", type=int, default=40, help="demonstrations for the reflexes")
    parser.add_argument("--epochs", type=int, default=20, help="Stage II epochs per reflex")
    parser.add_argument("--duration", type=float, default=12.0)
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--ray-address", default=None, help="run the trials as Ray tasks there")
    parser.add_argument("--demo-override", default=None,
                        help="YAML merged into the demonstrations' scenario, e.g. the operator's force "
                             "feedback and the task's disturbance: \"{teleop: {force_feedback: {gain: 0.015}}, "
                             "wipe_curve: {disturbance: {enabled: true}}}\"")
    parser.add_argument("--out", default="out/rate_sweep")
    args = parser.parse_args()
    if NOMINAL_RATE not in args.rates:
        parser.error(f"--rates must include the nominal {NOMINAL_RATE:g} Hz")
    out = Path(args.out)
    backbone = str(checkpoint_path("dp"))

    # 1. demonstrations logged fast enough for every rate
    import torch

    from unireflex_drake.collect import collect
    from unireflex_drake.training.stage2 import Stage2Config, train_stage2
    from unireflex_drake.training.stage2_data import MIN_POSE_STD_ONE_TASK

    if any(r != int(r) for r in args.rates):
        parser.error(f"--rates must be whole Hz, got {args.rates}")
    log_period = 1.0 / math.lcm(*(int(r) for r in args.rates))  # a whole divisor of every period
    store = out / "demos.zarr"
    override = merged(yaml.safe_load(args.demo_override or "{}") or {},
                      {"teleop": {"log_period": log_period, "sample_period": log_period}})
    collect(args.task, store, episodes=args.episodes, workers=args.workers, override=as_override(override))

    # 2. one reflex per rate
    torch.set_num_threads(args.workers)
    reflexes = {}
    for rate in args.rates:
        path = out / f"reflex_{rate:g}hz.safetensors"
        if not path.exists():
            result = train_stage2(Stage2Config(backbone=backbone, data=str(store), out=str(path),
                                               cache_dir=str(out / "cache"), epochs=args.epochs,
                                               override=f"{{controllers: {{reflex: {{period: {1.0 / rate!r}}}}}}}",
                                               tasks=[args.task], min_pose_std=MIN_POSE_STD_ONE_TASK))
            print(f"{path}: test F_rel_L1 {result.metrics['all']['F_rel_L1']:.3f}, "
                  f"phi_cos {result.metrics['all']['phi_cos']:.3f}")
        reflexes[rate] = str(path)
    torch.set_num_threads(1)

    # 3. the trials (resumable: OUT/episodes.jsonl), 4. the report
    plan = SuitePlan(trials=args.trials, seed0=args.seed0, duration=args.duration, kinds=("dp",),
                     rate_reflexes=str(out), rate_task=args.task, rates=tuple(args.rates),
                     latencies=tuple(args.latencies))
    specs = suite_specs("rates", plan)
    check_heldout([(s["task"], s["seed"]) for s in specs],
                  [backbone, *reflexes.values()], store=store)
    run = run_specs(specs, out, workers=args.workers, ray_address=args.ray_address)
    if run["lost"]:
        sys.exit(f"{len(run['lost'])} trial(s) lost to dead workers (rerun to retry): {run['lost'][:3]}")
    paths = write_report(run["records"], out, header=f"Command: `{' '.join(sys.argv)}`")
    print(markdown_table(summarize(rate_rows(run["records"]))))
    print("wrote", ", ".join(str(p) for p in paths.values()))


if __name__ == "__main__":
    main()
