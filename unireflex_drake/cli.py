"""The ``unireflex`` command.

    unireflex demo [--task T] [--seed S] [--kind {dp,flow,wam}] [--out DIR]
        The frozen backbone alone and UniReflex + it (the shipped checkpoints) on the same held-out
        episode: DIR/<task>_<kind>_seed<S>.png (the force along the task's axis against its
        target and the reflex's F_ref, the gates, the stiffness; each run's Phase I / II outcome)
        and DIR/<task>_<kind>_seed<S>_summary.json.
    unireflex teleop [--scenario NAME] [--override YAML] [--out DIR]
        Simulates one teleoperated demonstration (default Wipe (Incline)) and writes
        DIR/<scenario>_force.png (measured normal force vs F_intent) and DIR/<scenario>_summary.json.
    unireflex render-diagrams [--out DIR]
        Writes the SVG of every published diagram (needs graphviz's `dot`).
    unireflex collect --task T [--episodes N] [--workers W] [--out PATH] [--seed0 S]
                      [--override YAML] [--ray-address ADDR] [--overwrite] [--quiet]
        Makes episodes 0..N-1 (seed S+i, scenario T_demo) in the zarr store PATH: resumable
        (a rerun completes missing or partial episodes, keeps complete ones), on a spawn process
        pool of W workers, or as Ray tasks on the cluster at ADDR.
    unireflex train-backbone --kind {dp,flow,wam} --data PATH --out PATH [--steps N] [--seed S]
                             [--batch-size B] [--half] [--threads N] [--overwrite] [--quiet]
        Stage I: trains one task-conditioned backbone on every task of the store PATH and writes
        its EMA weights, normaliser and config to OUT (safetensors). Resumable: the training
        state is kept in OUT.train_state.pt and a rerun of the same command continues from it.
    unireflex train-reflex --backbone CKPT --data PATH --out PATH [--epochs N] [--seed S]
                           [--batch-size B] [--tasks T ...] [--min-pose-std POS ROT] [--half]
                           [--threads N] [--overwrite] [--quiet]
        Stage II: trains the reflex on top of the frozen backbone CKPT (only the reflex's
        parameters are optimised) on every task of PATH, caching the backbone's latents beside
        OUT; writes the best-validation reflex to OUT and prints its held-out test metrics.
    unireflex evaluate --suite {success,ablations,recovery,rates,force_tracking,generalisation,all}
                       --out DIR
                       [--trials N] [--seed0 S] [--kinds ...] [--tasks ...] [--checkpoints DIR]
                       [--rate-reflexes DIR] [--data STORE] [--workers W] [--ray-address ADDR]
        The paper's evaluation on held-out seeds (refused if a checkpoint or STORE trained on
        them): DIR/episodes.jsonl (one record per episode, resumable), DIR/episodes.csv,
        DIR/report.md (Tables 1-3, Q4, each rate with n and a 95 % Wilson interval) and its
        PNG figures.
    unireflex timing [--scenario NAME] [--override YAML] [--duration S] [--arm {left,right}]
                     [--window T0 T1] [--contact-at S | --no-contact] [--out DIR]
        Multirate timing analysis of the scenario's UniReflex diagram (untrained networks:
        timing depends on rates and sizes, not weights): the schedule check, the latency chain
        per path (analytic and measured), the compute budget; writes DIR/timing_report.json,
        DIR/timing_report.md and DIR/timeline.png.
"""

import argparse
import sys
from pathlib import Path

from .collect import DEFAULT_EPISODES  # a light import: no numpy, pydrake or torch

# `unireflex demo`'s default episode: a held-out seed on which the frozen DP policy fails
# (measured: the closing note of the issue that made the reflex work in closed loop).
DEMO_TASK, DEMO_SEED = "wipe_curve", 2003
DEMO_TASKS = ("wipe_incline", "wipe_curve", "plug_charger", "peel_note", "flip_chip_box")


