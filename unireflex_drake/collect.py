"""Collects teleoperated demonstrations into a dataset store: in parallel, resumably.

Episode i of a job is scenario ``{task}_demo`` (with the job's YAML override) and seed
``seed0 + i``; its id is ``episode_id(i)``. The recipe:

1. plan: resolve every episode's scenario; an id already complete with the same resolved
   scenario is skipped, a missing or partial one is (re)made, a complete one made from another
   scenario is an error (unless ``overwrite``);
2. simulate: ``run_episode`` (the same function on both backends) in a spawn process pool, one
   torch/OpenMP/BLAS thread per worker, or as Ray tasks when a Ray address is given
   (``jobs.run_jobs``: a killed worker's episode runs again, the others go on);
3. write: only this (the parent) process writes, one whole episode at a time as results arrive,
   so an interrupt loses at most the episodes in flight and a rerun completes the rest.

Heavy modules (numpy, pydrake, torch, zarr) are imported inside functions: a spawned worker sets
its thread limits before any of them loads.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .jobs import consume, run_jobs, single_thread, worker_init

DEFAULT_EPISODES = 200  # the paper's demonstrations per task


@dataclass
class EpisodeResult:
    """What a worker sends back: the arrays, the episode attrs and what it cost."""

    index: int
    arrays: dict  # EPISODE_FIELDS name → (N, ...) numpy array
    attrs: dict  # seed, scenario_yaml, demonstration, segments, versions, source_digest
    sim_s: float  # simulated duration [s]
    wall_s: float  # wall time of the simulation in the worker [s]
    worker_max_rss_mib: float  # the worker's peak resident memory so far (getrusage) [MiB]
    worker_pid: int


@dataclass
class CollectReport:
    """What ``collect`` did: ids written, ids skipped (already complete), partial ids rewritten."""

    path: Path
    task: str
    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    replaced_partial: list[str] = field(default_factory=list)
    results: list[dict] = field(default_factory=list)  # per written episode: cost (no arrays)
    wall_s: float = 0.0


def _jsonable(value):
    """`value` with numpy arrays and scalars (also inside dicts and lists) as JSON types."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return value


def run_episode(index: int, scenario_yaml: str) -> EpisodeResult:
    """Simulates and labels one demonstration of the resolved scenario `scenario_yaml` (the
    per-episode function of both backends; it returns arrays and never touches the store)."""
    single_thread()
    import resource

    from pydrake.common.yaml import yaml_load_typed

    from .dataset.store import provenance, segment_runs
    from .scenario import Scenario
    from .teleop import run_demonstration

    scenario = yaml_load_typed(schema=Scenario, data=scenario_yaml, defaults=Scenario()).validate()
    single_thread()  # again, in case an import above brought torch in
    start = time.perf_counter()
    demo = run_demonstration(scenario, progress=False)
    wall = time.perf_counter() - start
    # Everything else the Demonstration carries (task variables, success tests, ...), as JSON.
    extra = {f.name: _jsonable(getattr(demo, f.name)) for f in dataclasses.fields(demo)
             if f.name not in ("arrays", "segment")}
    attrs = {"seed": scenario.seed, "scenario_yaml": scenario_yaml, "demonstration": extra,
             "segments": segment_runs(demo.segment), **provenance()}
    times = demo.arrays["time"]
    return EpisodeResult(
        index=index, arrays=dict(demo.arrays), attrs=attrs,
        sim_s=float(times[-1] - times[0]) if len(times) else 0.0, wall_s=wall,
        worker_max_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        worker_pid=os.getpid())


def episode_scenarios(task: str, episodes: int, seed0: int = 0,
                      override: str | None = None) -> list[str]:
    """The resolved scenario YAML of each episode of the job (episode i: seed seed0 + i)."""
    from pydrake.common.yaml import yaml_dump_typed

    from .scenario import load_scenario

    base = load_scenario(f"{task}_demo", override=override)
    if base.task != task:
        raise ValueError(f"scenario {task}_demo (override {override!r}) has task {base.task!r}, "
                         f"not {task!r}")
    out = []
    for i in range(episodes):
        scenario = dataclasses.replace(base, seed=seed0 + i).validate()
        out.append(yaml_dump_typed(scenario))
    return out


def _seed_of(scenario_yaml: str) -> int | None:
    for line in scenario_yaml.splitlines():
        if line.startswith("seed:"):
            return int(line.split(":", 1)[1])
    return None


