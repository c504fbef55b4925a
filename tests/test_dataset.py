"""The demonstration store and loader: a round trip through a killed and resumed collection is
bit for bit; partial, truncated, incomplete and corrupted episodes are found; nothing is
overwritten unless asked; the label equations hold on stored data; window index semantics."""

import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml

from unireflex_drake.collect import collect
from unireflex_drake.dataset import (
    ARMS, CorruptEpisodeError, DatasetError, DatasetWarning, Episode, EpisodeExistsError,
    EpisodeStore, SchemaMismatchError, Stage1Windows, Stage2Windows, action, load, observation,
    scan)
from unireflex_drake.scenario import load_scenario
from unireflex_drake.station.bimanual_station import ARMS as STATION_ARMS
from unireflex_drake.station.bimanual_station import MakeBimanualStation
from unireflex_drake.teleop import run_demonstration
from unireflex_drake.teleop.demonstration import EPISODE_FIELDS

TASK = "wipe_incline"
OVERRIDE = "{teleop: {passes: 1}}"  # one wiping pass: ~7 s simulated, ~3 s wall
SEEDS = (0, 1, 2)


def _bits(value: np.ndarray) -> tuple:
    value = np.asarray(value)
    return value.dtype.str, value.shape, np.ascontiguousarray(value).tobytes()


def _reference_demos() -> dict:
    """run_demonstration of the job's seeds, in this process (seed → arrays)."""
    return {seed: run_demonstration(load_scenario(
        "wipe_incline_demo", override=f"{{seed: {seed}, teleop: {{passes: 1}}}}"),
        progress=False).arrays for seed in SEEDS}


def _write_partial(store: EpisodeStore, eid: str) -> None:
    """What a writer killed mid-episode leaves: the group and some arrays, no complete flag."""
    group = store.root.require_group(TASK).require_group("episodes").create_group(
        eid, attributes={"seed": 99})
    group.create_array("time", shape=(10,), dtype="float64")[...] = np.arange(10.0)


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """(store path, reference arrays) of a 3-episode job: `unireflex collect` on one worker is
    killed (SIGKILL, with its worker) after its first episode, the first missing episode is left
    as an interrupted write leaves it, and the same job is resumed on 2 workers. The reference
    demonstrations run here meanwhile, on the other core, while a watcher thread kills the run
    as soon as its first episode is complete (however loaded the machine is)."""
    path = tmp_path_factory.mktemp("dataset") / "demos.zarr"
    command = [sys.executable, "-m", "unireflex_drake.cli", "collect", "--task", TASK,
               "--episodes", str(len(SEEDS)), "--workers", "1", "--out", str(path),
               "--override", OVERRIDE, "--quiet"]
    log = path.with_suffix(".log")
    with open(log, "wb") as stderr:
        process = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL,
                                   stderr=stderr)
    def kill_after_first_episode():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and process.poll() is None:
            try:
                if EpisodeStore(path, mode="r").is_complete(TASK, "000000"):
                    break
            except (FileNotFoundError, DatasetError):  # not created yet
                pass
            time.sleep(0.02)
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)  # the collect run and its worker, mid-job

    watcher = threading.Thread(target=kill_after_first_episode, daemon=True)
    watcher.start()
    try:
        reference = _reference_demos()
        watcher.join(timeout=150)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)  # the collect run and its worker, mid-job
        process.wait()
    store = EpisodeStore(path, fields=EPISODE_FIELDS)
    ids = [f"{i:06d}" for i in range(len(SEEDS))]
    complete = [eid for eid in ids if store.is_complete(TASK, eid)]
    assert "000000" in complete, log.read_text()[-2000:]
    assert ids[-1] not in complete, "the run was not interrupted mid-way"
    interrupted = next(eid for eid in ids if eid not in complete)
    if interrupted not in store.episode_ids(TASK):
        _write_partial(store, interrupted)
    assert scan(path, TASK)[interrupted].startswith("partial")
    with pytest.warns(DatasetWarning, match=f"{interrupted}: partial"):
        assert load(path, TASK).ids == complete

    report = collect(TASK, path, episodes=len(SEEDS), workers=2, override=OVERRIDE, progress=False)
    assert report.skipped == complete and report.written == [e for e in ids if e not in complete]
    assert interrupted in report.replaced_partial
    again = collect(TASK, path, episodes=len(SEEDS), workers=2, override=OVERRIDE, progress=False)
    assert again.written == [] and again.skipped == ids  # never duplicates
    return path, reference


