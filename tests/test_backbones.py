"""The three generative backbones: the read-only hook at the last step, seeded sampling, task
conditioning, clear input errors, the training loss, padding, and ChunkPolicy compatibility."""

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from backbone_fixtures import K_STEPS, KINDS, TINY, one_torch_thread, random_obs, tiny_backbone  # noqa: F401
from unireflex_drake.networks import (
    ACTION_DIM, MAX_KEYPOINTS, OBS_DIM, PROPRIO_DIM, TASK_NAMES, ChunkBackbone, LatentHook,
    MlpChunkBackbone, make_backbone, pad_observation)
from unireflex_drake.networks.generative_backbone import masked_mse
from unireflex_drake.systems.chunk_policy import ChunkPolicy

B, T = 3, 16


def _bits(model):
    return {k: v.detach().clone() for k, v in model.state_dict(keep_vars=True).items()}


@pytest.mark.parametrize("kind", KINDS)
def test_hook_is_read_only_and_keeps_only_the_last_step(kind):
    model = tiny_backbone(kind)
    obs, task = random_obs(B), torch.tensor([0, 2, 4])
    a0, z0 = model.sample_chunk(obs, torch.Generator().manual_seed(3), task)
    before = _bits(model)
    inputs = []  # an independent recorder of every final-projection input
    handle = model.final_projection.register_forward_pre_hook(lambda m, a: inputs.append(a[0].clone()))
    with LatentHook(model.final_projection, layout=model.latent_layout) as hook:
        a1, z1 = model.sample_chunk(obs, torch.Generator().manual_seed(3), task)
    handle.remove()
    after = model.state_dict(keep_vars=True)
    for name, value in before.items():  # every parameter and buffer, bit for bit
        assert value.dtype == after[name].dtype and torch.equal(value, after[name]), name
    assert torch.equal(a0, a1) and torch.equal(z0, z1)  # identical with and without the hook
    assert hook.calls == K_STEPS[kind] == model.num_steps == len(inputs) and hook.kept == 1
    assert z0.shape == (B, T, model.latent_dim) and a0.shape == (B, T, ACTION_DIM)
    last = inputs[-1].transpose(1, 2) if model.latent_layout == "BHT" else inputs[-1]
    assert torch.equal(hook.latent(), last) and torch.equal(z0, last)  # k -> 0 ...
    first = inputs[0].transpose(1, 2) if model.latent_layout == "BHT" else inputs[0]
    assert not torch.allclose(z0, first)  # ... not the first step's
    assert not model.final_projection._forward_pre_hooks  # sample_chunk's own hook is gone too


def test_dp_latent_is_channel_first_transposed():
    model = tiny_backbone("dp")
    assert model.latent_layout == "BHT" and model.final_projection is model.unet.final_conv[1]
    assert isinstance(model.final_projection, torch.nn.Conv1d) and model.final_projection.kernel_size == (1,)
    for kind in ("flow", "wam"):
        m = tiny_backbone(kind)
        assert m.latent_layout == "BTH" and m.final_projection is m.action_out_proj
        assert isinstance(m.final_projection, torch.nn.Linear)
        assert m.final_projection.in_features == m.latent_dim


@pytest.mark.parametrize("kind", KINDS)
def test_sampling_is_seeded_and_task_conditioned(kind):
    model = tiny_backbone(kind)
    obs = random_obs(1)
    sample = lambda seed, task: model.sample_chunk(obs, torch.Generator().manual_seed(seed), task)[0]  # noqa
    assert torch.equal(sample(0, 0), sample(0, 0))
    assert not torch.allclose(sample(0, 0), sample(1, 0))  # another seed, another sample
    assert not torch.allclose(sample(0, 0), sample(0, 3))  # the task index is used
    assert torch.equal(sample(0, "peel_note"), sample(0, TASK_NAMES.index("peel_note")))
    assert torch.equal(sample(0, None), sample(0, model.default_task))


@pytest.mark.parametrize("kind", KINDS)
def test_clear_errors(kind):
    model = tiny_backbone(kind)
    g = torch.Generator().manual_seed(0)
    with pytest.raises(ValueError, match=rf"expected \(B, {OBS_DIM}\).*pad_observation"):
        model.sample_chunk(torch.zeros(1, 33), g)
    with pytest.raises(ValueError, match="expected"):
        model.sample_chunk(torch.zeros(OBS_DIM), g)
    bad = random_obs(2)
    bad[1, 7] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite.*\[1, 7\]"):
        model.sample_chunk(bad, g)
    for task, pattern in [(5, r"task index \[5\] out of range \[0, 5\)"), (-1, r"\[-1\] out of range"),
                          (torch.tensor([0, 9]), r"\[9\] out of range"), ("wash_dishes", "unknown task 'wash_dishes'"),
                          (1.0, "integer index"), (torch.tensor([0, 1, 2]), r"shape \(3,\), expected \(2,\)")]:
        with pytest.raises(ValueError, match=pattern):
            model.sample_chunk(random_obs(2), g, task)
    model.default_task = None
    with pytest.raises(ValueError, match="task is None and the backbone has no default_task"):
        model.sample_chunk(random_obs(1), g)
    with pytest.raises(ValueError, match=r"task index \[7\]"):
        make_backbone(kind, TINY[kind], default_task=7)


