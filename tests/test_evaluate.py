"""``unireflex evaluate``: the suites' episodes, the held-out check, the recovery score against
the task's target, every suite end to end on one task with a well-formed report, resume, and
Ray against the local pool."""

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from unireflex_drake.checkpoints import checkpoint_path, reflex_checkpoint_path
from unireflex_drake.controllers_config import ABLATIONS
from unireflex_drake.evaluate import SuitePlan, evaluate, plan_specs
from unireflex_drake.evaluate.episode import _recovery, spec_key
from unireflex_drake.evaluate.heldout import TrainingSeedError, check_heldout, checkpoint_seeds
from unireflex_drake.evaluate.report import (ablation_table, generalisation_table, phase_ii_matrix,
                                              recovery_table, success_table)
from unireflex_drake.evaluate.runner import run_specs, spec_digest
from unireflex_drake.evaluate.suites import suite_specs
from unireflex_drake.evaluation import episode_override
from unireflex_drake.scenario import load_scenario


def _scenario(spec):
    return load_scenario(f"{spec['task']}_demo", override=episode_override(
        spec["seed"], spec["duration"], spec["override"]))


def test_each_suite_draws_its_cells_and_their_scenarios_load(tmp_path):
    plan = SuitePlan(trials=2, kinds=("dp", "wam", "tavla"), rate_reflexes=str(tmp_path))
    success = suite_specs("success", plan)
    assert len(success) == 2 * 5 * 2 * 2 + 5 * 2 and {s["seed"] for s in success} == {2000, 2001}
    # a force-aware baseline runs as it is (no reflex), in Table 1 and beyond it only
    assert {s["diagram"] for s in success if s["kind"] == "tavla"} == {"frozen"}
    ablations = suite_specs("ablations", plan)
    assert {s["diagram"] for s in ablations} == {"frozen", "unireflex", *(
        f"ablation:{a}" for a in ABLATIONS if a != "none")}
    assert {s["task"] for s in ablations} == {"wipe_incline", "wipe_curve", "peel_note", "flip_chip_box"}
    assert {s["kind"] for s in ablations} == {"dp"}
    recovery = suite_specs("recovery", plan)
    assert len(recovery) == 2 * (3 + 3) * 2 * 2 and "tavla" not in {s["kind"] for s in recovery}
    for spec in (next(s for s in recovery if s["condition"] == "disturbance" and s["task"] == "peel_note"),
                 next(s for s in recovery if s["condition"] == "tcp_bias")):
        scenario = _scenario(spec)
        assert (scenario.peel_note.disturbance.enabled if spec["condition"] == "disturbance"
                else scenario.tcp_bias.enabled)
    rates = suite_specs("rates", plan)
    points = sorted({(s["rate"] or 0.0, s["latency"]) for s in rates})
    assert points == [(0.0, 0.05), (0.0, 0.1), (0.0, 0.3), (25.0, 0.1), (50.0, 0.1), (100.0, 0.05),
                      (100.0, 0.1), (100.0, 0.3), (200.0, 0.1), (500.0, 0.1)]
    s25 = next(s for s in rates if s["rate"] == 25.0)
    scenario = _scenario(s25)
    assert scenario.controllers.reflex.period == pytest.approx(0.04)
    assert scenario.controllers.policy.latency == pytest.approx(0.1)
    assert scenario.wipe_curve.disturbance.enabled and s25["reflex"].endswith("reflex_25hz.safetensors")
    beyond = suite_specs("generalisation", plan)
    assert len(beyond) == 2 * 5 * 2 * 2 + 5 * 2 and {s["condition"] for s in beyond} == {"generalisation"}
    wide = _scenario(next(s for s in beyond if s["task"] == "wipe_incline"))
    assert wide.wipe_incline.incline_deg == [25.0, 30.0]  # outside the demonstrations' 0–25°
    with pytest.raises(ValueError, match="--rate-reflexes"):
        suite_specs("rates", SuitePlan(trials=1))
    with pytest.raises(ValueError, match="unknown suite"):
        suite_specs("tables", plan)
    with pytest.raises(ValueError, match="kinds must be"):
        SuitePlan(kinds=("act",))  # no such policy
    # "all": one episode per key; Peel Note's Table 1 episodes carry force_tracking's trace.
    every = plan_specs(["all"], plan)
    keys = [spec_key(s) for s in every]
    assert len(keys) == len(set(keys))
    traced = [s for s in every if s.get("trace")]
    assert {(s["kind"], s["task"], s["seed"]) for s in traced} == {
        ("dp", "peel_note", 2000), ("wam", "peel_note", 2000), ("tavla", "peel_note", 2000),
        ("dp", "wipe_incline", 2000)}


