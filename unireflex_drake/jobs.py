"""Independent jobs (episodes) on a process pool or on Ray, surviving a worker that dies.

``run_jobs(function, jobs, workers)`` calls ``function(*args)`` for every ``(key, args)`` of
`jobs` in a spawn process pool of `workers` processes (or as Ray tasks, given `ray_address`)
and yields a ``JobOutcome`` per job as each finishes, in completion order. A worker killed in
the middle of a job (``kill -9``, the OOM killer, a segfault in native code) costs only the
jobs in flight: the pool is replaced and those jobs run again, one at a time (which of them
killed the worker is not known; run alone, a death is its own), each up to `retries` more
deaths; a worker that dies between jobs costs none. A job that kills its worker every time
comes back as an outcome with ``crashed`` set, and the run goes on. An exception raised by
`function` is an outcome with ``error`` set (not retried: it would raise again). At most
`workers` jobs are submitted at a time, so every job in flight is running (none is blamed while
still queued). Workers that cannot start at all (a failing initializer, an import error: pools
dying before finishing any job, `retries` + 2 in a row) raise RuntimeError rather than report
every remaining job as crashed.

On Ray the same holds through Ray's own task retries (``max_retries``): a killed Ray worker's
task is resubmitted by Ray, and one that exhausts them comes back as ``crashed``.

Heavy modules are not imported here: a spawned worker runs `initializer` (e.g. thread limits)
before `function` imports anything.
"""

from __future__ import annotations

import concurrent.futures
import functools
import multiprocessing
import os
import signal
import sys
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Hashable, Iterable, Iterator


_THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def single_thread() -> None:
    """One compute thread in this process (a worker). The environment limits OpenMP/MKL/OpenBLAS
    for whatever loads after this, torch included (its intra-op pool reads OMP_NUM_THREADS when
    it is imported); a torch already loaded is set explicitly. Torch is not imported only to
    be configured: a job may not use it (importing it costs a worker ~1.6 s and ~180 MiB)."""
    for name in _THREAD_VARIABLES:
        os.environ[name] = "1"
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def worker_init() -> None:
    """A pool worker's initializer: one thread, and Ctrl-C is the parent's to handle (it ends
    the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    single_thread()


@dataclass
class JobOutcome:
    """One job's end: its `value` (the function's return), or why there is none."""

    key: Hashable
    value: Any = None
    error: str | None = None  # the function raised: "TypeName: message"
    crashed: str | None = None  # its worker died on every attempt: what was seen
    attempts: int = 1

    @property
    def ok(self) -> bool:
        return self.error is None and self.crashed is None


def consume(outcomes: Iterator[JobOutcome], write: Callable[[JobOutcome], None], bar,
            name: Callable[[Hashable], str] = str) -> list[str]:
    """Hands each job that succeeded to `write` as it arrives (in this process: one writer) and
    ticks the progress `bar`; closes `bar` and `outcomes` (ending the workers) when done or
    interrupted; returns ``"name(key): why"`` for each job that failed."""
    failed = []
    try:
        for outcome in outcomes:
            if not outcome.ok:
                failed.append(f"{name(outcome.key)}: {outcome.error or outcome.crashed}")
                continue
            write(outcome)
            bar.update(1)
    finally:
        bar.close()
        outcomes.close()
    return failed


def _terminate(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """Ends the pool's workers now (a worker also runs the call queued behind its current one)."""
    if hasattr(pool, "terminate_workers"):  # Python >= 3.14
        pool.terminate_workers()
        return
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def run_jobs(function: Callable, jobs: Iterable[tuple[Hashable, tuple]], workers: int | None,
             ray_address: str | None = None, retries: int = 1,
             initializer: Callable[[], None] | None = None) -> Iterator[JobOutcome]:
    """Yields a JobOutcome per job of `jobs` ((key, args) pairs; keys unique) — module
    docstring. `function` and `initializer` must be importable module-level callables (they
    cross to spawned processes). Closing the generator early (or an interrupt) ends the
    workers."""
    jobs = list(jobs)
    keys = [key for key, _ in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError("run_jobs: job keys must be unique")
    if (workers is None and ray_address is None) or (workers is not None and workers < 1) \
            or retries < 0:
        raise ValueError(f"run_jobs needs workers >= 1 (None only on Ray: the cluster's CPUs) "
                         f"and retries >= 0; got {workers}, {retries}")
    if ray_address is not None:
        yield from _ray_jobs(function, jobs, workers, ray_address, retries, initializer)
    else:
        yield from _local_jobs(function, jobs, workers, retries, initializer)


def _local_jobs(function, jobs, workers, retries, initializer) -> Iterator[JobOutcome]:
    context = multiprocessing.get_context("spawn")
    queue = list(jobs)  # (key, args), in submission order
    suspects = []  # jobs in flight when a worker died: rerun alone, so a crash is attributed
    attempts = {key: 0 for key, _ in jobs}
    crashes = {key: 0 for key, _ in jobs}  # deaths while it ran alone
    pool, running, finished = None, {}, False
    barren = 0  # pools in a row that broke before finishing any job
    try:
        while queue or suspects or running:
            if pool is None:
                if barren > retries + 1:  # more than one job's allowance of deaths
                    raise RuntimeError(
                        f"{barren} process pools in a row lost a worker before finishing any "
                        f"job: the workers cannot start (a failing initializer, an import "
                        f"error, too little memory?); stopping with {len(queue) + len(suspects)}"
                        f" job(s) not run")
                pool = concurrent.futures.ProcessPoolExecutor(
                    max_workers=workers, mp_context=context, initializer=initializer)
                completed_here = False
            try:
                if suspects:
                    if not running:
                        _submit(pool, function, suspects, running, attempts)
                else:
                    while queue and len(running) < workers:
                        _submit(pool, function, queue, running, attempts)
            except BrokenProcessPool:  # a worker died since the last wait; the job stays queued
                if not running:  # it died idle: no job is to blame
                    barren = 0 if completed_here else barren + 1
                    _terminate(pool)
                    pool = None
                    continue
                # what is in flight fails with the pool: the wait below hands it over
            alone = len(running) == 1
            done, _ = concurrent.futures.wait(running, return_when=concurrent.futures.FIRST_COMPLETED)
            broken = []
            for future in done:
                key, args = running.pop(future)
                try:
                    value = future.result()
                except BrokenProcessPool as error:
                    broken.append((key, args, error))
                    continue
                except Exception as error:  # noqa: BLE001 - the job's own failure, reported
                    completed_here = True
                    yield JobOutcome(key, error=f"{type(error).__name__}: {error}",
                                     attempts=attempts[key])
                    continue
                completed_here = True
                yield JobOutcome(key, value, attempts=attempts[key])
            if not broken:
                continue
            barren = 0 if completed_here else barren + 1
            # A worker died: every job still in flight on this pool fails with it.
            broken += [(*running.pop(future), None) for future in list(running)]
            _terminate(pool)
            pool = None
            for key, args, error in broken:
                crashes[key] += alone
                if crashes[key] <= retries:
                    suspects.append((key, args))
                else:
                    yield JobOutcome(key, crashed=f"a worker process died while running it "
                                     f"alone, {crashes[key]} time(s): {error}",
                                     attempts=attempts[key])
        finished = True
    finally:  # on an error, an interrupt or the consumer stopping: end the workers
        if pool is not None:
            if finished:
                pool.shutdown(wait=True)
            else:
                _terminate(pool)


def _submit(pool, function, waiting: list, running: dict, attempts: dict) -> None:
    """Moves the first job of `waiting` into `running` on `pool`; on BrokenProcessPool (raised
    by ``submit`` once a worker has died) the job stays first in `waiting`, its attempt not
    counted."""
    key, args = waiting[0]
    running[pool.submit(function, *args)] = (key, args)
    waiting.pop(0)
    attempts[key] += 1


def _ray_jobs(function, jobs, workers, address, retries, initializer) -> Iterator[JobOutcome]:
    try:
        import ray
    except ImportError:
        raise ValueError("a Ray address needs Ray: pip install 'unireflex_drake[ray]'") from None
    from ray.exceptions import RayTaskError

    started = not ray.is_initialized()
    if started:
        ray.init(address=address)
    queue, pending = list(jobs), {}

    @functools.wraps(function)  # Ray names the task (and its worker's title) after it
    def call(*args):
        if initializer is not None:
            initializer()
        return function(*args)

    try:
        limit = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        remote = ray.remote(num_cpus=1, max_retries=retries)(call)
        while queue or pending:
            while queue and len(pending) < limit:
                key, args = queue.pop(0)
                pending[remote.remote(*args)] = key
            done, _ = ray.wait(list(pending), num_returns=1)
            key = pending.pop(done[0])
            try:
                value = ray.get(done[0])
            except RayTaskError as error:  # the function raised
                cause = error.cause if isinstance(error.cause, BaseException) else error
                yield JobOutcome(key, error=f"{type(cause).__name__}: {cause}")
                continue
            except ray.exceptions.RayError as error:  # its worker died (after Ray's retries)
                yield JobOutcome(key, crashed=f"{type(error).__name__}: "
                                 f"{str(error).splitlines()[0]}", attempts=retries + 1)
                continue
            yield JobOutcome(key, value)
    finally:  # on an error or an interrupt: stop what is still running
        for ref in pending:
            try:
                ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - already finished or gone
                pass
        if started:
            ray.shutdown()
