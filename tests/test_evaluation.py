"""Closed-loop evaluation: the recorded rollout, the success scoring, the confidence interval."""

import numpy as np
import pytest
import torch

from unireflex_drake.diagram import MakeUniReflexDiagram
from unireflex_drake.evaluation import evaluate_episode, wilson_interval
from unireflex_drake.networks import MlpChunkBackbone
from unireflex_drake.rollout import record_rollout
from unireflex_drake.scenario import load_scenario


def test_wilson_interval_matches_the_closed_form():
    lo, hi = wilson_interval(8, 10)
    assert (lo, hi) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_record_rollout_samples_every_check_and_the_grasp_status():
    # The untrained MLP's first chunk spins the left wrist to 33 rad/s within 20 ms (its torque
    # clamped, but the plant models no motor speed limit): a state no Panda reaches, which the
    # default rollout ends as sim_blowup (faults.blowup_joint_velocity). Sampling is tested here.
    scenario = load_scenario("wipe_incline_demo", override="{faults: {blowup_joint_velocity: 1000}}")
    torch.manual_seed(0)
    diagram = MakeUniReflexDiagram(scenario, MlpChunkBackbone(obs_dim=35, latent_dim=8, widths=(16,)),
                                   None)
    _, events, arrays = record_rollout(diagram, 0.2, ("keypoints_true", "right.tcp_pose"),
                                       faults=scenario.faults)
    np.testing.assert_allclose(arrays["time"], np.arange(21) * 0.01, atol=1e-12)
    assert arrays["keypoints_true"].shape == (21, 15) and arrays["right.tcp_pose"].shape == (21, 9)
    # The left hand holds the board at the start; the untrained policy's gripper command (~0)
    # opens it at the first check, which the status records from then on.
    # (An untrained MLP's first chunk jerks the arms: their safe stops are in the log too.)
    assert events[0] == "t=0.000 left releases board"
    assert all(" safe stop: " in e for e in events[1:])
    np.testing.assert_array_equal(arrays["gripper"], np.zeros((21, 2)))


def test_an_untrained_policy_fails_the_lift_and_the_episode_is_scored():
    scenario = load_scenario("wipe_incline_demo", override="{seed: 5}")
    torch.manual_seed(0)
    result = evaluate_episode(scenario, MlpChunkBackbone(obs_dim=35, latent_dim=8, widths=(16,)),
                              duration=0.5)
    assert result["phase_I"] == 0.0 and result["phase_II"] == 0.0
    assert set(result) >= {"strip_coverage", "grasp_events"}
