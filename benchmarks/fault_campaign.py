"""A fault campaign: N closed-loop UniReflex episodes (shipped checkpoints, every task and
backbone), one or two random faults each, every episode bounded by ``faults.max_wall_time``
and checked for the properties of ``unireflex_drake.fault_campaign`` (module docstring).

    python benchmarks/fault_campaign.py --episodes 1000 --workers 2 --out DIR
        [--seed 0] [--duration 8] [--max-wall-time 120] [--ray-address ADDR]
    python benchmarks/fault_campaign.py --out DIR --summary-only

Writes ``DIR/episodes.jsonl`` (one record per episode, appended as each finishes: a killed
run resumes from the same command and reruns nothing finished), then ``DIR/summary.md`` (the
table per fault kind) and ``DIR/campaign.json`` (the command, wall time and every record). A
worker that dies (kill -9) costs only its episode's attempt (``unireflex_drake.jobs``).
"""

import argparse
import os
import sys
from pathlib import Path

from unireflex_drake.fault_campaign import run_campaign, summary
from unireflex_drake.io import atomic_write_bytes, atomic_write_json, read_jsonl


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--seed", type=int, default=0, help="draws the campaign's faults")
    parser.add_argument("--duration", type=float, default=8.0, help="episode length [s]")
    parser.add_argument("--max-wall-time", type=float, default=120.0,
                        help="faults.max_wall_time of every episode [s]")
    parser.add_argument("--tasks", nargs="+", default=None)
    parser.add_argument("--ray-address", default=None)
    parser.add_argument("--out", required=True)
    parser.add_argument("--summary-only", action="store_true",
                        help="print the summary of the episodes already in OUT; run nothing")
    args = parser.parse_args()
    out = Path(args.out)
    if args.summary_only:
        records = {r["index"]: r for r in read_jsonl(out / "episodes.jsonl")}
        print(summary([records[i] for i in sorted(records)]))
        return
    result = run_campaign(out, args.episodes, args.workers, args.seed, args.duration,
                          args.max_wall_time, args.ray_address, args.tasks)
    text = summary(result["records"], result["crashed"])
    text += (f"\n\nCommand: `{' '.join(sys.argv)}`; this invocation ran for "
             f"{result['wall_s'] / 60:.1f} min on {args.workers} workers.")
    print(text)
    atomic_write_bytes(out / "summary.md", (text + "\n").encode())
    atomic_write_json(out / "campaign.json", {"command": sys.argv, "wall_s": result["wall_s"],
                                              "episodes": result["records"]})


if __name__ == "__main__":
    main()
