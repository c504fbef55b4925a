"""GruReflex: its discrete update is ReflexGRU.step, h_0 resets per chunk, ports, errors."""

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from unireflex_drake.networks import REFLEX_SLICES, MlpChunkBackbone, ReflexGRU
from unireflex_drake.systems.chunk_policy import ChunkPolicy
from unireflex_drake.systems.gru_reflex import GruReflex

T, H, F, P, HID = 3, 5, 4, 18, 12
PERIOD = 0.01


def make_net(**kw) -> ReflexGRU:
    torch.manual_seed(0)
    return ReflexGRU(latent_dim=H, horizon=T, feedback_dim=F, pose_dim=P, hidden_dim=HID,
                     fast_steps_per_action=2, slow_embed_dim=8, ext_embed_dim=8, step_embed_dim=4,
                     decoder_dim=16, **kw)


def fix(system, ctx, z, count, feedback, pose):
    for name, v in [("z", z), ("chunk_count", [count]), ("feedback", feedback), ("pose", pose)]:
        system.GetInputPort(name).FixValue(ctx, np.asarray(v, float))


def outputs(system, ctx) -> np.ndarray:
    """(18,) stored output, assembled from the per-arm ports in the network's layout."""
    out = np.zeros(18)
    for arm, fields in REFLEX_SLICES.items():
        for field, sl in fields.items():
            out[sl] = system.GetOutputPort(f"{arm}.{field}").Eval(ctx)
    return out


def test_discrete_update_equals_network_step_and_resets_per_chunk():
    net = make_net()
    gru = GruReflex(net, PERIOD)
    ctx = gru.CreateDefaultContext()
    rng = np.random.default_rng(0)
    zs = {1: rng.normal(size=T * H), 2: rng.normal(size=T * H)}
    counts = [1] * 5 + [2] * 4  # a new chunk takes effect at tick 5
    poses = rng.normal(size=(len(counts), P))
    feedbacks = rng.normal(size=(len(counts), F))
    sim = Simulator(gru, ctx)
    sim.Initialize()
    np.testing.assert_array_equal(outputs(gru, ctx), 0.0)  # before the first tick
    f32 = lambda x: torch.tensor(np.asarray(x), dtype=torch.float32)[None]
    h, step, last = None, 0, None
    with torch.no_grad():
        for n, count in enumerate(counts):
            fix(gru, ctx, zs[count], count, feedbacks[n], poses[n])
            sim.AdvanceTo(n * PERIOD + PERIOD / 2)  # processes exactly the tick at n·PERIOD
            z = f32(zs[count]).view(1, T, H)
            # what the step would give without the reset (h and counter carried on)
            continued = net.step(z, f32(feedbacks[n]), torch.tensor([step]), h) if n == 5 else None
            if count != last:
                h, step, last = net.initial_hidden(z, f32(poses[n])), 0, count
            out, h = net.step(z, f32(feedbacks[n]), torch.tensor([step]), h)
            step += 1
            assert np.abs(outputs(gru, ctx) - out[0].numpy()).max() <= 1e-6, n
            assert np.abs(gru.GetOutputPort("hidden_state").Eval(ctx) - h[0].numpy()).max() <= 1e-6
            if continued is not None:  # the reset matters: not resetting would give another output
                assert np.abs(continued[0][0].numpy() - out[0].numpy()).max() > 1e-4
    assert step == 4  # the counter restarted at the new chunk


def test_hidden_state_is_carried_between_ticks():
    gru = GruReflex(make_net(), PERIOD)
    ctx = gru.CreateDefaultContext()
    fix(gru, ctx, np.ones(T * H), 1, np.ones(F), np.zeros(P))
    sim = Simulator(gru, ctx)
    sim.AdvanceTo(PERIOD / 2)
    h1 = gru.GetOutputPort("hidden_state").Eval(ctx).copy()
    sim.AdvanceTo(1.5 * PERIOD)
    assert np.abs(gru.GetOutputPort("hidden_state").Eval(ctx) - h1).max() > 1e-5