@pytest.fixture(scope="module")
def store_path(job):
    return job[0]


@pytest.fixture(scope="module")
def reference(job):
    return job[1]


@pytest.fixture
def store_copy(store_path, tmp_path):
    copy = tmp_path / "copy.zarr"
    shutil.copytree(store_path, copy)
    return copy


def test_round_trip_after_interrupt_is_bit_for_bit(store_path, reference):
    data = load(store_path, TASK, strict=True)
    assert data.ids == ["000000", "000001", "000002"] and data.problems == {}
    for episode, seed in zip(data.episodes, SEEDS):
        assert episode.seed == seed
        assert yaml.safe_load(episode.scenario_yaml)["seed"] == seed
        assert set(episode.arrays) == set(EPISODE_FIELDS)
        for name, value in reference[seed].items():
            assert _bits(episode.arrays[name]) == _bits(value), f"episode {episode.id} {name}"
        assert episode.n == len(reference[seed]["time"])
        assert set(episode.attrs["versions"]) >= {"unireflex_drake", "drake", "torch"}
        assert episode.attrs["complete"] is True
        assert (episode.segment() != None).all()  # noqa: E711 (object array)
    # Windows cut from the stored arrays are the reference arrays at the documented indices.
    windows = Stage1Windows(data.episodes, n_obs=2, horizon=16, action_period=0.1)
    P = 10  # 0.1 s actions at the 0.01 s log period
    ref = reference[SEEDS[1]]
    k = [i for i, (e, t) in enumerate(windows.index) if e == 1 and t == 37][0]
    item = windows[k]
    assert np.array_equal(item["obs"], observation(ref)[[37 - P, 37]])
    assert np.array_equal(item["action"], action(ref)[37 + P * np.arange(16)])
    assert item["action_mask"].all()
    stage2 = Stage2Windows(data.episodes, horizon=16, action_period=0.1, execute_steps=8)
    starts = stage2.index[stage2.index[:, 0] == 1, 1]
    assert list(starts) == list(range(0, len(ref["time"]), 80))
    item = stage2[int(np.flatnonzero(stage2.index[:, 0] == 1)[2])]
    window = slice(160, 320)
    assert np.array_equal(item["x_slave"], ref["x_slave"][window])
    assert np.array_equal(item["obs"], observation(ref)[[160]])
    assert np.array_equal(item["F_intent"], ref["F_intent"][window])
    assert np.array_equal(item["delta_x"], ref["delta_x"][window])
    assert np.array_equal(item["K_label"], ref["K_label"][window])
    assert np.array_equal(item["gripper"], ref["gripper"][window])
    assert np.array_equal(item["pose0"], ref["x_slave"][160].ravel())
    assert item["mask"].all()
    # The observation is the station's `observation` port layout (what ChunkPolicy reads).
    station = MakeBimanualStation(load_scenario("wipe_incline_demo", override=OVERRIDE))
    assert observation(ref).shape[1] == station.observation_size


def test_label_equations_hold_on_stored_data(store_path):
    for episode in load(store_path, TASK, strict=True).episodes:
        a = episode.arrays
        teleop = yaml.safe_load(episode.scenario_yaml)["teleop"]
        eps = teleop["label_epsilon"]
        assert np.array_equal(a["delta_x"], a["x_master"][..., :3] - a["x_slave"][..., :3])
        F = np.einsum("naij,naj->nai", a["K_virtual"], a["delta_x"])
        np.testing.assert_allclose(a["F_intent"], F, rtol=1e-12, atol=1e-12)
        diag = np.diagonal(a["K_label"], axis1=-2, axis2=-1)  # (N, 2, 3)
        assert (diag >= eps - 1e-15).all()
        norm = np.linalg.norm(a["delta_x"], axis=-1)
        assert (norm > 0).mean() > 0.9
        np.testing.assert_allclose(np.linalg.norm(a["n"], axis=-1)[norm > 0], 1.0, atol=1e-12)
        assert (a["n"][norm == 0] == 0).all()
        if teleop["label_mode"] == "diagonal":
            np.testing.assert_allclose(diag, np.abs(a["n"]) + eps, atol=1e-15)
        assert np.isfinite(a["K_virtual"]).all() and (np.linalg.eigvalsh(a["K_virtual"]) > 0).all()


