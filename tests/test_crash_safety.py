"""Long runs survive kill -9 (issue 18): a SIGKILLed pool worker costs only its episode's
attempt, a SIGKILLed driver (and its workers) costs only the episodes in flight, and the same
command resumes — nothing finished is lost or made twice, nothing half-written is read back.
For ``unireflex collect`` and for ``unireflex evaluate``;
the fault campaign's are in test_fault_campaign.py, Ray's in test_jobs.py."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from unireflex_drake.collect import collect
from unireflex_drake.dataset import EpisodeStore, load
from unireflex_drake.io import read_jsonl
from unireflex_drake.teleop.demonstration import EPISODE_FIELDS
from worker_killer import WorkerKiller, pool_workers

ROOT = Path(__file__).resolve().parents[1]
TASK, OVERRIDE = "wipe_incline", "{teleop: {passes: 1}}"


def _start(args: list[str]) -> subprocess.Popen:
    """A driver in its own session (so that its workers can be killed with it)."""
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _kill_session(process: subprocess.Popen) -> None:
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=30)


def _wait_for(condition, process: subprocess.Popen, timeout: float = 300.0) -> None:
    end = time.monotonic() + timeout
    while not condition():
        if process.poll() is not None:
            raise AssertionError(f"the driver ended first:\n{process.stdout.read()}")
        if time.monotonic() > end:
            _kill_session(process)
            raise AssertionError("timed out")
        time.sleep(0.05)


def _complete(path: Path) -> list[str]:
    """The complete episode ids at `path` ([] while the driver is still creating the store)."""
    try:
        store = EpisodeStore(path, fields=EPISODE_FIELDS, mode="r")
        return [e for e in store.episode_ids(TASK) if store.is_complete(TASK, e)] if (
            TASK in store.tasks()) else []
    except Exception:  # noqa: BLE001 - not yet a store (no zarr.json, or its attrs unwritten)
        return []


def test_collect_survives_a_killed_worker_then_a_killed_driver(tmp_path):
    out = tmp_path / "demos.zarr"
    driver = _start(["-c", "from unireflex_drake.cli import main; raise SystemExit(main())",
                     "collect", "--task", TASK, "--episodes", "8", "--workers", "2",
                     "--override", OVERRIDE, "--out", str(out), "--quiet"])
    killer = WorkerKiller(lambda: len(_complete(out)) >= 1, parent=driver.pid)
    killer.start()
    _wait_for(lambda: killer.killed is not None and len(_complete(out)) >= 2, driver)
    assert driver.poll() is None  # the run went on after its worker died
    _kill_session(driver)  # the driver and its workers, mid-episode
    before = _complete(out)
    report = collect(TASK, out, episodes=8, workers=2, override=OVERRIDE, progress=False)
    assert report.skipped == before  # finished episodes kept as they were
    assert sorted(report.written + report.skipped) == [f"{i:06d}" for i in range(8)]
    assert set(report.written).isdisjoint(report.skipped)  # none made twice
    dataset = load(out, TASK, strict=True)  # every episode complete and well-formed
    assert [e.id for e in dataset.episodes] == [f"{i:06d}" for i in range(8)]
    assert [e.seed for e in dataset.episodes] == list(range(8))


def test_the_evaluation_survives_a_killed_worker_then_a_killed_driver(tmp_path):
    out = tmp_path / "eval"
    partial = out / "episodes.jsonl"
    command = ["-m", "unireflex_drake.cli", "evaluate", "--suite", "success", "--kinds", "dp",
               "--tasks", TASK, "--trials", "3", "--duration", "0.6", "--workers", "2",
               "--out", str(out)]
    lines = lambda: len(read_jsonl(partial)) if partial.exists() else 0
    driver = _start(command)
    killer = WorkerKiller(lambda: lines() >= 1, parent=driver.pid)
    killer.start()
    _wait_for(lambda: killer.killed is not None and lines() >= 3, driver)
    assert driver.poll() is None
    _kill_session(driver)
    kept = read_jsonl(partial)
    assert len(kept) < 6  # killed mid-run
    with partial.open("a") as f:  # as if the kill had come in the middle of a write
        f.write(json.dumps(kept[-1])[:40])
    rerun = subprocess.run([sys.executable, *command], cwd=ROOT, capture_output=True, text=True,
                           timeout=600)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert f"resuming: {len(kept)} episodes already" in rerun.stdout
    episodes = read_jsonl(partial)
    keys = [tuple(e["key"]) for e in episodes]
    assert len(keys) == len(set(keys)) == 6  # each of 3 seeds × frozen / UniReflex once
    assert sorted({e["seed"] for e in episodes}) == [2000, 2001, 2002]
    text = lambda e: json.dumps(e, sort_keys=True)  # (NaN != NaN as a number)
    assert [text(e) for e in episodes[:len(kept)]] == [text(e) for e in kept]  # kept as saved
    assert (out / "report.md").exists() and (out / "episodes.csv").exists()
    assert pool_workers(os.getpid()) == []
