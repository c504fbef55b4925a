"""Stage II: the reflex windows' layout and split, the frozen backbone stays bit-identical with no
gradient, teacher forcing equals GruReflex stepping in a Drake diagram, the latent cache, the reflex
checkpoint (round trip; another backbone or rate refused, named), and the CLI."""

import hashlib
from pathlib import Path

import numpy as np
import pytest
import safetensors.torch
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from backbone_fixtures import (  # noqa: F401
    NO_HELD_MASS, STAGE2_STORE_FIELDS, one_torch_thread, synthetic_stage2_episodes, tiny_backbone)
from unireflex_drake.controllers_config import ControllersConfig
from unireflex_drake.cli import main
from unireflex_drake.dataset import EpisodeStore
from unireflex_drake.networks import CheckpointError, save_checkpoint
from unireflex_drake.networks.reflex_checkpoint import backbone_digest, load_reflex, read_reflex, save_reflex
from unireflex_drake.networks.reflex_gru import REFLEX_SLICES
from unireflex_drake.systems.gru_reflex import GruReflex
from unireflex_drake.training import latent_cache
from unireflex_drake.training.latent_cache import cached_latents
from unireflex_drake.training.stage2 import (
    Stage2Config, batch_tensors, teacher_forced, train_stage2)
from unireflex_drake.networks.reflex_feedback import FEEDBACK, feedback_slices
from unireflex_drake.systems.contact_gate import gate_trajectory
from unireflex_drake.training.stage2_data import TEST, TRAIN, VAL, ReflexWindows, phi_label
from unireflex_drake.training import reflex_eval
from unireflex_drake.training.reflex_eval import episode_as_deployed, plot_reflex_predictions, reflex_metrics

TINY_REFLEX = "{controllers: {reflex: {hidden_dim: 16}}}"  # the GRU's width in these tests
GATE = ControllersConfig().gate  # the diagram's


@pytest.fixture(scope="module")
def episodes():
    return synthetic_stage2_episodes()


@pytest.fixture(scope="module")
def windows(episodes):
    return ReflexWindows.build(episodes, GATE, latency=0.1, seed=3, masses=NO_HELD_MASS)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stage2")
    paths = {}
    for kind in ("dp", "flow"):
        paths[kind] = save_checkpoint(tiny_backbone(kind), folder / f"{kind}.safetensors")
    return paths


@pytest.fixture(scope="module")
def trained(checkpoints, windows, tmp_path_factory):
    """(config, result, the backbone object trained on, its state before) of 3 epochs on dp."""
    from unireflex_drake.networks import load_checkpoint

    out = tmp_path_factory.mktemp("reflex") / "reflex.safetensors"
    config = Stage2Config(backbone=str(checkpoints["dp"]), out=str(out), epochs=3, batch_size=8,
                          override=TINY_REFLEX, lr=3e-3)
    backbone = load_checkpoint(checkpoints["dp"])
    before = {k: v.clone() for k, v in backbone.state_dict().items()}
    result = train_stage2(config, windows=windows, progress=False, backbone=backbone)
    return config, result, backbone, before


