"""The ``unireflex`` command.

    unireflex demo [--scenario NAME] [--override YAML] [--out DIR]
        Simulates one teleoperated Wipe (Incline) demonstration and writes
        DIR/<scenario>_force.png (measured normal force vs F_intent) and DIR/<scenario>_summary.json.
    unireflex render-diagrams [--out DIR]
        Writes the SVG of every published diagram (needs graphviz's `dot`).
"""

import argparse
import sys
from pathlib import Path


def _demo(args) -> int:
    from .io import atomic_write_json
    from .plots import plot_demonstration_forces
    from .scenario import load_scenario
    from .teleop.demonstration import run_wipe_incline_demonstration

    scenario = load_scenario(args.scenario, override=args.override)  # 1. load and validate
    demo = run_wipe_incline_demonstration(scenario, progress=not args.quiet)  # 2. simulate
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
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, KeyError) as error:  # bad input: say what, not a traceback
        print(f"unireflex {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