def test_resets_when_chunk_policy_promotes_a_chunk():
    """In a diagram the reset happens at the first GRU tick strictly after k·P + L."""
    builder = DiagramBuilder()
    backbone = MlpChunkBackbone(obs_dim=2, horizon=T, latent_dim=H, widths=(8,))
    policy = builder.AddSystem(ChunkPolicy(backbone, 0.1, execute_steps=3, latency=0.105))
    gru = builder.AddSystem(GruReflex(make_net(), PERIOD))
    for _name, size, dst in [("obs", 2, policy.GetInputPort("observation")),
                            ("fb", F, gru.GetInputPort("feedback")), ("pose", P, gru.GetInputPort("pose"))]:
        builder.Connect(builder.AddSystem(ConstantVectorSource(np.ones(size))).get_output_port(), dst)
    builder.Connect(policy.GetOutputPort("z"), gru.GetInputPort("z"))
    builder.Connect(policy.GetOutputPort("chunk_count"), gru.GetInputPort("chunk_count"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    gctx = diagram.GetSubsystemContext(gru, sim.get_context())
    meta = lambda: gctx.get_discrete_state(1).value().tolist()  # [fast step counter, chunk_count]
    sim.AdvanceTo(0.4)  # the new chunk takes effect at 0.3 + 0.105 = 0.405
    assert meta() == [40.0, 1.0]  # ticks 0.00 ... 0.39
    sim.AdvanceTo(0.409)  # tick 0.40 still saw chunk 1
    assert meta() == [41.0, 1.0]
    sim.AdvanceTo(0.419)  # tick 0.41 saw chunk 2 and restarted the counter
    assert meta() == [1.0, 2.0]


def test_port_sizes_and_no_feedthrough():
    gru = GruReflex(make_net())
    assert gru.period == 0.01
    inputs = {gru.get_input_port(i).get_name(): gru.get_input_port(i).size()
              for i in range(gru.num_input_ports())}
    assert inputs == {"z": T * H, "chunk_count": 1, "feedback": F, "pose": P}
    sizes = {gru.get_output_port(i).get_name(): gru.get_output_port(i).size()
             for i in range(gru.num_output_ports())}
    assert sizes == {"left.delta_x": 3, "left.F_ref": 3, "left.Phi_K": 3, "right.delta_x": 3,
                     "right.F_ref": 3, "right.Phi_K": 3, "hidden_state": HID}
    assert not gru.HasAnyDirectFeedthrough()


@pytest.mark.parametrize("port", ["z", "chunk_count", "feedback", "pose"])
def test_non_finite_input_names_the_port(port):
    gru = GruReflex(make_net())
    ctx = gru.CreateDefaultContext()
    fix(gru, ctx, np.zeros(T * H), 1, np.zeros(F), np.zeros(P))
    bad = gru.GetInputPort(port).Eval(ctx).copy()
    bad[-1] = np.nan
    gru.GetInputPort(port).FixValue(ctx, bad)
    with pytest.raises(RuntimeError, match=f"input port '{port}' has non-finite entries"):
        Simulator(gru, ctx).AdvanceTo(PERIOD / 2)


def test_wrong_size_fix_value_raises():
    gru = GruReflex(make_net())
    with pytest.raises(RuntimeError, match="size=4"):
        gru.GetInputPort("feedback").FixValue(gru.CreateDefaultContext(), np.zeros(F + 1))


@pytest.mark.parametrize("period", [0.0, -0.01, float("inf")])
def test_constructor_validation(period):
    with pytest.raises(ValueError, match=f"period must be finite and > 0, got {period}"):
        GruReflex(make_net(), period)
    with pytest.raises(TypeError, match="network must be a ReflexGRU"):
        GruReflex(torch.nn.GRUCell(3, 4))
