"""The same scenario and seed give a bit-identical episode log: in one process, across spawned
processes, and through Ray — for a policy rollout of each shipped backbone with an untrained
reflex (the log: every sampled port, torques and safety status included, events, records)."""

import concurrent.futures
import multiprocessing
import os

import numpy as np
import pytest

from unireflex_drake.evaluation import LOG_PORTS, policy_episode

JOB = ("wipe_incline", "{seed: 4}", "dp", 0.3)


def same_log(a: dict, b: dict) -> None:
    assert a["digest"] == b["digest"]
    assert (a["status"], a["events"], a["safety"], a["faults"]) == (
        b["status"], b["events"], b["safety"], b["faults"])
    for name in a["arrays"]:
        x, y = a["arrays"][name], b["arrays"][name]
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), name


@pytest.fixture(scope="module")
def reference():
    return policy_episode(*JOB)


@pytest.mark.parametrize("kind", ["dp", "flow", "wam"])
def test_same_seed_same_log_in_one_process(kind):
    job = JOB[:2] + (kind, JOB[3])
    a, b = policy_episode(*job), policy_episode(*job)
    same_log(a, b)
    assert set(LOG_PORTS) <= set(a["arrays"]) and a["status"] == "ok"
    other = policy_episode(job[0], "{seed: 5}", kind, job[3])
    assert other["digest"] != a["digest"]  # the log does depend on the seed


def test_same_log_across_spawned_processes(reference):
    with concurrent.futures.ProcessPoolExecutor(
            2, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = list(pool.map(policy_episode, *([x, x] for x in JOB)))
    for result in results:
        same_log(result, reference)


def test_same_log_through_ray(reference):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'unireflex_drake[ray]')")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    assert not ray.is_initialized()
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(policy_episode)
        results = ray.get([remote.remote(*JOB) for _ in range(2)])
    finally:
        ray.shutdown()
    for result in results:
        same_log(result, reference)
    assert np.isfinite(reference["arrays"]["right.torque"]).all()
