"""The ``unireflex`` command.

    unireflex demo [--scenario NAME] [--override YAML] [--out DIR]
        Simulates one teleoperated Wipe (Incline) demonstration and writes
        DIR/<scenario>_force.png (measured normal force vs F_intent) and DIR/<scenario>_summary.json.
    unireflex render-diagrams [--out DIR]
        Writes the SVG of every published diagram (needs graphviz's `dot`).
    unireflex collect --task T [--episodes N] [--workers W] [--out PATH] [--seed0 S]
                      [--override YAML] [--ray-address ADDR] [--overwrite] [--quiet]
        Makes episodes 0..N-1 (seed S+i, scenario T_demo) in the zarr store PATH: resumable
        (a rerun completes missing or partial episodes, keeps complete ones), on a spawn process
        pool of W workers, or as Ray tasks on the cluster at ADDR.
"""

import argparse
import sys
from pathlib import Path

from .collect import DEFAULT_EPISODES  # a light import: no numpy, pydrake or torch


def _demo(args) -> int:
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="unireflex", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    demo = commands.add_parser("demo", help="one teleoperated Wipe (Incline) demonstration")
    demo.add_argument("--scenario", default="wipe_incline_demo", help="named scenario")
    demo.add_argument("--override", default=None, help='YAML override, e.g. "{seed: 3}"')
    demo.add_argument("--out", default="out", help="output folder")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(run=_demo)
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
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, KeyError) as error:  # bad input: say what, not a traceback
        print(f"unireflex {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
