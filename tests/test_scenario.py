"""Scenarios load from YAML into dataclasses and bad values are refused before any simulation."""

import pytest

from unireflex_drake.scenario import Scenario, load_scenario, make_task_layout


def test_named_scenarios_load_with_defaults_and_overrides():
    demo = load_scenario("wipe_incline_demo")
    assert demo.task == "wipe_incline" and demo.seed == 0
    assert demo.station.time_step == 0.001 and demo.controllers.reflex.period == 0.01
    bench = load_scenario("wipe_incline_benchmark", override="{seed: 7, controllers: {gate: {force_on: 6.0}}}")
    assert bench.wipe_incline.start_in_contact and bench.seed == 7
    assert bench.controllers.gate.force_on == 6.0


def test_the_seed_fixes_the_layout():
    a, b = make_task_layout(Scenario(seed=4)), make_task_layout(Scenario(seed=4))
    c = make_task_layout(Scenario(seed=5))
    assert a.info == b.info and a.info != c.info
    lo, hi = Scenario().wipe_incline.incline_deg
    incline = [make_task_layout(Scenario(seed=s)).info["incline_deg"] for s in range(20)]
    assert all(lo <= x <= hi for x in incline) and max(incline) - min(incline) > 10


@pytest.mark.parametrize("override, message", [
    ("{sed: 1}", "sed"),  # unknown key
    ("{controllers: {vic: {k_max: 1.0, k_min: 5.0}}}", "k_min/k_max"),
    ("{controllers: {reflex: {period: -0.01}}}", "period > 0"),
    ("{controllers: {reflex: {period: 0.0105}}}", "not a multiple of the plant step"),
    ("{controllers: {policy: {latency: 0.8}}}", "must be below the chunk period"),
    ("{controllers: {gate: {force_off: 9.0}}}", "force_off"),
    ("{wipe_incline: {incline_deg: [10, 5]}}", "incline_deg"),
    ("{teleop: {label_mode: cube}}", "label_mode"),
    ("{station: {discrete_contact_approximation: tamsi}}", "discrete_contact_approximation"),
    ("{task: peel}", "scenario.task"),
])
def test_bad_scenarios_are_refused_with_the_value_named(override, message):
    with pytest.raises(ValueError, match=message):
        load_scenario("wipe_incline_demo", override=override)


def test_unknown_scenario_names_the_known_ones():
    with pytest.raises(KeyError, match="wipe_incline_demo"):
        load_scenario("no_such_scenario")


def test_safety_tank_and_faults_sections_default_to_the_panda_on_and_nothing_injected():
    s = load_scenario("wipe_incline_demo")
    assert s.controllers.safety.enabled and s.controllers.energy_tank.enabled
    assert s.controllers.safety.joint_torque == [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]
    assert not s.faults.any_injected and s.controllers.gate.on_nonfinite_wrench == "hold"
    off = load_scenario("wipe_incline_demo", override="{controllers: {safety: {enabled: false}, "
                        "energy_tank: {enabled: false}}, faults: {wrench: {mode: dropout}}}")
    assert not off.controllers.safety.enabled and off.faults.any_injected