def _episode(store_path, eid="000001"):
    return EpisodeStore(store_path).episode_group(TASK, eid)


def test_truncated_episode_is_detected(store_copy):
    group = _episode(store_copy)
    n = group.attrs["N"]
    group["wrench"].resize((n - 7, 2, 6))
    assert scan(store_copy, TASK) == {
        "000000": None, "000002": None,
        "000001": f"field 'wrench' has {n - 7} samples, the episode has N = {n} (truncated)"}
    with pytest.warns(DatasetWarning, match=r"000001: field 'wrench' has \d+ samples"):
        data = load(store_copy, TASK)
    assert data.ids == ["000000", "000002"] and list(data.problems) == ["000001"]
    with pytest.raises(CorruptEpisodeError, match="000001.*truncated"):
        load(store_copy, TASK, strict=True)


def test_missing_field_and_missing_flag_are_reported(store_copy):
    del _episode(store_copy, "000000")["keypoints"]
    group = _episode(store_copy, "000002")
    group.update_attributes({"complete": False})
    problems = scan(store_copy, TASK)
    assert problems["000000"] == "missing field(s) ['keypoints']"
    assert problems["000002"].startswith("partial: no 'complete' flag")
    assert problems["000001"] is None


def test_corrupted_and_non_finite_values_are_reported(store_copy):
    group = _episode(store_copy, "000000")
    x = group["x_slave"][...]
    x[5, 1, 2] = np.nextafter(x[5, 1, 2], np.inf)  # one bit of one float
    group["x_slave"][...] = x
    assert scan(store_copy, TASK)["000000"] == "field 'x_slave' does not match its stored digest (corrupted)"
    # A chunk file that disappears reads as the fill value NaN.
    for chunk in (store_copy / TASK / "episodes" / "000002" / "F_intent" / "c").rglob("*"):
        if chunk.is_file():
            chunk.unlink()
            break
    reason = scan(store_copy, TASK)["000002"]
    assert reason.startswith("field 'F_intent'"), reason


def test_complete_episode_is_never_overwritten_unless_asked(store_copy, reference):
    store = EpisodeStore(store_copy, fields=EPISODE_FIELDS)
    other = reference[SEEDS[2]]
    with pytest.raises(EpisodeExistsError, match="episode 000000 .* already exists and is complete"):
        store.write_episode(TASK, "000000", other, {"seed": 2})
    assert _bits(load(store_copy, TASK).episodes[0].arrays["x_master"]) == \
        _bits(reference[SEEDS[0]]["x_master"])
    store.write_episode(TASK, "000000", other, {"seed": 2, "scenario_yaml": "seed: 2\n"},
                        overwrite=True)
    assert _bits(load(store_copy, TASK).episodes[0].arrays["x_master"]) == _bits(other["x_master"])
    # Appending a new episode touches no other episode's files.
    before = {p: p.stat().st_mtime_ns for p in (store_copy / TASK / "episodes" / "000001").rglob("*")}
    store.write_episode(TASK, "000003", other, {"seed": 2, "scenario_yaml": "seed: 2\n"})
    after = {p: p.stat().st_mtime_ns for p in (store_copy / TASK / "episodes" / "000001").rglob("*")}
    assert before == after


def test_store_with_other_schema_is_refused(store_copy):
    fields = dict(EPISODE_FIELDS, wrench=(2, 3))
    with pytest.raises(SchemaMismatchError, match=r"wrench: \[2, 6\] vs \[2, 3\]"):
        EpisodeStore(store_copy, fields=fields)
    with pytest.raises(SchemaMismatchError, match="joint_torque: absent vs"):
        EpisodeStore(store_copy, fields=dict(EPISODE_FIELDS, joint_torque=(2, 7)))
    root = EpisodeStore(store_copy).root
    meta = dict(root.attrs["unireflex_dataset"], schema_version=0)
    root.update_attributes({"unireflex_dataset": meta})
    with pytest.raises(SchemaMismatchError, match="schema version 0"):
        load(store_copy, TASK)


