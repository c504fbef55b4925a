"""The rate sweep's summary, table and plot (its trials: test_evaluate.py)."""

import math

import numpy as np
import pytest

from unireflex_drake.analysis.rate_sweep import markdown_table, plot_sweep, summarize


def test_summary_table_and_plot():
    rows = [{"rate": r, "latency": 0.1, "disturbed": True, "T_rec": tr, "F_err": 0.1}
            for r, tr in ((None, 1.0), (None, math.nan), (100.0, 0.2), (100.0, 0.4))]
    rows.append({"rate": 100.0, "latency": 0.1, "disturbed": False, "T_rec": math.nan, "F_err": math.nan})
    rows.append({"rate": 100.0, "latency": 0.3, "disturbed": True, "T_rec": 0.5, "F_err": 0.2})
    table = summarize(rows)
    assert [(r["rate"], r["latency"], r["trials"], r["disturbed"], r["recovered"]) for r in table] == [
        (None, 0.1, 2, 2, 1), (100.0, 0.1, 3, 2, 2), (100.0, 0.3, 1, 1, 1)]
    assert table[1]["T_rec_median"] == pytest.approx(0.3)
    text = markdown_table(table)
    assert "none (chunk only)" in text and "| 100 Hz | 0.1 | 3 | 2 | 2 | 0.30 (0.25–0.35) |" in text
    fig = plot_sweep(table, 0.1, 100.0)
    assert len(fig.axes) == 4


def test_the_sweeps_demonstration_override_keeps_its_log_rate():
    """benchmarks/rate_sweep.py --demo-override: the user's YAML and the sweep's log period
    merged key by key (both under teleop), loadable as one scenario override."""
    import yaml

    from benchmark_scripts import load_benchmark
    from unireflex_drake.evaluate.suites import as_override
    from unireflex_drake.scenario import load_scenario

    sweep = load_benchmark("rate_sweep")
    user = yaml.safe_load("{teleop: {force_feedback: {gain: 0.015}, log_period: 0.5}, "
                          "wipe_curve: {disturbance: {enabled: true}}}")
    merged = sweep.merged(user, {"teleop": {"log_period": 0.002, "sample_period": 0.002}})
    assert merged == {"teleop": {"force_feedback": {"gain": 0.015}, "log_period": 0.002,
                                 "sample_period": 0.002},
                      "wipe_curve": {"disturbance": {"enabled": True}}}
    assert user["teleop"]["log_period"] == 0.5  # the inputs are left as they were
    scenario = load_scenario("wipe_curve_demo", override=as_override(merged))
    assert scenario.teleop.force_feedback.gain == 0.015 and scenario.teleop.log_period == 0.002
    assert scenario.wipe_curve.disturbance.enabled