@pytest.mark.parametrize("kind", KINDS)
def test_loss_trains_and_uses_the_action_mask(kind):
    model = tiny_backbone(kind).train()
    g = torch.Generator().manual_seed(4)
    batch = {"obs": random_obs(4), "action": torch.randn(4, T, ACTION_DIM, generator=g),
             "task": torch.tensor([0, 1, 2, 3]), "future_obs": torch.randn(4, 2, OBS_DIM, generator=g)}
    loss = model.loss(batch, torch.Generator().manual_seed(5))
    loss.backward()
    assert loss.ndim == 0 and torch.isfinite(loss) and model.final_projection.weight.grad.abs().sum() > 0
    mask = torch.ones(4, T, dtype=torch.bool)
    with torch.no_grad():
        assert torch.equal(model.loss(dict(batch, action_mask=mask), torch.Generator().manual_seed(5)), loss)
        mask[:, 10:] = False
        assert not torch.allclose(model.loss(dict(batch, action_mask=mask), torch.Generator().manual_seed(5)), loss)
    with pytest.raises(ValueError, match=r"action has shape \(4, 8, 20\)"):
        model.loss(dict(batch, action=batch["action"][:, :8]))
    with pytest.raises(ValueError, match=r"action_mask has shape \(4, 3\)"):
        model.loss(dict(batch, action_mask=mask[:, :3]))


def test_masked_mse_ignores_masked_entries():
    pred, target = torch.randn(2, 5, 3), torch.randn(2, 5, 3)
    mask = torch.tensor([[1, 1, 0, 0, 0], [1, 0, 0, 0, 0]], dtype=torch.bool)
    expected = (pred - target).square()[mask].mean()
    torch.testing.assert_close(masked_mse(pred, target, mask), expected)
    target2 = target.clone()
    target2[~mask] += 1e3
    torch.testing.assert_close(masked_mse(pred, target2, mask), expected)
    torch.testing.assert_close(masked_mse(pred, target, None), (pred - target).square().mean())


def test_world_model_predicts_future_observation_latents():
    model = tiny_backbone("wam")
    actions, z, extras = model.sample(random_obs(2), torch.Generator().manual_seed(0), 0)
    assert extras["future_obs_latents"].shape == (2, 2, 8)
    assert model.future_obs_offsets() == (4, 8)
    assert model.execute_steps == model.horizon > make_backbone("dp").execute_steps
    with pytest.raises(ValueError, match="future_obs"):
        model.loss({"obs": random_obs(2), "action": torch.zeros(2, T, ACTION_DIM), "task": torch.tensor([0, 1])})


@pytest.mark.parametrize("kind", KINDS)
def test_default_widths_are_small(kind):
    model = make_backbone(kind)
    n = sum(p.numel() for p in model.parameters())
    assert 0.5e6 <= n <= 2.0e6, n
    assert model.obs_dim == OBS_DIM and model.horizon == 16 and model.num_tasks == len(TASK_NAMES)
    assert model.num_steps == K_STEPS[kind]


def test_pad_observation():
    k = 5
    obs = np.arange(3 * k + PROPRIO_DIM, dtype=np.float64)[None].repeat(2, 0)  # (2, 35)
    padded = pad_observation(obs)
    assert padded.shape == (2, OBS_DIM) and padded.dtype == obs.dtype
    np.testing.assert_array_equal(padded[:, :3 * k], obs[:, :3 * k])
    np.testing.assert_array_equal(padded[:, 3 * k:3 * MAX_KEYPOINTS], 0.0)
    np.testing.assert_array_equal(padded[:, -PROPRIO_DIM:], obs[:, -PROPRIO_DIM:])
    assert torch.equal(pad_observation(torch.as_tensor(obs)), torch.as_tensor(padded))
    assert pad_observation(padded[:, :OBS_DIM]).shape == (2, OBS_DIM)  # K = MAX_KEYPOINTS: unchanged
    for width in (19, 36, 3 * (MAX_KEYPOINTS + 1) + PROPRIO_DIM):
        with pytest.raises(ValueError, match=f"width {width}"):
            pad_observation(np.zeros(width))


def test_task_names_follow_the_task_registry():
    import unireflex_drake.station  # noqa: F401  (tasks and station import each other)
    from unireflex_drake.tasks import TASKS
    assert [name for name in TASK_NAMES if name in TASKS] == list(TASKS)


def test_mlp_accepts_and_ignores_the_task():
    mlp = MlpChunkBackbone(obs_dim=7, horizon=4, latent_dim=6, widths=(8,)).eval()
    obs = torch.randn(2, 7)
    a, z = mlp.sample_chunk(obs, None)
    a3, z3 = mlp.sample_chunk(obs, None, task=3)
    assert torch.equal(a, a3) and torch.equal(z, z3) and z.shape == (2, 4, 6)
    with LatentHook(mlp.final_projection) as hook:
        mlp.sample_chunk(obs)
    assert hook.calls == 1 and torch.equal(hook.latent(), z)


@pytest.mark.parametrize("kind", KINDS)
def test_chunk_policy_runs_it_unchanged(kind):
    """ChunkPolicy calls sample_chunk(obs, generator): the backbone's default_task is used."""
    model = tiny_backbone(kind)
    assert isinstance(model, ChunkBackbone)
    builder = DiagramBuilder()
    obs = random_obs(1)[0].numpy().astype(float)
    source = builder.AddSystem(ConstantVectorSource(obs))
    policy = builder.AddSystem(ChunkPolicy(model, 0.1, model.execute_steps, 0.0, seed=0))
    builder.Connect(source.get_output_port(), policy.GetInputPort("observation"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    context = diagram.GetSubsystemContext(policy, simulator.get_context())
    z = policy.GetOutputPort("z").Eval(context)
    assert z.shape == (T * model.latent_dim,) and np.isfinite(z).all()
    assert np.abs(policy.GetOutputPort("left.pose_target").Eval(context)).sum() > 0
