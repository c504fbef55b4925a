"""MakeUniReflexDiagram wiring, a short closed-loop run, and the committed diagram SVGs."""

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator

from unireflex_drake.controllers_config import ABLATIONS
from unireflex_drake.diagram import MakeUniReflexDiagram, make_reflex_network
from unireflex_drake.networks.reflex_feedback import FEEDBACK_DIM
from unireflex_drake.graphviz import example_diagrams, render_svg
from unireflex_drake.networks import MlpChunkBackbone
from unireflex_drake.scenario import load_scenario

DIAGRAMS = Path(__file__).parents[1] / "diagrams"
SUBSYSTEMS = ("station", "chunk_policy", "gru_reflex", "left_gate", "right_gate", "left_vic",
              "right_vic")


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("wipe_incline_demo", override="{controllers: {reflex: {hidden_dim: 32}}}")


def small_backbone(obs_dim=35):
    torch.manual_seed(0)
    return MlpChunkBackbone(obs_dim=obs_dim, latent_dim=16, widths=(32,))


def test_subsystems_and_ports(scenario):
    backbone = small_backbone()
    diagram = MakeUniReflexDiagram(scenario, backbone, make_reflex_network(scenario, backbone))
    for name in SUBSYSTEMS:
        assert diagram.HasSubsystemNamed(name)
    gru = diagram.GetSubsystemByName("gru_reflex")
    assert gru.GetInputPort("feedback").size() == FEEDBACK_DIM
    assert gru.GetInputPort("z").size() == backbone.horizon * backbone.latent_dim
    assert diagram.GetOutputPort("right.gripper_target").size() == 1
    assert diagram.num_input_ports() == 0  # closed loop: nothing left to connect


def test_mismatched_backbone_or_reflex_is_refused(scenario):
    with pytest.raises(ValueError, match="obs_dim = 30 but .* 35 entries"):
        backbone = small_backbone(obs_dim=30)
        MakeUniReflexDiagram(scenario, backbone, make_reflex_network(scenario, backbone))
    backbone, other = small_backbone(), MlpChunkBackbone(obs_dim=35, latent_dim=8, widths=(8,))
    with pytest.raises(ValueError, match="does not fit backbone"):
        MakeUniReflexDiagram(scenario, backbone, make_reflex_network(scenario, other))


def test_closed_loop_runs_and_holds_phase_one_targets(scenario):
    """With the policy's output statistics at the start pose, the arms hold it (g stays 0)."""
    from unireflex_drake.pose import pose_from_transform
    from unireflex_drake.station.bimanual_station import MakeBimanualStation

    layout = MakeBimanualStation(scenario).layout
    backbone = small_backbone()
    mean = np.concatenate([pose_from_transform(layout.initial_tcp_poses["left"]), [1.0],
                           pose_from_transform(layout.initial_tcp_poses["right"]), [0.0]])
    backbone.set_normalizer(np.zeros(35), np.ones(35), mean, np.full(20, 1e-5))
    diagram = MakeUniReflexDiagram(scenario, backbone, make_reflex_network(scenario, backbone))
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetSubsystemByName("station").initialize_grasps(context)
    simulator.AdvanceTo(0.5)
    right = diagram.GetOutputPort("right.tcp_pose").Eval(context)
    assert np.linalg.norm(right[:3] - layout.initial_tcp_poses["right"].translation()) < 5e-3
    gate = diagram.GetSubsystemByName("right_gate")
    assert gate.GetOutputPort("gate").Eval(gate.GetMyContextFromRoot(context))[0] == 0.0
    assert diagram.GetOutputPort("right.gripper_target").Eval(context)[0] == pytest.approx(0.0, abs=1e-3)


def _names(text: str) -> set[str]:
    return set(re.findall(r"name=([a-z_]+)", text))


def test_committed_svgs_exist_and_match_the_code():
    for name in ("unireflex", "station"):
        assert (DIAGRAMS / f"{name}.svg").exists(), f"run diagrams/render.py ({name}.svg missing)"
    diagrams = example_diagrams()
    dot = diagrams["unireflex"].GetGraphvizString(max_depth=1)
    assert set(SUBSYSTEMS) <= _names(dot)
    committed = (DIAGRAMS / "unireflex.svg").read_text()
    assert _names(dot) == _names(committed), "diagrams/unireflex.svg is stale: run diagrams/render.py"


@pytest.mark.skipif(shutil.which("dot") is None, reason="graphviz's dot is not installed")
def test_render_script_writes_an_svg(tmp_path):
    path = render_svg(example_diagrams()["station"], tmp_path / "station.svg")
    assert path.read_text().lstrip().startswith(("<?xml", "<svg"))


