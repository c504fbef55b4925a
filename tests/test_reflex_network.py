"""The torch networks: the backbone interface, the MLP backbone and ReflexGRU (Eq. 4-7)."""

import math
import subprocess
import sys

import pytest
import torch

from unireflex_drake.networks import (
    ACTION_DIM, LEFT_DELTA_X, LEFT_F_REF, LEFT_PHI_K, REFLEX_OUTPUT_DIM, RIGHT_DELTA_X,
    RIGHT_F_REF, RIGHT_PHI_K, ChunkBackbone, MlpChunkBackbone, ReflexGRU)


def small_reflex(**kw) -> ReflexGRU:
    torch.manual_seed(0)
    args = dict(latent_dim=6, horizon=4, feedback_dim=5, pose_dim=18, hidden_dim=16,
                fast_steps_per_action=3, slow_embed_dim=8, ext_embed_dim=8, step_embed_dim=4,
                decoder_dim=16)
    return ReflexGRU(**{**args, **kw}).eval()


# ---- backbone ---------------------------------------------------------------------------------
def test_mlp_backbone_defaults_size_and_protocol():
    b = MlpChunkBackbone(obs_dim=40)
    assert isinstance(b, ChunkBackbone)
    assert (b.obs_dim, b.action_dim, b.horizon, b.latent_dim) == (40, ACTION_DIM, 16, 256)
    assert sum(p.numel() for p in b.parameters()) >= 1_000_000
    assert not isinstance(object(), ChunkBackbone)


def test_mlp_backbone_z_is_the_input_of_the_final_projection():
    torch.manual_seed(0)
    b = MlpChunkBackbone(obs_dim=7, horizon=5, latent_dim=12, widths=(32,)).eval()
    b.set_normalizer(torch.rand(7), torch.rand(7) + 0.5, torch.randn(ACTION_DIM),
                     torch.rand(ACTION_DIM) + 0.5)
    seen = []
    b.w_out.register_forward_hook(lambda m, inp, out: seen.append((inp[0], out)))
    obs = torch.randn(3, 7)
    actions, z = b.sample_chunk(obs, None)
    assert actions.shape == (3, 5, ACTION_DIM) and z.shape == (3, 5, 12)
    hook_in, hook_out = seen[0]
    torch.testing.assert_close(z, hook_in, rtol=0, atol=0)
    torch.testing.assert_close(actions, hook_out * b.action_std + b.action_mean)
    # obs normaliser applied: shifting obs by its mean in normalised units changes nothing
    b2 = MlpChunkBackbone(obs_dim=7, horizon=5, latent_dim=12, widths=(32,)).eval()
    b2.load_state_dict(b.state_dict())
    b2.set_normalizer(b.obs_mean + 1.0, b.obs_std, b.action_mean, b.action_std)
    torch.testing.assert_close(b2.sample_chunk(obs + 1.0)[0], actions)


@pytest.mark.parametrize("bad, match", [
    (dict(obs_std=torch.zeros(7)), "obs_std must be > 0"),
    (dict(action_mean=torch.zeros(3)), r"action_mean has shape \(3,\), expected \(20,\)"),
    (dict(obs_mean=torch.full((7,), float("nan"))), "obs_mean has non-finite"),
])
def test_mlp_backbone_normalizer_validation(bad, match):
    b = MlpChunkBackbone(obs_dim=7, horizon=2, latent_dim=4, widths=(8,))
    stats = dict(obs_mean=torch.ones(7), obs_std=torch.ones(7), action_mean=torch.ones(20),
                 action_std=torch.ones(20))
    with pytest.raises(ValueError, match=match):
        b.set_normalizer(**{**stats, **bad})
    assert (b.obs_mean == 0).all()  # nothing applied on failure


