"""Bad input everywhere a user touches: each class is refused before any simulation starts, with
an error that names the value and what was expected."""

import numpy as np
import pytest
import torch

from unireflex_drake.dataset.store import DatasetError, check_episode_arrays
from unireflex_drake.diagram import MakeUniReflexDiagram, make_reflex_network
from unireflex_drake.networks import MlpChunkBackbone
from unireflex_drake.rollout import run_episode
from unireflex_drake.scenario import load_scenario


def refused(override: str, match: str):
    with pytest.raises(ValueError, match=match):
        load_scenario("wipe_incline_demo", override=override)


@pytest.mark.parametrize("override, match", [
    ("{bogus: 1}", r"override '\{bogus: 1\}'.*\['bogus'\] were unknown"),
    ("{controllers: {vic: {k_maxx: 3}}}", r"\['k_maxx'\] were unknown"),
    ("{faults: {wrench: {modee: nan}}}", r"\['modee'\] were unknown"),
])
def test_unknown_keys(override, match):
    refused(override, match)


@pytest.mark.parametrize("override, match", [
    ("{seed: [", r"not valid YAML"),
    ("{seed: abc}", r"seed = 'abc'; expected int"),
    ("{controllers: {safety: {torque_rate: fast}}}",
     r"controllers\.safety\.torque_rate = 'fast'; expected float"),
    ("{controllers: {vic: {k_base: 3}}}", r"controllers\.vic\.k_base = 3; expected a list"),
])
def test_malformed_yaml_and_wrong_types(override, match):
    refused(override, match)


@pytest.mark.parametrize("override, match", [
    ("{duration: -1}", r"scenario\.duration must be > 0 s, got -1"),
    ("{controllers: {reflex: {period: -0.01}}}", r"controllers\.reflex needs period > 0.*-0\.01"),
    ("{controllers: {policy: {action_period: -0.1}}}", r"action_period > 0.*-0\.1"),
    ("{controllers: {policy: {interpolation: spline}}}",
     r"controllers\.policy\.interpolation = 'spline'; expected one of \('linear', 'hold'\)"),
    ("{controllers: {gate: {period: 0.0015, ramp_time: 0.2}}}",
     r"controllers\.gate\.period = 0\.0015 s is not a multiple of the plant step"),
    ("{controllers: {reflex: {period: 0.0105}}}",
     r"controllers\.reflex\.period = 0\.0105 s is not a multiple of the plant step "
     r"station\.time_step = 0\.001 s"),
    ("{controllers: {policy: {latency: 0.9}}}", r"latency = 0\.9 s must be below the chunk period"),
    ("{controllers: {safety: {joint_torque: [1, 2]}}}", r"joint_torque = \[1\.0, 2\.0\]|joint_torque"),
    ("{controllers: {safety: {ee_velocity: [1.7, -2.5]}}}", r"ee_velocity\[1\] = -2\.5; expected"),
    ("{controllers: {energy_tank: {initial_energy: 5.0}}}", r"initial_energy.*<= max_energy"),
    ("{faults: {wrench: {mode: fire}}}", r"faults\.wrench\.mode = 'fire'; expected one of"),
    ("{faults: {wrench: {mode: nan, arm: middle}}}", r"faults\.wrench\.arm = 'middle'"),
    ("{faults: {reflex_output: {mode: nan, duration: 0}}}", r"reflex_output\.duration = 0"),
    ("{faults: {policy_overrun: {mode: late, chunk: 0}}}", r"policy_overrun\.chunk = 0; expected"),
    ("{faults: {blowup_velocity: -5}}", r"faults\.blowup_velocity = -5"),
    ("{faults: {blowup_joint_velocity: 0}}", r"faults\.blowup_joint_velocity = 0\.0; expected a joint speed"),
    ("{faults: {monitor_actuation: 1}}", r"monitor_actuation"),
    ("{controllers: {vic: {nullspace_stiffness: -1.0}}}",
     r"vic\.nullspace gains must be >= 0, got \(-1\.0, "),
])
def test_out_of_range_values(override, match):
    refused(override, match)


def small_backbone():
    torch.manual_seed(0)
    return MlpChunkBackbone(obs_dim=35, latent_dim=8, widths=(16,))


def test_execute_steps_above_the_backbones_horizon_is_refused_naming_both():
    scenario = load_scenario("wipe_incline_demo", override="{controllers: {policy: "
                             "{execute_steps: 20, action_period: 0.01}}}")
    backbone = small_backbone()
    with pytest.raises(ValueError, match=r"execute_steps = 20 must lie in \[1, T_slow\]: the "
                                         rf"backbone's horizon T_slow = {backbone.horizon}"):
        MakeUniReflexDiagram(scenario, backbone, None)


def test_a_reflex_of_another_backbone_is_refused():
    scenario = load_scenario("wipe_incline_demo", override="{controllers: {reflex: {hidden_dim: 8}}}")
    other = MlpChunkBackbone(obs_dim=35, latent_dim=12, widths=(16,))
    with pytest.raises(ValueError, match=r"latent_dim=12.*does not fit backbone \(latent_dim=8"):
        MakeUniReflexDiagram(scenario, small_backbone(), make_reflex_network(scenario, other))


def test_late_chunk_that_would_land_after_the_next_one_is_refused():
    scenario = load_scenario("wipe_incline_demo", override="{faults: {policy_overrun: "
                             "{mode: late, delay: 0.75}}}")
    with pytest.raises(ValueError, match=r"delay = 0\.75 s: latency \+ delay = 0\.85 s must stay "
                                         r"below the chunk period 0\.8 s"):
        MakeUniReflexDiagram(scenario, small_backbone(), None)


def test_unknown_blowup_object_is_refused_before_simulating():
    scenario = load_scenario("wipe_incline_demo", override="{faults: {contact_blowup: "
                             "{enabled: true, object: teapot}}}")
    diagram = MakeUniReflexDiagram(scenario, small_backbone(), None)
    with pytest.raises(ValueError, match=r"object = 'teapot' is not an object of this task; "
                                         r"expected one of \['board', 'wiper'\]"):
        run_episode(diagram, 0.1, faults=scenario.faults)


def test_an_episode_missing_a_field_is_refused_by_the_dataset():
    spec = {"time": [], "wrench": [6]}
    good = {"time": np.zeros(4), "wrench": np.zeros((4, 6))}
    assert check_episode_arrays(good, spec) == 4
    with pytest.raises(DatasetError, match=r"missing \['wrench'\]"):
        check_episode_arrays({"time": np.zeros(4)}, spec)
    with pytest.raises(DatasetError, match=r"field 'wrench' has per-sample shape \[3\], the store "
                                           r"expects \[6\]"):
        check_episode_arrays({"time": np.zeros(4), "wrench": np.zeros((4, 3))}, spec)
