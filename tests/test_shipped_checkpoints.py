"""The shipped Stage I checkpoints: they load as what they claim, and they are trained — from a
station's first observation each one commands both hands to (near) where they start, as every
demonstration does, holding the left grasp closed where the left arm holds something."""

import numpy as np
import pytest
import torch

from unireflex_drake.checkpoints import checkpoint_path
from unireflex_drake.networks.checkpoint import load_checkpoint, read_checkpoint
from unireflex_drake.networks.conditioning import pad_observation
from unireflex_drake.networks.registry import BACKBONES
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
    """task → (its station's observation at t = 0 of seed 7, left hand holds at start)."""
    out = {}
    for task in TASKS:
        station = MakeBimanualStation(load_scenario(f"{task}_demo", override="{seed: 7}"))
        context = station.CreateDefaultContext()
        holds = any(g.arm == "left" and g.active_at_start for g in station.layout.grasps)
        out[task] = station.GetOutputPort("observation").Eval(context), holds
    return out


@pytest.mark.parametrize("kind", KINDS)
def test_trained_policies_start_where_the_demonstrations_start(kind, first_observations):
    torch.set_num_threads(1)
    model = load_checkpoint(checkpoint_path(kind))
    for task, (obs, left_holds) in first_observations.items():
        padded = torch.as_tensor(pad_observation(obs), dtype=torch.float32)[None]
        actions, z = model.sample_chunk(padded, torch.Generator().manual_seed(0), task=task)
        first = actions[0, 0].numpy()
        assert np.all(np.isfinite(first)) and z.shape == (1, model.horizon, model.latent_dim)
        for arm, (pose, tcp) in {"left": (slice(0, 3), obs[-18:-15]),
                                 "right": (slice(10, 13), obs[-9:-6])}.items():
            error = np.linalg.norm(first[pose] - tcp)
            assert error < 0.03, f"{kind} {task}: first {arm} target {error * 100:.1f} cm off"
        if left_holds:
            assert first[9] > 0.5, f"{kind} {task}: the left hand lets go at the start"