def test_windows_layout_split_and_length(episodes, windows):
    # Feedback columns follow networks.reflex_feedback.FEEDBACK: both TCP poses, both gates.
    columns = feedback_slices()
    assert [name for name, _ in FEEDBACK] == ["left.tcp_pose", "right.tcp_pose", "left.gate",
                                              "right.gate"] and windows.feedback.shape[-1] == 20
    w = 5
    e = episodes[str(windows.episode[w]).split("/")[0]][int(str(windows.episode[w]).split("/")[1])]
    s, n = int(windows.start[w]), windows.steps
    assert n == 80 + 20  # C = 8 actions · 10 samples, + 0.2 s margin
    a = e.arrays
    assert np.allclose(windows.feedback[w, :, columns["right.tcp_pose"]], a["x_slave"][s:s + n, 1])
    # the gate feedback is the diagram's gate, run at the log period over the logged wrench
    import dataclasses
    g = gate_trajectory(dataclasses.replace(GATE, period=0.01), a["wrench"][:, 1], a["gripper"][:, 1])
    assert np.allclose(windows.feedback[w, :, columns["right.gate"]][:, 0], g[s:s + n])
    assert 0 < windows.gate[..., 1].mean() < 1  # contact comes and goes in these episodes
    right = REFLEX_SLICES["right"]
    assert np.allclose(windows.target[w, :, right["delta_x"]], g[s:s + n, None] * a["delta_x"][s:s + n, 1])
    assert np.allclose(windows.target[w, :, right["F_ref"]], g[s:s + n, None] * a["F_intent"][s:s + n, 1])
    assert np.allclose(windows.target[w, :, right["Phi_K"]], phi_label(a["K_label"][s:s + n, 1]))
    assert np.allclose(windows.pose0[w], a["x_slave"][s].ravel())
    # The observation is the one 0.1 s (the latency) before the chunk start, padded.
    assert np.allclose(windows.obs[w, -20:-2], np.concatenate(a["x_slave"][max(s - 10, 0)]))
    assert np.array_equal(windows.obs[w, -2:], a["gripper"][max(s - 10, 0)])  # grasp status
    # Whole episodes per split, every split used per task.
    by_episode = {}
    for name, split in zip(windows.episode, windows.split):
        by_episode.setdefault(str(name), set()).add(int(split))
    assert all(len(v) == 1 for v in by_episode.values())
    for task in episodes:
        splits = {v.pop() for k, v in by_episode.items() if k.startswith(task)}
        assert splits == {TRAIN, VAL, TEST}
    assert phi_label(np.diag([0.2, 1.3, -0.1])[None]).tolist() == [[0.2, 1.0, 0.0]]


def test_pose_normaliser_floors_follow_the_config(windows, checkpoints):
    """min_pose_std floors every pose entry of the feedback and of the chunk-start pose, and
    nothing else: a wider floor is max(std, floor) of the default's, same means and outputs."""
    from unireflex_drake.networks import load_checkpoint
    from unireflex_drake.training.stage2 import make_reflex
    from unireflex_drake.training.stage2_data import MIN_POSE_STD_ONE_TASK

    narrow, wide = windows.normalizer_stats(), windows.normalizer_stats(*MIN_POSE_STD_ONE_TASK)
    position, rotation = MIN_POSE_STD_ONE_TASK
    cols = feedback_slices()
    for key, poses in (("feedback_std", [cols["left.tcp_pose"], cols["right.tcp_pose"]]),
                       ("pose_std", [slice(0, 9), slice(9, 18)])):
        for sl in poses:
            got, base = wide[key][sl], narrow[key][sl]
            assert np.allclose(got[:3], np.maximum(base[:3], position))
            assert np.allclose(got[3:], np.maximum(base[3:], rotation))
            assert (got[3:] >= rotation).all() and (base[3:] < rotation).any()  # the floor acts
    gates = [cols["left.gate"], cols["right.gate"]]
    assert all(np.array_equal(wide["feedback_std"][sl], narrow["feedback_std"][sl]) for sl in gates)
    for key in ("feedback_mean", "pose_mean", "out_mean", "out_std"):
        assert np.array_equal(wide[key], narrow[key])
    config = Stage2Config(backbone=str(checkpoints["dp"]), out="unused.safetensors",
                          override=TINY_REFLEX, min_pose_std=MIN_POSE_STD_ONE_TASK)
    reflex = make_reflex(load_checkpoint(checkpoints["dp"]), windows, config)
    assert np.allclose(reflex.feedback_std.numpy(), wide["feedback_std"])
    assert np.allclose(reflex.pose_std.numpy(), wide["pose_std"])
    for bad in ((0.0, 0.4), (0.05,), (0.05, float("nan"))):
        with pytest.raises(ValueError, match="min_pose_std"):
            Stage2Config(backbone="b", out="o", min_pose_std=bad).validate()


