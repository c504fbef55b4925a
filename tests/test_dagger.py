"""DAgger's Stage II data: a rollout's expert labels (Table 2's manual schedule), windows
joined to the demonstrations', a DAgger store read beside them, real rollouts stored with their
learner's digests."""

import numpy as np
import pytest
from backbone_fixtures import (  # noqa: F401
    NO_HELD_MASS, STAGE2_STORE_FIELDS, one_torch_thread, synthetic_stage2_episodes, tiny_backbone)
from unireflex_drake.controllers_config import ControllersConfig
from unireflex_drake.systems.variable_impedance_controller import VicParams
from unireflex_drake.training.dagger import PHASE_I, PHASE_II, label_rollout
from unireflex_drake.training.stage2_data import TRAIN, ReflexWindows

UP = np.array([0.0, 0.0, 1.0])  # a table's contact axis: out of the surface


def test_base_phi_gives_the_base_stiffness():
    p = VicParams()
    np.testing.assert_allclose(p.k_min + (p.k_max - p.k_min) * np.asarray(p.base_phi()), p.k_base)


def _rollout_arrays(n=50, n_kp=6):
    rng = np.random.default_rng(0)
    poses = {arm: np.tile(np.r_[0.4, y, 0.2, 1, 0, 0, 0, 1, 0], (n, 1)) for arm, y in
             (("left", 0.3), ("right", -0.3))}
    target = poses["right"].copy()
    target[:, 2] -= np.linspace(-0.005, 0.01, n)  # from above the hand to 10 mm into the surface
    gripper = np.zeros((n, 2))
    arrays = {"time": 0.01 * np.arange(n), "gripper": gripper,
              "observation": np.concatenate([rng.normal(size=(n, n_kp)), poses["left"],
                                             poses["right"], gripper], axis=1),
              "left_vic/pose_target": poses["left"], "right_vic/pose_target": target}
    for arm in ("left", "right"):
        arrays[f"{arm}.tcp_pose"] = poses[arm]
        arrays[f"{arm}.wrench"] = rng.normal(size=(n, 6))
    return arrays


def test_a_rollout_is_labelled_by_the_manual_schedule_for_the_contact_arm_only():
    arrays = _rollout_arrays()
    phi = np.array([0.4, 0.5, 0.6])
    engaged = np.arange(50) >= 20
    out = label_rollout(arrays, {"left": (np.zeros(3), None), "right": (-4.0 * UP, None)}, phi, engaged)
    np.testing.assert_array_equal(out["keypoints"], arrays["observation"][:, :6])
    np.testing.assert_array_equal(out["x_master"][:, 1], arrays["right_vic/pose_target"])
    np.testing.assert_array_equal(out["phase"], np.where(engaged, PHASE_II, PHASE_I))
    np.testing.assert_array_equal(out["F_intent"][:, 1], np.broadcast_to([0.0, 0.0, -4.0], (50, 3)))
    np.testing.assert_array_equal(out["F_intent"][:, 0], 0.0)
    np.testing.assert_array_equal(out["delta_x"], 0.0)  # the chunk's own target
    np.testing.assert_allclose(np.diagonal(out["K_label"], axis1=-2, axis2=-1), np.broadcast_to(phi, (50, 2, 3)))
    from unireflex_drake.dataset.loader import observation
    np.testing.assert_array_equal(observation(out), arrays["observation"])  # the policy's input, rebuilt
    bad = dict(arrays, observation=arrays["observation"][:, ::-1])
    with pytest.raises(ValueError, match="observation"):
        label_rollout(bad, {"left": (np.zeros(3), None), "right": (-4.0 * UP, None)}, phi, engaged)
    with pytest.raises(ValueError, match="force per arm"):
        label_rollout(arrays, {"left": np.zeros(3), "right": np.full(3, np.nan)}, phi, engaged)


def test_an_insertion_is_labelled_with_the_target_held_at_the_hand_along_the_push():
    """Plug's expert (TeleopScript.hold_axis_at_hand): Δx moves the chunk's target back to the
    hand along the push where it is deeper — 10 mm at the end — and not where it pulls back."""
    arrays = _rollout_arrays()
    out = label_rollout(arrays, {"left": (np.zeros(3), None), "right": (-4.0 * UP, -UP)},
                        np.full(3, 0.5), np.arange(50) >= 20)
    depth = np.linspace(-0.005, 0.01, 50)  # how far the target is into the surface
    np.testing.assert_allclose(out["delta_x"][:, 1], np.maximum(depth, 0)[:, None] * -UP, atol=1e-15)
    np.testing.assert_array_equal(out["delta_x"][:, 0], 0.0)
    held = out["x_master"][:, 1, :3] - out["delta_x"][:, 1]  # the expert's x_reflex
    np.testing.assert_allclose(held[depth > 0], out["x_slave"][depth > 0, 1, :3], atol=1e-15)


