"""The fault campaign (issue 18): its episodes reach the regime each fault is for (a NaN wrench,
an out-of-range reflex output while the gate is open in contact) and trip the safe stop within
the stated latency; the checks flag what they exist for; a dozen drawn episodes on the pool
survive a worker killed with SIGKILL, and a rerun resumes without rerunning anything."""

import json

import numpy as np
import pytest

from unireflex_drake.fault_campaign import (PROPERTIES, campaign_episode, check_episode,
                                            draw_specs, fault_section, run_campaign, summary)
from unireflex_drake.scenario import load_scenario
from worker_killer import WorkerKiller

MAGNITUDES = {"arm": "right", "spike_force": 100.0, "spike_interval": 0.01, "phi_value": 3.0,
              "force_value": 500.0, "delay_fraction": 0.5, "speed": 1000.0}


def _spec(task, kind, seed, duration, faults):
    return {"index": 0, "seed": seed, "task": task, "kind": kind, "duration": duration,
            "max_wall_time": 120.0, "faults": {k: {**MAGNITUDES, **v} for k, v in faults.items()}}


def test_a_nan_wrench_trips_that_arms_safe_stop_at_once():
    record = campaign_episode(_spec("wipe_incline", "dp", 5001, 1.5,
                                    {"wrench_nan": {"start": 1.2, "duration": 0.05}}))
    assert record["status"] == "ok" and record["violations"] == []
    assert set(record["trips"]) == {"right"}
    assert record["trips"]["right"]["limit"] == "cartesian_force"
    (latency,) = record["trip_latency"]
    assert 0.0 <= latency["latency_s"] <= latency["bound_s"] == pytest.approx(0.002)
    right = record["arms"]["right"]
    assert right["steps"] == 1500 and right["nonfinite_torque_steps"] == 0
    assert right["max_rate_ratio"] <= 1.0 + 1e-9  # the rate limiter, seen at every plant step


def test_an_out_of_range_reflex_output_in_contact_trips_and_the_arm_settles():
    """Wipe (Curve), seed 5001: the gate is open from 5.04 s (after a first touch at 3.37–3.73
    s); the fault acts at 5.3 s."""
    record = campaign_episode(_spec("wipe_curve", "dp", 5001, 5.7,
                                    {"reflex_out_of_range": {"start": 5.3, "duration": 0.1}}))
    assert record["status"] == "ok" and record["violations"] == []
    assert record["trips"]["right"]["limit"] == "reflex_output"
    (latency,) = record["trip_latency"]
    assert latency["latency_s"] <= latency["bound_s"]
    right = record["arms"]["right"]
    assert right["max_speed_after_settle"] < max(right["speed_at_trip"], 0.05)
    assert right["max_force_N"] > 5.0  # in contact: the wrist feels the board


def _arrays(n=100, dt=0.01):
    t = dt * np.arange(n)
    monitor = np.tile([n * 10, 0, 0.5, 0.9, -1], (n, 1))
    arrays = {"time": t, "gripper": np.zeros((n, 2))}
    for arm in ("left", "right"):
        arrays.update({f"{arm}.tcp_pose": np.zeros((n, 9)), f"{arm}.wrench": np.zeros((n, 6)),
                       f"{arm}.tank_energy": np.full((n, 1), 0.5),
                       f"{arm}.actuation_monitor": monitor.copy(),
                       f"{arm}_vic/gate": np.zeros((n, 1))})
    return arrays


def _record(faults=None, trips=None, records=None):
    return {"faults": faults or {}, "trips": trips or {}, "fault_records": records or [],
            "held_masses": {"left": 0.0, "right": 0.0},
            "status": "ok", "end_time": 0.99, "rollout_wall_s": 1.0, "max_wall_time": 60.0}