def test_a_multi_task_backbone_gets_the_padded_observation_its_task_and_its_chunk_refresh():
    from unireflex_drake.networks.conditioning import pad_observation, task_index
    from unireflex_drake.networks.registry import make_backbone

    scenario = load_scenario("flip_chip_box_demo", override="{controllers: {reflex: {hidden_dim: 16}}}")
    torch.manual_seed(0)
    backbone = make_backbone("wam", {"width": 32, "depth": 1, "heads": 2})
    diagram = MakeUniReflexDiagram(scenario, backbone, make_reflex_network(scenario, backbone))
    context = diagram.CreateDefaultContext()
    station, policy = diagram.GetSubsystemByName("station"), diagram.GetSubsystemByName("chunk_policy")
    raw = station.GetOutputPort("observation").Eval(station.GetMyContextFromRoot(context))
    fed = policy.GetInputPort("observation").Eval(policy.GetMyContextFromRoot(context))
    assert raw.shape == (38,) and fed.shape == (44,)
    np.testing.assert_array_equal(fed, pad_observation(raw))
    assert policy._task.tolist() == [task_index("flip_chip_box", backbone.task_names)]
    assert policy.chunk_period == pytest.approx(16 * 0.1)  # the world model's long chunks
    assert policy.interpolation == "linear"
    fixed = load_scenario("flip_chip_box_demo", override="{controllers: {policy: "
                                                          "{execute_steps: 4, interpolation: hold}}}")
    fixed_policy = MakeUniReflexDiagram(fixed, backbone, None).GetSubsystemByName("chunk_policy")
    assert fixed_policy.chunk_period == pytest.approx(0.4) and fixed_policy.interpolation == "hold"


def test_without_a_reflex_the_vics_hold_fixed_impedance_on_the_chunk():
    scenario = load_scenario("wipe_incline_demo")
    backbone = small_backbone()
    diagram = MakeUniReflexDiagram(scenario, backbone, None)
    for name in ("gru_reflex", "left_gate", "right_gate"):
        assert not diagram.HasSubsystemNamed(name)
    context = diagram.CreateDefaultContext()
    diagram.ExecuteInitializationEvents(context)
    for arm in ("left", "right"):
        vic = diagram.GetSubsystemByName(f"{arm}_vic")
        vic_context = vic.GetMyContextFromRoot(context)
        assert vic.GetInputPort("gate").Eval(vic_context)[0] == 0.0
        np.testing.assert_array_equal(vic.GetOutputPort("stiffness").Eval(vic_context)[3:],
                                      scenario.controllers.vic.k_base)


@pytest.mark.parametrize("ablation", sorted(ABLATIONS))
def test_each_ablation_wires_what_it_says_into_the_vics(scenario, ablation):
    """With the GRU's held outputs and the gates' g set to known values, each VIC's inputs are
    the composition ``controllers.ablation`` names (controllers_config.ABLATIONS)."""
    from dataclasses import replace

    from unireflex_drake.networks.reflex_gru import REFLEX_OUTPUT_DIM, REFLEX_SLICES
    from unireflex_drake.tasks import TASKS

    case = replace(scenario, controllers=replace(scenario.controllers, ablation=ablation)).validate()
    backbone = small_backbone()
    diagram = MakeUniReflexDiagram(case, backbone, make_reflex_network(case, backbone))
    context = diagram.CreateDefaultContext()
    diagram.ExecuteInitializationEvents(context)
    outputs = np.zeros(REFLEX_OUTPUT_DIM)
    emitted = {}
    for a, arm in enumerate(("left", "right")):
        sl = REFLEX_SLICES[arm]
        emitted[arm] = dict(delta_x=np.array([0.01, -0.02, 0.03]) * (a + 1),
                            F_ref=np.array([1.0, -2.0, 3.0]) * (a + 1),
                            Phi_K=np.array([0.2, 0.4, 0.6]) + 0.1 * a)
        for name, value in emitted[arm].items():
            outputs[sl[name]] = value
        gate = diagram.GetSubsystemByName(f"{arm}_gate")
        gate.GetMyMutableContextFromRoot(context).get_mutable_discrete_state(1).SetFromVector([0.5])
    gru = diagram.GetSubsystemByName("gru_reflex")
    gru.SetOutputs(gru.GetMyMutableContextFromRoot(context), outputs)

    vic_params = case.controllers.vic
    phi_base = (np.asarray(vic_params.k_base) - vic_params.k_min) / (vic_params.k_max - vic_params.k_min)
    cfg = getattr(case, case.task)
    station = diagram.GetSubsystemByName("station")
    script = TASKS[case.task].teleop_script(station.layout, cfg, case.teleop)
    for arm in ("left", "right"):
        vic = diagram.GetSubsystemByName(f"{arm}_vic")
        vic_context = vic.GetMyContextFromRoot(context)
        read = {name: vic.GetInputPort(name).Eval(vic_context).copy()
                for name in ("pose_target", "x_reflex", "F_ref", "Phi_K", "gate")}
        out = emitted[arm]
        offset = np.zeros(9)
        if ablation not in ("chunk_target", "wrench_only", "manual"):
            offset[:3] -= out["delta_x"]
        if ablation == "delta_x_force":
            offset[:3] += out["F_ref"] / np.asarray(vic_params.k_base)
        np.testing.assert_allclose(read["x_reflex"], read["pose_target"] + offset, atol=1e-12)
        F = out["F_ref"]
        if ablation in ("no_force", "delta_x_force"):
            F = np.zeros(3)
        elif ablation == "manual":
            F = (-cfg.target_force * np.asarray(script.contact_axis) if arm == script.contact_arm
                 else np.zeros(3))
        np.testing.assert_allclose(read["F_ref"], F, atol=1e-12)
        phi = {"fixed_stiffness": phi_base, "wrench_only": phi_base, "delta_x_force": phi_base,
               "manual": phi_base, "isotropic": np.ones(3)}.get(ablation, out["Phi_K"])
        np.testing.assert_allclose(read["Phi_K"], phi, atol=1e-12)
        assert read["gate"][0] == (1.0 if ablation == "ungated" else 0.5)
        assert vic.GetInputPort("contact_force").HasValue(vic_context)


