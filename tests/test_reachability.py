"""Start poses out of the training ranges (issue 17, item 8): the station's IK retries from
other starts before declaring a pose out of reach, so Wipe (Incline) at 27–30° builds for the
seeds that crashed from the ready posture (0 and 5), the arm's TCP exactly at its start pose;
a pose truly out of reach is an UnreachableLayoutError naming task, seed and arm."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform

from unireflex_drake.models.arm_plant import make_arm_control_plant
from unireflex_drake.models.panda import READY_POSITIONS
from unireflex_drake.kinematics import solve_tcp_ik, solve_tcp_ik_from_starts, tcp_pose_error
from unireflex_drake.scenario import load_scenario
from unireflex_drake.station import bimanual_station
from unireflex_drake.station.bimanual_station import (MakeBimanualStation, UnreachableLayoutError,
                                                      arm_base_pose)

STEEP = "{seed: %d, wipe_incline: {incline_deg: [27, 30]}}"


@pytest.mark.parametrize("seed", [0, 5])
def test_a_steep_board_is_reached_from_another_start(seed):
    scenario = load_scenario("wipe_incline_demo", override=STEEP % seed)
    station = MakeBimanualStation(scenario)
    for arm in ("left", "right"):
        plant, tcp = make_arm_control_plant(arm_base_pose(scenario.station, arm))
        context = plant.CreateDefaultContext()
        plant.SetPositions(context, station.initial_positions[arm])
        error = tcp_pose_error(plant, context, tcp, station.layout.initial_tcp_poses[arm])
        assert np.linalg.norm(error) < 1e-8, arm
    # From the ready posture alone one of the arms does not converge (the old behaviour).
    failures = 0
    for arm in ("left", "right"):
        plant, tcp = make_arm_control_plant(arm_base_pose(scenario.station, arm))
        try:
            solve_tcp_ik(plant, plant.CreateDefaultContext(), tcp,
                         station.layout.initial_tcp_poses[arm], READY_POSITIONS, READY_POSITIONS)
        except RuntimeError:
            failures += 1
    assert failures >= 1


def test_a_pose_out_of_reach_is_a_named_error(monkeypatch):
    plant, tcp = make_arm_control_plant(RigidTransform())
    far = RigidTransform([3.0, 0.0, 0.5])
    with pytest.raises(RuntimeError, match=r"did not converge from 8 starts \(best residual"):
        solve_tcp_ik_from_starts(plant, plant.CreateDefaultContext(), tcp, far, READY_POSITIONS)
    draw = bimanual_station.make_task_layout

    def unreachable(task, config, seed):
        layout = draw(task, config, seed)
        return dataclasses.replace(layout, initial_tcp_poses={
            **layout.initial_tcp_poses, "right": RigidTransform([3.0, 0.0, 0.5])})

    monkeypatch.setattr(bimanual_station, "make_task_layout", unreachable)
    with pytest.raises(UnreachableLayoutError, match=r"wipe_incline, seed 4: .*\(the right arm "
                                                     r"cannot reach its start pose"):
        MakeBimanualStation(load_scenario("wipe_incline_demo", override="{seed: 4}"))
