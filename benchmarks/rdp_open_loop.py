"""Does the RDP-style baseline's fast decoder help it? The same episodes with each waypoint decoded
with the wrench of its action boundary (``ReactiveChunkPolicy``, as the evaluation runs it) and
open loop (``ChunkPolicy``: the chunk ``sample_chunk`` decodes with the wrench at sampling time
held) — same checkpoint, seeds and slow latents.

    python benchmarks/rdp_open_loop.py [--tasks wipe_incline flip_chip_box] [--seeds 20]
        [--seed0 2000] [--workers 2]

Prints Phase I / II (95 % Wilson intervals), and F-err and the contact force over the episodes
that reached contact, per task and decoding.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _open_loop_worker_init() -> None:
    """A worker whose diagrams decode the RDP-style chunks open loop."""
    from unireflex_drake import diagram
    from unireflex_drake.jobs import worker_init
    from unireflex_drake.systems.chunk_policy import ChunkPolicy

    worker_init()
    diagram.ReactiveChunkPolicy = ChunkPolicy


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["wipe_incline", "flip_chip_box"])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--seed0", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)

    import numpy as np

    from unireflex_drake.checkpoints import checkpoint_path
    from unireflex_drake.evaluate.episode import run_spec, spec_key
    from unireflex_drake.evaluate.heldout import check_heldout
    from unireflex_drake.evaluate.report import wilson
    from unireflex_drake.evaluate.suites import SuitePlan, suite_specs
    from unireflex_drake.jobs import run_jobs, worker_init

    plan = SuitePlan(kinds=("rdp",), tasks=tuple(args.tasks), trials=args.seeds, seed0=args.seed0)
    specs = suite_specs("success", plan)
    check_heldout([(s["task"], s["seed"]) for s in specs], [checkpoint_path("rdp")])
    results = {}
    for decoding, init in (("reactive", worker_init), ("open loop", _open_loop_worker_init)):
        jobs = [(spec_key(s), (s,)) for s in specs]
        results[decoding] = [o.value for o in run_jobs(run_spec, jobs, args.workers, initializer=init)]
    print("| task | decoding | Phase I | Phase II | F-err | contact force [N] |\n|---|---|---|---|---|---|")
    for task in args.tasks:
        for decoding, records in results.items():
            rs = [r["result"] for r in records if r["task"] == task]
            n = len(rs)
            cells = [wilson(int(sum(r[phase] for r in rs)), n) for phase in ("phase_I", "phase_II")]
            # F-err and the contact force over the episodes that reached contact
            mean = lambda key: np.nanmean([r.get(key, np.nan) for r in rs])  # noqa: E731
            print(f"| {task} | {decoding} | {cells[0]} | {cells[1]} | {mean('F_err'):.2f} | "
                  f"{mean('contact_force_N'):.2f} |")


if __name__ == "__main__":
    main()
