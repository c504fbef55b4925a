"""Closed-loop evaluation: one episode of a frozen backbone (with the reflex, or alone under
fixed impedance) in its task's station, scored by the task's physical success tests, and the
success counts of many episodes with their confidence intervals."""

import math

import numpy as np

from .diagram import MakeUniReflexDiagram
from .rollout import EpisodeLog, run_episode
from .tasks import TASKS

# What the success tests read, beside time and gripper (task_state where the task has it).
SUCCESS_PORTS = ("keypoints_true", "object_contact_forces")


def evaluate_episode(scenario, backbone, reflex=None, duration: float | None = None,
                     progress: bool = False) -> dict[str, float]:
    """Rolls `backbone` (+ `reflex`; None: fixed impedance) out for `duration` (default the
    scenario's) and returns the task's success dict (``phase_I``, ``phase_II``, …) plus the
    number of grasp events, ``safety_stops`` (arms whose safe stop tripped) and ``sim_blowup``
    (1.0 if the simulation blew up and the episode was ended early: its success is scored on
    what was recorded). It never raises for what happens inside the simulation."""
    log = evaluate_episode_log(scenario, backbone, reflex, duration, progress=progress)
    arrays = dict(log.arrays)
    arrays.setdefault("task_state", np.zeros((len(arrays["time"]), 0)))
    result = TASKS[scenario.task].success(getattr(scenario, scenario.task), arrays, log.layout)
    grasps = [e for e in log.events if " grasps " in e or " releases " in e]
    return {**result, "grasp_events": float(len(grasps)),
            "safety_stops": float(sum(r is not None for r in log.safety.values())),
            "sim_blowup": float(log.status == "sim_blowup")}


def evaluate_episode_log(scenario, backbone, reflex=None, duration: float | None = None,
                         ports=(), progress: bool = False) -> EpisodeLog:
    """The EpisodeLog of one episode (``rollout.run_episode``), sampling SUCCESS_PORTS (and
    ``task_state``) plus `ports`; ``log.layout`` is the station's task layout."""
    diagram = MakeUniReflexDiagram(scenario, backbone, reflex)
    extra = ("task_state",) if diagram.HasOutputPort("task_state") else ()
    return run_episode(diagram, duration or scenario.duration, SUCCESS_PORTS + extra + tuple(ports),
                       faults=scenario.faults, progress=progress, seed=scenario.seed)


# Sampled by ``policy_episode`` (beside SUCCESS_PORTS): what the determinism checks compare.
LOG_PORTS = tuple(f"{arm}.{port}" for arm in ("left", "right")
                  for port in ("torque", "wrench", "tcp_pose", "safety_status", "tank_energy"))


def policy_episode(task: str, override: str | None, kind: str, duration: float,
                   reflex_seed: int | None = 0, reflex_hidden: int = 32) -> dict:
    """One policy rollout from names only (for process pools and Ray: no objects cross): the
    ``{task}_demo`` scenario with `override`, the shipped `kind` checkpoint, and an untrained
    reflex of width `reflex_hidden` initialised from ``torch.manual_seed(reflex_seed)`` (None:
    fixed impedance, no reflex). Returns the log's digest, status, events, safety and fault
    records and arrays (numpy)."""
    import torch

    from .checkpoints import checkpoint_path
    from .diagram import make_reflex_network
    from .networks.checkpoint import load_checkpoint
    from .scenario import load_scenario

    torch.set_num_threads(1)
    scenario = load_scenario(f"{task}_demo", override=override)
    backbone = load_checkpoint(checkpoint_path(kind))
    reflex = None
    if reflex_seed is not None:
        scenario.controllers.reflex.hidden_dim = reflex_hidden
        torch.manual_seed(reflex_seed)
        reflex = make_reflex_network(scenario, backbone)
    log = evaluate_episode_log(scenario, backbone, reflex, duration, ports=LOG_PORTS)
    return {"digest": log.digest(), "status": log.status, "message": log.message,
            "end_time": log.end_time, "events": log.events, "safety": log.safety,
            "faults": log.faults, "arrays": log.arrays}


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % for z = 1.96)."""
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denominator = 1 + z * z / trials
    center = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, center - half), min(1.0, center + half)