def _teleop(args) -> int:
    from .io import atomic_write_json
    from .plots import plot_demonstration_forces
    from .scenario import load_scenario
    from .teleop import run_demonstration

    scenario = load_scenario(args.scenario, override=args.override)  # 1. load and validate
    demo = run_demonstration(scenario, progress=not args.quiet)  # 2. simulate
    out = Path(args.out)  # 3. report
    plot_path = out / f"{args.scenario}_force.png"
    plot_demonstration_forces(demo, plot_path)
    summary = {"scenario": args.scenario, "seed": scenario.seed, **demo.summary()}
    summary_path = atomic_write_json(out / f"{args.scenario}_summary.json", summary)
    for key, value in summary.items():
        print(f"  {key:42s} {value:.3f}" if isinstance(value, float) else f"  {key:42s} {value}")
    print(f"wrote {plot_path} and {summary_path}")
    return 0


def _demo(args) -> int:
    import time

    from .io import atomic_write_json
    from .showcase import compare_episode, plot_comparison, summary

    start = time.perf_counter()  # 1. both runs on the same seed, 2. the figure and the summary
    comparison = compare_episode(args.task, args.seed, args.kind, progress=not args.quiet)
    out = Path(args.out)
    stem = f"{args.task}_{args.kind}_seed{args.seed}"
    figure = out / f"{stem}.png"
    plot_comparison(comparison, figure)
    summary_path = atomic_write_json(out / f"{stem}_summary.json", summary(comparison))
    for name in ("frozen", "unireflex"):
        r = comparison[name]["result"]
        print(f"  {name:10s} Phase I {r['phase_I']:.0f}  Phase II {r['phase_II']:.0f}  "
              f"F-err {r.get('F_err', float('nan')):.2f}  safe stops {r['safety_stops']:.0f}  "
              f"({r['wall_s']:.1f} s)")
    print(f"wrote {figure} and {summary_path} in {time.perf_counter() - start:.0f} s")
    return 0


def _render(args) -> int:
    from .graphviz import render_all

    for path in render_all(args.out):
        print(f"wrote {path}")
    return 0


def _collect(args) -> int:
    from .collect import collect
    from .dataset import DatasetError

    try:
        report = collect(args.task, args.out, episodes=args.episodes, workers=args.workers,
                         seed0=args.seed0, override=args.override, ray_address=args.ray_address,
                         overwrite=args.overwrite, progress=not args.quiet)
    except DatasetError as error:
        print(f"unireflex collect: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"unireflex collect: interrupted; complete episodes are kept in {args.out}: rerun "
              f"the same command to finish", file=sys.stderr)
        return 130
    sim = sum(r["sim_s"] for r in report.results)
    print(f"{report.path} [{report.task}]: wrote {len(report.written)} episode(s) "
          f"({sim:.1f} sim s in {report.wall_s:.1f} s wall), kept {len(report.skipped)} complete, "
          f"rewrote {len(report.replaced_partial)} partial")
    return 0


def _torch_threads(args) -> None:
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)


def _train_backbone(args) -> int:
    from .training import Stage1Config, train_stage1

    _torch_threads(args)
    config = Stage1Config(kind=args.kind, data=args.data, out=args.out, steps=args.steps,
                          seed=args.seed, batch_size=args.batch_size, half=args.half)
    try:
        result = train_stage1(config, progress=not args.quiet, overwrite=args.overwrite)
    except KeyboardInterrupt:
        print(f"unireflex train-backbone: interrupted; the last training state is kept in "
              f"{config.state_path()}: rerun the same command to resume", file=sys.stderr)
        return 130
    if result.skipped:
        print(f"{result.out}: already trained ({result.steps} steps); pass --overwrite to retrain")
        return 0
    tail = result.losses[-100:]
    print(f"{result.out}: {config.kind} backbone, {result.num_parameters} parameters, steps "
          f"{result.start_step}..{result.steps} in {result.wall_s:.1f} s, final loss "
          f"{sum(tail) / max(1, len(tail)):.4f}")
    return 0


