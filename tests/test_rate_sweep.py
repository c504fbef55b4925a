"""The rate sweep's scoring (onset, T_rec against F_ref or the pre-onset force, F-err over the
engaged samples), its table and plot, and the scenarios its trials run."""

import math

import numpy as np
import pytest

from unireflex_drake.analysis.rate_sweep import (
    Trial, markdown_table, plot_sweep, score_trial, summarize, sweep_trials, trial_scenario_override)
from unireflex_drake.scenario import load_scenario


def _log(with_reflex=True):
    """A 3 s trial: 10 N down until a push at 1.0 s doubles it for 0.4 s, then back."""
    t = np.arange(0, 3, 0.01)
    force = np.tile([0.0, 0.0, 10.0], (len(t), 1))
    force[(t >= 1.0) & (t < 1.4), 2] = 20.0
    log = {"time": t, "right.wrench": np.hstack([np.zeros((len(t), 3)), -force]),
           "right_vic/gate": np.where(t >= 0.5, 1.0, 0.0)[:, None],
           "disturbance_scale": np.where((t >= 1.0) & (t < 1.4), 1.0, 0.0)[:, None]}
    if with_reflex:
        log["gru_reflex/right.F_ref"] = np.tile([0.0, 0.0, 10.0], (len(t), 1))
    return log


def test_score_against_the_reflex_reference_and_without_one():
    s = score_trial(_log(), "right", has_reflex=True)
    assert s["disturbed"] and s["onset"] == pytest.approx(1.0)
    assert s["T_rec"] == pytest.approx(0.4, abs=1e-9)
    # F-err over g > 0.5 (t ≥ 0.5 s): 40 samples off by 10 N out of 250 at 10 N.
    assert s["F_err"] == pytest.approx(40 * 10 / (250 * 10))
    s = score_trial(_log(with_reflex=False), "right", has_reflex=False)
    assert s["T_rec"] == pytest.approx(0.4, abs=1e-9) and math.isnan(s["F_err"])  # pre-onset 10 N
    quiet = _log()
    quiet["disturbance_scale"][:] = 0.0
    assert not score_trial(quiet, "right", True)["disturbed"]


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


def test_trials_cover_the_points_and_their_scenarios_load():
    trials = sweep_trials("wipe_curve", "dp.safetensors", {25.0: "a", 100.0: "b"}, [None, 25.0, 100.0],
                          [0.05, 0.3], trials=2, seed0=2000, duration=5.0, nominal_latency=0.1,
                          nominal_rate=100.0)
    points = sorted({(t.rate or 0.0, t.latency) for t in trials})
    assert points == [(0.0, 0.05), (0.0, 0.1), (0.0, 0.3), (25.0, 0.1), (100.0, 0.05), (100.0, 0.1),
                      (100.0, 0.3)]
    assert len(trials) == 2 * len(points) and {t.seed for t in trials} == {2000, 2001}
    with pytest.raises(ValueError, match=r"no reflex checkpoint for rate\(s\) \[50.0\]"):
        sweep_trials("wipe_curve", "dp", {}, [50.0], [0.1], 1, 0, 1.0, 0.1, 100.0)
    scenario = load_scenario("wipe_curve_demo", override=trial_scenario_override(
        Trial("wipe_curve", 2001, 25.0, 0.3, "dp", "a", 5.0)))
    assert scenario.seed == 2001 and scenario.duration == 5.0
    assert scenario.controllers.reflex.period == pytest.approx(0.04)
    assert scenario.controllers.policy.latency == pytest.approx(0.3)
    assert scenario.wipe_curve.disturbance.enabled