def test_diagrams_keeps_only_the_named_rows_and_refuses_unknown_or_empty_ones():
    plan = SuitePlan(trials=3, seed0=2500, kinds=("dp",), tasks=("flip_chip_box", "plug_charger"),
                     diagrams=("ablation:manual", "frozen"))
    specs = plan_specs(["ablations"], plan)
    assert {(s["task"], s["diagram"]) for s in specs} == {("flip_chip_box", "ablation:manual"),
                                                          ("flip_chip_box", "frozen")}
    assert sorted(s["seed"] for s in specs if s["diagram"] == "frozen") == [2500, 2501, 2502]
    # the same frozen episodes as the full suite's (a folder of both resumes across them)
    full = {spec_key(s) for s in plan_specs(["ablations"], SuitePlan(trials=3, seed0=2500, kinds=("dp",),
                                                                     tasks=("flip_chip_box",)))}
    assert {spec_key(s) for s in specs} <= full
    with pytest.raises(ValueError, match="ablation:stiff"):
        SuitePlan(diagrams=("ablation:stiff",))
    with pytest.raises(ValueError, match="no episode of the suites"):  # Table 2 has no Plug row
        plan_specs(["ablations"], SuitePlan(trials=1, kinds=("dp",), tasks=("plug_charger",),
                                            diagrams=("ablation:manual",)))


