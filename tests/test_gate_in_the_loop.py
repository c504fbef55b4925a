"""The contact gates in the full diagram, past their arming: off while a hand holds a load with no
contact (Peel Note's 1 kg support, the wiping board), on through a sustained press — and the
load setting is what keeps them off (without it a held object reads as contact)."""

import numpy as np
import pytest
import torch

from unireflex_drake.diagram import MakeUniReflexDiagram, holding_networks
from unireflex_drake.pose import pose_from_transform
from unireflex_drake.rollout import record_rollout
from unireflex_drake.scenario import load_scenario
from unireflex_drake.station.bimanual_station import BimanualStation, MakeBimanualStation

SMALL = "{controllers: {reflex: {hidden_dim: 16}}}"
GATES = ("left_gate/gate", "right_gate/gate", "left_gate/filtered_force", "right_gate/filtered_force")


def holding(scenario, right_target=None):
    """A diagram whose policy holds both hands at their start poses (the right at `right_target`
    if given), the reflex's Δx and F_ref ≈ 0."""
    torch.manual_seed(0)
    station = MakeBimanualStation(scenario)
    poses = {arm: pose_from_transform(station.layout.initial_tcp_poses[arm]) for arm in ("left", "right")}
    if right_target is not None:
        poses["right"] = pose_from_transform(right_target)
    grippers = {g.arm: float(g.active_at_start) for g in station.layout.grasps}
    backbone, reflex = holding_networks(scenario, poses, {"left": grippers.get("left", 0.0),
                                                          "right": grippers.get("right", 0.0)},
                                        station.observation_size, latent_dim=16, widths=(32,))
    return MakeUniReflexDiagram(scenario, backbone, reflex)


@pytest.mark.parametrize("task", ["peel_note", "wipe_incline"])
def test_a_held_load_without_contact_keeps_the_gate_off(task):
    scenario = load_scenario(f"{task}_demo", override=SMALL)
    _, _, arrays = record_rollout(holding(scenario), 2.5, ports=GATES)
    armed = arrays["time"] >= 1.0
    assert np.all(arrays["left_gate/gate"][armed] == 0.0) and np.all(arrays["right_gate/gate"][armed] == 0.0)
    assert arrays["left_gate/filtered_force"][armed].max() < 1.5  # the load taken out: ~0 N


def test_without_the_load_setting_the_held_support_reads_as_contact(monkeypatch):
    """The same hold with the held mass not taken out: 1 kg at the left wrist is 9.8 N > force_on,
    and the left gate sits open with nothing touched (what the first shipped reflex met)."""
    monkeypatch.setattr(BimanualStation, "held_object_mass", lambda self, arm: 0.0)
    scenario = load_scenario("peel_note_demo", override=SMALL)
    _, _, arrays = record_rollout(holding(scenario), 2.5, ports=GATES)
    late = arrays["time"] >= 1.5
    assert arrays["left_gate/filtered_force"][late].min() > 9.0
    assert np.all(arrays["left_gate/gate"][late] == 1.0)


def test_a_sustained_press_opens_the_gate_and_keeps_it_on():
    """The right hand holds the wiper pressed 2 cm into the board from the start: once armed
    (1 s), its gate opens within debounce + ramp and stays on."""
    scenario = load_scenario("wipe_incline_benchmark", override=SMALL)
    station = MakeBimanualStation(scenario)
    from pydrake.math import RigidTransform
    n = station.layout.object("board").X_WO.rotation().matrix()[:, 2]
    pressed = RigidTransform(-0.02 * n) @ station.layout.initial_tcp_poses["right"]
    _, _, arrays = record_rollout(holding(scenario, pressed), 2.5, ports=GATES)
    t, g = arrays["time"], arrays["right_gate/gate"][:, 0]
    assert np.all(g[t < 1.0] == 0.0)  # held off while arming
    params = scenario.controllers.gate
    on_by = 1.0 + params.debounce_on + params.ramp_time + 0.05
    assert np.all(g[t >= on_by] > 0.99), g[t >= on_by].min()
    assert arrays["right_gate/filtered_force"][t >= on_by].min() > params.force_on
