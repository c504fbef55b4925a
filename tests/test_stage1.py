"""Stage I training: multi-task windows (padding, task index, Stage1Windows semantics), the loss
goes down, seeded determinism, resume after an interruption = an uninterrupted run, the CLI."""

import numpy as np
import pytest
import torch

from backbone_fixtures import KINDS, TINY, one_torch_thread, synthetic_episodes  # noqa: F401
from unireflex_drake.cli import main
from unireflex_drake.dataset import EpisodeStore, Stage1Windows
from unireflex_drake.networks import MAX_KEYPOINTS, OBS_DIM, TASK_NAMES, load_checkpoint, make_backbone
from unireflex_drake.networks.conditioning import pad_observation
from unireflex_drake.training import MultiTaskWindows, Stage1Config, train_stage1

STORE_FIELDS = {"time": (), "keypoints": None, "x_slave": (2, 9), "x_master": (2, 9), "gripper": (2,)}


@pytest.fixture(scope="module")
def episodes():
    return synthetic_episodes()


@pytest.fixture(scope="module")
def store(tmp_path_factory, episodes):
    """A zarr store with the synthetic episodes (only the Stage I fields)."""
    path = tmp_path_factory.mktemp("stage1") / "demos.zarr"
    s = EpisodeStore(path, fields=STORE_FIELDS)
    for task, eps in episodes.items():
        for e in eps:
            s.write_episode(task, e.id, e.arrays, attrs={"seed": e.seed, "scenario_yaml": ""})
    return path


def _config(kind, tmp_path, name="out", **kw):
    base = dict(kind=kind, out=str(tmp_path / f"{name}.safetensors"), steps=30, batch_size=16, lr=3e-3,
                warmup_steps=5, backbone=TINY[kind], checkpoint_every=1000)
    return Stage1Config(**{**base, **kw})


def _windows(episodes, kind="wam"):
    return MultiTaskWindows(episodes, future_offsets=make_backbone(kind, TINY[kind]).future_obs_offsets())


def test_windows_match_stage1_windows(episodes):
    data = _windows(episodes)
    assert data.counts == {"plug_charger": {"episodes": 3, "windows": 360, "seeds": [0, 1, 2]},
                           "wipe_incline": {"episodes": 3, "windows": 360, "seeds": [0, 1, 2]}}
    ids = np.array([0, 5, 119, 359, 360, 700, 719])
    batch = data.batch(ids)
    assert batch["obs"].shape == (7, OBS_DIM) and batch["action"].shape == (7, 16, 20)
    assert batch["future_obs"].shape == (7, 2, OBS_DIM) and batch["obs"].dtype == torch.float32
    # plug_charger (task index 0) comes first in TASK_NAMES order, wipe_incline (1) second
    assert batch["task"].tolist() == [0, 0, 0, 0, 1, 1, 1]
    for row, i in enumerate(ids):
        name = "plug_charger" if i < 360 else "wipe_incline"
        ref = Stage1Windows(episodes[name], n_obs=1, horizon=16)
        item = ref[int(i) % 360]
        np.testing.assert_allclose(batch["obs"][row].numpy(), pad_observation(item["obs"][0]), rtol=1e-6)
        np.testing.assert_allclose(batch["action"][row].numpy(), item["action"], rtol=1e-6)
        np.testing.assert_array_equal(batch["action_mask"][row].numpy(), item["action_mask"])
        k, t = ref.index[int(i) % 360]  # world-model targets: obs at t + 4P, t + 8P (P = 10)
        obs = pad_observation(ref.obs[k])
        for f, j in enumerate((4, 8)):
            np.testing.assert_allclose(batch["future_obs"][row, f].numpy(),
                                       obs[min(t + 10 * j, len(obs) - 1)], rtol=1e-6)
            assert bool(batch["future_obs_mask"][row, f]) == (t + 10 * j < len(obs))
    # episodes are 120 samples: from t = 0 12 actions are inside, from the last sample only 1
    assert batch["action_mask"][0].sum() == 12 and batch["action_mask"][3].sum() == 1
    # plug_charger has 3 keypoints: its padding is zero, and its proprio sits at the end
    assert (batch["obs"][0, 9:3 * MAX_KEYPOINTS] == 0).all() and (batch["obs"][4, 15:3 * MAX_KEYPOINTS] == 0).all()


def test_normalizer_stats(episodes):
    obs_mean, obs_std, action_mean, action_std = _windows(episodes).normalizer_stats(min_std=1e-2)
    assert obs_mean.shape == obs_std.shape == (OBS_DIM,) and action_std.shape == (20,)
    np.testing.assert_array_equal(obs_mean[15:3 * MAX_KEYPOINTS], 0.0)  # padding of both tasks
    np.testing.assert_array_equal(obs_std[15:3 * MAX_KEYPOINTS], np.float32(1e-2))
    assert action_std[9] == pytest.approx(0.5, abs=0.01)  # the gripper is closed half the time
    assert (obs_std >= 1e-2).all() and (action_std >= 1e-2).all()


