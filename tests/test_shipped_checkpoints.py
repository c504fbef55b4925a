"""The shipped checkpoints. Stage I: they load as what they claim, and they are trained — from a
station's first observation each one commands both hands to (near) where they start, as every
demonstration does, holding the left grasp closed where the left arm holds something. Stage II:
each reflex loads for its own backbone only, with its deployment contract, commands nothing at
rest, and runs in the diagram (in the loop, into contact: test_reflex_in_the_loop.py)."""

import numpy as np
from pydrake.common import RandomGenerator
import pytest
import torch

from unireflex_drake.checkpoints import checkpoint_path, reflex_checkpoint_path
from unireflex_drake.diagram import X_REFLEX, MakeUniReflexDiagram
from unireflex_drake.networks.reflex_feedback import FEEDBACK
from unireflex_drake.networks.checkpoint import CheckpointError, load_checkpoint, read_checkpoint
from unireflex_drake.networks.reflex_checkpoint import load_reflex, read_reflex
from unireflex_drake.networks.reflex_gru import REFLEX_SLICES
from unireflex_drake.networks.conditioning import pad_observation
from unireflex_drake.force_signals import episode_signal
from unireflex_drake.networks.force_aware import force_input
from unireflex_drake.networks.registry import BACKBONES, FORCE_AWARE
from unireflex_drake.rollout import run_episode
from unireflex_drake.scenario import load_scenario
from unireflex_drake.station.bimanual_station import MakeBimanualStation
from unireflex_drake.tasks import TASKS

KINDS = [k for k in BACKBONES if checkpoint_path(k).exists()]


def test_every_kind_is_shipped():
    assert KINDS == list(BACKBONES), f"missing: {set(BACKBONES) - set(KINDS)}"


@pytest.mark.parametrize("kind", KINDS)
def test_checkpoint_is_small_half_precision_and_of_its_kind(kind):
    path = checkpoint_path(kind)
    assert path.stat().st_size < 8e6
    meta, tensors = read_checkpoint(path)
    assert meta["kind"] == kind
    assert any(t.dtype == torch.float16 for t in tensors.values())


@pytest.fixture(scope="module")
def first_observations():
    """task → (its station's observation at t = 0 of seed 7, left hand holds at start, the
    station's wrench and state then (what a force-aware baseline's force history starts from))."""
    out = {}
    for task in TASKS:
        station = MakeBimanualStation(load_scenario(f"{task}_demo", override="{seed: 7}"))
        context = station.CreateDefaultContext()
        # the keypoint noise of seed 7 (a default context's would depend on how many random
        # sources this process built before: the tests' order)
        station.SetRandomContext(context, RandomGenerator(7))
        holds = any(g.arm == "left" and g.active_at_start for g in station.layout.grasps)
        logged = {name: np.stack([station.GetOutputPort(f"{arm}.{name}").Eval(context)
                                  for arm in ("left", "right")])[None] for name in ("wrench", "state")}
        out[task] = station.GetOutputPort("observation").Eval(context), holds, logged
    return out


def _first_input(model, obs, logged) -> torch.Tensor:
    """(1, obs_dim): the padded observation, and a force-aware model's force history at rest
    (its first sample repeated, as in the loop)."""
    x = pad_observation(obs)
    force = force_input(model)
    if force is not None:
        x = np.concatenate([x, np.tile(episode_signal(force.signal, logged)[0], force.history)])
    return torch.as_tensor(x, dtype=torch.float32)[None]


@pytest.mark.parametrize("kind", KINDS)
def test_trained_policies_start_where_the_demonstrations_start(kind, first_observations):
    torch.set_num_threads(1)
    model = load_checkpoint(checkpoint_path(kind))
    for task, (obs, left_holds, logged) in first_observations.items():
        actions, z = model.sample_chunk(_first_input(model, obs, logged),
                                        torch.Generator().manual_seed(0), task=task)
        first = actions[0, 0].numpy()
        assert np.all(np.isfinite(first)) and z.shape == (1, model.horizon, model.latent_dim)
        # the observation ends [left TCP pose (9), right TCP pose (9), grasp status (2)]
        for arm, (pose, tcp) in {"left": (slice(0, 3), obs[-20:-17]),
                                 "right": (slice(10, 13), obs[-11:-8])}.items():
            error = np.linalg.norm(first[pose] - tcp)
            assert error < 0.03, f"{kind} {task}: first {arm} target {error * 100:.1f} cm off"
        if left_holds:
            assert first[9] > 0.5, f"{kind} {task}: the left hand lets go at the start"


