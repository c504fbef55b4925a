"""LatentHook on heads it was not written for (diffusion_policy- and LeRobot π0-shaped, random
weights): read-only, last step only, z (B, T, H) by the declared layout."""

import pytest
import torch
from torch import nn

from backbone_fixtures import one_torch_thread  # noqa: F401 (autouse fixture)
from third_party_heads import DiffusionPolicyUnet, Pi0ActionExpert
from unireflex_drake.networks import LatentHook

B, T = 3, 16


def _state(module: nn.Module) -> dict:
    return {k: v.detach().clone() for k, v in module.state_dict(keep_vars=True).items()}


def _assert_bit_identical(before: dict, module: nn.Module) -> None:
    after = module.state_dict(keep_vars=True)
    assert before.keys() == after.keys()
    for name, value in before.items():
        assert value.dtype == after[name].dtype and torch.equal(value, after[name].detach()), name


def _all_inputs(module: nn.Module, store: list):
    """An independent recorder: every input of `module`."""
    return module.register_forward_pre_hook(lambda m, args: store.append(args[0].detach().clone()))


def _dp_head(width=32):
    torch.manual_seed(0)
    return DiffusionPolicyUnet(down_dims=(width, 2 * width)).eval(), torch.randn(B, 24)


def _pi0_head():
    torch.manual_seed(0)
    return Pi0ActionExpert().eval(), torch.randn(B, 24)


HEADS = {
    # name: (make head, run K steps, module hooked, layout, on, K, H)
    "diffusion_policy.final_conv[1]": (_dp_head, lambda h, c, g: h.ddim_sample(c, T, 20, g),
                                       lambda h: h.final_conv[1], "BHT", "input", 20, 32),
    "diffusion_policy.final_conv[0]": (_dp_head, lambda h, c, g: h.ddim_sample(c, T, 20, g),
                                       lambda h: h.final_conv[0], "BHT", "output", 20, 32),
    "lerobot_pi0.action_out_proj": (_pi0_head, lambda h, s, g: h.sample_actions(s, 10, g),
                                    lambda h: h.action_out_proj, "BTH", "input", 10, 32),
}


@pytest.mark.parametrize("name", list(HEADS))
def test_hook_on_third_party_heads(name):
    make, run, target, layout, on, K, H = HEADS[name]
    head, cond = make()
    without = run(head, cond, torch.Generator().manual_seed(7))
    before = _state(head)
    recorded = []
    handle = _all_inputs(target(head) if on == "input" else head.final_conv[1], recorded)
    with LatentHook(target(head), layout=layout, on=on, horizon=T, latent_dim=H) as hook:
        with_hook = run(head, cond, torch.Generator().manual_seed(7))
    handle.remove()
    _assert_bit_identical(before, head)
    assert torch.equal(without, with_hook)  # the sample is unchanged by the hook
    assert hook.calls == K == len(recorded) and hook.kept == 1
    z = hook.latent()
    assert z.shape == (B, T, H)
    # z is the W_out input of the LAST call (k -> 0), in (B, T, H) order, not the first one's
    last = recorded[-1].transpose(1, 2) if layout == "BHT" else recorded[-1]
    assert torch.equal(z, last) and not torch.allclose(z, recorded[0].transpose(1, 2) if layout == "BHT"
                                                       else recorded[0])
    assert not target(head)._forward_pre_hooks and not target(head)._forward_hooks  # removed


def test_pre_hook_on_projection_equals_hook_on_phi_dec():
    head, cond = _dp_head()
    with LatentHook(head.final_conv[1], layout="BHT") as a, \
            LatentHook(head.final_conv[0], layout="BHT", on="output") as b:
        head.ddim_sample(cond, T, 20, torch.Generator().manual_seed(1))
    assert torch.equal(a.latent(), b.latent())


def test_layout_is_declared_not_guessed_when_H_equals_T():
    head, cond = _dp_head(width=T)  # H == T == 16: a shape test could not tell the axes apart
    raw = []
    handle = _all_inputs(head.final_conv[1], raw)
    with LatentHook(head.final_conv[1], layout="BHT") as hook:
        head.ddim_sample(cond, T, 4, torch.Generator().manual_seed(2))
    handle.remove()
    z = hook.latent()
    assert z.shape == (B, T, T)
    assert torch.equal(z[1, 3, 5], raw[-1][1, 5, 3])  # z[b, t, h] = x[b, h, t]
    assert not torch.equal(z, raw[-1])


def test_reset_removal_and_errors():
    proj = nn.Linear(8, 2)
    hook = LatentHook(proj, layout="BTH")
    with pytest.raises(RuntimeError, match="has not fired"):
        hook.latent()
    proj(torch.randn(2, 5, 8))
    proj(torch.randn(2, 5, 8))
    assert hook.calls == 2 and hook.latent().shape == (2, 5, 8)
    hook.reset()
    assert hook.calls == 0 and hook.kept == 0
    hook.remove()
    proj(torch.randn(2, 5, 8))
    assert hook.calls == 0  # removed: no longer fires
    with pytest.raises(ValueError, match="layout"):
        LatentHook(proj, layout="TBH")
    with pytest.raises(ValueError, match="on must be"):
        LatentHook(proj, on="weights")
    wrong = LatentHook(proj, layout="BTH", horizon=4)
    proj(torch.randn(2, 5, 8))
    with pytest.raises(RuntimeError, match="expected horizon 4"):
        wrong.latent()
    wrong.remove()
    flat = LatentHook(proj)
    proj(torch.randn(2, 8))
    with pytest.raises(RuntimeError, match="needs 3 dims"):
        flat.latent()


def test_kept_tensor_is_a_copy():
    """Changing the module's input afterwards (in place) does not change the recorded z."""
    proj = nn.Linear(4, 2)
    x = torch.randn(1, 3, 4)
    with LatentHook(proj) as hook:
        proj(x)
    x.add_(1.0)
    assert not torch.equal(hook.latent(), x)


class _NormWithGate(nn.Module):
    """Returns (x, gate), as openpi's Gemma RMSNorm does."""

    def forward(self, x):
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + 1e-6), torch.sigmoid(x)


def test_a_tuple_output_never_raises_inside_the_forward():
    norm, x = _NormWithGate(), torch.randn(2, 5, 8)
    expected = norm(x)
    hook = LatentHook(norm, on="output")
    out = norm(x)  # the policy's forward runs on, unchanged
    assert all(torch.equal(a, b) for a, b in zip(out, expected)) and hook.calls == 1
    named = r"_NormWithGate \(output\): its output is a tuple.*output_index"
    with pytest.raises(TypeError, match=named):
        hook.latent()
    hook.remove()
    with LatentHook(norm, on="output", output_index=0) as first:
        norm(x)
    assert torch.equal(first.latent(), expected[0])
    with LatentHook(norm, on="output", output_index=5) as wrong:
        norm(x)  # an index the output does not have: reported, not raised here
    with pytest.raises(TypeError, match="asked for element 5"):
        wrong.latent()
    with pytest.raises(ValueError, match="needs on='output'"):
        LatentHook(norm, output_index=0)


def test_a_keyword_only_call_is_reported_at_latent_not_raised():
    proj = nn.Linear(8, 2)
    with LatentHook(proj) as hook:
        proj(input=torch.randn(2, 5, 8))
    with pytest.raises(TypeError, match="no positional input"):
        hook.latent()