def plan(store, task: str, scenarios: list[str], overwrite: bool = False
         ) -> tuple[list[int], list[str], list[str]]:
    """(indices to simulate, ids already complete and kept, partial ids to rewrite).

    Raises DatasetError if a complete episode was made from another scenario than the job's,
    unless `overwrite` (then every complete episode of the job is remade)."""
    from .dataset.store import DatasetError, episode_id

    todo, kept, partial, conflicts = [], [], [], []
    for i, scenario_yaml in enumerate(scenarios):
        eid = episode_id(i)
        if not store.is_complete(task, eid):
            todo.append(i)
            if eid in store.episode_ids(task):
                partial.append(eid)
            continue
        stored = store.episode_group(task, eid).attrs.get("scenario_yaml")
        if overwrite:
            todo.append(i)
        elif stored == scenario_yaml:
            kept.append(eid)
        else:
            seeds = _seed_of(stored or ""), _seed_of(scenario_yaml)
            conflicts.append(f"{eid} (stored seed {seeds[0]}, this job's {seeds[1]})"
                             if seeds[0] != seeds[1] else f"{eid} (same seed, other settings)")
    if conflicts:
        raise DatasetError(
            f"{store.path} [{task}] holds complete episodes made from another scenario than this "
            f"job's (--seed0/--override differ?): {', '.join(conflicts[:10])}"
            f"{' ...' if len(conflicts) > 10 else ''}; use another --out, the same job settings, "
            f"or --overwrite to remake them")
    return todo, kept, partial


def collect(task: str, out: str | Path, episodes: int = DEFAULT_EPISODES,
            workers: int | None = None, seed0: int = 0, override: str | None = None,
            ray_address: str | None = None, overwrite: bool = False,
            progress: bool = True) -> CollectReport:
    """Makes sure episodes 0..episodes−1 of the job exist, complete, in the store at `out`.

    `workers`: pool size (default: this machine's CPUs); with `ray_address` the episodes run as
    Ray tasks instead, `workers` then capping how many are in flight. Returns a CollectReport.
    One collect per store at a time: two writing the same store are not coordinated (the
    second to finish an episode the first completed gets EpisodeExistsError, nothing is lost)."""
    from tqdm import tqdm

    from .dataset.store import EpisodeStore, episode_id
    from .teleop.demonstration import EPISODE_FIELDS

    if episodes < 1 or seed0 < 0 or (workers is not None and workers < 1):
        raise ValueError(f"collect needs episodes >= 1, seed0 >= 0, workers >= 1; got "
                         f"{episodes}, {seed0}, {workers}")
    if ray_address is not None and importlib.util.find_spec("ray") is None:
        raise ValueError("--ray-address needs Ray: pip install 'unireflex_drake[ray]'")
    t0 = time.perf_counter()
    scenarios = episode_scenarios(task, episodes, seed0, override)  # 1. plan
    store = EpisodeStore(out, fields=EPISODE_FIELDS)
    todo, kept, partial = plan(store, task, scenarios, overwrite)
    report = CollectReport(Path(out), task, skipped=kept, replaced_partial=partial)
    _warn_mixed_code(store, task, kept)
    if not todo:
        report.wall_s = time.perf_counter() - t0
        return report
    jobs = [(i, (i, scenarios[i])) for i in todo]  # 2. simulate (a dead worker's episode reruns)
    workers = min(workers or _cpu_count(), len(jobs)) if ray_address is None else workers
    outcomes = run_jobs(run_episode, jobs, workers, ray_address=ray_address,
                        initializer=worker_init)
    bar = tqdm(total=episodes, initial=len(kept), unit="episode", disable=not progress,
               desc=f"collect {task}", file=sys.stderr)

    def write(outcome):  # 3. write, in the parent only
        result = outcome.value
        eid = episode_id(result.index)
        store.write_episode(task, eid, result.arrays, result.attrs, overwrite=overwrite)
        report.written.append(eid)
        report.results.append({
            "id": eid, "seed": result.attrs["seed"], "sim_s": result.sim_s,
            "wall_s": result.wall_s, "worker_max_rss_mib": result.worker_max_rss_mib,
            "worker_pid": result.worker_pid, "attempts": outcome.attempts})
        bar.set_postfix_str(f"wrote {eid}", refresh=False)

    failed = consume(outcomes, write, bar, episode_id)
    if failed:
        raise RuntimeError(f"{len(failed)} episode(s) failed ({len(report.written)} written, "
                           f"kept; a rerun makes only the missing ones): " + "; ".join(failed[:5]))
    report.written.sort()
    report.wall_s = time.perf_counter() - t0
    return report


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _warn_mixed_code(store, task: str, kept: list[str]) -> None:
    """Warns when kept episodes were written by other package source than this process runs."""
    import warnings

    from .dataset.store import provenance

    here = provenance()["source_digest"]
    other = [eid for eid in kept
             if store.episode_group(task, eid).attrs.get("source_digest") != here]
    if other:
        warnings.warn(f"{store.path} [{task}]: {len(other)} kept episode(s) were made by other "
                      f"unireflex_drake source than this run's (e.g. {other[:5]}); the dataset mixes "
                      f"code versions (--overwrite remakes them)", stacklevel=3)