def test_the_held_out_check_refuses_a_training_seed(tmp_path):
    shipped = [checkpoint_path("dp"), reflex_checkpoint_path("dp")]
    assert checkpoint_seeds(shipped[0])["wipe_curve"] == list(range(80))
    check_heldout([("wipe_curve", 2000), ("plug_charger", 2049)], shipped)
    with pytest.raises(TrainingSeedError, match=r"seed 79 of wipe_curve is a training seed .* 0–79"):
        check_heldout([("wipe_curve", 2000), ("wipe_curve", 79)], shipped)
    # A checkpoint that records its seeds is checked against those, not the shipped ones.
    from backbone_fixtures import tiny_backbone
    from unireflex_drake.networks.checkpoint import save_checkpoint

    recorded = save_checkpoint(tiny_backbone("dp"), tmp_path / "dp.safetensors", info={
        "data": {"tasks": {"wipe_incline": {"episodes": 2, "windows": 9, "seeds": [2000, 2003]}}}})
    check_heldout([("wipe_incline", 79), ("wipe_curve", 2003)], [recorded])
    with pytest.raises(TrainingSeedError, match="seed 2003 of wipe_incline"):
        check_heldout([("wipe_incline", 2003)], [recorded])
    unknown = save_checkpoint(tiny_backbone("dp"), tmp_path / "other.safetensors")
    with pytest.raises(TrainingSeedError, match="does not record its training seeds"):
        check_heldout([("wipe_incline", 2003)], [unknown])
    # and evaluate refuses before it runs anything
    with pytest.raises(TrainingSeedError, match="seed 5 of"):
        evaluate(["success"], SuitePlan(trials=1, seed0=5, kinds=("dp",), tasks=("peel_note",)),
                 tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_recovery_counts_from_the_onset_to_the_tasks_target():
    t = np.arange(0, 4, 0.01)
    scale = np.where((t >= 1.0) & (t < 1.5), 1.0, 0.0)[:, None]
    force = np.where(t < 1.0, 6.0, np.where(t < 2.0, 1.0, 10.0))  # target 10 N: reached at 2.0 s
    engaged = t >= 0.5
    r = _recovery("disturbance", {"time": t, "disturbance_scale": scale}, force, engaged, 10.0)
    assert r["disturbed"] and r["onset"] == pytest.approx(1.0) and r["T_rec"] == pytest.approx(1.0)
    r = _recovery("contact", {"time": t}, force, engaged, 10.0)  # from the first contact, 0.5 s
    assert r["onset"] == pytest.approx(0.5) and r["T_rec"] == pytest.approx(1.5)
    r = _recovery("disturbance", {"time": t, "disturbance_scale": 0 * scale}, force, engaged, 10.0)
    assert not r["disturbed"] and math.isnan(r["T_rec"])  # the push never landed: counted as such
    assert math.isnan(_recovery("disturbance", {"time": t, "disturbance_scale": scale},
                                np.full(len(t), 5.0), engaged, 10.0)["T_rec"])  # never at target


def _record(kind, task, seed, diagram, condition="nominal", **result):
    return {"kind": kind, "task": task, "seed": seed, "diagram": diagram, "condition": condition,
            "result": {"phase_I": 1.0, "phase_II": 0.0, "safety_stops": 0.0, **result}}


def test_the_tables_count_and_interval_each_cell():
    records = [_record("dp", "wipe_curve", s, "frozen", phase_II=float(s < 2001), F_err=0.5)
               for s in range(2000, 2004)]
    records += [_record("dp", "wipe_curve", s, "unireflex", phase_II=1.0, F_err=0.2)
                for s in range(2000, 2004)]
    records += [_record("dp", "wipe_curve", s, "ablation:no_force", phase_II=float(s < 2002), F_err=0.4)
                for s in range(2000, 2004)]
    glance = phase_ii_matrix(records + [_record("tavla", "wipe_curve", s, "frozen", phase_II=float(s < 2002))
                                        for s in range(2000, 2004)]).splitlines()
    assert glance[0] == "| task | dp | dp + UniReflex | tavla (baseline) |"
    assert glance[2] == "| wipe_curve | 1/4 (25 %) | **4/4 (100 %)** | 2/4 (50 %) |"
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in success_table(records).splitlines()[2:]]
    assert [r[2] for r in rows] == ["frozen", "unireflex", "ablation:no_force"]
    assert rows[0][5] == "1/4 25 % [5, 70]" and rows[1][6] == "+75" and rows[2][6] == "-50"
    records[-1]["result"].update(safety_stops=1.0, trips=["right:joint_torque"])
    table2 = ablation_table(records).splitlines()
    assert table2[0] == "| diagram | wipe_curve | safe stops / ep. (limits) |"
    assert table2[2] == "| full UniReflex | 4/4 100 % [51, 100] / 0.20 | 0.00 |"
    assert table2[3] == "| no_force | 2/4 50 % [15, 85] / 0.40 | 0.25 (joint_torque 1) |"
    beyond = [_record("dp", "wipe_incline", s, "frozen", "generalisation", phase_II=1.0)
              for s in range(2000, 2003)]
    beyond[0]["result"] = {"phase_I": 0.0, "phase_II": 0.0, "unreachable": "no IK"}
    (row,) = generalisation_table(beyond).splitlines()[2:]
    assert row.startswith("| wipe_incline | board incline 25–30° (0–25°) | dp | frozen | 3 | 1 | 2/2 100 %")
    recovery = [_record("dp", "peel_note", s, "unireflex", "disturbance", disturbed=s < 2003,
                        T_rec=0.5 if s < 2002 else math.nan) for s in range(2000, 2004)]
    recovery[3]["result"].update(safety_stops=2.0, trips=["left:ee_velocity", "right:ee_velocity"])
    (row,) = recovery_table(recovery).splitlines()[2:]
    assert "| 4 | 3 | 2/3 67 % [21, 94] | 0.50 [0.50, 0.50] |" in row
    assert row.endswith("| 0/4 0 % [0, 49] | 0.50 (ee_velocity 2) |")  # Phase II; stops per episode