def test_stage2_trains_only_the_reflex(trained, checkpoints):
    config, result, backbone, before = trained
    # Every backbone parameter bit-identical, no gradient, not trainable.
    for name, value in backbone.state_dict().items():
        assert torch.equal(value, before[name]), name
    assert all(p.grad is None and not p.requires_grad for p in backbone.parameters())
    assert not backbone.training
    assert result.train_losses[-1] < result.train_losses[0]
    assert 0 <= result.best_epoch < 3 and result.val_losses[result.best_epoch] == min(result.val_losses)
    meta, _ = read_reflex(result.out)
    assert meta["backbone"]["digest"] == backbone_digest(backbone)
    assert meta["info"]["test_metrics"]["all"]["contact_arm_samples"] > 0
    # the training episodes' seeds, which an evaluation must not reuse (evaluate.heldout)
    from unireflex_drake.evaluate.heldout import checkpoint_seeds
    assert checkpoint_seeds(result.out) == meta["info"]["data"]["seeds"] and set(
        meta["info"]["data"]["seeds"]) == {"wipe_incline", "plug_charger"}
    assert result.num_parameters == meta["num_parameters"]
    # the deployment contract: the scenario's rates, latency, refresh, feedback and gate
    contract = meta["contract"]
    assert contract["reflex_period"] == 0.01 and contract["latency"] == 0.1
    assert contract["feedback"] == [list(f) for f in FEEDBACK]
    assert contract["gate"]["force_on"] == GATE.force_on and contract["execute_steps"] == 8


def test_teacher_forcing_equals_gru_reflex_in_a_diagram(trained, windows, checkpoints):
    """The sequence the loss sees is what GruReflex computes when stepped by Drake."""
    config, result, backbone, _ = trained
    reflex = load_reflex(result.out, backbone)
    z, _ = cached_latents(backbone, windows.obs, windows.task, config.cache_dir or result.out.parent,
                          config.seed, config.latent_batch_size, progress=False)
    w, period = 7, 0.01
    batch = batch_tensors(windows, z, np.array([w]))
    expected = teacher_forced(reflex, batch)[0].detach().numpy()  # (N, 18)
    n = windows.steps
    builder = DiagramBuilder()
    gru = builder.AddSystem(GruReflex(reflex, period))
    for port, value in (("z", z[w].reshape(-1)), ("chunk_count", [1.0]), ("pose", windows.pose0[w])):
        source = builder.AddSystem(ConstantVectorSource(np.asarray(value, dtype=float)))
        builder.Connect(source.get_output_port(), gru.GetInputPort(port))
    # feedback[k] held on [t_k − p/2, t_k + p/2): the update at t_k = k·p reads sample k.
    breaks = (np.arange(n + 1) - 0.5) * period
    values = np.vstack([windows.feedback[w], windows.feedback[w, -1:]]).T.astype(float)
    feedback = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(breaks, values)))
    builder.Connect(feedback.get_output_port(), gru.GetInputPort("feedback"))
    logs = {}
    for arm, fields in REFLEX_SLICES.items():
        for field in fields:
            log = builder.AddSystem(VectorLogSink(gru.GetOutputPort(f"{arm}.{field}").size(), period))
            builder.Connect(gru.GetOutputPort(f"{arm}.{field}"), log.get_input_port())
            logs[(arm, field)] = log
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(n * period + period / 4)
    for (arm, field), log in logs.items():
        record = log.FindLog(context)
        data = record.data().T  # (N + 1, d)
        assert np.allclose(record.sample_times(), np.arange(n + 1) * period)
        # A log at t_k reads the output before that tick's update (Drake's event order), so
        # row k + 1 holds update k; row 0 is the documented all-zero output before the first.
        assert not data[0].any()
        assert np.max(np.abs(data[1:] - expected[:, REFLEX_SLICES[arm][field]])) <= 1e-5, (arm, field)


