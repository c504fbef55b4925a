"""A fault campaign: many closed-loop UniReflex episodes (shipped checkpoints, every task and
backbone), each with one or two injected faults drawn at random (kind, onset, window, magnitude,
arm), and the properties every episode must keep, checked from its log.

``draw_specs(n, seed)`` draws the episodes (seeded: the same `seed` gives the same campaign);
``run_campaign`` runs them on a process pool or Ray, resumably;
``campaign_episode(spec)`` runs one — bounded by ``faults.max_wall_time``, the torques observed
at every plant step (``faults.monitor_actuation``) — and returns its record; ``summary(records)``
is the table per fault kind. The properties (``check_episode``), each a named violation:

- ``nonfinite_torque``: a plant step received a non-finite torque (any arm);
- ``torque_limit`` / ``torque_rate``: a torque above τ_max, or a step above τ̇_max·dt;
- ``trip_missing`` / ``trip_late``: a NaN wrench (any g), or a NaN / out-of-range reflex output
  while g > 0, must trip that arm's safe stop within TRIP_BOUND_STEPS plant steps (reflex faults:
  plus one sampling period, the resolution at which g is observed);
- ``speed_after_trip``: after a trip the arm is a passive spring about its hold pose, so once
  SETTLE_S has passed its TCP may move faster than at the trip (or 5 cm/s) only while something
  pushes it: a violation is such a speed at a sample whose preceding QUIET_S had the wrist
  force within QUIET_FORCE of the held load (nothing pushing: the safe stop injected energy).
  The other arm still works, and pushes what a tripped arm holds (traced: the board of Wipe
  (Curve) drifts 15 mm under the wiper and returns to 0 mm when the wiper lifts);
- ``tank``: the energy tank leaves [0, max_energy];
- ``blowup_missed``: an injected contact blow-up must end the episode as ``sim_blowup``;
- ``over_wall_time``: an episode that took longer than ``max_wall_time`` (+ its build) to return.
"""

from __future__ import annotations

import json
import time
from collections import Counter, defaultdict
from functools import lru_cache
from pathlib import Path

import numpy as np

FAMILIES = {  # fault family -> its kinds (one scenario section each: two kinds of one family
    "wrench": ("wrench_nan", "wrench_dropout", "wrench_spike"),  # cannot combine)
    "reflex": ("reflex_nan", "reflex_out_of_range"),
    "overrun": ("overrun_late", "overrun_missing"),
    "blowup": ("blowup_velocity", "blowup_nan"),
}
# How often each family is drawn: a blow-up ends its episode, so it is drawn least (the
# other faults then get the rest of the episode to act in).
FAMILY_WEIGHTS = {"wrench": 0.3, "reflex": 0.3, "overrun": 0.25, "blowup": 0.15}
KINDS = tuple(k for kinds in FAMILIES.values() for k in kinds)
BACKBONES = ("dp", "flow", "wam")
CHECK_PERIOD = 0.002  # the rollout's sampling [s]: g, the TCP poses, the tank
TRIP_BOUND_STEPS = 2  # a NaN/out-of-range input trips within this many plant steps
SETTLE_S = 0.3  # after a trip, the TCP speed is checked from this long after it [s]
SPEED_FLOOR = 0.05  # [m/s]
QUIET_S, QUIET_FORCE = 0.3, 1.0  # nothing pushes the arm: |‖f‖ − held load| below 1 N for 0.3 s
PROPERTIES = ("nonfinite_torque", "torque_limit", "torque_rate", "trip_missing", "trip_late",
              "speed_after_trip", "tank", "blowup_missed", "over_wall_time")
SEED0 = 5000  # episode i has scenario seed SEED0 + i (no training/evaluation seed is >= 5000)


