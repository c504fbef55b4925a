"""Closed-loop evaluation: one episode of a frozen backbone (with the reflex, or alone under
fixed impedance) in its task's station, scored by the task's physical success tests, and the
success counts of many episodes with their confidence intervals."""

import math

import numpy as np

from .diagram import MakeUniReflexDiagram
from .rollout import record_rollout
from .tasks import TASKS

# What the success tests read, beside time and gripper (task_state where the task has it).
SUCCESS_PORTS = ("keypoints_true", "object_contact_forces")


def evaluate_episode(scenario, backbone, reflex=None, duration: float | None = None,
                     progress: bool = False) -> dict[str, float]:
    """Rolls `backbone` (+ `reflex`; None: fixed impedance) out for `duration` (default the
    scenario's) and returns the task's success dict (``phase_I``, ``phase_II``, …) plus the
    number of grasp events."""
    diagram = MakeUniReflexDiagram(scenario, backbone, reflex)
    ports = SUCCESS_PORTS + (("task_state",) if diagram.HasOutputPort("task_state") else ())
    _, events, arrays = record_rollout(diagram, duration or scenario.duration, ports,
                                       progress=progress)
    arrays.setdefault("task_state", np.zeros((len(arrays["time"]), 0)))
    layout = diagram.GetSubsystemByName("station").layout
    result = TASKS[scenario.task].success(getattr(scenario, scenario.task), arrays, layout)
    return {**result, "grasp_events": float(len(events))}


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % for z = 1.96)."""
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denominator = 1 + z * z / trials
    center = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, center - half), min(1.0, center + half)
