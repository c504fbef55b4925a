"""One evaluation episode, from names only (a process-pool or Ray job: no objects cross).

A *spec* is a JSON-able dict:

- ``kind`` (dp, flow, wam), ``backbone`` and ``reflex`` (checkpoint paths; ``reflex`` unused by
  the frozen diagram), ``task``, ``seed``, ``duration`` [s]; optional ``executor``: the chunk
  executor's ``controllers.policy`` settings (``suites.EXECUTOR``);
- ``diagram``: "frozen" (the backbone alone under fixed impedance), "unireflex", or
  "ablation:NAME" (UniReflex under ``controllers.ablation`` NAME);
- ``condition``: a name for ``override`` (a scenario YAML override for the episode: a
  disturbance, a TCP bias, a reflex period), "nominal" without one; ``allow_contract``: the
  reflex contract keys the override may change on purpose (e.g. the latency of a rate sweep);
- ``recovery``: None, "disturbance" (T_rec from the onset of the task's push) or "contact"
  (T_rec from the first engaged contact: a TCP bias that shifts where the contact is found);
- ``trace``: also return the contact arm's force, F_ref and gate at 100 Hz (the force figure);
- optional ``rate`` [Hz] and ``latency`` [s]: carried into the record (the rate sweep's axes).

``run_spec(spec)`` returns ``{key fields, "result": {...}}``: the task's Phase I / II tests,
safe stops and their limits, F-err against the task's target force (``evaluation``), the wall
time (``unreachable``, the message, if the drawn layout is out of the arms' reach), and with
``recovery`` set: ``disturbed`` (the disturbance landed: the push started, or
the contact was reached), ``onset`` [s] and ``T_rec`` [s] — until the force along the task's
contact axis is within ±20 % of the task's target force for 0.2 s (NaN: not recovered). A
rollout that raises is a failed episode with its ``error``; it never raises itself.
"""

from __future__ import annotations

import math
import time
from functools import lru_cache

import numpy as np

KEY_FIELDS = ("kind", "task", "seed", "diagram", "condition")
DIAGRAMS = ("frozen", "unireflex")
ABLATION = "ablation:"  # diagram name prefix of an ablation
TRACE_PERIOD = 0.01  # [s]
RECOVERY_BAND, RECOVERY_HOLD = 0.2, 0.2  # ±20 % of the target force, held 0.2 s


def spec_key(spec: dict) -> tuple:
    """The (kind, task, seed, diagram, condition) that names an episode in every record."""
    return tuple(spec.get(k, "nominal") if k == "condition" else spec[k] for k in KEY_FIELDS)


@lru_cache(maxsize=None)
def _backbone(path: str):
    from ..networks.checkpoint import load_checkpoint
    return load_checkpoint(path)


@lru_cache(maxsize=None)
def _reflex(path: str, backbone_path: str, fast_steps_per_action: float | None):
    from ..networks.reflex_checkpoint import load_reflex
    return load_reflex(path, _backbone(backbone_path), fast_steps_per_action=fast_steps_per_action)


def run_spec(spec: dict) -> dict:
    """The record of one episode (module docstring)."""
    import torch

    torch.set_num_threads(1)
    start = time.perf_counter()
    record = {**dict(zip(KEY_FIELDS, spec_key(spec))),
              **{k: spec[k] for k in ("rate", "latency") if k in spec}}
    from ..station.bimanual_station import UnreachableLayoutError

    try:
        result, trace = _rollout(spec)
    except UnreachableLayoutError as error:  # the layout, not the policy: counted apart
        result, trace = {"phase_I": 0.0, "phase_II": 0.0, "unreachable": str(error)[:300]}, None
    except Exception as error:  # noqa: BLE001 - a failed rollout is a failed episode, reported
        result, trace = {"phase_I": 0.0, "phase_II": 0.0, "error": repr(error)[:300]}, None
    result["wall_s"] = time.perf_counter() - start
    return {**record, "result": result, **({"trace": trace} if trace is not None else {})}


