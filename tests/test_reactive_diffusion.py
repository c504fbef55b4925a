"""The RDP-style baseline (networks/reactive_diffusion.py, systems/reactive_chunk_policy.py): the
fast decoder stepped one waypoint at a time is the open-loop chunk, the slow policy learns the
tokenizer's latents without shaping them, and in the loop each next waypoint — and only that
one — follows the wrench measured when it is decoded."""

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from backbone_fixtures import TINY, one_torch_thread, tiny_backbone  # noqa: F401
from unireflex_drake.networks import OBS_DIM, load_checkpoint, make_config, save_checkpoint
from unireflex_drake.networks.reactive_diffusion import WRENCH
from unireflex_drake.systems.chunk_policy import ChunkPolicy
from unireflex_drake.systems.reactive_chunk_policy import ReactiveChunkPolicy


def test_the_config_refuses_what_the_decoder_cannot_take():
    with pytest.raises(ValueError, match="force_history 1"):
        make_config("rdp", {"force_history": 5, "obs_dim": OBS_DIM + 5 * WRENCH})
    with pytest.raises(ValueError, match="obs_dim = 44 must be"):
        make_config("rdp", {"obs_dim": OBS_DIM})
    with pytest.raises(ValueError, match="num_inference_steps counts W_out's calls"):
        make_config("rdp", {"num_inference_steps": 20})
    with pytest.raises(ValueError, match="horizon 10 must be divisible by 4"):
        make_config("rdp", {"horizon": 10})