def _train_reflex(args) -> int:
    import json

    from .training.stage2 import Stage2Config, train_stage2

    _torch_threads(args)
    config = Stage2Config(backbone=args.backbone, data=args.data, out=args.out, epochs=args.epochs,
                          seed=args.seed, batch_size=args.batch_size, half=args.half,
                          tasks=list(args.tasks or []), override=args.override or "",
                          **({"min_pose_std": tuple(args.min_pose_std)} if args.min_pose_std else {}))
    result = train_stage2(config, progress=not args.quiet, overwrite=args.overwrite)
    print(f"{result.out}: reflex of {result.num_parameters} parameters "
          f"({100 * result.num_parameters / result.backbone_parameters:.2f} % of the frozen "
          f"backbone's {result.backbone_parameters}), best epoch {result.best_epoch}, "
          f"{result.wall_s:.1f} s; held-out test metrics:")
    print(json.dumps(result.metrics, indent=1))
    return 0


def _timing(args) -> int:
    import torch

    from .analysis.unireflex_timing import run_timing_analysis

    torch.set_num_threads(1)  # one core, as the real-time figures in the README
    contact_at = None if args.no_contact else (float("nan") if args.contact_at is None
                                               else args.contact_at)
    report = run_timing_analysis(args.scenario, args.override, args.out, duration=args.duration,
                                 arm=args.arm, window=tuple(args.window) if args.window else None,
                                 contact_at=contact_at)
    objects = report["_objects"]
    check, budget = objects["check"], objects["budget"]
    print("schedule: " + ("every block fires at its declared period and offset" if check.ok
                          else f"{len(check.problems())} problem(s)")
          + "".join(f"\n  {r.block} {r.event}: {r.status}: {r.message}" for r in check.problems()))
    for latency in objects["latency"]:
        measured = "—" if latency.measured is None else f"{latency.measured * 1e3:g} ms"
        print(f"latency {latency.path.name:14s} analytic {latency.analytic * 1e3:g} ms, measured "
              f"{measured} (step at {latency.t_step:g} s; over step times "
              f"{latency.bounds[0] * 1e3:g}-{latency.bounds[1] * 1e3:g} ms)")
    print(f"real-time factor {budget.real_time_factor:.2f}; " + ", ".join(
        f"{r.period * 1e3:g} ms rate: {r.margin:.2f}x" for r in budget.rates))
    files = report["files"]
    print(f"wrote {files['json']}, {files['markdown']} and {files['timeline']}")
    return 0 if check.ok and all(l.matches for l in objects["latency"]) else 1


