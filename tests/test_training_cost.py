"""benchmarks/training_cost.py measures what it says: Stage II has only the reflex trainable and
leaves the frozen backbone without gradients; joint fine-tuning backpropagates into both."""

import pytest

from benchmark_scripts import load_benchmark


@pytest.fixture(scope="module")
def training_cost():
    return load_benchmark("training_cost")


@pytest.mark.parametrize("row", ["dp", "wam"])
def test_stage2_trains_the_reflex_only_and_joint_trains_both(training_cost, row):
    a = training_cost.measure(row, "reflex", batch=2, fast_steps=5, repeats=1, device="cpu", threads=1)
    b = training_cost.measure(row, "joint", batch=2, fast_steps=5, repeats=1, device="cpu", threads=1)
    assert a["trainable"] == a["fast_params"] and b["trainable"] == b["slow_params"] + b["fast_params"]
    assert a["slow_params"] == b["slow_params"] > a["fast_params"]
    assert a["backward_ms"] > 0 and b["backward_ms"] > 0
    assert b["grad_norms"]["slow"] > 0 and a["grad_norms"]["slow"] == 0  # z carries the graph