def test_stepping_the_decoder_waypoint_by_waypoint_gives_the_open_loop_chunk():
    model = tiny_backbone("rdp")
    obs = torch.randn(1, model.obs_dim, generator=torch.Generator().manual_seed(3))
    chunk, z = model.sample_chunk(obs, torch.Generator().manual_seed(0))
    u = model.decoder_inputs(model.sample_latent(obs, torch.Generator().manual_seed(0)))
    wrench, h, steps = obs[:, None, -WRENCH:], None, []
    for j in range(model.horizon):
        a, y = model.decode(u[:, j:j + 1], wrench, h)
        steps.append(a)
        h = y[:, -1]
    torch.testing.assert_close(torch.cat(steps, 1), chunk, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(h, z[:, -1], atol=1e-5, rtol=1e-5)  # z: W_out's input
    # another wrench at step 5 changes waypoint 5 on, nothing before it
    pressed = wrench.expand(-1, model.horizon, -1).clone()
    pressed[:, 5:] += 2.0
    other, _ = model.decode(u, pressed)
    assert torch.allclose(other[:, :5], chunk[:, :5], atol=1e-5)
    assert (other[:, 5] - chunk[:, 5]).abs().max() > 1e-3


def test_the_slow_policy_learns_the_latents_without_shaping_the_tokenizer():
    model = tiny_backbone("rdp").train()
    g = torch.Generator().manual_seed(0)
    B, T = 3, model.horizon
    batch = {"obs": torch.randn(B, model.obs_dim, generator=g), "action": torch.randn(B, T, 20, generator=g),
             "future_obs": torch.randn(B, T - 1, model.obs_dim, generator=g),
             "future_obs_mask": torch.ones(B, T - 1, dtype=torch.bool), "task": torch.tensor([0, 2, 4])}
    assert model.future_obs_offsets() == tuple(range(1, T))

    def grads(mask):
        model.zero_grad()
        model.loss({**batch, "action_mask": torch.full((B, T), mask)}, torch.Generator().manual_seed(1)).backward()
        return {name: p.grad.abs().sum().item() if p.grad is not None else 0.0
                for name, p in model.named_parameters()}

    both, latent_only = grads(True), grads(False)  # a fully masked chunk: no reconstruction term
    for name in ("encoder.0.weight", "gru.weight_hh_l0", "force_proj.weight", "unet.final_conv.1.weight"):
        assert both[name] > 0, name
    assert latent_only["unet.final_conv.1.weight"] > 0 and latent_only["obs_encoder.0.weight"] > 0
    for name in ("encoder.0.weight", "gru.weight_hh_l0", "action_out.weight", "force_proj.weight"):
        assert latent_only[name] == 0.0, name  # the latent target is detached
    # the fast decoder reads the wrench of each step: the future observations' last 12 entries
    model.zero_grad()
    future = batch["future_obs"].clone().requires_grad_(True)
    model.loss({**batch, "future_obs": future}, torch.Generator().manual_seed(1)).backward()
    assert future.grad[..., -WRENCH:].abs().sum() > 0 and future.grad[..., :-WRENCH].abs().sum() == 0


def test_a_checkpoint_round_trip_is_exact(tmp_path):
    model = tiny_backbone("rdp")
    loaded = load_checkpoint(save_checkpoint(model, tmp_path / "rdp.safetensors"), kind="rdp")
    assert loaded.config == model.config and loaded.config.down_dims == tuple(TINY["rdp"]["down_dims"])
    obs = torch.randn(2, model.obs_dim, generator=torch.Generator().manual_seed(4))
    a, z = model.sample_chunk(obs, torch.Generator().manual_seed(0), task=3)
    a2, z2 = loaded.sample_chunk(obs, torch.Generator().manual_seed(0), task=3)
    assert torch.equal(a, a2) and torch.equal(z, z2)


def _run(policy_class, backbone, wrench_step: float, until: float):
    """The policy fed a fixed scene whose wrench steps by `wrench_step` at t = 0.35 s; returns
    {t: (pose_targets (18,), active chunk (T, A))} at 0.05 s steps."""
    obs = torch.randn(backbone.obs_dim, generator=torch.Generator().manual_seed(7)).double().numpy()
    pressed = obs.copy()
    pressed[-WRENCH:] += wrench_step
    source = PiecewisePolynomial.ZeroOrderHold([0.0, 0.35, 10.0], np.stack([obs, pressed, pressed], axis=1))
    builder = DiagramBuilder()
    scene = builder.AddSystem(TrajectorySource(source))
    policy = builder.AddSystem(policy_class(backbone, 0.1, 8, 0.1, seed=3, task=1))
    builder.Connect(scene.get_output_port(), policy.GetInputPort("observation"))
    simulator = Simulator(builder.Build())
    context = policy.GetMyContextFromRoot(simulator.get_mutable_context())
    out = {}
    for t in np.arange(0.0, until + 1e-9, 0.05):
        simulator.AdvanceTo(t)
        out[round(t, 2)] = (policy.GetOutputPort("pose_targets").Eval(context).copy(),
                            context.get_discrete_state(policy._active).value().reshape(backbone.horizon, -1).copy())
    return out


def test_in_the_loop_each_next_waypoint_follows_the_wrench_measured_when_it_is_decoded():
    backbone = tiny_backbone("rdp")
    # a wrench that never changes: the fast decoder's waypoints are ChunkPolicy's open-loop chunk
    held, fast = _run(ChunkPolicy, backbone, 0.0, 2.0), _run(ReactiveChunkPolicy, backbone, 0.0, 2.0)
    for t in held:
        np.testing.assert_allclose(fast[t][0], held[t][0], atol=1e-5, err_msg=f"t = {t}")
    # the wrench steps at 0.35 s: chunk 0's waypoint 4 (decoded at 0.3 s) stays, waypoint 5
    # (decoded at 0.4 s, where the arm heads next) and those after follow the new wrench
    pressed = _run(ReactiveChunkPolicy, backbone, 3.0, 0.95)
    np.testing.assert_allclose(pressed[0.35][0], fast[0.35][0], atol=1e-9)  # heading to waypoint 4
    chunk, base = pressed[0.45][1], fast[0.45][1]
    np.testing.assert_allclose(chunk[:5], base[:5], atol=1e-9)
    assert np.abs(chunk[5] - base[5]).max() > 1e-3
    np.testing.assert_allclose(chunk[6:], base[6:], atol=1e-9)  # not decoded yet
    assert np.abs(pressed[0.45][0] - fast[0.45][0]).max() > 1e-4  # the target moves elsewhere
    # chunk 1 (sampled at 0.8 s, active at 0.9 s): the slow policy does not read the wrench,
    # so its latent is the unpressed run's, but its waypoints are decoded with the pressed one
    assert np.abs(pressed[0.95][1][0] - fast[0.95][1][0]).max() > 1e-3


def test_the_fast_policy_refuses_a_latency_between_boundaries_and_a_backbone_without_a_decoder():
    with pytest.raises(ValueError, match="whole number of action periods"):
        ReactiveChunkPolicy(tiny_backbone("rdp"), 0.1, 8, 0.05)
    with pytest.raises(TypeError, match="has no fast decoder"):
        ReactiveChunkPolicy(tiny_backbone("flow"), 0.1, 8, 0.1)


def test_stage1_windows_give_the_decoder_each_steps_wrench_and_it_learns_from_them():
    """The windows' observation ends with the wrench now and their future observations with the
    wrench 1..T−1 steps ahead (the last sample past the end) — f_j of the decoder — and a few optimiser steps lower the loss."""
    from backbone_fixtures import synthetic_episodes, with_stage2_fields
    from unireflex_drake.networks.force_aware import force_input
    from unireflex_drake.training.stage1 import MultiTaskWindows

    episodes = {name: [with_stage2_fields(e) for e in group]
                for name, group in synthetic_episodes(per_task=2).items()}
    for group in episodes.values():
        for e in group:
            e.attrs["scenario_yaml"] = "{}"
    model = tiny_backbone("rdp", normalizer=False).train()
    data = MultiTaskWindows(episodes, horizon=model.horizon, future_offsets=model.future_obs_offsets(),
                            force=force_input(model))
    model.set_normalizer(*data.normalizer_stats())
    batch = data.batch(np.array([0, 3, 40]))
    e = episodes["plug_charger"][0]
    P = data.period[0]
    wrench = e.arrays["wrench"].reshape(e.n, 12).astype(np.float32)
    np.testing.assert_allclose(batch["obs"][0, -WRENCH:].numpy(), wrench[0])
    np.testing.assert_allclose(batch["future_obs"][0, :, -WRENCH:].numpy(),
                               wrench[np.minimum(P * np.arange(1, model.horizon), e.n - 1)])
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    ids = np.random.default_rng(0).integers(0, len(data), size=(41, 32))
    losses = []
    for step_ids in ids:
        loss = model.loss(data.batch(step_ids), torch.Generator().manual_seed(0))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])