def _evaluate(args) -> int:
    from .evaluate import SuitePlan, evaluate

    plan = SuitePlan(trials=args.trials, seed0=args.seed0, duration=args.duration,
                     kinds=tuple(args.kinds), tasks=tuple(args.tasks),
                     ablation_trials=args.ablation_trials, rate_trials=args.rate_trials,
                     checkpoints=args.checkpoints, rate_reflexes=args.rate_reflexes,
                     diagrams=tuple(args.diagrams) if args.diagrams else None)
    try:
        run = evaluate(args.suite, plan, args.out, workers=args.workers, ray_address=args.ray_address,
                       data=args.data, command=" ".join(["unireflex", *sys.argv[1:]]),
                       progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"unireflex evaluate: interrupted; finished episodes are kept in {args.out}: rerun "
              f"the same command to finish", file=sys.stderr)
        return 130
    print(f"{len(run['records'])} episodes ({run['ran']} run now, {run['wall_s'] / 60:.1f} min); "
          f"wrote " + ", ".join(str(p) for p in run["paths"].values()))
    if run["lost"]:
        print(f"unireflex evaluate: {len(run['lost'])} episode(s) lost to dead workers; rerun the "
              f"same command to retry them", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="unireflex", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    demo = commands.add_parser(
        "demo", help="the frozen DP policy and UniReflex + DP on the same held-out episode")
    demo.add_argument("--task", default=DEMO_TASK, choices=DEMO_TASKS,
                      help=f"task (default {DEMO_TASK})")
    demo.add_argument("--seed", type=int, default=DEMO_SEED,
                      help=f"held-out seed (default {DEMO_SEED}: the frozen policy fails it)")
    demo.add_argument("--kind", default="dp", choices=("dp", "flow", "wam"), help="the backbone")
    demo.add_argument("--out", default="out", help="output folder")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(run=_demo)
    teleop = commands.add_parser("teleop", help="one teleoperated demonstration and its labels")
    teleop.add_argument("--scenario", default="wipe_incline_demo", help="named scenario")
    teleop.add_argument("--override", default=None, help='YAML override, e.g. "{seed: 3}"')
    teleop.add_argument("--out", default="out", help="output folder")
    teleop.add_argument("--quiet", action="store_true", help="no progress bar")
    teleop.set_defaults(run=_teleop)
    render = commands.add_parser("render-diagrams", help="SVGs of the diagrams")
    render.add_argument("--out", default="diagrams", help="output folder")
    render.set_defaults(run=_render)
    coll = commands.add_parser("collect", help="teleoperated demonstrations into a zarr store")
    coll.add_argument("--task", required=True, help="task name; uses the scenario TASK_demo")
    coll.add_argument("--episodes", type=int, default=DEFAULT_EPISODES,
                      help=f"episodes 0..N-1 (default {DEFAULT_EPISODES}, the paper's count)")
    coll.add_argument("--workers", type=int, default=None,
                      help="worker processes (default: the CPUs); with Ray, tasks in flight")
    coll.add_argument("--out", default="data/demonstrations.zarr", help="the store (a folder)")
    coll.add_argument("--seed0", type=int, default=0, help="episode i gets seed SEED0 + i")
    coll.add_argument("--override", default=None, help='YAML override, e.g. "{teleop: {passes: 1}}"')
    coll.add_argument("--ray-address", default=None,
                      help="run on Ray (ray.init(address=...), e.g. 'auto'); needs the ray extra")
    coll.add_argument("--overwrite", action="store_true", help="remake complete episodes too")
    coll.add_argument("--quiet", action="store_true", help="no progress bar")
    coll.set_defaults(run=_collect)
    from .evaluate.suites import ALL_TASKS, BACKBONES, BASELINES, SUITES
    train = commands.add_parser("train-backbone", help="Stage I: train a frozen backbone")
    train.add_argument("--kind", required=True, choices=BACKBONES + BASELINES,
                       help="dp: DP-style U-Net; flow: π0-style expert; wam: world-action model; "
                            "forcevla, tavla: the force-aware baselines (networks/force_aware.py)")
    train.add_argument("--data", required=True, help="the demonstration store (every task in it)")
    train.add_argument("--out", required=True, help="the checkpoint to write (.safetensors)")
    train.add_argument("--steps", type=int, default=20000,
                       help="optimiser steps (default %(default)s)")
    train.add_argument("--seed", type=int, default=0, help="initialisation, batches and noise")
    train.add_argument("--batch-size", type=int, default=128,
                       help="windows per step (default %(default)s)")
    train.add_argument("--half", action="store_true", help="store the parameters in float16")
    train.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    train.add_argument("--overwrite", action="store_true",
                       help="start again: discard OUT and its training state")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.set_defaults(run=_train_backbone)
    reflex = commands.add_parser("train-reflex", help="Stage II: train the reflex on a frozen backbone")
    reflex.add_argument("--backbone", required=True, help="the frozen backbone's checkpoint")
    reflex.add_argument("--data", required=True, help="the demonstration store (every task in it)")
    reflex.add_argument("--out", required=True, help="the reflex checkpoint to write (.safetensors)")
    reflex.add_argument("--epochs", type=int, default=30, help="epochs (default %(default)s)")
    reflex.add_argument("--seed", type=int, default=0, help="split, initialisation, batches, z noise")
    reflex.add_argument("--batch-size", type=int, default=64,
                        help="windows per step (default %(default)s)")
    reflex.add_argument("--tasks", nargs="+", default=None, help="only these tasks (default all)")
    reflex.add_argument("--override", default=None,
                        help="scenario YAML override of the controllers it will run with (rates, "
                             "latency, gate), e.g. \"{controllers: {reflex: {period: 0.02}}}\"")
    reflex.add_argument("--min-pose-std", nargs=2, type=float, default=None, metavar=("POS", "ROT"),
                        help="floors of the pose inputs' normaliser std, position [m] and 6-D "
                             "rotation entries (default 0.01 0.05; one task: 0.05 0.4)")
    reflex.add_argument("--half", action="store_true", help="store the parameters in float16")
    reflex.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    reflex.add_argument("--overwrite", action="store_true", help="replace OUT")
    reflex.add_argument("--quiet", action="store_true", help="no progress bar")
    reflex.set_defaults(run=_train_reflex)
    timing = commands.add_parser(
        "timing", help="multirate timing analysis: schedule, latency chain, compute budget",
        description="Times the scenario's UniReflex diagram with an untrained MlpChunkBackbone "
                    "and an untrained reflex (their outputs set to hold the start pose): timing "
                    "depends on the blocks' rates and sizes, not on their weights. Exits 1 "
                    "when a block fires off its declared schedule or a measured latency differs "
                    "from the analytic one.")
    timing.add_argument("--scenario", default="wipe_incline_demo",
                        help="named scenario (default wipe_incline_demo)")
    timing.add_argument("--override", default=None,
                        help='YAML override, e.g. "{controllers: {reflex: {period: 0.005}}}"')
    timing.add_argument("--duration", type=float, default=None,
                        help="simulated seconds of the record (default 2 chunk periods + L + 0.05)")
    timing.add_argument("--arm", default="right", choices=("left", "right"),
                        help="the arm whose latency paths are measured (default right)")
    timing.add_argument("--window", type=float, nargs=2, metavar=("T0", "T1"), default=None,
                        help="timeline window [s] (default around the first chunk boundary)")
    timing.add_argument("--contact-at", type=float, default=None,
                        help="time of the contact wrench step at the arm's gate in the record "
                             "(default P + L/2: the timeline shows the gate's switch)")
    timing.add_argument("--no-contact", action="store_true", help="no contact step in the record")
    timing.add_argument("--out", default="out/timing", help="output folder")
    timing.set_defaults(run=_timing)

    ev = commands.add_parser("evaluate", help="the paper's evaluation suites on held-out seeds")
    ev.add_argument("--suite", nargs="+", required=True, choices=(*SUITES, "all"),
                    help="success (Table 1), ablations (Table 2), recovery (Table 3), rates (Q4), "
                         "force_tracking (the figure), generalisation (layouts beyond the "
                         "demonstrations' ranges), or all")
    ev.add_argument("--trials", type=int, default=50, help="seeds per cell (default %(default)s)")
    ev.add_argument("--ablation-trials", type=int, default=None, help="seeds per ablation cell")
    ev.add_argument("--rate-trials", type=int, default=None, help="seeds per rate-sweep point")
    ev.add_argument("--seed0", type=int, default=2000, help="the first seed (default %(default)s)")
    ev.add_argument("--duration", type=float, default=12.0, help="episode length [s]")
    ev.add_argument("--kinds", nargs="+", default=list(BACKBONES + BASELINES),
                    choices=BACKBONES + BASELINES,
                    help="backbones (frozen and + UniReflex) and force-aware baselines (as they run)")
    ev.add_argument("--tasks", nargs="+", default=list(ALL_TASKS), choices=ALL_TASKS)
    ev.add_argument("--diagrams", nargs="+", default=None, metavar="DIAGRAM",
                    help="only these diagrams' episodes: frozen, unireflex, ablation:NAME "
                         "(default: every diagram of each suite)")
    ev.add_argument("--checkpoints", default=None,
                    help="folder of {kind}.safetensors and reflex_{kind}.safetensors (default: shipped)")
    ev.add_argument("--rate-reflexes", default=None,
                    help="folder of reflex_{rate}hz.safetensors (the rates suite; "
                         "benchmarks/rate_sweep.py makes them)")
    ev.add_argument("--data", default=None,
                    help="the dataset the checkpoints were trained on: its seeds are refused too")
    ev.add_argument("--workers", type=int, default=2, help="worker processes (with Ray: tasks in flight)")
    ev.add_argument("--ray-address", default=None, help="run the episodes as Ray tasks there")
    ev.add_argument("--out", required=True, help="results folder (resumable: rerun to finish)")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.set_defaults(run=_evaluate)
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, KeyError, FileExistsError, FileNotFoundError) as error:  # bad input: say what, not a traceback
        print(f"unireflex {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
