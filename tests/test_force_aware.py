"""The monolithic force-aware baselines (networks/force_aware.py) and the force history they see:
the networks read their force token (and only TA-VLA learns the future torque), the Drake
systems give in the loop what Stage I makes of a log, and τ_ext is the load at the flange."""

import numpy as np
import pytest
import torch
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Sine

from backbone_fixtures import TINY, one_torch_thread, tiny_backbone  # noqa: F401
from unireflex_drake.diagram import MakeUniReflexDiagram
from unireflex_drake.force_signals import episode_signal
from unireflex_drake.models.arm_plant import make_arm_control_plant
from unireflex_drake.networks import OBS_DIM, make_backbone, make_config
from unireflex_drake.networks.force_aware import FORCE_SIGNALS, ForceInput, force_input
from unireflex_drake.networks.registry import FORCE_AWARE
from unireflex_drake.scenario import load_scenario
from unireflex_drake.station.bimanual_station import ARMS, arm_base_pose
from unireflex_drake.systems.external_joint_torque import external_joint_torque, flange_chain
from unireflex_drake.systems.force_history import ForceHistory, force_history
from unireflex_drake.training.stage1 import MultiTaskWindows


def test_each_baseline_declares_its_force_input_and_refuses_a_mismatched_width():
    from unireflex_drake.evaluate.suites import BACKBONES as REFLEXED, BASELINES
    from unireflex_drake.networks.registry import BACKBONES

    assert BASELINES == FORCE_AWARE and set(REFLEXED) | set(BASELINES) == set(BACKBONES)
    assert force_input(make_backbone("flow")) is None
    for kind, signal in (("forcevla", "wrench"), ("tavla", "joint_torque")):
        model = make_backbone(kind)
        assert force_input(model) == ForceInput(signal, 5, 0.02)
        assert model.obs_dim == OBS_DIM + 5 * FORCE_SIGNALS[signal]
        with pytest.raises(ValueError, match=rf"obs_dim = {OBS_DIM} must be .* = {model.obs_dim}"):
            make_config(kind, {"obs_dim": OBS_DIM})
    with pytest.raises(ValueError, match="force_signal must be one of"):
        make_config("forcevla", {"force_signal": "pressure"})


@pytest.mark.parametrize("kind", FORCE_AWARE)
def test_the_chunk_depends_on_the_force_history(kind):
    model = tiny_backbone(kind)
    obs = torch.randn(2, model.obs_dim, generator=torch.Generator().manual_seed(1))
    pressed = obs.clone()
    pressed[:, OBS_DIM:] += 3.0  # another force history, the same scene
    a0, _ = model.sample_chunk(obs, torch.Generator().manual_seed(0))
    a1, _ = model.sample_chunk(obs, torch.Generator().manual_seed(0))
    a2, _ = model.sample_chunk(pressed, torch.Generator().manual_seed(0))
    assert torch.equal(a0, a1) and (a0 - a2).abs().max() > 1e-3


def test_only_tavla_learns_the_future_torque():
    forcevla, tavla = tiny_backbone("forcevla"), tiny_backbone("tavla")
    assert forcevla.future_force_proj is None and forcevla.future_obs_offsets() == ()
    assert tavla.future_obs_offsets() == tuple(range(1, tavla.horizon + 1))
    g = torch.Generator().manual_seed(0)
    T, B = tavla.horizon, 3
    batch = {"obs": torch.randn(B, tavla.obs_dim, generator=g), "action": torch.randn(B, T, 20, generator=g),
             "future_obs": torch.randn(B, T, tavla.obs_dim, generator=g),
             "future_obs_mask": torch.ones(B, T, dtype=torch.bool), "task": torch.tensor([0, 1, 2])}
    tavla.train()
    loss = tavla.loss(batch, torch.Generator().manual_seed(5))
    loss.backward()
    assert tavla.future_force_proj.weight.grad.abs().sum() > 0
    # the auxiliary term is the weighted error of the torque head, the rest the flow loss
    flow_only = tavla._flow_loss(tavla.normalize_obs(batch["obs"]), batch["task"],
                                 (batch["action"] - tavla.action_mean) / tavla.action_std, None,
                                 torch.Generator().manual_seed(5))[0]
    assert loss.item() > flow_only.item()
    batch["future_obs_mask"][:] = False  # nothing ahead to predict: the flow loss alone
    assert torch.isclose(tavla.loss(batch, torch.Generator().manual_seed(5)), flow_only)