def _rollout(spec: dict) -> tuple[dict, dict | None]:
    from ..evaluation import contact_force, episode_override, evaluate_episode_log, score_episode
    from ..scenario import load_scenario

    diagram = spec["diagram"]
    ablation = diagram[len(ABLATION):] if diagram.startswith(ABLATION) else "none"
    scenario = load_scenario(f"{spec['task']}_demo", override=episode_override(
        spec["seed"], spec["duration"], spec.get("override", ""), ablation, spec.get("executor")))
    reflex = None
    if diagram != "frozen":
        period = scenario.controllers.reflex.period
        reflex = _reflex(spec["reflex"], spec["backbone"],
                         scenario.controllers.policy.action_period / period)
    arm = _contact_arm(scenario)
    ports = []
    if spec.get("trace"):
        ports += [f"{arm}_vic/gate"] + ([f"gru_reflex/{arm}.F_ref"] if reflex is not None else [])
    log = evaluate_episode_log(scenario, _backbone(spec["backbone"]), reflex, ports=ports,
                               allow_contract=spec.get("allow_contract", ()))
    result = score_episode(scenario, log)
    arrays = dict(log.arrays)
    force, engaged, target = contact_force(scenario, arrays, log.layout, log.held_masses)
    if spec.get("recovery"):
        result.update(_recovery(spec["recovery"], arrays, force, engaged, target))
    trace = _trace(arrays, arm, force, engaged, target, reflex is not None) if spec.get("trace") else None
    return result, trace


def _contact_arm(scenario) -> str:
    from ..tasks import TASKS, make_task_layout

    cfg = getattr(scenario, scenario.task)
    layout = make_task_layout(scenario.task, cfg, scenario.seed)
    return TASKS[scenario.task].teleop_script(layout, cfg, scenario.teleop).contact_arm


def _recovery(kind: str, arrays: dict, force: np.ndarray, engaged: np.ndarray, target: float) -> dict:
    from ..force_metrics import recovery_time_to_target

    t = np.asarray(arrays["time"])
    if kind == "disturbance":
        if "disturbance_scale" not in arrays:
            raise ValueError("recovery 'disturbance' needs the task's disturbance enabled")
        started = np.asarray(arrays["disturbance_scale"])[:, 0] > 0
    elif kind == "contact":
        started = engaged
    else:
        raise ValueError(f"recovery must be 'disturbance' or 'contact', got {kind!r}")
    if not started.any():
        return {"disturbed": False, "onset": math.nan, "T_rec": math.nan}
    onset = float(t[np.argmax(started)])
    return {"disturbed": True, "onset": onset,
            "T_rec": recovery_time_to_target(t, force, target, onset, RECOVERY_BAND, RECOVERY_HOLD)}


def _trace(arrays: dict, arm: str, force: np.ndarray, engaged: np.ndarray, target: float,
           has_reflex: bool) -> dict:
    """Lists at TRACE_PERIOD: time, the contact arm's exerted force (3) and along the task's
    axis, the engaged flag, the gate and F_ref (3; zeros without a reflex), the target."""
    from ..force_metrics import exerted_force

    t = np.asarray(arrays["time"])
    step = max(1, int(round(TRACE_PERIOD / float(np.median(np.diff(t)))))) if len(t) > 1 else 1
    take = slice(None, None, step)
    n = len(t[take])
    gate = arrays.get(f"{arm}_vic/gate")
    f_ref = arrays.get(f"gru_reflex/{arm}.F_ref") if has_reflex else None
    as_list = lambda x: np.round(np.asarray(x, float), 4).tolist()
    return {"arm": arm, "target": target, "time": as_list(t[take]),
            "force": as_list(exerted_force(arrays[f"{arm}.wrench"])[take]),
            "axis_force": as_list(force[take]), "engaged": np.asarray(engaged[take], int).tolist(),
            "gate": as_list(gate[take, 0] if gate is not None else np.zeros(n)),
            "F_ref": as_list(f_ref[take] if f_ref is not None else np.zeros((n, 3)))}
