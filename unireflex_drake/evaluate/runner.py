"""Runs episode specs into a results folder, resumably, on a process pool or Ray.

``OUT/episodes.jsonl`` gets one record per finished episode (``evaluate.episode.run_spec``),
appended and fsynced as it finishes: a killed run loses nothing finished, and the same command
reruns only what is missing. Each record carries its spec's digest (everything that decides
the rollout: the content of the checkpoints it runs, duration, override, …): a folder whose
record of an episode was made with other settings, or with a checkpoint since retrained in
place, is refused, not silently mixed in. Checkpoints count by content, not path, so a
results folder resumes on any clone. Specs may come from several invocations (one suite,
then another): the folder holds their union.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Sequence

from ..io import file_sha256
from .episode import spec_key
from .suites import networks

EPISODES = "episodes.jsonl"


def spec_digest(spec: dict) -> str:
    """sha256 of what decides an episode's rollout: its spec less the trace flag and the
    checkpoint paths, plus the sha256 of each checkpoint file it runs (``suites.networks``)."""
    decisive = {k: v for k, v in spec.items() if k not in ("trace", "backbone", "reflex")}
    decisive["networks"] = [file_sha256(path) for path in networks(spec)]
    return hashlib.sha256(json.dumps(decisive, sort_keys=True).encode()).hexdigest()[:16]


def finished_records(out: str | Path) -> list[dict]:
    """The records in `out` (a torn last line is cut off: it was not finished)."""
    from ..io import read_jsonl

    path = Path(out) / EPISODES
    return read_jsonl(path, repair=True) if path.exists() else []


def run_specs(specs: Sequence[dict], out: str | Path, workers: int | None = 2,
              ray_address: str | None = None, progress: bool = True) -> dict:
    """Runs the `specs` not yet finished in `out` (module docstring). Returns {"records": the
    records of `specs` (finished before or now), "ran": how many ran now, "lost": keys whose
    worker died on every attempt (not recorded: a rerun retries them), "wall_s"}."""
    from tqdm import tqdm

    from ..io import append_jsonl
    from ..jobs import run_jobs, worker_init
    from .episode import run_spec

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    done = {}
    for record in finished_records(out):
        done[tuple(record["key"])] = record
    todo, records = [], {}
    for spec in specs:
        key, digest = spec_key(spec), spec_digest(spec)
        record = done.get(key)
        if record is not None and record["spec_digest"] != digest:
            raise ValueError(f"{out / EPISODES} holds episode {key} run with other settings "
                             f"(spec digest {record['spec_digest']}, now {digest}: another "
                             f"checkpoint, duration or override); use another --out")
        if record is not None and (record.get("trace") is not None or not spec.get("trace")):
            records[key] = record
        else:
            todo.append(spec)
    if progress and len(todo) < len(specs):
        print(f"resuming: {len(specs) - len(todo)} episodes already in {out / EPISODES}, "
              f"{len(todo)} to go")
    start, lost = time.perf_counter(), []
    jobs = [(spec_key(s), (s,)) for s in todo]
    by_key = {spec_key(s): s for s in todo}
    with tqdm(total=len(specs), initial=len(specs) - len(todo), desc="evaluate", unit="episode",
              disable=not progress) as bar:
        for outcome in run_jobs(run_spec, jobs, workers, ray_address=ray_address,
                                initializer=worker_init):
            if not outcome.ok:  # run_spec never raises: its worker died on every attempt
                lost.append(f"{outcome.key}: {outcome.crashed or outcome.error}")
                continue
            record = {**outcome.value, "key": list(outcome.key),
                      "spec_digest": spec_digest(by_key[outcome.key])}
            append_jsonl(out / EPISODES, record)
            records[outcome.key] = record
            bar.update()
    ordered = [records[spec_key(s)] for s in specs if spec_key(s) in records]
    return {"records": ordered, "ran": len(todo) - len(lost), "lost": lost,
            "wall_s": time.perf_counter() - start}
