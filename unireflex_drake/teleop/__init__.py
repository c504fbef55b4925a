"""Simulated bilateral teleoperation: scripted master, PD slave in the plant, labels (paper §4.1)."""


def run_demonstration(scenario, progress: bool = True):
    """One teleoperated demonstration of ``scenario.task`` (a ``Demonstration``)."""
    from .demonstration import run_task_demonstration

    return run_task_demonstration(scenario, progress=progress)