def test_plug_chargers_manual_schedule_holds_the_inserting_arms_target_at_the_hand():
    """On an insertion (TeleopScript.hold_axis_at_hand) the manual row's x_reflex is the chunk's
    target through AxisHeldTarget along the push into the socket (−z_S), on the inserting arm
    only; the other arm's is the chunk's."""
    from unireflex_drake.diagram import manual_schedule
    from unireflex_drake.station.bimanual_station import MakeBimanualStation

    case = load_scenario("plug_charger_demo", override="{controllers: {ablation: manual, reflex: {hidden_dim: 32}}}")
    backbone = small_backbone(MakeBimanualStation(case).observation_size)
    diagram = MakeUniReflexDiagram(case, backbone, make_reflex_network(case, backbone))
    context = diagram.CreateDefaultContext()
    station = diagram.GetSubsystemByName("station")
    schedule = manual_schedule(case, station.layout)
    z_S = station.layout.object("socket").X_WO.rotation().matrix()[:, 2]
    np.testing.assert_allclose(schedule["right"][1], -z_S, atol=1e-12)
    np.testing.assert_allclose(schedule["right"][0], case.plug_charger.target_force * -z_S, atol=1e-12)
    assert schedule["left"][1] is None and not diagram.HasSubsystemNamed("left_axis_held_target")
    held = diagram.GetSubsystemByName("right_axis_held_target")
    held_context = held.GetMyContextFromRoot(context)
    vics = {arm: diagram.GetSubsystemByName(f"{arm}_vic") for arm in ("left", "right")}
    read = {arm: {name: vic.GetInputPort(name).Eval(vic.GetMyContextFromRoot(context))
                  for name in ("pose_target", "x_reflex")} for arm, vic in vics.items()}
    np.testing.assert_array_equal(held.GetInputPort("target").Eval(held_context), read["right"]["pose_target"])
    np.testing.assert_array_equal(held.GetInputPort("tcp_pose").Eval(held_context),
                                  station.GetOutputPort("right.tcp_pose").Eval(station.GetMyContextFromRoot(context)))
    np.testing.assert_array_equal(held.GetOutputPort("target").Eval(held_context), read["right"]["x_reflex"])
    np.testing.assert_array_equal(read["left"]["x_reflex"], read["left"]["pose_target"])


def test_a_reflex_deployed_off_its_contract_is_refused_naming_both_values(scenario):
    from dataclasses import replace

    from unireflex_drake.diagram import reflex_contract

    backbone = small_backbone()
    reflex = make_reflex_network(scenario, backbone)
    reflex.contract = reflex_contract(scenario, backbone)
    MakeUniReflexDiagram(scenario, backbone, reflex)  # on contract: builds
    c = scenario.controllers
    slower = replace(scenario, controllers=replace(c, policy=replace(c.policy, latency=0.05))).validate()
    with pytest.raises(ValueError, match=r"controllers.policy.latency = 0.1; the scenario and "
                                         r"backbone give 0.05"):
        MakeUniReflexDiagram(slower, backbone, reflex)
    MakeUniReflexDiagram(slower, backbone, reflex, allow_contract=("latency",))  # on purpose
    other_gate = replace(scenario, controllers=replace(c, gate=replace(c.gate, force_on=5.0))).validate()
    with pytest.raises(ValueError, match=r"controllers.gate.force_on = 3.0; the scenario has 5.0"):
        MakeUniReflexDiagram(other_gate, backbone, reflex)
    reflex.contract = {**reflex.contract, "x_reflex": "measured pose + delta"}
    with pytest.raises(ValueError, match="x_reflex composition"):
        MakeUniReflexDiagram(scenario, backbone, reflex)
