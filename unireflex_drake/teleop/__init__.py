"""Simulated bilateral teleoperation: scripted master, PD slave in the plant, labels (paper §4.1)."""


def run_demonstration(scenario, progress: bool = True):
    """One teleoperated demonstration of ``scenario.task`` (a ``Demonstration``)."""
    from .demonstration import run_wipe_incline_demonstration

    demonstrators = {"wipe_incline": run_wipe_incline_demonstration}
    if scenario.task not in demonstrators:
        raise ValueError(f"no teleoperation demonstrator for task {scenario.task!r}; there are "
                         f"{sorted(demonstrators)}")
    return demonstrators[scenario.task](scenario, progress=progress)