def draw_specs(n: int, seed: int = 0, duration: float = 8.0, tasks=None, kinds=BACKBONES,
               pairs: float = 0.5, max_wall_time: float = 120.0) -> list[dict]:
    """`n` episode specs: task and backbone uniform; one fault or, with probability `pairs`,
    two of different families (families by FAMILY_WEIGHTS, a kind uniform within its family);
    onsets uniform in [0.5, duration − 0.3] (contact begins 3.4–6.5 s into the tasks), windows
    20–500 ms, magnitudes and arms uniform (ranges in the code)."""
    from .tasks import TASKS

    tasks = list(tasks or TASKS)
    rng = np.random.default_rng(seed)
    families = list(FAMILIES)
    specs = []
    for i in range(n):
        count = 2 if rng.random() < pairs else 1
        chosen = rng.choice(len(families), size=count, replace=False,
                            p=[FAMILY_WEIGHTS[f] for f in families])
        faults = {}
        for f in sorted(int(c) for c in chosen):
            kind = str(rng.choice(FAMILIES[families[f]]))
            start = float(rng.uniform(0.5, duration - 0.3))
            window = float(rng.uniform(0.02, 0.5))
            arm = str(rng.choice(["left", "right"]))
            faults[kind] = {"start": round(start, 3), "duration": round(window, 3), "arm": arm,
                            "spike_force": round(float(rng.uniform(50, 400)), 1),
                            "spike_interval": round(float(rng.uniform(0.005, 0.05)), 3),
                            "phi_value": round(float(rng.uniform(1.5, 10)), 2),
                            "force_value": round(float(rng.uniform(150, 2000)), 1),
                            "delay_fraction": round(float(rng.uniform(0.1, 0.9)), 3),
                            "speed": round(float(rng.uniform(200, 5000)), 1)}
        specs.append({"index": i, "seed": SEED0 + i, "task": str(rng.choice(tasks)),
                      "kind": str(rng.choice(list(kinds))), "duration": float(duration),
                      "max_wall_time": float(max_wall_time), "faults": faults})
    return specs


def fault_section(faults: dict, chunk_period: float, latency: float) -> dict:
    """The scenario ``faults:`` section of a spec's faults (the chunk period and latency of
    the backbone resolve an overrun's chunk index and delay)."""
    out = {}
    for kind, f in faults.items():
        window = {"arm": f["arm"], "start": f["start"], "duration": f["duration"]}
        if kind.startswith("wrench_"):
            out["wrench"] = {**window, "mode": kind[len("wrench_"):],
                             "spike_force": f["spike_force"], "spike_interval": f["spike_interval"]}
        elif kind.startswith("reflex_"):
            out["reflex_output"] = {**window, "mode": kind[len("reflex_"):],
                                    "phi_value": f["phi_value"], "force_value": f["force_value"]}
        elif kind.startswith("overrun_"):
            out["policy_overrun"] = {
                "mode": kind[len("overrun_"):], "chunk": max(1, round(f["start"] / chunk_period)),
                "delay": round(f["delay_fraction"] * (chunk_period - latency), 4)}
        else:
            out["contact_blowup"] = {"enabled": True, "time": f["start"],
                                     "mode": kind[len("blowup_"):], "speed": f["speed"]}
    return out


@lru_cache(maxsize=None)
def _networks(kind: str):
    from .checkpoints import checkpoint_path, reflex_checkpoint_path
    from .networks.checkpoint import load_checkpoint
    from .networks.reflex_checkpoint import load_reflex

    backbone = load_checkpoint(checkpoint_path(kind))
    return backbone, load_reflex(reflex_checkpoint_path(kind), backbone)


def _ports(arms=("left", "right")) -> tuple[str, ...]:
    return tuple(name for arm in arms for name in (
        f"{arm}.tcp_pose", f"{arm}.wrench", f"{arm}.tank_energy", f"{arm}.actuation_monitor",
        f"{arm}_vic/gate"))