def test_the_force_history_system_outputs_what_the_log_function_makes():
    """Sampled every Δ in the loop = force_history on a log at Δ, at every k·Δ (what a chunk
    event at k·Δ reads), the first sample repeated before the start."""
    C, n, period = 3, 4, 0.02
    builder = DiagramBuilder()
    source = builder.AddSystem(Sine(amplitudes=[1.0, 2.0, 0.5], frequencies=[3.0, 5.0, 7.0],
                                    phases=[0.3, 0.0, 1.0]))
    history = builder.AddSystem(ForceHistory(C, n, period))
    builder.Connect(source.get_output_port(0), history.GetInputPort("signal"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    sub = history.GetMyContextFromRoot(simulator.get_mutable_context())
    times = np.arange(12) * period
    log = np.stack([np.sin(3.0 * times + 0.3), 2.0 * np.sin(5.0 * times),
                    0.5 * np.sin(7.0 * times + 1.0)], axis=1)  # the source at each k·Δ
    expected = force_history(log, n, 1)
    for k, t in enumerate(times):
        simulator.AdvanceTo(t)
        np.testing.assert_allclose(history.GetOutputPort("history").Eval(sub), expected[k],
                                   atol=1e-12, err_msg=f"t = {t}")
    assert not np.allclose(expected[0], expected[-1])


def test_external_joint_torque_is_the_weight_of_a_payload_at_the_flange():
    """J(q)ᵀ·[0; m·g] at the flange = the gravity torques a mass m there adds (Drake's own
    CalcGravityGeneralizedForces, with the payload in the control plant)."""
    X_WBase, m = RigidTransform([0.0, 0.3, 0.0]), 1.3
    bare, tcp = make_arm_control_plant(X_WBase)
    p_TcpFlange = tcp.GetFixedPoseInBodyFrame().inverse().translation()  # the hand origin in T
    loaded, _ = make_arm_control_plant(X_WBase, payload=(m, p_TcpFlange))
    chain = flange_chain(X_WBase)
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(-1.5, 1.5, 7)
        tau = []
        for plant in (bare, loaded):
            context = plant.CreateDefaultContext()
            plant.SetPositions(context, q)
            tau.append(plant.CalcGravityGeneralizedForces(context))
        weight = np.concatenate([np.zeros(3), [0.0, 0.0, -9.81 * m]])
        np.testing.assert_allclose(external_joint_torque(chain, q, weight), tau[1] - tau[0], atol=1e-9)
        assert np.abs(tau[1] - tau[0]).max() > 0.5


@pytest.mark.parametrize("kind", FORCE_AWARE)
def test_a_baseline_sees_in_the_loop_the_force_history_stage1_makes(kind, tmp_path):
    """The diagram's observation of a force-aware baseline ends with its force history; its
    newest sample is the signal episode_signal makes of the station's logged wrench and state
    (so Stage I's windows and the loop agree), here with a board in the left hand."""
    scenario = load_scenario("wipe_incline_demo", override="{seed: 2500, duration: 0.2}")
    backbone = tiny_backbone(kind)
    backbone.set_normalizer(torch.zeros(backbone.obs_dim), torch.ones(backbone.obs_dim),
                            torch.zeros(20), torch.full((20,), 1e-4))  # a chunk that stays put
    diagram = MakeUniReflexDiagram(scenario, backbone, None)
    assert diagram.GetSubsystemByName("chunk_policy").GetInputPort("observation").size() == backbone.obs_dim
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station = diagram.GetSubsystemByName("station")
    station.initialize_grasps(context)
    simulator.AdvanceTo(0.1)
    policy = diagram.GetSubsystemByName("chunk_policy")
    obs = policy.GetInputPort("observation").Eval(policy.GetMyContextFromRoot(context))
    s = station.GetMyContextFromRoot(context)
    arrays = {name: np.stack([station.GetOutputPort(f"{arm}.{name}").Eval(s) for arm in ARMS])[None]
              for name in ("wrench", "state")}
    newest = episode_signal(force_input(backbone).signal, arrays, scenario.station)[0]
    C = FORCE_SIGNALS[force_input(backbone).signal]
    np.testing.assert_allclose(obs[-C:], newest, atol=1e-9)
    assert np.abs(newest).max() > 0.5  # the held board's weight is in it
    assert obs.shape == (backbone.obs_dim,) and np.isfinite(obs).all()


def test_stage1_windows_end_with_the_force_history_of_the_log(tmp_path):
    from backbone_fixtures import synthetic_episodes

    episodes = synthetic_episodes(per_task=2)
    rng = np.random.default_rng(0)
    for group in episodes.values():
        for e in group:
            e.arrays["wrench"] = rng.normal(size=(e.n, 2, 6))
            e.attrs["scenario_yaml"] = "{}"
    force = ForceInput("wrench", 3, 0.02)
    data = MultiTaskWindows(episodes, force=force)
    assert data.obs.shape[1] == OBS_DIM + force.size and data.force == force
    first = next(iter(sorted(episodes, key=lambda n: ("plug_charger", "wipe_incline").index(n))))
    e = episodes[first][0]
    expected = force_history(e.arrays["wrench"].reshape(e.n, 12), 3, 2)  # Δ = 2 log samples
    np.testing.assert_allclose(data.obs[:e.n, OBS_DIM:], expected.astype(np.float32))