# Fast checks on synthetic data (no simulation).

def _synthetic(n: int, kp: int = 2) -> dict:
    rng = np.random.default_rng(n)
    shapes = {name: (3 * kp,) if shape is None else shape for name, shape in EPISODE_FIELDS.items()}
    arrays = {name: rng.normal(size=(n, *shape)) for name, shape in shapes.items()}
    arrays["time"] = 0.01 * np.arange(n)
    arrays["phase"] = np.ones(n, dtype=np.int64)
    return arrays


def test_writer_rejects_malformed_episodes(tmp_path):
    store = EpisodeStore(tmp_path / "s.zarr", fields=EPISODE_FIELDS)
    good = _synthetic(30)
    for broken, match in [
        ({k: v for k, v in good.items() if k != "n"}, r"missing \['n'\]"),
        (dict(good, wrench=good["wrench"][:29]), "share one length"),
        (dict(good, state=good["state"][:, :, :7]), r"'state' has per-sample shape \[2, 7\]"),
        (dict(good, F_intent=np.where(np.arange(30)[:, None, None] == 3, np.inf, good["F_intent"])),
         "'F_intent' has 6 non-finite"),
    ]:
        with pytest.raises(DatasetError, match=match):
            store.write_episode(TASK, "000000", broken, {"seed": 0, "scenario_yaml": ""})
    assert store.episode_ids(TASK) == []
    with pytest.raises(DatasetError, match="creating the store .* needs the field list"):
        EpisodeStore(tmp_path / "new.zarr")
    with pytest.raises(FileNotFoundError):
        load(tmp_path / "absent.zarr", TASK)


def test_window_padding_and_masks():
    n = 25
    episode = Episode(TASK, "000000", _synthetic(n), {"N": n, "seed": 0})
    w = Stage1Windows([episode], n_obs=3, horizon=4, action_period=0.05, stride=1)  # P = 5
    assert len(w) == n
    obs, act = observation(episode.arrays), action(episode.arrays)
    assert obs.shape == (n, 3 * 2 + 18 + 2) and act.shape == (n, 20)  # + both grasp statuses
    np.testing.assert_array_equal(obs[:, -2:], episode.arrays["gripper"])
    item = w[7]
    assert np.array_equal(item["obs"], obs[[0, 2, 7]])  # 7−10 < 0 repeats the first sample
    assert np.array_equal(item["action"], act[[7, 12, 17, 22]]) and item["action_mask"].all()
    item = w[18]
    assert np.array_equal(item["action"], act[[18, 23, 24, 24]])
    assert item["action_mask"].tolist() == [True, True, False, False]
    assert np.array_equal(act[:, 9], episode.arrays["gripper"][:, 0])
    assert np.array_equal(act[:, 10:19], episode.arrays["x_master"][:, 1])
    s2 = Stage2Windows([episode], horizon=4, action_period=0.05, execute_steps=2)  # C = 10, L = 20
    assert s2.index[:, 1].tolist() == [0, 10, 20]
    item = s2[1]
    assert item["mask"].tolist() == [True] * 15 + [False] * 5
    assert np.array_equal(item["F_intent"], episode.arrays["F_intent"][np.minimum(np.arange(10, 30), n - 1)])
    assert s2.stack()["x_slave"].shape == (3, 20, 2, 9)
    s2 = Stage2Windows([episode], horizon=4, action_period=0.05, execute_steps=2,
                       latency=0.03)  # D = 3
    assert np.array_equal(s2[1]["obs"], obs[[7]]) and np.array_equal(s2[0]["obs"], obs[[0]])
    with pytest.raises(ValueError, match="latency"):
        Stage2Windows([episode], latency=-0.01)
    with pytest.raises(ValueError, match="not a whole number"):
        Stage1Windows([episode], action_period=0.013)
    assert ARMS == STATION_ARMS