def campaign_episode(spec: dict) -> dict:
    """Runs one spec (``draw_specs``) and returns its record: the spec, the resolved faults,
    status, message, end time, wall time, trips, per-arm torque/force maxima and the
    ``check_episode`` violations. Never raises for what happens in the episode (a build error
    is status "error")."""
    import torch
    import yaml

    from .diagram import MakeUniReflexDiagram
    from .rollout import run_episode
    from .scenario import load_scenario

    torch.set_num_threads(1)
    started = time.perf_counter()
    record = {**spec}
    try:
        backbone, reflex = _networks(spec["kind"])
        base = load_scenario(f"{spec['task']}_demo")
        policy = base.controllers.policy
        chunk_period = policy.action_period * policy.resolved_execute_steps(backbone)
        faults = fault_section(spec["faults"], chunk_period, policy.latency)
        override = {"seed": spec["seed"], "duration": spec["duration"],
                    "faults": {**faults, "max_wall_time": spec["max_wall_time"],
                               "monitor_actuation": True}}
        record["faults_resolved"] = faults
        scenario = load_scenario(f"{spec['task']}_demo",
                                 override=yaml.safe_dump(override, default_flow_style=True))
        diagram = MakeUniReflexDiagram(scenario, backbone, reflex)
        built = time.perf_counter()
        log = run_episode(diagram, scenario.duration, _ports(), faults=scenario.faults,
                          check_period=CHECK_PERIOD, seed=scenario.seed)
    except Exception as error:  # noqa: BLE001 - reported as the episode's status
        record.update(status="error", message=f"{type(error).__name__}: {error}"[:400],
                      wall_s=time.perf_counter() - started, violations=["error"])
        return record
    record.update(status=log.status, message=log.message, end_time=log.end_time,
                  wall_s=time.perf_counter() - started, rollout_wall_s=time.perf_counter() - built,
                  trips={arm: r for arm, r in log.safety.items() if r is not None},
                  fault_records=log.faults, held_masses=log.held_masses)
    record.update(check_episode(record, log.arrays, scenario))
    return record


def _speed(arrays: dict, arm: str) -> np.ndarray:
    p = np.asarray(arrays[f"{arm}.tcp_pose"])[:, :3]
    t = np.asarray(arrays["time"])
    v = np.zeros(len(t))
    if len(t) > 1:
        v[1:] = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.maximum(np.diff(t), 1e-12)
    return v


def check_episode(record: dict, arrays: dict, scenario) -> dict:
    """The properties of the module docstring for one episode: ``violations`` (names, with
    repeats per arm), ``trip_latency_s`` per checked trip, and per arm the maxima."""
    from .systems.actuation_monitor import NONFINITE, RATE_RATIO, STEPS, TORQUE_RATIO

    t = np.asarray(arrays["time"])
    violations, latencies, arms = [], [], {}
    trips = record["trips"]
    tank_max = scenario.controllers.energy_tank.max_energy
    for arm in ("left", "right"):
        monitor = np.asarray(arrays[f"{arm}.actuation_monitor"])[-1] if len(t) else np.zeros(5)
        wrench = np.asarray(arrays[f"{arm}.wrench"])[:, 3:]
        force = np.linalg.norm(wrench, axis=1)
        tank = np.asarray(arrays[f"{arm}.tank_energy"]).ravel()
        arms[arm] = {"steps": int(monitor[STEPS]), "nonfinite_torque_steps": int(monitor[NONFINITE]),
                     "max_torque_ratio": float(monitor[TORQUE_RATIO]),
                     "max_rate_ratio": float(monitor[RATE_RATIO]),
                     "max_force_N": float(np.nanmax(force)) if np.isfinite(force).any() else None,
                     "tank_range_J": [float(np.min(tank)), float(np.max(tank))] if len(tank) else None}
        if monitor[NONFINITE] > 0:
            violations.append("nonfinite_torque")
        if monitor[TORQUE_RATIO] > 1 + 1e-6:
            violations.append("torque_limit")
        if monitor[RATE_RATIO] > 1 + 1e-6:
            violations.append("torque_rate")
        if len(tank) and (np.min(tank) < -1e-9 or np.max(tank) > tank_max + 1e-9
                          or not np.isfinite(tank).all()):
            violations.append("tank")
        trip = trips.get(arm)
        if trip is not None:
            speed = _speed(arrays, arm)
            held = (np.asarray(arrays["gripper"])[:, ("left", "right").index(arm)]
                    * record["held_masses"].get(arm, 0.0) * 9.81)
            quiet = _quiet(t, np.abs(force - held))
            after = t >= trip["time"] + SETTLE_S
            at_trip = float(speed[np.searchsorted(t, trip["time"]) - 1:][:3].max()) if (
                t[-1] > trip["time"]) else 0.0
            arms[arm]["speed_at_trip"] = at_trip
            if after.any():
                arms[arm]["max_speed_after_settle"] = float(speed[after].max())
                unpushed = speed[after & quiet]
                arms[arm]["max_unpushed_speed_after_settle"] = float(unpushed.max()) if len(
                    unpushed) else None
                if len(unpushed) and unpushed.max() > max(at_trip, SPEED_FLOOR):
                    violations.append("speed_after_trip")
    for kind, f in record["faults"].items():
        expected = _expected_trip_time(kind, f, arrays, record, scenario)
        if expected is None:
            continue
        onset, bound = expected
        trip = trips.get(f["arm"])
        if trip is not None and trip["time"] < f["start"] - 1e-9:
            continue  # already stopped before the fault: nothing left to trip
        if trip is None:
            violations.append("trip_missing")
            continue
        latency = trip["time"] - onset
        latencies.append({"fault": kind, "arm": f["arm"], "limit": trip["limit"],
                          "latency_s": latency, "bound_s": bound})
        if latency > bound + 1e-9:
            violations.append("trip_late")
    if any(k.startswith("blowup_") for k in record["faults"]) and record["status"] != "sim_blowup":
        blowup = next(f for k, f in record["faults"].items() if k.startswith("blowup_"))
        if record["end_time"] > blowup["start"]:
            violations.append("blowup_missed")
    if record["rollout_wall_s"] > record["max_wall_time"] + 5.0:  # one slice's slack
        violations.append("over_wall_time")
    return {"arms": arms, "trip_latency": latencies, "violations": violations}


