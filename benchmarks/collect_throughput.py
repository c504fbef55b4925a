"""Throughput of `unireflex collect`: simulated seconds per wall second with 1 and 2 workers.

The same episodes (seeds 0..N-1 of ``{task}_demo``) are collected into a fresh store once per
worker count, through ``unireflex_drake.collect.collect`` exactly as the CLI runs it (spawn pool,
one thread per worker, the parent writing the store). Printed per worker count: the end-to-end
throughput (simulated s / wall s, pool start-up and store writes included), each worker's own
real-time factor (simulated s / its simulation wall s) and its peak resident memory (getrusage
in the worker); then the scaling ratio, and whether both runs stored the same bits. Beside each
run the load average, and at the end the machine's own 1 -> 2 process scaling measured on a pure
loop: the numbers mean something only on an otherwise idle machine.

    python benchmarks/collect_throughput.py [--episodes 6] [--workers 1 2] [--task wipe_incline]
                                            [--override YAML]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path


def run(task: str, episodes: int, workers: int, override: str | None, out: Path) -> dict:
    from unireflex_drake.collect import collect
    from unireflex_drake.dataset import EpisodeStore

    report = collect(task, out, episodes=episodes, workers=workers, override=override,
                     progress=False)
    per_worker = defaultdict(lambda: {"sim_s": 0.0, "wall_s": 0.0, "rss": 0.0, "episodes": 0})
    for r in report.results:
        w = per_worker[r["worker_pid"]]
        w["sim_s"] += r["sim_s"]
        w["wall_s"] += r["wall_s"]
        w["rss"] = max(w["rss"], r["worker_max_rss_mib"])
        w["episodes"] += 1
    sim = sum(r["sim_s"] for r in report.results)
    store = EpisodeStore(out, mode="r")
    digests = {eid: store.episode_group(task, eid).attrs["digests"] for eid in store.episode_ids(task)}
    return {"workers": workers, "sim_s": sim, "wall_s": report.wall_s,
            "throughput": sim / report.wall_s, "per_worker": dict(per_worker), "digests": digests}


def _spin(_) -> float:
    start, total = time.perf_counter(), 0
    for i in range(10_000_000):
        total += i
    return time.perf_counter() - start


def machine_scaling() -> float:
    """How much faster 2 processes finish 2 fixed pure-Python loops than 1 process runs them in
    turn, right now: 2.0 on two idle cores; less when something else holds a core."""
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        one = pool.map(_spin, [0])[0]
        two = max(pool.map(_spin, [0, 1]))
    return 2 * one / two


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="wipe_incline")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--override", default=None, help='YAML override, e.g. "{teleop: {passes: 1}}"')
    args = parser.parse_args()
    cpus = len(os.sched_getaffinity(0))
    print(f"collect throughput: {args.episodes} episodes of {args.task}_demo"
          f"{' + ' + args.override if args.override else ''}, {cpus} CPUs")
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for workers in args.workers:
            load_before = os.getloadavg()[0]
            r = run(args.task, args.episodes, workers, args.override, Path(tmp) / f"w{workers}.zarr")
            results.append(r)
            print(f"  {workers} worker(s): {r['sim_s']:7.1f} sim s in {r['wall_s']:6.1f} s wall "
                  f"= {r['throughput']:5.2f} sim s / wall s   (1-min load average "
                  f"{load_before:.2f} before, {os.getloadavg()[0]:.2f} after: other processes "
                  f"competing for the CPUs skew both numbers)")
            for pid, w in sorted(r["per_worker"].items()):
                print(f"      worker {pid}: {w['episodes']} episode(s), real-time factor "
                      f"{w['sim_s'] / w['wall_s']:5.2f}, peak RSS {w['rss']:6.0f} MiB")
    print(f"  reference: this machine's own 1 -> 2 process scaling right now "
          f"{machine_scaling():.2f}x (pure-Python loops)")
    base = results[0]
    for r in results[1:]:
        print(f"  scaling {base['workers']} -> {r['workers']} workers: "
              f"{r['throughput'] / base['throughput']:.2f}x")
    same = all(r["digests"] == base["digests"] for r in results)
    print(f"  stored arrays identical across worker counts: {same}")


if __name__ == "__main__":  # the spawn pool re-imports this file in each worker
    main()
