"""ChunkPolicy: chunk timing (period, latency L, hold), the pose targets' path between actions,
ports, reproducible sampling, errors."""

import math

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.primitives import ConstantVectorSource

from unireflex_drake.networks import (ACTION_DIM, LEFT_GRIPPER, LEFT_POSE, RIGHT_GRIPPER, RIGHT_POSE,
                                      MlpChunkBackbone)
from unireflex_drake.pose import pose_from_transform, rotation_from_6d
from unireflex_drake.systems.chunk_policy import ChunkPolicy

T, H = 8, 3


class ClockBackbone:
    """Chunk step i encodes the observation [t, c] it was sampled from and i; z[:, 2] is random."""

    obs_dim, action_dim, horizon, latent_dim = 2, ACTION_DIM, T, H
    dtype = torch.float64  # ChunkPolicy feeds observations in this dtype

    def __init__(self, bad=None):
        self.bad = bad

    def sample_chunk(self, obs, generator, task=None):
        i = torch.arange(T, dtype=obs.dtype)
        a = torch.zeros(1, T, ACTION_DIM, dtype=obs.dtype)
        a[0, :, 0], a[0, :, 1], a[0, :, 9] = obs[0, 0], i, obs[0, 1]
        a[0, :, 10] = -obs[0, 0]
        z = torch.stack([obs[0, 0].expand(T), i, torch.rand(T, generator=generator, dtype=obs.dtype)], -1)
        if self.bad == "shape":
            return a[:, :-1], z[None]
        if self.bad == "nan":
            a[0, 2, 3] = float("nan")
        return a, z[None]