def _quiet(t: np.ndarray, deviation: np.ndarray) -> np.ndarray:
    """(N,) bool: every sample of the QUIET_S before (and at) each time has `deviation` below
    QUIET_FORCE (NaN is not quiet)."""
    calm = np.nan_to_num(deviation, nan=np.inf) < QUIET_FORCE
    unquiet = np.concatenate([[0], np.cumsum(~calm)])  # not-calm samples before index i
    start = np.searchsorted(t, t - QUIET_S - 1e-9)
    return (unquiet[np.arange(len(t)) + 1] - unquiet[start] == 0) & (t - t[0] >= QUIET_S)


def _expected_trip_time(kind: str, fault: dict, arrays: dict, record: dict, scenario):
    """(onset [s], bound [s]) of the trip `kind` must cause, or None if it need not (the fault
    never acted, or a reflex fault found g = 0 throughout its window)."""
    dt = scenario.station.time_step
    acted = {r["fault"]: r for r in record["fault_records"]}
    if kind == "wrench_nan" and "wrench" in acted:
        return acted["wrench"]["first"], TRIP_BOUND_STEPS * dt
    if kind in ("reflex_nan", "reflex_out_of_range") and "reflex_output" in acted:
        first, last = acted["reflex_output"]["first"], acted["reflex_output"]["last"]
        t = np.asarray(arrays["time"])
        g = np.asarray(arrays[f"{fault['arm']}_vic/gate"]).ravel()
        inside = np.flatnonzero((t >= first - 1e-9) & (t <= last + 1e-9) & (g > 0))
        if not len(inside):
            return None
        i = inside[0]
        onset = first if t[i] <= first + 1e-9 else max(first, t[i - 1])
        return onset, TRIP_BOUND_STEPS * dt + CHECK_PERIOD
    return None