def test_from_store(store, episodes):
    data = MultiTaskWindows.from_store(store)
    assert data.counts == _windows(episodes, "dp").counts and len(data) == 720
    assert data.digest == _windows(episodes, "dp").digest  # stored digests = computed ones
    with pytest.raises(ValueError, match=r"task\(s\) \['plug_charger'\] the backbones do not know"):
        MultiTaskWindows.from_store(store, task_names=("wipe_incline",))


def _eval_loss(model, data):
    with torch.no_grad():
        return float(model.loss(data.batch(np.arange(0, len(data), 3)), torch.Generator().manual_seed(5)))


@pytest.mark.parametrize("kind", KINDS)
def test_training_lowers_the_loss(kind, episodes, tmp_path):
    data = _windows(episodes, kind)
    config = _config(kind, tmp_path)
    result = train_stage1(config, data, progress=False)
    assert result.start_step == 0 and len(result.losses) == 30 and not result.skipped
    with torch.random.fork_rng():
        torch.manual_seed(config.seed)
        initial = make_backbone(kind, TINY[kind])  # the run's initial weights
    initial.set_normalizer(*data.normalizer_stats())
    trained = load_checkpoint(config.out, kind=kind)  # the EMA weights
    assert torch.equal(trained.obs_mean, initial.obs_mean)  # the normaliser is saved with them
    assert _eval_loss(trained, data) < 0.9 * _eval_loss(initial, data)


def _tensors(path):
    return load_checkpoint(path).state_dict()


def test_same_seed_same_weights_and_resume_equals_uninterrupted(episodes, tmp_path):
    data = _windows(episodes, "flow")
    full = _config("flow", tmp_path, "full", steps=12, checkpoint_every=4)
    train_stage1(full, data, progress=False)
    again = _config("flow", tmp_path, "again", steps=12, checkpoint_every=4)
    train_stage1(again, data, progress=False)
    other = _config("flow", tmp_path, "other", steps=12, checkpoint_every=4, seed=1)
    train_stage1(other, data, progress=False)
    a, b, c = _tensors(full.out), _tensors(again.out), _tensors(other.out)
    assert all(torch.equal(a[k], b[k]) for k in a)  # same seed: bit-identical weights
    assert not all(torch.equal(a[k], c[k]) for k in a)

    class Interrupt(Exception):
        pass

    def stop_at_6(step, loss):
        if step == 6:
            raise Interrupt

    cut = _config("flow", tmp_path, "cut", steps=12, checkpoint_every=4)
    with pytest.raises(Interrupt):
        train_stage1(cut, data, progress=False, callback=stop_at_6)
    assert cut.state_path().exists() and not (tmp_path / "cut.safetensors").exists()
    steps_run = []
    resumed = train_stage1(cut, data, progress=False, callback=lambda s, l: steps_run.append(s))
    assert resumed.start_step == 4 and steps_run == list(range(4, 12))  # from the last state, once each
    d = _tensors(cut.out)
    assert all(torch.equal(a[k], d[k]) for k in a)  # = the uninterrupted run, bit for bit
    assert train_stage1(cut, data, progress=False).skipped  # finished: not redone

    changed = _config("flow", tmp_path, "cut", steps=12, checkpoint_every=4, lr=1e-3)
    with pytest.raises(ValueError, match=r"lr: state 0.003 vs now 0.001"):
        train_stage1(changed, data, progress=False)
    cut.state_path().unlink()
    with pytest.raises(FileExistsError, match="pass overwrite"):
        train_stage1(cut, data, progress=False)


def test_cli_train_backbone(store, tmp_path, capsys):
    out = tmp_path / "wam.safetensors"
    argv = ["train-backbone", "--kind", "wam", "--data", str(store), "--out", str(out), "--steps", "2",
            "--batch-size", "4", "--half", "--quiet"]
    assert main(argv) == 0
    model = load_checkpoint(out, kind="wam")
    assert model.task_names == TASK_NAMES and model.config.width == 128  # the default widths
    assert "wam backbone" in capsys.readouterr().out
    assert main(argv) == 0 and "already trained" in capsys.readouterr().out
    assert main([("3" if a == "2" else a) for a in argv]) == 2  # another config: refused, named
    assert "steps: state 2 vs now 3" in capsys.readouterr().err
    assert main(["train-backbone", "--kind", "dp", "--data", str(tmp_path / "none.zarr"),
                 "--out", str(tmp_path / "x.safetensors"), "--quiet"]) == 2