class Clock(LeafSystem):
    """Outputs [t, 7]: a time-varying observation."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("y", 2, lambda c, o: o.SetFromVector([c.get_time(), 7.0]),
                                     {self.time_ticket()})


def build(latency, execute_steps=4, seed=0, action_clock="activation"):
    """ClockBackbone's poses are not rotations: the timing tests hold each action."""
    builder = DiagramBuilder()
    policy = builder.AddSystem(ChunkPolicy(ClockBackbone(), 0.1, execute_steps, latency, seed,
                                           interpolation="hold", action_clock=action_clock))
    clock = builder.AddSystem(Clock())
    builder.Connect(clock.get_output_port(), policy.GetInputPort("observation"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    return policy, sim, diagram.GetSubsystemContext(policy, sim.get_context())


def read(policy, ctx):
    names = ["left.pose_target", "left.gripper_target", "right.pose_target", "z",
             "step_in_chunk", "chunk_count"]
    return {n: policy.GetOutputPort(n).Eval(ctx).copy() for n in names}


def expected(t, P, L, execute_steps, action_clock="activation"):
    """(sampling time, step index, chunk count) of the chunk applied at t under Drake semantics:
    chunk k >= 1 is sampled at k·P, takes effect at a_k = k·P + L and is seen strictly after a_k;
    its steps count from a_k ("activation") or from k·P ("sample")."""
    k = 0
    while t > (k + 1) * P + L + 1e-12:
        k += 1
    a_k = 0.0 if k == 0 else k * P + L
    t_0 = a_k if action_clock == "activation" else k * P
    step = min(math.floor((t - t_0) / 0.1 + 1e-9), T - 1)
    return k * P, step, k + 1


@pytest.mark.parametrize("action_clock", ["activation", "sample"])
@pytest.mark.parametrize("latency, execute_steps", [(0.1, 4), (0.25, 4), (0.0, 4), (0.0, 6), (0.5, 6)])
def test_chunks_switch_exactly_at_kP_plus_L(latency, execute_steps, action_clock):
    P = 0.1 * execute_steps
    policy, sim, ctx = build(latency, execute_steps, action_clock=action_clock)
    times = set(np.round(0.005 + 0.01 * np.arange(300), 6))  # never on an action boundary
    for k in range(1, 5):  # each switch: just before, exactly at, just after
        a_k = (P + latency) + (k - 1) * P  # the event time as Drake computes it (offset + n·period)
        times |= {a_k - 1e-6, a_k, a_k + 1e-6}
    switches = 0
    for t in sorted(times):
        sim.AdvanceTo(t)
        y = read(policy, ctx)
        t_sample, step, count = expected(t, P, latency, execute_steps, action_clock)
        assert y["chunk_count"][0] == count, t
        assert y["step_in_chunk"][0] == step, t
        assert y["left.pose_target"][0] == pytest.approx(t_sample, abs=1e-12), t
        assert y["left.pose_target"][1] == step and y["left.gripper_target"][0] == 7.0
        assert y["right.pose_target"][0] == pytest.approx(-t_sample, abs=1e-12)
        z = y["z"].reshape(T, H)  # row-major (T_slow, H)
        np.testing.assert_allclose(z[:, 0], t_sample, atol=1e-12)
        np.testing.assert_array_equal(z[:, 1], np.arange(T))
        switches = count - 1
    assert switches >= 4  # the switch points above all lie inside the simulated window


@pytest.mark.parametrize("latency", [0.1, 0.3])
def test_the_sample_clock_applies_the_action_predicted_for_now(latency):
    """ClockBackbone's action i is for t_sample + 0.1·i. Under "sample" the applied action's
    time is the last action boundary at or before t on every chunk, so the timeline never
    steps back at a switch; under "activation" every switch steps it back by the latency."""
    times = 0.005 + 0.01 * np.arange(200)  # never on a boundary; four switches by 2 s
    for clock in ("sample", "activation"):
        policy, sim, ctx = build(latency, 4, action_clock=clock)
        lag = []
        for t in times:
            sim.AdvanceTo(t)
            y = read(policy, ctx)
            lag.append(math.floor(t / 0.1) * 0.1 - (y["left.pose_target"][0] + 0.1 * y["left.pose_target"][1]))
        lag = np.array(lag)
        if clock == "sample":
            np.testing.assert_allclose(lag, 0.0, atol=1e-9)
        else:  # after the first switch at P + L the applied time lags by L (to the boundary)
            late = times > 0.4 + latency + 0.1
            assert lag[late].max() == pytest.approx(math.ceil(latency / 0.1 - 1e-9) * 0.1, abs=1e-9)
            assert lag[late].min() >= -1e-9


class ShiftBackbone:
    """Action i: both TCPs at x = t_sample + 0.01·i (t_sample: the observation's time), no
    rotation, so consecutive chunks disagree by the time between their samples."""

    obs_dim, action_dim, horizon, latent_dim = 2, ACTION_DIM, T, H
    dtype = torch.float64

    def sample_chunk(self, obs, generator, task=None):
        a = torch.zeros(1, T, ACTION_DIM, dtype=obs.dtype)
        for i in range(T):
            pose = torch.tensor(pose_from_transform(RigidTransform([float(obs[0, 0]) + 0.01 * i, 0.0, 0.5])))
            a[0, i, LEFT_POSE], a[0, i, RIGHT_POSE] = pose, pose
        return a, torch.zeros(1, T, H, dtype=obs.dtype)


def test_the_blend_cross_fades_the_pose_targets_from_the_previous_chunk():
    """Chunk 1 is sampled at P = 0.4 and takes effect at P + L = 0.5; with blend_time τ = 0.2
    the target at 0.5 + u·τ is the smoothstep(u) mix of chunk 0's (its own clock) and chunk
    1's, so nothing steps at the switch; without a blend it steps by chunk 1's 0.4 m lead."""
    P, L, tau = 0.4, 0.1, 0.2

    def x_target(chunk_t, t, clock):  # a ShiftBackbone chunk sampled at chunk_t, linear path
        t_0 = chunk_t if clock == "sample" or chunk_t == 0 else chunk_t + L
        return chunk_t + 0.01 * min((t - t_0) / 0.1, T - 1)

    for clock in ("activation", "sample"):
        for blend in (0.0, tau):
            builder = DiagramBuilder()
            policy = builder.AddSystem(ChunkPolicy(ShiftBackbone(), 0.1, 4, L, 0,
                                                   action_clock=clock, blend_time=blend))
            builder.Connect(builder.AddSystem(Clock()).get_output_port(), policy.GetInputPort("observation"))
            sim = Simulator(builder.Build())
            sim.Initialize()
            ctx = policy.GetMyContextFromRoot(sim.get_context())
            for u in (0.0, 0.25, 0.5, 0.75, 1.0, 1.5):
                t = P + L + 1e-6 + u * tau
                sim.AdvanceTo(t)
                v = min((t - P - L) / tau, 1.0)
                w = 1.0 if blend == 0 else v * v * (3 - 2 * v)
                want = (1 - w) * x_target(0.0, t, clock) + w * x_target(P, t, clock)
                for port in ("pose_targets", "left.pose_target"):
                    got = policy.GetOutputPort(port).Eval(ctx)
                    assert got[0] == pytest.approx(want, abs=1e-6), (clock, blend, u, port)
                if u == 0.0:  # the step at the switch: none with the blend
                    jump = abs(want - x_target(0.0, t, clock))
                    assert jump < 1e-4 if blend else jump > 0.3


def test_hold_last_action_when_the_chunk_runs_out():
    policy, sim, ctx = build(latency=0.5, execute_steps=6)  # P = 0.6: chunk 0 is applied until 1.1
    sim.AdvanceTo(1.05)
    y = read(policy, ctx)
    assert y["chunk_count"][0] == 1 and y["step_in_chunk"][0] == T - 1
    assert y["left.pose_target"][1] == T - 1


class TurningBackbone:
    """Action i: the left TCP at x = 0.01·i turned 0.3·i rad about z, the right turned −0.2·i
    about x; gripper targets i and −i."""

    obs_dim, action_dim, horizon, latent_dim = 1, ACTION_DIM, T, H
    dtype = torch.float64

    def sample_chunk(self, obs, generator, task=None):
        a = torch.zeros(1, T, ACTION_DIM, dtype=obs.dtype)
        for i in range(T):
            a[0, i, LEFT_POSE] = torch.tensor(turning_pose("left", i))
            a[0, i, RIGHT_POSE] = torch.tensor(turning_pose("right", i))
            a[0, i, LEFT_GRIPPER], a[0, i, RIGHT_GRIPPER] = float(i), -float(i)
        return a, torch.zeros(1, T, H, dtype=obs.dtype)


def turning_pose(arm: str, steps: float) -> np.ndarray:
    """TurningBackbone's pose after `steps` (fractional: on the uniform path between actions)."""
    if arm == "left":
        return pose_from_transform(RigidTransform(RotationMatrix.MakeZRotation(0.3 * steps),
                                                  [0.01 * steps, 0.0, 0.5]))
    return pose_from_transform(RigidTransform(RotationMatrix.MakeXRotation(-0.2 * steps),
                                              [0.0, -0.3, 0.4]))


@pytest.mark.parametrize("interpolation", ["linear", "hold"])
def test_pose_targets_run_through_the_chunks_waypoints(interpolation):
    """Linear: at t_active + (k + s)·period the target is the uniform path's point k + s (the
    position on the line, the rotation turned at a constant rate); the gripper holds action k.
    Hold: every target is action k. Chunk 1 starts at P + L = 0.5 s, chunk 0's last action is
    never reached (k ≤ 4)."""
    builder = DiagramBuilder()
    policy = builder.AddSystem(ChunkPolicy(TurningBackbone(), 0.1, 4, 0.1, interpolation=interpolation,
                                           action_clock="activation"))
    source = builder.AddSystem(ConstantVectorSource([0.0]))
    builder.Connect(source.get_output_port(), policy.GetInputPort("observation"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = diagram.GetSubsystemContext(policy, sim.get_context())
    for t_active, t_next in ((0.0, 0.5), (0.5, 0.9)):
        for periods in np.arange(0.0, (t_next - t_active) / 0.1 - 1e-9, 0.125):
            sim.AdvanceTo(t_active + periods * 0.1 + (1e-6 if t_active > 0 else 0.0))
            k = int(np.floor(periods + 1e-6))
            steps = periods if interpolation == "linear" else k
            both = policy.GetOutputPort("pose_targets").Eval(ctx)  # what the diagram splits
            for a, arm in enumerate(("left", "right")):
                target = policy.GetOutputPort(f"{arm}.pose_target").Eval(ctx)
                np.testing.assert_array_equal(both[9 * a:9 * a + 9], target)
                expected = turning_pose(arm, steps)
                np.testing.assert_allclose(target[:3], expected[:3], atol=1e-5)  # the 1 µs nudge
                np.testing.assert_allclose(rotation_from_6d(target[3:]), rotation_from_6d(expected[3:]),
                                           atol=1e-4)
            assert policy.GetOutputPort("left.gripper_target").Eval(ctx)[0] == k
            assert policy.GetOutputPort("right.gripper_target").Eval(ctx)[0] == -k


def test_linear_interpolation_refuses_a_degenerate_rotation():
    policy = ChunkPolicy(ClockBackbone())  # its poses' 6-D rotations are all zero
    ctx = policy.CreateDefaultContext()
    policy.GetInputPort("observation").FixValue(ctx, [0.0, 0.0])
    with pytest.raises(RuntimeError, match="degenerate left rotation at step 0 of chunk 0 .*'hold'"):
        Simulator(policy, ctx).Initialize()
    with pytest.raises(ValueError, match=r"interpolation must be one of \('linear', 'hold'\), got 'cubic'"):
        ChunkPolicy(ClockBackbone(), interpolation="cubic")


def test_sampling_is_reproducible_from_seed_and_chunk_index():
    def randoms(seed):
        policy, sim, ctx = build(0.1, seed=seed)
        out = []
        for t in [0.01, 0.51, 0.91]:
            sim.AdvanceTo(t)
            out.append(policy.GetOutputPort("z").Eval(ctx).reshape(T, H)[:, 2].copy())
        return np.array(out)

    a, b, c = randoms(3), randoms(3), randoms(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert not np.allclose(a[0], a[1]) and not np.allclose(a[1], a[2])  # new generator per chunk


def test_ports_and_frozen_mlp_backbone_outputs():
    torch.manual_seed(0)
    backbone = MlpChunkBackbone(obs_dim=40, widths=(64,))
    backbone.train()
    before = {k: v.clone() for k, v in backbone.state_dict().items()}
    policy = ChunkPolicy(backbone)
    assert not backbone.training
    sizes = {policy.get_output_port(i).get_name(): policy.get_output_port(i).size()
             for i in range(policy.num_output_ports())}
    assert sizes == {"left.pose_target": 9, "left.gripper_target": 1, "right.pose_target": 9,
                     "right.gripper_target": 1, "pose_targets": 18, "z": 16 * 256,
                     "step_in_chunk": 1, "chunk_count": 1}
    assert policy.GetInputPort("observation").size() == 40
    assert not policy.HasAnyDirectFeedthrough()
    ctx = policy.CreateDefaultContext()
    obs = np.linspace(-1, 1, 40)
    policy.GetInputPort("observation").FixValue(ctx, obs)
    Simulator(policy, ctx).Initialize()
    with torch.no_grad():
        a, z = backbone.sample_chunk(torch.tensor(obs[None], dtype=torch.float32))
    np.testing.assert_allclose(policy.GetOutputPort("left.pose_target").Eval(ctx), a[0, 0, LEFT_POSE])
    np.testing.assert_allclose(policy.GetOutputPort("right.pose_target").Eval(ctx), a[0, 0, RIGHT_POSE])
    np.testing.assert_allclose(policy.GetOutputPort("left.gripper_target").Eval(ctx), a[0, 0, LEFT_GRIPPER])
    np.testing.assert_allclose(policy.GetOutputPort("z").Eval(ctx), z[0].reshape(-1))
    for k, v in backbone.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_non_finite_observation_names_port_and_entries():
    policy = ChunkPolicy(ClockBackbone())
    ctx = policy.CreateDefaultContext()
    policy.GetInputPort("observation").FixValue(ctx, [1.0, np.inf])
    with pytest.raises(RuntimeError, match=r"'observation' has non-finite entries at indices \[1\]"):
        Simulator(policy, ctx).Initialize()


@pytest.mark.parametrize("bad, match", [("shape", r"actions of shape \(1, 7, 20\), expected \(1, 8, 20\)"),
                                        ("nan", "non-finite actions")])
def test_bad_backbone_output_raises(bad, match):
    policy = ChunkPolicy(ClockBackbone(bad=bad))
    ctx = policy.CreateDefaultContext()
    policy.GetInputPort("observation").FixValue(ctx, [0.0, 0.0])
    with pytest.raises(RuntimeError, match=match):
        Simulator(policy, ctx).Initialize()


def test_wrong_size_observation_fix_value_raises():
    policy = ChunkPolicy(ClockBackbone())
    with pytest.raises(RuntimeError, match="size=2"):
        policy.GetInputPort("observation").FixValue(policy.CreateDefaultContext(), np.zeros(3))


@pytest.mark.parametrize("horizon, kwargs, match", [
    (6, dict(execute_steps=7), r"execute_steps must be an integer in \[1, horizon=6\], got 7"),
    (6, dict(execute_steps=0), r"execute_steps .* got 0"),
    (8, dict(execute_steps=8, latency=-0.01),
     r"latency must be in \[0, chunk period = execute_steps·action_period = 0.8\), got -0.01"),
    (8, dict(execute_steps=8, latency=0.8), r"latency must be in .* got 0.8"),
    (6, dict(action_period=0.0), "action_period must be finite and > 0, got 0.0"),
    (6, dict(action_period=float("nan")), "action_period must be finite and > 0, got nan"),
    (6, dict(execute_steps=4, blend_time=0.4), r"blend_time \(controllers.policy.blend_time\) must be in \[0, chunk period = 0.4\) s, got 0.4"),
    (6, dict(execute_steps=4, action_clock="wall"), r"action_clock must be one of \('activation', 'sample'\), got 'wall'"),
])
def test_constructor_validation(horizon, kwargs, match):
    backbone = ClockBackbone()
    backbone.horizon = horizon
    with pytest.raises(ValueError, match=match):
        ChunkPolicy(backbone, **kwargs)


def test_constructor_rejects_non_backbones_and_wrong_action_dim():
    with pytest.raises(TypeError, match="does not satisfy ChunkBackbone"):
        ChunkPolicy(object())
    backbone = ClockBackbone()
    backbone.action_dim = 14
    with pytest.raises(ValueError, match="action_dim is 14, expected 20"):
        ChunkPolicy(backbone)
