"""Finds and kills (SIGKILL) the spawn pool workers of a process, for crash-safety tests."""

import os
import signal
import threading
import time
from pathlib import Path


def pool_workers(parent: int) -> list[int]:
    """PIDs of `parent`'s child processes that are multiprocessing spawn workers."""
    out = []
    for task in Path(f"/proc/{parent}/task").glob("*"):
        try:
            children = (task / "children").read_text().split()
        except OSError:  # the thread or process ended
            continue
        for pid in map(int, children):
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if b"spawn_main" in cmdline:
                out.append(pid)
    return out


def ray_workers(task: str) -> list[int]:
    """PIDs of the Ray worker processes running a task named `task` (their title is
    ``ray::<task>`` while they run it)."""
    out = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            if (proc / "cmdline").read_bytes().startswith(f"ray::{task}".encode()):
                out.append(int(proc.name))
        except OSError:
            continue
    return out


class WorkerKiller(threading.Thread):
    """Kills one spawn worker of `parent` (default: this process) — or, with `ray_task`, one Ray
    worker running that task — once `ready()` is true (polled every 0.05 s), then stops;
    ``killed`` is its PID (None if none was found in `timeout` s)."""

    def __init__(self, ready, parent: int | None = None, ray_task: str | None = None,
                 timeout: float = 300.0):
        super().__init__(daemon=True)
        self.ready, self.parent, self.timeout = ready, parent or os.getpid(), timeout
        self.ray_task, self.killed = ray_task, None

    def run(self):
        end = time.monotonic() + self.timeout
        while time.monotonic() < end and self.killed is None:
            find = (lambda: ray_workers(self.ray_task)) if self.ray_task else (
                lambda: pool_workers(self.parent))
            workers = find() if self.ready() else []
            if workers:
                os.kill(workers[0], signal.SIGKILL)
                self.killed = workers[0]
            time.sleep(0.05)