@pytest.fixture(scope="module")
def every_suite(tmp_path_factory):
    """`evaluate --suite all` on Wipe (Curve), DP and the TA-VLA-style baseline, one 3 s trial
    (the rates suite with the shipped reflex as its only, 100 Hz, reflex), then the same command
    again."""
    out = tmp_path_factory.mktemp("evaluate")
    rates = out / "rate_reflexes"
    rates.mkdir()
    shutil.copy(reflex_checkpoint_path("dp"), rates / "reflex_100hz.safetensors")
    plan = SuitePlan(trials=1, kinds=("dp", "tavla"), tasks=("wipe_curve",), duration=3.0,
                     rate_reflexes=str(rates), rates=(100.0,), latencies=(0.1,))
    first = evaluate(["all"], plan, out / "report", workers=2, command="test", progress=False)
    again = evaluate(["all"], plan, out / "report", workers=2, command="test", progress=False)
    return out / "report", first, again


def test_every_suite_writes_a_well_formed_report(every_suite):
    out, first, _ = every_suite
    records = first["records"]
    # DP: 21 episodes; the baseline: Table 1, generalisation and Peel Note's force, frozen only
    assert first["lost"] == [] and first["ran"] == len(records) == 21 + 3
    assert {r["diagram"] for r in records if r["kind"] == "tavla"} == {"frozen"}
    assert all("error" not in r["result"] and r["result"]["phase_I"] in (0.0, 1.0) for r in records)
    text = (out / "report.md").read_text()
    for heading in ("## Table 1", "## Table 2", "## Table 3", "## Q4", "## Generalisation",
                    "## Force tracking"):
        assert heading in text
    assert "| task | dp | dp + UniReflex | tavla (baseline) |" in text
    for figure in ("success.png", "recovery.png", "rate_sweep.png", "force_tracking.png"):
        assert (out / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"]({figure})" in text
    rows = (out / "episodes.csv").read_text().splitlines()
    assert len(rows) == 1 + len(records) and rows[0].startswith("kind,task,seed,diagram,condition")
    recovery = [r for r in records if r["condition"] in ("disturbance", "tcp_bias")]
    assert len(recovery) == 4 and all({"disturbed", "onset", "T_rec"} <= set(r["result"]) for r in recovery)
    (traced,) = [r for r in records if r["task"] == "wipe_incline"]
    trace = traced["trace"]
    n = len(trace["time"])
    assert n == pytest.approx(3.0 / 0.01, abs=2) and trace["arm"] == "right"
    assert np.shape(trace["force"]) == np.shape(trace["F_ref"]) == (n, 3) and len(trace["gate"]) == n
    assert trace["target"] == load_scenario("wipe_incline_demo").wipe_incline.target_force


def test_a_rerun_runs_nothing_finished(every_suite, tmp_path):
    out, first, again = every_suite
    assert again["ran"] == 0
    timeless = lambda rs: [json.dumps({k: v for k, v in r.items() if k != "result"}, sort_keys=True)
                           for r in rs]
    assert timeless(again["records"]) == timeless(first["records"])
    # Table 2 alone at fewer seeds than the plan's trials: nothing to run, and the report's
    # header names the suite's own seeds
    shutil.copy(out / "episodes.jsonl", tmp_path / "episodes.jsonl")
    table2 = evaluate(["ablations"], SuitePlan(trials=5, ablation_trials=1, kinds=("dp",),
                                               tasks=("wipe_curve",), duration=3.0),
                      tmp_path, progress=False)
    assert table2["ran"] == 0 and len(table2["records"]) == 10  # frozen, UniReflex, 8 ablations
    assert "seeds 2000–2000, held out" in (tmp_path / "report.md").read_text()
    with pytest.raises(ValueError, match="no episode for tasks"):
        evaluate(["ablations"], SuitePlan(trials=1, kinds=("dp",), tasks=("plug_charger",)),
                 tmp_path, progress=False)
    with pytest.raises(ValueError, match="other settings"):  # the same episodes, another duration
        evaluate(["success"], SuitePlan(trials=1, kinds=("dp",), tasks=("wipe_curve",), duration=2.0),
                 out, progress=False)


def test_every_episode_runs_the_default_chunk_executor_and_its_digest_names_it():
    """Each spec carries the executor (EXECUTOR = ChunkPolicyConfig's defaults), the episode's
    scenario gets it, and a record made under another executor has another digest."""
    from unireflex_drake.controllers_config import ChunkPolicyConfig
    from unireflex_drake.evaluate.suites import EXECUTOR

    defaults = ChunkPolicyConfig()
    assert EXECUTOR == {"action_clock": defaults.action_clock, "blend_time": defaults.blend_time}
    (spec,) = suite_specs("success", SuitePlan(trials=1, kinds=("dp",), tasks=("plug_charger",)))[:1]
    assert spec["executor"] == EXECUTOR
    other = SuitePlan(trials=1, kinds=("dp",), tasks=("plug_charger",),
                      executor={"action_clock": "activation", "blend_time": 0.0})
    (old,) = suite_specs("success", other)[:1]
    policy = load_scenario("plug_charger_demo", override=episode_override(
        old["seed"], old["duration"], old["override"], executor=old["executor"])).controllers.policy
    assert (policy.action_clock, policy.blend_time) == ("activation", 0.0)
    assert spec_digest(old) != spec_digest(spec)
    with pytest.raises(ValueError, match="executor must give exactly"):
        SuitePlan(executor={"clock": "sample"})


def test_a_spec_digest_names_checkpoints_by_content_not_path(tmp_path):
    """A results folder resumes on another clone (other paths, same files) and refuses its
    records once a checkpoint is retrained in place; a frozen episode ignores the reflex file."""
    (spec,) = suite_specs("success", SuitePlan(trials=1, kinds=("dp",), tasks=("wipe_curve",)))[1:]
    assert spec["diagram"] == "unireflex"
    moved = {}
    for name in ("backbone", "reflex"):
        moved[name] = tmp_path / "clone" / Path(spec[name]).name
        moved[name].parent.mkdir(exist_ok=True)
        shutil.copyfile(spec[name], moved[name])
    elsewhere = {**spec, **{k: str(v) for k, v in moved.items()}}
    assert spec_digest(elsewhere) == spec_digest(spec)
    with open(moved["reflex"], "r+b") as f:  # one byte of the reflex changed: another checkpoint
        f.seek(-1, os.SEEK_END)
        last = f.read(1)
        f.seek(-1, os.SEEK_END)
        f.write(bytes([last[0] ^ 1]))
    os.utime(moved["reflex"], ns=(0, 10**9))  # a new mtime
    assert spec_digest(elsewhere) != spec_digest(spec)
    frozen = {**spec, "diagram": "frozen"}
    assert spec_digest({**frozen, "reflex": str(tmp_path / "absent.safetensors")}) == spec_digest(frozen)
    with pytest.raises(FileNotFoundError, match="absent"):
        spec_digest({**spec, "reflex": str(tmp_path / "absent.safetensors")})


def test_ray_gives_the_local_pools_records(tmp_path):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'unireflex_drake[ray]')")
    specs = suite_specs("success", SuitePlan(trials=1, kinds=("dp",), tasks=("wipe_incline",),
                                             duration=1.0))
    local = run_specs(specs, tmp_path / "local", workers=2, progress=False)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    assert not ray.is_initialized()
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        remote = run_specs(specs, tmp_path / "ray", workers=2, ray_address="auto", progress=False)
    finally:
        ray.shutdown()
    timeless = lambda rs: [json.dumps({**r, "result": {k: v for k, v in r["result"].items()
                                                        if k != "wall_s"}}, sort_keys=True) for r in rs]
    assert len(local["records"]) == 2 and timeless(remote["records"]) == timeless(local["records"])
