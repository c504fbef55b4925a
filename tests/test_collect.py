"""`unireflex collect`: job planning and resume rules, CLI errors, and Ray vs the local pool."""

import os
import time

import numpy as np
import pytest

from unireflex_drake.cli import main
from unireflex_drake.collect import collect, episode_scenarios, plan
from unireflex_drake.dataset import DatasetError, EpisodeStore, load
from unireflex_drake.teleop.demonstration import EPISODE_FIELDS
from worker_killer import WorkerKiller

TASK = "wipe_incline"
OVERRIDE = "{teleop: {passes: 1}}"


def _fake_arrays(n: int = 12) -> dict:
    arrays = {name: np.zeros((n, *((6,) if shape is None else shape)))
              for name, shape in EPISODE_FIELDS.items()}
    arrays["time"] = 0.01 * np.arange(n)
    return arrays


def test_default_job_is_the_papers_200_episodes(capsys):
    with pytest.raises(SystemExit):
        main(["collect", "--help"])
    assert "default 200, the paper's count" in " ".join(capsys.readouterr().out.split())


def test_episode_scenarios_set_seed_and_override():
    scenarios = episode_scenarios(TASK, 3, seed0=7, override=OVERRIDE)
    assert [s.splitlines()[0] for s in scenarios] == ["seed: 7", "seed: 8", "seed: 9"]
    assert all("passes: 1" in s for s in scenarios)
    with pytest.raises(KeyError, match="no scenario named 'nope_demo'"):
        episode_scenarios("nope", 1)


def test_plan_resumes_and_refuses_other_jobs(tmp_path):
    store = EpisodeStore(tmp_path / "s.zarr", fields=EPISODE_FIELDS)
    job = episode_scenarios(TASK, 4, seed0=0, override=OVERRIDE)
    store.write_episode(TASK, "000000", _fake_arrays(), {"seed": 0, "scenario_yaml": job[0]})
    store.write_episode(TASK, "000002", _fake_arrays(), {"seed": 2, "scenario_yaml": job[2]})
    store.episode_group(TASK, "000002").update_attributes({"complete": False})  # interrupted
    assert plan(store, TASK, job) == ([1, 2, 3], ["000000"], ["000002"])
    assert plan(store, TASK, job, overwrite=True) == ([0, 1, 2, 3], [], ["000002"])
    other_seeds = episode_scenarios(TASK, 4, seed0=5, override=OVERRIDE)
    with pytest.raises(DatasetError, match=r"000000 \(stored seed 0, this job's 5\)"):
        plan(store, TASK, other_seeds)
    other_settings = episode_scenarios(TASK, 4, seed0=0)
    with pytest.raises(DatasetError, match=r"000000 \(same seed, other settings\)"):
        plan(store, TASK, other_settings)


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["collect", "--task", "nope", "--out", str(tmp_path / "a.zarr"), "--quiet"]) == 2
    assert "no scenario named 'nope_demo'" in capsys.readouterr().err
    assert main(["collect", "--task", TASK, "--episodes", "0", "--out", str(tmp_path / "b.zarr")]) == 2
    assert "episodes >= 1" in capsys.readouterr().err
    store = EpisodeStore(tmp_path / "c.zarr", fields=EPISODE_FIELDS)
    job = episode_scenarios(TASK, 1, override=OVERRIDE)
    store.write_episode(TASK, "000000", _fake_arrays(), {"seed": 0, "scenario_yaml": job[0]})
    assert main(["collect", "--task", TASK, "--episodes", "1", "--seed0", "3", "--override",
                 OVERRIDE, "--out", str(tmp_path / "c.zarr"), "--quiet"]) == 2
    assert "000000 (stored seed 0, this job's 3)" in capsys.readouterr().err
    assert main(["collect", "--task", TASK, "--episodes", "1", "--override", OVERRIDE,
                 "--out", str(tmp_path / "c.zarr"), "--quiet"]) == 0  # nothing left to do
    assert "wrote 0 episode(s)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["collect", "--episodes", "3"])  # --task is required


def test_ray_collects_the_same_episodes_as_the_local_pool_with_a_ray_worker_killed(tmp_path):
    """A Ray worker SIGKILLed in the middle of an episode: Ray reruns that task and the dataset
    is still bit-identical to the local pool's."""
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'unireflex_drake[ray]')")

    local = collect(TASK, tmp_path / "local.zarr", episodes=2, workers=2, override=OVERRIDE,
                    progress=False)
    assert local.written == ["000000", "000001"]
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    assert not ray.is_initialized()
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1",
             log_to_driver=False)
    started = time.monotonic()
    killer = WorkerKiller(lambda: time.monotonic() - started > 1.0, ray_task="run_episode")
    killer.start()
    try:
        remote = collect(TASK, tmp_path / "ray.zarr", episodes=2, override=OVERRIDE,
                         ray_address="auto", progress=False)
        assert ray.is_initialized()  # collect leaves a Ray it did not start running
    finally:
        ray.shutdown()
    assert killer.killed is not None
    assert remote.written == ["000000", "000001"]
    assert len({r["worker_pid"] for r in remote.results} & {os.getpid()}) == 0
    a, b = load(tmp_path / "local.zarr", TASK, strict=True), load(tmp_path / "ray.zarr", TASK, strict=True)
    for ea, eb in zip(a.episodes, b.episodes):
        assert (ea.id, ea.seed, ea.scenario_yaml) == (eb.id, eb.seed, eb.scenario_yaml)
        assert ea.attrs["digests"] == eb.attrs["digests"]
        for name in EPISODE_FIELDS:
            x, y = ea.arrays[name], eb.arrays[name]
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), name
