"""Scenario files with huge, negative or non-finite numbers: every number of a scenario has a
declared range, the shipped scenarios lie inside theirs, and NaN, ±inf and ±1e12 anywhere are a
ValueError at load (before any diagram exists) naming the key, the value and the range."""

import copy
import math
import re

import pytest
from pydrake.common.yaml import yaml_load

from unireflex_drake.scenario import SCENARIO_DIR, Scenario, load_scenario
from unireflex_drake.scenario_limits import numbers, range_of

NAMES = [k for p in sorted(SCENARIO_DIR.glob("*.yaml")) for k in yaml_load(filename=str(p)) or {}]


def _set(scenario, shown: str, value):
    """Set the number at `shown` (e.g. ``wipe_incline.board_size[0]``, ``teleop.durations.pass``)."""
    path, index = re.fullmatch(r"(.*?)(?:\[(\d+)\])?", shown).groups()
    *parents, last = path.split(".")
    node = scenario
    for part in parents:
        node = node[part] if isinstance(node, dict) else getattr(node, part)
    if isinstance(node, dict):
        node[last] = value
    elif index is not None:
        getattr(node, last)[int(index)] = value
    else:
        setattr(node, last, value)


def test_every_number_of_the_shipped_scenarios_has_a_range_and_lies_in_it():
    undeclared, outside = set(), []
    for scenario in [Scenario()] + [load_scenario(name) for name in NAMES]:
        for key, shown, value in numbers(scenario):
            accepted, declared = range_of(key)
            if not declared:
                undeclared.add(key)
            if value not in accepted:
                outside.append(f"{scenario.task}: {shown} = {value} outside {accepted}")
    assert not undeclared, f"add a range to scenario_limits.RANGES for {sorted(undeclared)}"
    assert not outside
    assert len(NAMES) >= 6


def test_nan_inf_and_huge_values_are_refused_for_every_number():
    """NaN and ±inf are named by the range check itself (it runs first); ±1e12 is refused by it
    or by the section's own relational check (e.g. a box longer than its wall)."""
    base = Scenario()
    cases = 0
    for key, shown, value in numbers(base):
        accepted, _ = range_of(key)
        if isinstance(value, int):
            bad = [10**12, -10**12]
        else:
            bad = [v for v in (math.nan, math.inf, -math.inf, 1e12, -1e12) if v not in accepted]
        for v in bad:
            scenario = copy.deepcopy(base)
            _set(scenario, shown, v)
            with pytest.raises(ValueError) as error:
                scenario.validate()
            if not math.isfinite(v):
                assert str(error.value) == (f"scenario {shown} = {v!r} is not a finite number; "
                                            f"accepted range {accepted}")
            cases += 1
    assert cases > 800
    assert [k for k, _, _ in numbers(base) if math.inf in range_of(k)[0]] == [
        "controllers.vic.reflex_force_margin"]  # the one number where inf means "unbounded"


def refused(override: str, match: str):
    with pytest.raises(ValueError, match=match):
        load_scenario("wipe_incline_demo", override=override)


@pytest.mark.parametrize("override, match", [
    ("{duration: 1e9}", r"^scenario duration = 1000000000\.0 is outside its accepted range \(0, 3600\] s$"),
    ("{duration: .nan}", r"^scenario duration = nan is not a finite number; accepted range \(0, 3600\] s$"),
    ("{duration: .inf}", r"^scenario duration = inf is not a finite number"),
    ("{duration: -1}", r"scenario\.duration must be > 0 s, got -1"),
    ("{seed: 99999999999999999999}", r"scenario seed = 99999999999999999999 is outside its accepted "
                                     r"range \[0, 4294967295\]"),
    ("{seed: 1" + "0" * 400 + "}", r"scenario seed = 10{400} is outside its accepted range"),
    ("{teleop: {passes: -3}}", r"passes >= 1; got .*-3"),
    ("{teleop: {passes: 1000000}}", r"teleop\.passes = 1000000 is outside its accepted range \[1, 100\]"),
    ("{teleop: {durations: {pass: 1e7}}}", r"teleop\.durations\.pass = 10000000\.0 .* \(0, 600\] s"),
    ("{wipe_incline: {board_size: [1e6, 0.24, 0.015]}}",
     r"wipe_incline\.board_size\[0\] = 1000000\.0 is outside its accepted range \(0, 2\] m"),
    ("{wipe_incline: {board_size: [-0.34, 0.24, 0.015]}}", r"board_size must be 3 positive lengths.*-0\.34"),
    ("{wipe_incline: {board_mass: 1e6}}", r"wipe_incline\.board_mass = 1000000\.0 .* \(0, 100\] kg"),
    ("{plug_charger: {socket_center: [0.55, 0.0, -1e6]}}",
     r"plug_charger\.socket_center\[2\] = -1000000\.0 is outside its accepted range \[-2, 2\] m"),
    ("{flip_chip_box: {box_size: [0.12, 0.08, 1e6]}}", r"flip_chip_box.*1000000\.0"),
    ("{station: {keypoint_noise_std: .nan}}", r"station\.keypoint_noise_std = nan is not a finite number"),
    ("{station: {arm_base_y: -.inf}}", r"station\.arm_base_y = -inf is not a finite number; accepted "
                                       r"range \[0, 1\] m"),
    ("{station: {time_step: 0}}", r"station\.time_step must be > 0 s, got 0"),
    ("{controllers: {reflex: {period: 0}}}", r"controllers\.reflex needs period > 0.*got 0"),
    ("{controllers: {gate: {period: -0.001}}}", r"period=-0\.001 must be > 0 s"),
    ("{controllers: {policy: {action_period: 1e6}}}",
     r"controllers\.policy\.action_period = 1000000\.0 is outside its accepted range \(0, 10\] s"),
    ("{controllers: {reflex: {hidden_dim: 10000000}}}", r"hidden_dim = 10000000 .* \[1, 8192\]"),
    ("{controllers: {vic: {k_max: 1e9}}}", r"controllers\.vic\.k_max = 1000000000\.0 .* \[0, 100000\]"),
    ("{faults: {max_wall_time: 1e9}}", r"faults\.max_wall_time = 1000000000\.0 .* \[0, 86400\] s"),
    ("{faults: {wrench: {spike_force: .nan}}}", r"faults\.wrench\.spike_force = nan is not a finite"),
    ("{peel_note: {bond_grid: [100000, 2]}}", r"peel_note\.bond_grid\[0\] = 100000 .* \[1, 100\]"),
])
def test_out_of_range_files_are_refused_naming_key_value_and_range(override, match):
    refused(override, match)


def test_inf_is_accepted_where_the_range_says_so():
    scenario = load_scenario("wipe_incline_demo", override="{controllers: {vic: {reflex_force_margin: .inf}}}")
    assert scenario.controllers.vic.reflex_force_margin == math.inf
