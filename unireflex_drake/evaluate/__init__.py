"""The paper's evaluation (§5): closed-loop suites on held-out seeds, resumable, on a process
pool or Ray, with a Markdown report, figures and every episode as CSV/JSON-lines.

    unireflex evaluate --suite {success,ablations,recovery,rates,force_tracking,generalisation,all}
        --trials N
        --workers W [--ray-address A] --out DIR

- ``suites``: which episodes each suite runs (``SuitePlan``, ``suite_specs``);
- ``heldout``: the evaluation seeds against the checkpoints' and the dataset's training seeds;
- ``episode``: one episode from names (``run_spec``): success, safe stops, F-err and T_rec
  against the task's target force, an optional force trace;
- ``runner``: resumable execution into ``OUT/episodes.jsonl``;
- ``report``: the tables (counts with 95 % Wilson intervals) and figures.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

from .suites import SUITES, SuitePlan, networks, plan_specs


def evaluate(suites: Sequence[str], plan: SuitePlan, out: str | Path, workers: int | None = 2,
             ray_address: str | None = None, data: str | Path | None = None,
             command: str = "", progress: bool = True) -> dict:
    """Runs `suites` of `plan` into `out` and writes the report; the seeds are first checked
    against every checkpoint's (and, if given, the dataset `data`'s) training seeds. Returns
    ``runner.run_specs``'s dict plus "paths" (the report's files)."""
    from .heldout import check_heldout
    from .report import write_report
    from .runner import run_specs

    specs = plan_specs(suites, plan)
    if not specs:
        raise ValueError(f"suites {list(suites)} have no episode for tasks {list(plan.tasks)} "
                         f"and kinds {list(plan.kinds)} (e.g. ablations run DP on the "
                         f"sustained-contact tasks only)")
    check_heldout(sorted({(s["task"], s["seed"]) for s in specs}),
                  sorted({p for s in specs for p in networks(s)}), store=data)
    start = time.perf_counter()
    run = run_specs(specs, out, workers=workers, ray_address=ray_address, progress=progress)
    seeds = [s["seed"] for s in specs]  # the suites' own (ablations, rates: fewer trials)
    header = (f"# UniReflex evaluation: {', '.join(suites)}\n\n"
              f"Command: `{command}`  \n{len(run['records'])} episodes ({run['ran']} run by this "
              f"invocation in {(time.perf_counter() - start) / 60:.1f} min); seeds "
              f"{min(seeds)}–{max(seeds)}, held out from every checkpoint's "
              f"training seeds; {plan.duration:g} s episodes.\n")
    if run["lost"]:
        header += f"\n**{len(run['lost'])} episode(s) lost to dead workers** (rerun to retry).\n"
    run["paths"] = write_report(run["records"], out, header)
    return run


__all__ = ["SUITES", "SuitePlan", "evaluate", "plan_specs"]