def test_dagger_windows_join_the_demonstrations_in_the_train_split():
    gate = ControllersConfig().gate
    demos = ReflexWindows.build(synthetic_stage2_episodes(), gate, seed=3, masses=NO_HELD_MASS)
    rollouts = ReflexWindows.build(synthetic_stage2_episodes(), gate, seed=3, masses=NO_HELD_MASS,
                                   val_fraction=0.0, test_fraction=0.0)
    joined = ReflexWindows.concatenate([demos, rollouts])
    assert len(joined) == len(demos) + len(rollouts)
    np.testing.assert_array_equal(joined.split[:len(demos)], demos.split)
    assert (joined.split[len(demos):] == TRAIN).all() and (demos.split != TRAIN).any()
    np.testing.assert_array_equal(joined.target[len(demos):], rollouts.target)
    assert joined.digest not in (demos.digest, rollouts.digest)
    other = ReflexWindows.build(synthetic_stage2_episodes(), gate, seed=3, masses=NO_HELD_MASS,
                                margin=0.5)
    with pytest.raises(ValueError, match="cannot join"):
        ReflexWindows.concatenate([demos, other])


def test_stage2_reads_a_dagger_store_beside_the_demonstrations(tmp_path):
    from unireflex_drake.dataset import EpisodeStore
    from unireflex_drake.training.stage2 import Stage2Config, windows_for

    episodes = synthetic_stage2_episodes(per_task=3)
    for name in ("demos", "dagger"):
        store = EpisodeStore(tmp_path / f"{name}.zarr", fields=STAGE2_STORE_FIELDS)
        for task, eps in episodes.items():
            for e in (eps if name == "demos" else eps[:1]):  # one rollout per task
                store.write_episode(task, e.id, e.arrays, attrs={"seed": e.seed, "scenario_yaml": ""})
    backbone = tiny_backbone("dp")
    config = Stage2Config(backbone="unused", out=str(tmp_path / "r.safetensors"),
                          data=str(tmp_path / "demos.zarr"))
    demos = windows_for(config, backbone)
    config.dagger, config.dagger_repeat = [str(tmp_path / "dagger.zarr")], 3
    joined = windows_for(config, backbone)
    per_rollout = len(demos) // 6  # every synthetic episode has as many windows
    assert len(joined) == len(demos) + 3 * 2 * per_rollout
    assert (joined.split[len(demos):] == TRAIN).all()
    config.dagger_repeat = 0
    with pytest.raises(ValueError, match="dagger_repeat"):
        config.validate()


def test_collect_dagger_stores_labelled_rollouts_and_refuses_another_learner(tmp_path):
    """One short real rollout of UniReflex + the shipped DP on Flip's training seed 0: stored
    as a whole Stage II episode with its learner's digests; a rerun keeps it; the same store
    asked for another reflex's states is refused, naming the digest."""
    import shutil

    from unireflex_drake.checkpoints import checkpoint_path, reflex_checkpoint_path
    from unireflex_drake.dataset import load
    from unireflex_drake.training.dagger import collect_dagger

    out = tmp_path / "dagger.zarr"
    args = (str(checkpoint_path("dp")), str(reflex_checkpoint_path("dp")))
    written = collect_dagger(out, *args, tasks=("flip_chip_box",), episodes=1, duration=2.0,
                             workers=1, progress=False)
    assert written == {"flip_chip_box": ["000000"]}
    (episode,) = load(out, "flip_chip_box").episodes
    a = episode.arrays
    assert episode.seed == 0 and episode.n == len(a["time"]) == 201  # 2 s every 10 ms
    assert np.isfinite(a["F_intent"]).all() and np.abs(a["F_intent"][:, 0]).max() == 0.0  # left arm
    np.testing.assert_allclose(np.linalg.norm(a["F_intent"][:, 1], axis=1), 7.2)  # Flip's target force
    assert collect_dagger(out, *args, tasks=("flip_chip_box",), episodes=1, workers=1,
                          progress=False) == {"flip_chip_box": []}
    other = tmp_path / "other_reflex.safetensors"
    shutil.copy(args[1], other)
    with open(other, "ab") as f:
        f.write(b" ")  # another file: another learner
    with pytest.raises(ValueError, match="reflex_sha256"):
        collect_dagger(out, args[0], str(other), tasks=("flip_chip_box",), episodes=1, workers=1,
                       progress=False)