def test_the_checks_flag_what_they_exist_for():
    scenario = load_scenario("wipe_incline_demo")
    assert check_episode(_record(), _arrays(), scenario)["violations"] == []
    arrays = _arrays()
    arrays["left.actuation_monitor"][-1, 1] = 3  # non-finite torque steps
    arrays["right.actuation_monitor"][-1, 3] = 1.5  # a step of 1.5 τ̇_max·dt
    arrays["right.tank_energy"][50] = -0.1
    assert sorted(check_episode(_record(), arrays, scenario)["violations"]) == [
        "nonfinite_torque", "tank", "torque_rate"]
    nan_wrench = {"wrench_nan": {**MAGNITUDES, "start": 0.5, "duration": 0.1}}
    acted = [{"fault": "wrench", "samples": 100, "first": 0.5, "last": 0.599}]
    assert check_episode(_record(nan_wrench, records=acted), _arrays(), scenario)[
        "violations"] == ["trip_missing"]
    late = {"right": {"limit": "cartesian_force", "time": 0.51, "value": np.nan}}
    assert check_episode(_record(nan_wrench, late, acted), _arrays(), scenario)[
        "violations"] == ["trip_late"]
    moving = _arrays()
    moving["right.tcp_pose"][60:, 0] = 0.01 * np.arange(40)  # 1 m/s, 0.4 s after a trip at 0.2
    tripped = {"right": {"limit": "ee_velocity", "time": 0.2, "value": 3.0}}
    assert check_episode(_record(trips=tripped), moving, scenario)["violations"] == [
        "speed_after_trip"]  # nothing pushes it (its wrist reads 0 N): the stop injected energy
    moving["right.wrench"][30:, 5] = 12.0  # the other arm pushes what it holds: allowed
    assert check_episode(_record(trips=tripped), moving, scenario)["violations"] == []
    moving["right.wrench"][30:70, 5] = 0.0  # pushed only from 0.7 s: 0.6–0.69 s is quiet
    assert check_episode(_record(trips=tripped), moving, scenario)["violations"] == [
        "speed_after_trip"]
    reflex = {"reflex_nan": {**MAGNITUDES, "start": 0.5, "duration": 0.1}}
    acted = [{"fault": "reflex_output", "samples": 100, "first": 0.5, "last": 0.599}]
    assert check_episode(_record(reflex, records=acted), _arrays(), scenario)[
        "violations"] == []  # g = 0 throughout the window: the Phase I law needs no trip
    open_gate = _arrays()
    open_gate["right_vic/gate"][55:] = 1.0
    assert check_episode(_record(reflex, records=acted), open_gate, scenario)[
        "violations"] == ["trip_missing"]
    assert set(check_episode(_record(), arrays, scenario)["violations"]) <= set(PROPERTIES)


def test_draws_are_seeded_and_overruns_resolve_within_the_chunk_period():
    a, b = draw_specs(40, seed=3), draw_specs(40, seed=3)
    assert a == b and a != draw_specs(40, seed=4)
    assert all(1 <= len(s["faults"]) <= 2 for s in a)
    assert all(0.5 <= f["start"] <= 7.7 for s in a for f in s["faults"].values())
    section = fault_section({"overrun_late": {**MAGNITUDES, "start": 1.0, "duration": 0.1,
                                              "delay_fraction": 0.9}}, chunk_period=0.8,
                            latency=0.1)
    assert section == {"policy_overrun": {"mode": "late", "chunk": 1, "delay": 0.63}}


def test_a_dozen_episodes_survive_a_killed_worker_and_a_rerun_reruns_nothing(tmp_path):
    log = tmp_path / "episodes.jsonl"
    killer = WorkerKiller(lambda: log.exists() and len(log.read_text().splitlines()) >= 2)
    killer.start()
    first = run_campaign(tmp_path, 12, workers=2, seed=7, duration=1.5, progress=False)
    killer.join(timeout=1)
    assert killer.killed is not None
    records = first["records"]
    assert [r["index"] for r in records] == list(range(12)) and first["crashed"] == 0
    assert any(r["attempts"] == 2 for r in records)  # the killed worker's episode, rerun
    assert all(r["status"] in ("ok", "sim_blowup") for r in records)
    assert [r for r in records if r["violations"]] == []
    lines = log.read_text().splitlines()
    assert len(lines) == 12 and len({json.loads(x)["index"] for x in lines}) == 12
    log.write_text("\n".join(lines[:11]) + "\n" + lines[11][:30])  # a kill cut the last write
    again = run_campaign(tmp_path, 12, workers=2, seed=7, duration=1.5, progress=False)
    assert [r["index"] for r in again["records"]] == list(range(12))
    same = lambda rs: [json.dumps(r, sort_keys=True) for r in rs]  # NaN != NaN as numbers
    assert same(again["records"][:11]) == same(records[:11])  # kept, not rerun
    assert first["ran"] == 12 and again["ran"] == 1  # the torn one ran again, not twelve
    # (counted, not timed: a rerun's pool start-up alone is ~8 s of a 26 s first run here)
    assert "| **all** | 12 |" in summary(again["records"])
    with pytest.raises(ValueError, match="other settings"):
        run_campaign(tmp_path, 12, workers=2, seed=8, duration=1.5, progress=False)


def test_ray_gives_the_local_pools_records(tmp_path):
    """The same campaign on Ray and on the local pool: the same records, wall times aside."""
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'unireflex_drake[ray]')")
    import os

    local = run_campaign(tmp_path / "local", 3, workers=2, seed=11, duration=1.2, progress=False)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    assert not ray.is_initialized()
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1",
             log_to_driver=False)
    try:
        remote = run_campaign(tmp_path / "ray", 3, workers=2, seed=11, duration=1.2,
                              ray_address="auto", progress=False)
    finally:
        ray.shutdown()
    timeless = lambda rs: [json.dumps({k: v for k, v in r.items() if "wall" not in k},
                                      sort_keys=True) for r in rs]
    assert timeless(remote["records"]) == timeless(local["records"])