def test_reflex_checkpoint_round_trip_and_refusals(trained, checkpoints, tmp_path):
    from unireflex_drake.networks import load_checkpoint

    config, result, backbone, _ = trained
    reflex = load_reflex(result.out, backbone, fast_steps_per_action=10)
    again = tmp_path / "again.safetensors"
    save_reflex(reflex, backbone, again)
    twice = load_reflex(again, backbone)
    for (k, a), (_, b) in zip(reflex.state_dict().items(), twice.state_dict().items()):
        assert torch.equal(a, b), k
    with pytest.raises(FileExistsError):
        save_reflex(reflex, backbone, again)
    flow = load_checkpoint(checkpoints["flow"])
    with pytest.raises(CheckpointError, match=r"kind: trained on 'dp', given 'flow'.*latent_dim: "
                                              r"trained on 16, given 32"):
        load_reflex(result.out, flow)
    longer = tiny_backbone("dp", horizon=8)
    with pytest.raises(CheckpointError, match="horizon: trained on 16, given 8"):
        load_reflex(result.out, longer)
    other = tiny_backbone("dp", seed=5)  # same kind and sizes, other weights: its z means something else
    with pytest.raises(CheckpointError, match="trained on another 'dp' backbone"):
        load_reflex(result.out, other)
    assert load_reflex(result.out, other, allow_other_weights=True) is not None
    with pytest.raises(CheckpointError, match="10 reflex steps per action; the scenario's rates give 20"):
        load_reflex(result.out, backbone, fast_steps_per_action=20)


