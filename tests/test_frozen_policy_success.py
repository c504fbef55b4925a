"""benchmarks/frozen_policy_success.py: saved runs of disjoint seeds merge into one table, a
frozen and a UniReflex run of the same seeds into two rows with the Δ between them, and an
episode saved twice is refused."""

import json
from pathlib import Path

import pytest

from benchmark_scripts import load_benchmark


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("frozen_policy_success")


def _run(path: Path, seeds, phase_I=1.0, phase_II=0.0, diagram=None) -> str:
    episodes = [{"kind": "dp", "task": "peel_note", "seed": s,
                 "result": {"phase_I": phase_I, "phase_II": phase_II, "safety_stops": 0.0}}
                for s in seeds]
    for e in episodes:
        if diagram is not None:  # runs saved before the diagram was recorded are frozen ones
            e["diagram"] = diagram
    path.write_text(json.dumps({"command": [], "episodes": episodes}))
    return str(path)


def _rows(text: str) -> list[list[str]]:
    return [[c.strip() for c in line.split("|")[1:-1]] for line in text.splitlines()
            if line.startswith("| dp")]


def test_saved_runs_merge_into_one_row_per_diagram(bench, tmp_path):
    a = _run(tmp_path / "a.json", [2002, 2000], phase_I=1.0)
    b = _run(tmp_path / "b.json", [2001], phase_I=0.0, diagram="frozen")
    episodes = bench.load_runs([a, b])
    assert sorted(e["seed"] for e in episodes) == [2000, 2001, 2002]
    assert {e["diagram"] for e in episodes} == {"frozen"}
    (row,) = _rows(bench.table(episodes))
    assert row[:4] == ["dp", "peel_note", "frozen", "3"]
    assert row[4].startswith("2/3") and row[5].startswith("0/3")


def test_a_frozen_and_a_unireflex_run_give_the_phase_two_difference(bench, tmp_path):
    frozen = _run(tmp_path / "f.json", [2000, 2001, 2002, 2003], phase_II=0.0)
    reflex = _run(tmp_path / "r.json", [2000, 2001, 2002, 2003], phase_II=1.0, diagram="unireflex")
    rows = _rows(bench.table(bench.load_runs([frozen, reflex])))
    assert [r[2] for r in rows] == ["frozen", "unireflex"]
    assert rows[0][6] == "" and rows[1][6] == "+100"


def test_an_episode_saved_twice_is_refused(bench, tmp_path):
    a = _run(tmp_path / "a.json", [2000, 2001])
    with pytest.raises(ValueError, match=r"\('dp', 'peel_note', 2001, 'frozen'\) is in both"):
        bench.load_runs([a, _run(tmp_path / "b.json", [2001], diagram="frozen")])


def test_an_episode_override_keeps_the_users_and_sets_seed_duration_ablation():
    import yaml

    from unireflex_drake.evaluation import episode_override

    merged = yaml.safe_load(episode_override(2003, 12.0, "{controllers: {vic: {force_limit: 30}}}",
                                             "no_force"))
    assert merged == {"seed": 2003, "duration": 12.0,
                      "controllers": {"vic": {"force_limit": 30}, "ablation": "no_force"}}
    assert yaml.safe_load(episode_override(5)) == {"seed": 5}  # the scenario's own duration
    executor = {"action_clock": "activation", "blend_time": 0.0}
    merged = yaml.safe_load(episode_override(7, None, "{controllers: {policy: {latency: 0.3, "
                                                      "blend_time: 0.2}}}", executor=executor))
    assert merged["controllers"] == {"policy": {"action_clock": "activation", "blend_time": 0.2,
                                                "latency": 0.3}}  # the override's own wins
    with pytest.raises(ValueError, match="YAML mapping"):
        episode_override(1, 1.0, "[1, 2]")
