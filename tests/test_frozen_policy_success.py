"""benchmarks/frozen_policy_success.py: saved runs of disjoint seeds merge into one table, and
an episode saved twice (or a frozen run mixed with a UniReflex one) is refused."""

import json
from pathlib import Path

import pytest

from benchmark_scripts import load_benchmark

FROZEN = "frozen backbone under fixed impedance"


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("frozen_policy_success")


def _run(path: Path, title: str, seeds, phase_I=1.0) -> str:
    path.write_text(json.dumps({"title": title, "command": [], "episodes": [
        {"kind": "dp", "task": "peel_note", "seed": s, "result": {"phase_I": phase_I, "phase_II": 0.0}}
        for s in seeds]}))
    return str(path)


def test_saved_runs_merge_in_seed_order_and_print_one_row(bench, tmp_path, capsys):
    a = _run(tmp_path / "a.json", FROZEN, [2002, 2000], phase_I=1.0)
    b = _run(tmp_path / "b.json", FROZEN, [2001], phase_I=0.0)
    results, title = bench.load_runs([a, b])
    assert title == FROZEN
    assert [seed for seed, _ in results["dp", "peel_note"]] == [2000, 2001, 2002]
    bench.print_table(results, title)
    row = [line for line in capsys.readouterr().out.splitlines() if line.startswith("dp")]
    assert len(row) == 1 and "2/3" in row[0] and "0/3" in row[0]


def test_an_episode_saved_twice_or_mixed_diagrams_are_refused(bench, tmp_path):
    a = _run(tmp_path / "a.json", FROZEN, [2000, 2001])
    with pytest.raises(ValueError, match=r"\('dp', 'peel_note', 2001\) is in both"):
        bench.load_runs([a, _run(tmp_path / "b.json", FROZEN, [2001])])
    with pytest.raises(ValueError, match="different diagrams"):
        bench.load_runs([a, _run(tmp_path / "c.json", "UniReflex", [2005])])
