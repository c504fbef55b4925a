"""Closed-loop evaluation: one episode of a frozen backbone (with the reflex, or alone under
fixed impedance) in its task's station, scored by the task's physical success tests, and the
success counts of many episodes with their confidence intervals."""

import math
import time

import numpy as np

from .diagram import OPTIONAL_STATION_OUTPUTS, MakeUniReflexDiagram
from .rollout import EpisodeLog, run_episode
from .tasks import TASKS

# What the success tests and the force error read, beside time and gripper (task_state where
# the task has it).
SUCCESS_PORTS = ("keypoints_true", "object_contact_forces", "left.wrench", "right.wrench")
GRAVITY = np.array([0.0, 0.0, -9.81])


def contact_force(scenario, arrays: dict, layout, held_masses: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """((N,) the force the task's contact arm exerts along the task's contact axis [N] — its
    wrist wrench, the weight of what it holds taken out, as the demonstrations measure it —,
    (N,) bool where the task's contact is engaged (its own test, else the first contact pair's
    force above ``teleop.contact_threshold``), the task's target force [N])."""
    task, cfg = TASKS[scenario.task], getattr(scenario, scenario.task)
    script = task.teleop_script(layout, cfg, scenario.teleop)
    a = ("left", "right").index(script.contact_arm)
    held = np.asarray(arrays["gripper"])[:, a, None] * held_masses.get(script.contact_arm, 0.0) * GRAVITY
    force = (np.asarray(arrays[f"{script.contact_arm}.wrench"])[:, 3:] - held) @ script.contact_axis
    if script.engaged is not None:
        engaged = np.asarray(script.engaged(arrays), bool)
    else:
        pair = np.asarray(arrays["object_contact_forces"])[:, :3]
        engaged = np.linalg.norm(pair, axis=1) > scenario.teleop.contact_threshold
    return force, engaged, float(cfg.target_force)


def task_force_error(scenario, arrays: dict, layout, held_masses: dict) -> dict[str, float]:
    """F-err (paper Eq. 8) of the contact arm's force along the task's contact axis against the
    task's target force (``{task}.target_force``: what a good demonstration exerts — never a
    reflex's own F_ref), over the samples where the task's contact is engaged: Σ|F − F*| / Σ F*;
    NaN with no engaged sample. Also the mean engaged force and how long it was engaged [s]."""
    force, engaged, target = contact_force(scenario, arrays, layout, held_masses)
    dt = float(np.median(np.diff(arrays["time"]))) if len(arrays["time"]) > 1 else 0.0
    if not engaged.any():
        return {"F_err": float("nan"), "contact_force_N": float("nan"), "engaged_s": 0.0}
    return {"F_err": float(np.abs(force[engaged] - target).sum() / (target * engaged.sum())),
            "contact_force_N": float(force[engaged].mean()), "engaged_s": dt * float(engaged.sum())}


def evaluate_episode(scenario, backbone, reflex=None, duration: float | None = None,
                     progress: bool = False) -> dict:
    """Rolls `backbone` (+ `reflex`; None: fixed impedance) out for `duration` (default the
    scenario's) and returns ``score_episode`` of it plus the wall time [s]. It never raises for
    what happens inside the simulation."""
    start = time.perf_counter()
    log = evaluate_episode_log(scenario, backbone, reflex, duration, progress=progress)
    return {**score_episode(scenario, log), "wall_s": time.perf_counter() - start}


def score_episode(scenario, log: EpisodeLog) -> dict:
    """The task's success dict (``phase_I``, ``phase_II``, …) of an episode's log plus the
    number of grasp events, ``safety_stops`` (arms whose safe stop tripped) and their limits
    (``trips``: "arm:limit" names), ``sim_blowup`` (1.0 if the simulation blew up and the
    episode was ended early: its success is scored on what was recorded) and the force error
    against the task's target (``task_force_error``)."""
    arrays = dict(log.arrays)
    arrays.setdefault("task_state", np.zeros((len(arrays["time"]), 0)))
    result = TASKS[scenario.task].success(getattr(scenario, scenario.task), arrays, log.layout)
    grasps = [e for e in log.events if " grasps " in e or " releases " in e]
    trips = [f"{arm}:{r['limit']}" for arm, r in log.safety.items() if r is not None]
    return {**result, "grasp_events": float(len(grasps)), "safety_stops": float(len(trips)),
            "trips": trips, "sim_blowup": float(log.status == "sim_blowup"),
            **task_force_error(scenario, arrays, log.layout, log.held_masses)}


def evaluate_episode_log(scenario, backbone, reflex=None, duration: float | None = None,
                         ports=(), progress: bool = False, allow_contract=()) -> EpisodeLog:
    """The EpisodeLog of one episode (``rollout.run_episode``), sampling SUCCESS_PORTS, the
    optional station outputs the diagram has (``task_state``, ``disturbance_scale``) and
    `ports`; ``log.layout`` is the station's task layout. `allow_contract`: the reflex contract
    keys the scenario may change on purpose (``MakeUniReflexDiagram``)."""
    diagram = MakeUniReflexDiagram(scenario, backbone, reflex, allow_contract=tuple(allow_contract))
    extra = tuple(n for n in OPTIONAL_STATION_OUTPUTS if diagram.HasOutputPort(n))
    return run_episode(diagram, duration or scenario.duration,
                       tuple(dict.fromkeys(SUCCESS_PORTS + extra + tuple(ports))),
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


def episode_override(seed: int, duration: float | None = None, override: str = "",
                     ablation: str = "none", executor: dict | None = None) -> str:
    """One evaluation episode's scenario override: `override` (YAML) with its seed, its duration
    (unless None: the scenario's own), (unless "none") ``controllers.ablation`` and (unless
    None) the chunk executor ``controllers.policy`` settings `executor`, under any that
    `override` sets itself."""
    import yaml

    extra = yaml.safe_load(override) if override else {}
    if not isinstance(extra or {}, dict):
        raise ValueError(f"the override must be a YAML mapping, got {override!r}")
    extra = {**(extra or {}), "seed": int(seed)}
    if duration is not None:
        extra["duration"] = float(duration)
    if ablation != "none":
        extra["controllers"] = {**(extra.get("controllers") or {}), "ablation": ablation}
    if executor:
        controllers = extra.get("controllers") or {}
        policy = {**executor, **(controllers.get("policy") or {})}  # the override's own win
        extra["controllers"] = {**controllers, "policy": policy}
    return yaml.safe_dump(extra, default_flow_style=True).strip()