def test_networks_do_not_import_pydrake():
    code = ("import sys, unireflex_drake.networks; "
            "assert not any(m.startswith('pydrake') for m in sys.modules), 'pydrake imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


# ---- ReflexGRU ----------------------------------------------------------------------------------
def test_align_interpolates_linearly_and_clamps():
    net = small_reflex()  # T = 4, 3 fast steps per action
    z = torch.randn(2, 4, 6)
    steps = torch.tensor([4, 100])  # slow positions 4/3 and clamped to 3
    expected = torch.stack([z[0, 1] + (1 / 3) * (z[0, 2] - z[0, 1]), z[1, 3]])
    torch.testing.assert_close(net.align(z, steps), expected)
    torch.testing.assert_close(net.align(z, torch.tensor([0, 6])), torch.stack([z[0, 0], z[1, 2]]))


def test_forward_sequence_equals_repeated_step():
    net = small_reflex(max_fast_steps=10)
    B, N = 3, 14  # runs past max_fast_steps: the embedding index clamps
    z, pose0, fb = torch.randn(B, 4, 6), torch.randn(B, 18), torch.randn(B, N, 5)
    with torch.no_grad():
        seq = net.forward_sequence(z, pose0, fb)
        h = net.initial_hidden(z, pose0)
        outs = []
        for n in range(N):
            out, h = net.step(z, fb[:, n], torch.full((B,), n), h)
            outs.append(out)
    assert seq.shape == (B, N, REFLEX_OUTPUT_DIM)
    assert (torch.stack(outs, 1) - seq).abs().max() <= 1e-6
    # the hidden state is carried: the same input after a different history gives another output
    assert (seq[:, 1] - seq[:, 0]).abs().max() > 1e-4


def test_outputs_layout_phi_k_sigmoid_bounded_delta_x_and_output_normaliser():
    net = small_reflex(delta_x_max=0.02)
    z, pose0, fb = torch.randn(2, 4, 6) * 10, torch.randn(2, 18), torch.randn(2, 3, 5) * 10
    assert REFLEX_OUTPUT_DIM == 18 and (LEFT_DELTA_X, LEFT_F_REF, LEFT_PHI_K) == (
        slice(0, 3), slice(3, 6), slice(6, 9)) and RIGHT_DELTA_X == slice(9, 12)
    with torch.no_grad():
        before = net.forward_sequence(z, pose0, fb)
        mean, std = torch.zeros(18), torch.ones(18)
        mean[LEFT_F_REF], std[RIGHT_F_REF] = 5.0, 2.0
        std[LEFT_DELTA_X] = 1e3  # far beyond the bound: Δx saturates at ±delta_x_max
        mean[RIGHT_DELTA_X], std[RIGHT_DELTA_X] = 0.005, 1e-9  # the value 5 mm, whatever raw is
        net.set_normalizer(torch.zeros(5), torch.ones(5), mean, std)
        after = net.forward_sequence(z, pose0, fb)
    phi = torch.cat([after[..., LEFT_PHI_K], after[..., RIGHT_PHI_K]], -1)
    assert ((phi >= 0) & (phi <= 1)).all()
    torch.testing.assert_close(after[..., LEFT_F_REF], before[..., LEFT_F_REF] + 5.0)
    torch.testing.assert_close(after[..., RIGHT_F_REF], before[..., RIGHT_F_REF] * 2.0)
    torch.testing.assert_close(after[..., LEFT_PHI_K], before[..., LEFT_PHI_K])
    delta = after[..., LEFT_DELTA_X]
    assert delta.abs().max() <= 0.02 and delta.abs().min() > 0.019  # bounded, and saturated
    # within the bound Δx is the unnormalised value through 2 cm·tanh(v / 2 cm)
    torch.testing.assert_close(after[..., RIGHT_DELTA_X],
                               torch.full_like(delta, 0.02 * math.tanh(0.005 / 0.02)))
    with pytest.raises(ValueError, match="delta_x_max must be finite and > 0"):
        small_reflex(delta_x_max=0.0)


def test_feedback_and_pose_normalisers_are_applied():
    net = small_reflex()
    z, pose0, fb = torch.randn(1, 4, 6), torch.randn(1, 18), torch.randn(1, 2, 5)
    with torch.no_grad():
        ref = net.forward_sequence(z, pose0, fb)
        net.set_normalizer(torch.full((5,), 3.0), torch.full((5,), 2.0), torch.zeros(18),
                           torch.ones(18), pose_mean=torch.ones(18), pose_std=torch.full((18,), 4.0))
        got = net.forward_sequence(z, pose0 * 4.0 + 1.0, fb * 2.0 + 3.0)
    torch.testing.assert_close(got, ref)


def test_initial_hidden_depends_on_z_and_pose():
    net = small_reflex()
    z, pose0 = torch.randn(1, 4, 6), torch.randn(1, 18)
    with torch.no_grad():
        h = net.initial_hidden(z, pose0)
        assert h.shape == (1, 16)
        assert (net.initial_hidden(z, pose0 + 1) - h).abs().max() > 1e-4
        assert (net.initial_hidden(z + 1, pose0) - h).abs().max() > 1e-4


@pytest.mark.parametrize("args, match", [
    (dict(z=torch.zeros(1, 5, 6)), r"z has shape \(1, 5, 6\), expected \(\*, 4, 6\)"),
    (dict(feedback=torch.zeros(1, 4)), r"feedback has shape \(1, 4\), expected \(1, 5\)"),
    (dict(step_index=torch.zeros(2, dtype=torch.long)), r"step_index has shape \(2,\), expected \(1,\)"),
    (dict(h_prev=torch.zeros(1, 15)), r"h_prev has shape \(1, 15\), expected \(1, 16\)"),
])
def test_step_shape_errors_name_the_tensor(args, match):
    net = small_reflex()
    good = dict(z=torch.zeros(1, 4, 6), feedback=torch.zeros(1, 5),
                step_index=torch.zeros(1, dtype=torch.long), h_prev=torch.zeros(1, 16))
    with pytest.raises(ValueError, match=match):
        net.step(**{**good, **args})


def test_sequence_shape_errors():
    net = small_reflex()
    with pytest.raises(ValueError, match=r"pose0 has shape \(2, 17\), expected \(2, 18\)"):
        net.forward_sequence(torch.zeros(2, 4, 6), torch.zeros(2, 17), torch.zeros(2, 3, 5))
    with pytest.raises(ValueError, match=r"feedback has shape \(2, 3\), expected \(2, \*, 5\)"):
        net.forward_sequence(torch.zeros(2, 4, 6), torch.zeros(2, 18), torch.zeros(2, 3))


def test_reflex_normalizer_and_constructor_validation():
    net = small_reflex()
    with pytest.raises(ValueError, match="feedback_std must be finite and > 0"):
        net.set_normalizer(torch.zeros(5), torch.zeros(5), torch.zeros(18), torch.ones(18))
    with pytest.raises(ValueError, match="Φ_K entries"):
        net.set_normalizer(torch.zeros(5), torch.ones(5), torch.ones(18), torch.ones(18))
    with pytest.raises(ValueError, match="pose_std is None"):
        net.set_normalizer(torch.zeros(5), torch.ones(5), torch.zeros(18), torch.ones(18),
                           pose_mean=torch.zeros(18))
    with pytest.raises(ValueError, match="hidden_dim must be >= 1, got 0"):
        ReflexGRU(latent_dim=4, horizon=2, feedback_dim=3, hidden_dim=0)
    assert ReflexGRU(latent_dim=4, horizon=16, feedback_dim=3).max_fast_steps == 160
