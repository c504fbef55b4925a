"""Hostile demonstration stores: arrays of the wrong dtype or trailing shape, NaN where the
digest was recomputed to match, a sample count that would allocate terabytes, an array whose
zarr.json names an unknown data type or a pickle codec. Each is refused when loaded — the
episode and field named, with what was found and what was expected — by ``scan``, by ``load``
(a DatasetWarning, the episode skipped) and by ``load(strict=True)`` (a CorruptEpisodeError, a
DatasetError); the writer refuses wrong dtypes too. Synthetic episodes: no simulation."""

import json
import pickle
import warnings

import numpy as np
import pytest

from unireflex_drake.dataset import (
    CorruptEpisodeError, DatasetError, DatasetWarning, EpisodeStore, array_digest, load, scan)
from unireflex_drake.dataset.store import MAX_SAMPLES
from unireflex_drake.teleop.demonstration import EPISODE_FIELDS

TASK = "wipe_incline"
N = 40


def _arrays(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    arrays = {name: rng.normal(size=(N, *((6,) if shape is None else shape)))
              for name, shape in EPISODE_FIELDS.items()}
    arrays["time"] = 0.01 * np.arange(N)
    arrays["phase"] = np.ones(N, dtype=np.int64)
    return arrays


@pytest.fixture
def store(tmp_path):
    """A store of two whole episodes, 000000 and 000001."""
    path = tmp_path / "demos.zarr"
    s = EpisodeStore(path, fields=EPISODE_FIELDS)
    for i in range(2):
        s.write_episode(TASK, f"{i:06d}", _arrays(i), {"seed": i, "scenario_yaml": ""})
    return path


def _replace(path, name, value, redigest=True, dtype=None, eid="000001"):
    """Rewrite one field of episode `eid` as `value` (of `dtype`, default value's); with
    `redigest` its stored digest too (a consistent, hostile writer)."""
    group = EpisodeStore(path).episode_group(TASK, eid)
    del group[name]
    group.create_array(name, shape=value.shape, dtype=dtype or value.dtype)[...] = value
    if redigest:
        group.update_attributes({"digests": {**group.attrs["digests"], name: array_digest(value)}})


def _refused(path, reason):
    """`reason` for 000001 from scan, load (warned, skipped) and load(strict=True)."""
    assert scan(path, TASK) == {"000000": None, "000001": reason}
    with pytest.warns(DatasetWarning) as caught:
        data = load(path, TASK)
    assert data.ids == ["000000"] and data.problems == {"000001": reason}
    assert f"000001: {reason}" in str(caught[0].message)
    with pytest.raises(CorruptEpisodeError) as error:
        load(path, TASK, strict=True)
    assert isinstance(error.value, DatasetError)
    assert f"{path} [{TASK}]" in str(error.value) and f"000001: {reason}" in str(error.value)


@pytest.mark.parametrize("name, value, reason", [
    ("wrench", np.ones((N, 2, 6), dtype=np.int8), "field 'wrench' has dtype int8, expected float64"),
    ("x_slave", np.ones((N, 2, 9), dtype=np.float32), "field 'x_slave' has dtype float32, expected float64"),
    ("phase", np.ones(N, dtype=bool), "field 'phase' has dtype bool, expected int64 or float64"),
    ("wrench", np.zeros((N, 2, 5)), "field 'wrench' has per-sample shape [2, 5], expected [2, 6]"),
    ("keypoints", np.zeros((N, 3, 2)),
     "field 'keypoints' has per-sample shape [3, 2], expected [W] (one axis of any width W <= 10000)"),
    ("time", np.zeros(N + 1), f"field 'time' has {N + 1} samples, the episode has N = {N} (truncated)"),
])
def test_wrong_dtype_or_shape_is_refused_naming_episode_field_found_and_expected(store, name, value, reason):
    _replace(store, name, value)
    _refused(store, reason)


def test_strings_where_floats_are_expected_are_refused(store):
    _replace(store, "time", np.array([f"{i}" for i in range(N)]), redigest=False, dtype=str)
    _refused(store, "field 'time' has dtype StringDType(), expected float64")


def test_nan_with_a_matching_digest_is_refused(store):
    value = _arrays(1)["F_intent"]
    value[3, 1, 2] = np.nan
    _replace(store, "F_intent", value)
    _refused(store, "field 'F_intent' has 1 non-finite values")


def test_sample_counts_are_checked_before_anything_is_read(store):
    group = EpisodeStore(store).episode_group(TASK, "000001")
    group.update_attributes({"N": 10**12})
    _refused(store, f"metadata N = {10**12} is not a sample count in [0, {MAX_SAMPLES}]")
    group.update_attributes({"N": "forty"})
    _refused(store, f"metadata N = 'forty' is not a sample count in [0, {MAX_SAMPLES}]")
    group.update_attributes({"N": N, "digests": ["not", "a", "mapping"]})
    _refused(store, "metadata 'digests' is a list, expected a mapping")


def test_an_unknown_data_type_or_a_pickle_codec_is_refused_and_never_unpickled(store, tmp_path):
    marker = tmp_path / "unpickled"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    field = store / TASK / "episodes" / "000001" / "wrench"
    meta = json.loads((field / "zarr.json").read_text())
    (field / "zarr.json").write_text(json.dumps({**meta, "data_type": "object"}))
    reason = scan(store, TASK)["000001"]
    assert reason.startswith("field 'wrench' cannot be opened: ValueError: No Zarr data type")
    (field / "zarr.json").write_text(json.dumps(
        {**meta, "codecs": [{"name": "numcodecs.pickle", "configuration": {}}]}))
    for chunk in (field / "c").rglob("*"):
        if chunk.is_file():
            chunk.write_bytes(pickle.dumps(Payload()))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DatasetWarning)
        assert load(store, TASK).ids == ["000000"]
    assert scan(store, TASK)["000001"].startswith("field 'wrench' cannot be opened")
    assert not marker.exists()


def test_the_writer_refuses_other_dtypes_and_keeps_integer_or_float_phases(tmp_path):
    s = EpisodeStore(tmp_path / "w.zarr", fields=EPISODE_FIELDS)
    good = _arrays(0)
    for name, value, match in [
        ("wrench", good["wrench"].astype(np.int8), r"field 'wrench' has dtype int8, expected float64"),
        ("time", np.array([str(t) for t in good["time"]]), r"field 'time' has dtype <U\d+, expected float64"),
        ("gripper", good["gripper"].astype(object), r"field 'gripper' has dtype object, expected float64"),
        ("phase", good["phase"].astype(np.int8), r"field 'phase' has dtype int8, expected int64 or float64"),
    ]:
        with pytest.raises(DatasetError, match=match):
            s.write_episode(TASK, "000000", {**good, name: value}, {"seed": 0, "scenario_yaml": ""})
    assert s.episode_ids(TASK) == []
    s.write_episode(TASK, "000000", good, {"seed": 0, "scenario_yaml": ""})
    s.write_episode(TASK, "000001", {**good, "phase": good["phase"].astype(float)},
                    {"seed": 1, "scenario_yaml": ""})
    assert load(tmp_path / "w.zarr", TASK, strict=True).ids == ["000000", "000001"]