# --- the shipped reflexes (Stage II on each shipped backbone) ----------------------------------
REFLEXED = [k for k in BACKBONES if k not in FORCE_AWARE]  # the baselines run without one
REFLEX_KINDS = [k for k in REFLEXED if reflex_checkpoint_path(k).exists()]


def test_every_reflex_is_shipped():
    assert REFLEX_KINDS == REFLEXED, f"missing: {set(REFLEXED) - set(REFLEX_KINDS)}"


@pytest.mark.parametrize("kind", REFLEX_KINDS)
def test_reflex_belongs_to_its_backbone_and_holds_still_at_rest(kind, first_observations):
    """Loads for its own backbone only, with its deployment contract; at rest with both gates off
    it commands nothing: Δx ≈ 0, F_ref ≈ 0 (finding 4: no force trained where the gate is off),
    Φ_K in [0, 1]."""
    torch.set_num_threads(1)
    path = reflex_checkpoint_path(kind)
    assert path.stat().st_size < 4e6 and read_reflex(path)[0]["parameter_dtype"] == "float16"
    backbone = load_checkpoint(checkpoint_path(kind))
    for other in (k for k in KINDS if k != kind):
        with pytest.raises(CheckpointError, match=f"reflex for a '{kind}' backbone"):
            load_reflex(path, load_checkpoint(checkpoint_path(other)))
    reflex = load_reflex(path, backbone, fast_steps_per_action=10)
    assert reflex.contract["feedback"] == [list(f) for f in FEEDBACK]
    assert reflex.contract["x_reflex"] == X_REFLEX
    for task, (obs, _, _) in first_observations.items():
        padded = torch.as_tensor(pad_observation(obs), dtype=torch.float32)[None]
        _, z = backbone.sample_chunk(padded, torch.Generator().manual_seed(0), task=task)
        pose = torch.as_tensor(obs[-20:-2], dtype=torch.float32)[None]  # both TCP poses
        feedback = torch.cat([pose, torch.zeros(1, 2)], dim=1)  # FEEDBACK: poses, gates off
        with torch.no_grad():
            out = reflex.forward_sequence(z, pose, feedback[:, None].repeat(1, 5, 1))[0, -1]
        for arm in ("left", "right"):
            sl = REFLEX_SLICES[arm]
            assert torch.linalg.norm(out[sl["delta_x"]]) < 0.002, (task, arm)
            assert torch.linalg.norm(out[sl["F_ref"]]) < 1.0, (task, arm)
            assert 0.0 <= out[sl["Phi_K"]].min() and out[sl["Phi_K"]].max() <= 1.0


def test_the_full_unireflex_diagram_runs_with_a_shipped_reflex():
    scenario = load_scenario("wipe_incline_demo", override="{seed: 2000}")
    backbone = load_checkpoint(checkpoint_path("dp"))
    diagram = MakeUniReflexDiagram(scenario, backbone, load_reflex(reflex_checkpoint_path("dp"), backbone))
    log = run_episode(diagram, 0.3, ("right.wrench",), seed=scenario.seed)
    assert log.status == "ok" and np.isfinite(log.arrays["right.wrench"]).all()


def test_regenerates_steps_are_given_for_every_kind_or_per_kind():
    from unireflex_drake.checkpoints import regenerate

    parser = regenerate.argparse.ArgumentParser()
    kinds = ["dp", "flow", "wam"]
    assert regenerate._steps_per_kind(parser, ["12000", "dp=24000"], kinds) == {
        "dp": 24000, "flow": 12000, "wam": 12000}
    for tokens in (["dp=5"], ["12000", "vae=3"], ["12000", "dp=-1"], ["many"]):
        with pytest.raises(SystemExit):
            regenerate._steps_per_kind(parser, tokens, kinds)