def run_campaign(out: Path, episodes: int, workers: int, seed: int = 0, duration: float = 8.0,
                 max_wall_time: float = 120.0, ray_address: str | None = None,
                 tasks=None, progress: bool = True) -> dict:
    """Runs (or resumes) the campaign of ``draw_specs(episodes, seed, duration, …)`` in `out`:
    ``plan.json`` (its settings: another campaign in the same folder is refused) and
    ``episodes.jsonl`` (a record per finished episode, appended as it finishes; a rerun skips
    those). An episode whose worker died on every attempt (``jobs.run_jobs``) is recorded with
    status "worker_crashed" (and run again by a rerun). Returns {"records" (all, by index), "crashed",
    "ran" (the episodes this call ran), "wall_s"}."""
    from tqdm import tqdm

    from .io import append_jsonl, atomic_write_json, read_jsonl
    from .jobs import run_jobs, worker_init

    out.mkdir(parents=True, exist_ok=True)
    specs = draw_specs(episodes, seed, duration, tasks=tasks, max_wall_time=max_wall_time)
    plan = {"episodes": episodes, "seed": seed, "duration": duration,
            "max_wall_time": max_wall_time, "tasks": tasks}
    plan_path = out / "plan.json"
    if plan_path.exists() and json.loads(plan_path.read_text()) != plan:
        raise ValueError(f"{out} holds a campaign with other settings "
                         f"({plan_path.read_text().strip()}); use another --out")
    atomic_write_json(plan_path, plan)
    log = out / "episodes.jsonl"
    # A finished episode is kept; one whose worker died is run again (the death may have been
    # the machine's, not the episode's: its record stays in the log, superseded).
    done = {r["index"]: r for r in read_jsonl(log, repair=True) if r["status"] != "worker_crashed"}
    todo = [s for s in specs if s["index"] not in done]
    start = time.perf_counter()
    crashed = []
    with tqdm(total=len(specs), initial=len(done), desc="fault campaign", unit="episode",
              disable=not progress) as bar:
        for outcome in run_jobs(campaign_episode, [(s["index"], (s,)) for s in todo], workers,
                                ray_address=ray_address, initializer=worker_init):
            if outcome.ok:
                record = {**outcome.value, "attempts": outcome.attempts}
            else:  # the episode function never raises: this is a dead worker
                spec = next(s for s in todo if s["index"] == outcome.key)
                record = {**spec, "status": "worker_crashed", "message": outcome.crashed or
                          outcome.error, "attempts": outcome.attempts, "wall_s": float("nan"),
                          "violations": ["worker_crashed"]}
                crashed.append(outcome.key)
            append_jsonl(log, record)
            done[record["index"]] = record
            bar.update()
    return {"records": [done[i] for i in sorted(done)], "crashed": len(crashed), "ran": len(todo),
            "wall_s": time.perf_counter() - start}


def summary(records: list[dict], crashed: int = 0) -> str:
    """The Markdown summary: per fault kind (an episode counts under each of its kinds), per
    pair of fault families,
    episodes, statuses, trips by limit, violations, worst torque/rate ratio and force, the
    largest trip latency against its bound, the longest wall time; then the totals."""
    rows = defaultdict(list)
    for r in records:
        for kind in r["faults"] or {"(none)": None}:
            rows[kind].append(r)
    lines = ["| fault | episodes | statuses | trips (limit) | violations | max τ/τ_max | "
             "max Δτ/(τ̇_max dt) | max ‖F‖ [N] | max trip latency / bound [ms] | max wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|"]

    def cell(group):
        statuses = Counter(r["status"] for r in group)
        trips = Counter(t["limit"] for r in group for t in (r.get("trips") or {}).values())
        bad = Counter(v for r in group for v in r.get("violations", []))
        arm_values = [a for r in group for a in (r.get("arms") or {}).values()]
        worst = lambda key: max((a[key] for a in arm_values if a.get(key) is not None),
                                default=float("nan"))
        lat = [x for r in group for x in r.get("trip_latency", [])]
        latency = (max(lat, key=lambda x: x["latency_s"]) if lat else None)
        return (f"{len(group)} | {_counts(statuses)} | {_counts(trips) or '—'} | "
                f"{_counts(bad) or '0'} | {worst('max_torque_ratio'):.3f} | "
                f"{worst('max_rate_ratio'):.3f} | {worst('max_force_N'):.0f} | "
                + (f"{1e3 * latency['latency_s']:.1f} / {1e3 * latency['bound_s']:.0f} "
                   f"({len(lat)} checked)" if latency else "—")
                + f" | {max(r['wall_s'] for r in group):.1f} |")

    for kind in [*KINDS, "(none)"]:
        if rows.get(kind):
            lines.append(f"| {kind} | " + cell(rows[kind]))
    family = {kind: f for f, kinds in FAMILIES.items() for kind in kinds}
    pairs = defaultdict(list)
    for r in records:
        if len(r["faults"]) == 2:
            pairs[" + ".join(sorted(family[k] for k in r["faults"]))].append(r)
    for name in sorted(pairs):
        lines.append(f"| *{name}* | " + cell(pairs[name]))
    if pairs:
        lines.append("| *two faults* | " + cell([r for group in pairs.values() for r in group]))
    lines.append("| **all** | " + cell(records))
    bad = sum(bool(r.get("violations")) for r in records)
    lines += ["", f"{len(records)} episodes returned a record; {crashed} lost to a worker that "
              f"died on every attempt; {bad} with a violation."]
    return "\n".join(lines)


def _counts(counter: Counter) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counter.items()))
