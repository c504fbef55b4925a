"""Shared by the backbone tests: tiny configs of every kind and synthetic Stage I episodes.

Not a test module (no test_ prefix); the test files import it (pytest puts tests/ on sys.path).
"""

import numpy as np
import pytest
import torch

from unireflex_drake.dataset.loader import Episode
from unireflex_drake.networks import OBS_DIM, make_backbone
from unireflex_drake.training.dagger import DAGGER_FIELDS

KINDS = ("dp", "flow", "wam")
K_STEPS = {"dp": 20, "flow": 10, "wam": 8}  # the paper's / the backbones' sampling steps
# Small widths so the tests run in seconds; sampling steps and horizon stay at their defaults.
TINY = {
    "dp": {"down_dims": [16, 32], "kernel_size": 3, "obs_embed_dim": 16, "task_embed_dim": 8,
           "step_embed_dim": 16},
    "flow": {"width": 32, "depth": 1, "heads": 2, "obs_tokens": 2},
    "wam": {"width": 32, "depth": 1, "heads": 2, "obs_tokens": 2, "obs_latent_dim": 8,
            "future_frames": 2, "frame_stride": 4},
    # the force-aware baselines (networks/force_aware.py): π0-style widths, their own force input
    "forcevla": {"width": 32, "depth": 1, "heads": 2, "obs_tokens": 2},
    "tavla": {"width": 32, "depth": 1, "heads": 2, "obs_tokens": 2},
    # the RDP-style baseline (networks/reactive_diffusion.py)
    "rdp": {"encoder_width": 32, "decoder_width": 32, "latent_channels": 8, "obs_embed_dim": 16,
            "task_embed_dim": 8, "step_embed_dim": 16, "down_dims": [16, 32], "ddim_steps": 4},
}


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """One torch thread in these tests (the other core runs simulations); restored afterwards.
    Imported by each backbone test module, where autouse makes it apply."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def tiny_backbone(kind: str, seed: int = 0, normalizer: bool = True, **overrides):
    """A tiny backbone of `kind` with seeded random weights and (optionally) a random normaliser."""
    torch.manual_seed(seed)
    model = make_backbone(kind, {**TINY[kind], **overrides}, default_task=1).eval()
    if normalizer:
        g = torch.Generator().manual_seed(seed + 100)
        model.set_normalizer(torch.randn(model.obs_dim, generator=g),
                             0.5 + torch.rand(model.obs_dim, generator=g),
                             torch.randn(model.action_dim, generator=g),
                             0.5 + torch.rand(model.action_dim, generator=g))
    return model


def random_obs(batch: int, seed: int = 0) -> torch.Tensor:
    return torch.randn(batch, OBS_DIM, generator=torch.Generator().manual_seed(seed))


def synthetic_episode(task: str, index: int, keypoints: int, n: int = 120, dt: float = 0.01) -> Episode:
    """A smooth episode: keypoints fixed per episode (its "layout"), both slaves moving towards
    them, the master (the action) leading the slave; the gripper closes half way."""
    rng = np.random.default_rng([index, keypoints])
    t = np.arange(n) * dt
    goal = rng.normal(size=(keypoints, 3)) * 0.1
    kp = np.repeat(goal.reshape(1, -1), n, axis=0) + 0.001 * rng.normal(size=(n, 3 * keypoints))
    phase = np.minimum(1.0, t / t[-1])[:, None]
    x_slave = np.zeros((n, 2, 9))
    x_slave[:, 0, :3] = phase * goal[0]
    x_slave[:, 1, :3] = phase * goal[-1]
    x_slave[:, :, 3], x_slave[:, :, 7] = 1.0, 1.0  # R = I: r6d = [1, 0, 0, 0, 1, 0]
    x_master = x_slave.copy()
    x_master[:, :, :3] += 0.02 * np.stack([goal[0], goal[-1]])[None]
    gripper = np.repeat((t > t[-1] / 2)[:, None], 2, axis=1).astype(np.float64)
    arrays = {"time": t, "keypoints": kp, "x_slave": x_slave, "x_master": x_master, "gripper": gripper}
    return Episode(task, f"{index:06d}", arrays, {"seed": index, "N": n})


def synthetic_episodes(tasks=(("wipe_incline", 5), ("plug_charger", 3)), per_task: int = 3):
    """task -> episodes, with different keypoint counts (so padding matters)."""
    return {name: [synthetic_episode(name, i, k) for i in range(per_task)] for name, k in tasks}


STAGE2_STORE_FIELDS = DAGGER_FIELDS  # what Stage II reads: a DAgger store holds exactly these
NO_HELD_MASS = {"wipe_incline": {"left": 0.0, "right": 0.0}, "plug_charger": {"left": 0.0, "right": 0.0}}


def with_stage2_fields(episode: Episode, epsilon: float = 0.05) -> Episode:
    """`episode` plus the Stage II fields: contact (phase 2) in the second half, where each arm
    pushes F_intent = (4 + 3 sin 3t)·n along a per-episode unit normal n and its wrist reads the
    reaction −F_intent (+ noise); Δx = x_master − x_slave; K_label = diag(|n|) + εI."""
    a = dict(episode.arrays)
    t, n = a["time"], len(a["time"])
    rng = np.random.default_rng([episode.seed, 7])
    normal = rng.normal(size=(2, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    contact = t >= t[n // 2]
    magnitude = np.where(contact, 4.0 + 3.0 * np.sin(3 * t), 0.0)  # (N,): in and out of contact
    a["phase"] = np.where(contact, 2.0, 1.0)
    a["F_intent"] = magnitude[:, None, None] * normal[None]  # (N, 2, 3)
    a["wrench"] = np.zeros((n, 2, 6))
    a["wrench"][:, :, 3:] = -a["F_intent"] + 0.05 * rng.normal(size=(n, 2, 3))
    a["delta_x"] = a["x_master"][:, :, :3] - a["x_slave"][:, :, :3]
    K = np.abs(normal)[:, :, None] * np.eye(3) + epsilon * np.eye(3)  # (2, 3, 3)
    a["K_label"] = np.repeat(K[None], n, axis=0)
    return Episode(episode.task, episode.id, a, dict(episode.attrs))


def synthetic_stage2_episodes(per_task: int = 5, n: int = 300):
    return {name: [with_stage2_fields(synthetic_episode(name, i, k, n=n)) for i in range(per_task)]
            for name, k in (("wipe_incline", 5), ("plug_charger", 3))}