def test_latents_are_cached_and_keyed(trained, windows, monkeypatch, tmp_path):
    config, result, backbone, _ = trained
    z, path = cached_latents(backbone, windows.obs, windows.task, result.out.parent, config.seed,
                             config.latent_batch_size, progress=False)
    assert path.is_file() and z.shape == (len(windows), 16, backbone.latent_dim)

    def no_backbone(*args, **kwargs):
        raise AssertionError("the backbone ran although its latents are cached")

    monkeypatch.setattr(latent_cache, "sample_latents", no_backbone)
    again, same = cached_latents(backbone, windows.obs, windows.task, result.out.parent, config.seed,
                                 config.latent_batch_size, progress=False)
    assert same == path and np.array_equal(again, z)
    with pytest.raises(AssertionError, match="backbone ran"):  # another seed: another key
        cached_latents(backbone, windows.obs, windows.task, result.out.parent, config.seed + 1,
                       config.latent_batch_size, progress=False)
    original, clean = path.read_bytes(), np.array(z)
    damaged = bytearray(original)
    damaged[len(damaged) // 2] ^= 4  # one bit of one latent
    path.write_bytes(bytes(damaged))
    with pytest.raises(ValueError, match=r"is damaged: the sha256 of its latents is [0-9a-f]{64}, the "
                                         r"digest it was written with is [0-9a-f]{64}"):
        cached_latents(backbone, windows.obs, windows.task, result.out.parent, config.seed,
                       config.latent_batch_size, progress=False)
    safetensors.torch.save_file({"z": torch.from_numpy(clean)}, str(path),
                                metadata={latent_cache.CACHE_KEY: latent_cache.cache_key(
                                    backbone, windows.obs, windows.task, config.seed,
                                    config.latent_batch_size)})
    with pytest.raises(AssertionError, match="backbone ran"):  # no digest (an older cache): a miss
        cached_latents(backbone, windows.obs, windows.task, result.out.parent, config.seed,
                       config.latent_batch_size, progress=False)
    path.write_bytes(original)


def test_metrics_and_plot(trained, windows, tmp_path):
    config, result, backbone, _ = trained
    reflex = load_reflex(result.out, backbone)
    z, _ = cached_latents(backbone, windows.obs, windows.task, result.out.parent, config.seed,
                          config.latent_batch_size, progress=False)
    ids = windows.indices(TEST)
    m = reflex_metrics(reflex, windows, z, ids)
    assert set(m["per_task"]) == {"wipe_incline", "plug_charger"} and m["episodes"] == 2
    assert np.isfinite(m["all"]["F_rel_L1"]) and -1 <= m["all"]["phi_cos"] <= 1
    # Outputs equal to the labels score 0 and 1.
    exact = reflex_eval._scores(windows.target[ids], windows.target[ids], windows.gate[ids],
                                windows.mask[ids], 1.0)
    assert exact["F_rel_L1"] == 0 and exact["phi_cos"] == pytest.approx(1.0)
    assert exact["delta_mm"] == 0 and exact["free_F_ref_N"] == 0
    episode = str(windows.episode[ids[0]])
    d = episode_as_deployed(reflex, windows, z, episode)
    assert np.all(np.diff(d["time"]) > 0)  # chunks stitched in order, each its first C steps
    fig = plot_reflex_predictions(reflex, windows, z, episode, tmp_path / "reflex.png")
    assert (tmp_path / "reflex.png").stat().st_size > 10_000 and len(fig.axes) == 8
    with pytest.raises(KeyError, match="no windows of episode"):
        episode_as_deployed(reflex, windows, z, "wipe_incline/999999")


def test_cli_train_reflex(episodes, checkpoints, tmp_path, capsys):
    store = tmp_path / "demos.zarr"
    s = EpisodeStore(store, fields=STAGE2_STORE_FIELDS)
    for task, eps in episodes.items():
        for e in eps:
            s.write_episode(task, e.id, e.arrays, attrs={"seed": e.seed, "scenario_yaml": ""})
    out = tmp_path / "reflex.safetensors"
    argv = ["train-reflex", "--backbone", str(checkpoints["flow"]), "--data", str(store), "--out", str(out),
            "--epochs", "1", "--batch-size", "16", "--half", "--quiet"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "held-out test metrics" in printed and "F_rel_L1" in printed
    meta, tensors = read_reflex(out)
    assert meta["parameter_dtype"] == "float16" and meta["backbone"]["kind"] == "flow"
    assert main(argv) == 2 and "exists" in capsys.readouterr().err  # never overwritten unasked
    # The checkpoint alone rebuilds its held-out evaluation (recorded config, cached latents).
    run = reflex_eval.held_out(out)
    assert len(run.episodes()) == 2 and run.windows.task_names == run.backbone.task_names
    assert run.metrics()["all"]["contact_arm_samples"] > 0
    assert len(run.plot().axes) == 8
    wide = tmp_path / "wide.safetensors"  # --min-pose-std reaches the checkpoint's normaliser
    assert main(argv[:6] + [str(wide)] + argv[7:] + ["--min-pose-std", "0.05", "0.4"]) == 0
    capsys.readouterr()
    std, narrow = (t["feedback_std"].float().numpy() for t in (read_reflex(wide)[1], tensors))
    assert (std[:3] >= 0.05 - 1e-4).all() and (std[3:9] >= 0.4 - 1e-3).all()  # fp16 storage
    assert (narrow[3:9] < 0.39).any()  # the default floor left some below
    assert main(["train-reflex", "--backbone", str(tmp_path / "none.safetensors"), "--data", str(store),
                 "--out", str(tmp_path / "x.safetensors"), "--quiet"]) == 2


def test_stage2_continues_a_reflex_checkpoint_with_its_normaliser(trained, windows, tmp_path):
    """A DAgger round (``Stage2Config.init``): the learner's weights move on, its normaliser and
    contract stay; a reflex trained for another gate is refused, naming the contract."""
    import dataclasses

    config, result, backbone, _ = trained
    more = dataclasses.replace(config, init=str(result.out), out=str(tmp_path / "round2.safetensors"),
                               epochs=1, lr=1e-3)
    train_stage2(more, windows=windows, progress=False, backbone=backbone)
    (meta0, before), (meta1, after) = read_reflex(result.out), read_reflex(more.out)
    for name in ("feedback_mean", "feedback_std", "out_mean", "out_std"):
        torch.testing.assert_close(after[name], before[name])
    assert any(not torch.equal(after[k], before[k]) for k in before if "weight" in k)
    assert meta1["contract"] == meta0["contract"]
    # the learner is named by content: regenerate_reflex replaces the file it continued
    assert meta1["info"]["init_sha256"] == hashlib.sha256(Path(result.out).read_bytes()).hexdigest()
    assert meta0["info"]["init_sha256"] == ""
    other_gate = dataclasses.replace(more, override="{controllers: {reflex: {hidden_dim: 16}, "
                                                    "gate: {force_on: 4.0}}}")
    with pytest.raises(ValueError, match="contract"):
        train_stage2(other_gate, windows=windows, progress=False, backbone=backbone, overwrite=True)
