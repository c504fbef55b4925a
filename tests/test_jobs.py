"""`jobs.run_jobs`: a worker killed with SIGKILL costs only its job's attempt; the run goes on,
every job comes back exactly once, on the local pool and on Ray."""

import os
import signal
import threading
import time
from pathlib import Path

import pytest

from unireflex_drake.jobs import run_jobs


def square_or_die_once(folder: str, x: int, die: bool) -> tuple[int, int]:
    """x², after killing its own process (SIGKILL: no cleanup, no exception) on the first
    attempt when `die`. Returns (x², pid)."""
    marker = Path(folder) / f"died_{x}"
    if die and not marker.exists():
        marker.write_text("")
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x, os.getpid()


def always_die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def fail(x: int) -> None:
    raise ValueError(f"bad job {x}")


def _jobs(folder, n=6, dying=(2,)):
    return [(x, (str(folder), x, x in dying)) for x in range(n)]


def test_a_killed_worker_costs_one_attempt_and_nothing_else(tmp_path):
    outcomes = list(run_jobs(square_or_die_once, _jobs(tmp_path, dying=(2, 4)), workers=2))
    assert sorted(o.key for o in outcomes) == list(range(6))  # each once, none lost
    assert all(o.ok for o in outcomes)
    assert {o.key: o.value[0] for o in outcomes} == {x: x * x for x in range(6)}
    retried = {o.key for o in outcomes if o.attempts > 1}
    assert {2, 4} <= retried and len(retried) <= 4  # the dead worker's job (and its neighbour)
    # A job is rerun once per death it was in flight for, and suspects then run alone, so a
    # healthy job is in flight for at most one death. A dying job may also be in flight, not
    # yet started, when the other one dies: one rerun for that, one for its own death.
    attempts = {o.key: o.attempts for o in outcomes}
    assert all(attempts[x] <= 2 for x in (0, 1, 3, 5)) and attempts[2] <= 3 and attempts[4] <= 3
    assert sum(attempts.values()) <= 6 + 2 * 2  # each of the 2 deaths reruns <= 2 jobs
    assert (tmp_path / "died_2").exists() and (tmp_path / "died_4").exists()


def test_a_job_that_always_kills_its_worker_is_reported_and_the_rest_finish(tmp_path):
    jobs = [("doomed", ())] + [(x, (str(tmp_path), x, False)) for x in range(3)]
    outcomes = {o.key: o for o in run_jobs(_dispatch, [(k, (k, a)) for k, a in jobs], workers=2,
                                           retries=1)}
    assert set(outcomes) == {"doomed", 0, 1, 2}
    doomed = outcomes.pop("doomed")
    assert not doomed.ok and "worker process died while running it alone, 2 time" in doomed.crashed
    assert all(o.ok and o.value[0] == o.key ** 2 for o in outcomes.values())


def _dispatch(key, args):
    return always_die() if key == "doomed" else square_or_die_once(*args)


def square_then_die_idle(x: int, die: bool) -> int:
    """x²; when `die`, its process kills itself 0.2 s after returning it (a worker dying idle,
    between jobs)."""
    if die:
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGKILL)).start()
    return x * x


def test_a_worker_that_dies_between_jobs_breaks_no_run():
    """The pool breaks while the consumer holds an outcome: the next submit raises
    BrokenProcessPool (not a future), and the run must go on (a clean clone's CI once ended on
    it)."""
    outcomes = []
    for outcome in run_jobs(square_then_die_idle, [(x, (x, x == 0)) for x in range(3)],
                            workers=1):
        outcomes.append(outcome)
        time.sleep(1.0)  # the worker that ran job 0 dies meanwhile
    assert [o.key for o in outcomes] == [0, 1, 2]
    assert all(o.ok for o in outcomes) and [o.value for o in outcomes] == [0, 1, 4]
    assert [o.attempts for o in outcomes] == [1, 1, 1]  # nothing was in flight: nothing rerun


def broken_initializer() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def test_workers_that_cannot_start_stop_the_run_instead_of_crashing_every_job(tmp_path):
    outcomes = []
    with pytest.raises(RuntimeError, match="before finishing any job: the workers cannot start"):
        for outcome in run_jobs(square_or_die_once, _jobs(tmp_path, n=20, dying=()), workers=2,
                                initializer=broken_initializer):
            outcomes.append(outcome)
    assert len(outcomes) <= 2  # not 20 jobs reported as crashed


def test_an_exception_is_an_error_outcome_not_a_retry():
    outcomes = list(run_jobs(fail, [(x, (x,)) for x in range(3)], workers=2))
    assert sorted(o.key for o in outcomes) == [0, 1, 2]
    assert all(o.error == f"ValueError: bad job {o.key}" and o.attempts == 1 for o in outcomes)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="unique"):
        list(run_jobs(fail, [(1, (1,)), (1, (2,))], workers=1))
    with pytest.raises(ValueError, match="workers >= 1"):
        list(run_jobs(fail, [(1, (1,))], workers=0))


def test_a_killed_ray_worker_is_retried_by_ray(tmp_path):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'unireflex_drake[ray]')")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    assert not ray.is_initialized()
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1",
             log_to_driver=False,  # the workers import this module's functions
             runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).parent)}})
    try:
        failed = list(run_jobs(fail, [(7, (7,))], workers=1, ray_address="auto"))
        outcomes = list(run_jobs(square_or_die_once, _jobs(tmp_path, n=4), workers=2,
                                 ray_address="auto"))
        doomed = list(run_jobs(always_die, [("doomed", ())], workers=1, ray_address="auto",
                               retries=1))
    finally:
        ray.shutdown()
    assert sorted(o.key for o in outcomes) == [0, 1, 2, 3] and all(o.ok for o in outcomes)
    assert {o.key: o.value[0] for o in outcomes} == {x: x * x for x in range(4)}
    assert (tmp_path / "died_2").exists()
    assert len(doomed) == 1 and not doomed[0].ok and doomed[0].crashed
    assert failed[0].error == "ValueError: bad job 7"
