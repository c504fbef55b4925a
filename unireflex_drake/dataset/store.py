"""The demonstration store: one zarr v3 hierarchy, one group per task, one subgroup per episode.

Why zarr, and why version 3: the field's imitation-learning stacks (diffusion_policy, RDP, ACP)
keep demonstrations in zarr, so the tooling and habits carry over; arrays are chunked along time
and compressed losslessly (zstd: every float comes back bit for bit) and any window is a partial
read. Format 3 is the current zarr specification (zarr-python 3): one ``zarr.json`` per node, and
from zarr 3.1.3 the local store writes every file to a temporary name and renames it into place,
so a killed writer leaves a missing file, never a half-written one (a leftover ``*.partial``
temporary at most). Each episode also stores a sha256 per field, so damage done later (a
truncated array, a lost chunk, a flipped bit) is found on load, not only interrupted writes.

Layout (``PATH`` is a directory)::

    PATH/zarr.json                      attrs["unireflex_dataset"] = {schema_version, fields}
    PATH/<task>/                        one group per task, attrs {"task": <task>}
    PATH/<task>/episodes/000042/        one group per episode: attrs below
    PATH/<task>/episodes/000042/<field> one (N, ...) array per field, chunked along time

Unlike diffusion_policy's ReplayBuffer (all episodes concatenated in shared arrays plus an
``episode_ends`` index) each episode is its own group: appending one never touches another, an
interrupted append cannot damage earlier episodes, and resuming is by episode id.

Episode attrs: ``seed``, ``task``, ``scenario_yaml`` (the resolved scenario, from
``pydrake.common.yaml.yaml_dump_typed``), ``N`` (samples), ``versions`` (unireflex_drake, drake,
torch, numpy, zarr), ``source_digest`` (sha256 of the package's .py/.yaml files: the code that
produced it), ``digests`` (sha256 of each field's bytes), ``demonstration`` (the Demonstration's
other fields as JSON: task variables, success tests, ...), ``segments`` ([name, start, stop]
runs of the master script), ``written_utc`` and, written LAST after every array, ``complete: true``. An episode without it is partial: the loader reports it and ``collect``
rewrites it; a complete one is never overwritten unless ``overwrite=True`` is passed.

This module imports neither torch nor pydrake (versions are read from package metadata).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import re
from datetime import datetime, timezone
from pathlib import Path
from typing import Mapping

import numpy as np
import zarr

SCHEMA_VERSION = 1
ROOT_KEY = "unireflex_dataset"
EPISODES = "episodes"
# Samples per chunk along time (10 s at the 100 Hz fast rate); the other axes are whole.
TIME_CHUNK = 1000
# Every field is float64, except integer labels (the phase), which may also be int64; any
# other dtype (int8, float32, bool, strings, objects) is refused on write and on load.
INTEGER_FIELDS = frozenset({"phase"})
# What a loader reads before it allocates: at most this many samples per episode (10⁴ s at the
# 100 Hz fast rate; a demonstration lasts under a minute) and this width of a free-width field.
MAX_SAMPLES = 1_000_000
MAX_WIDTH = 10_000
_ID = re.compile(r"^\d{6}$")


class DatasetError(Exception):
    """A store that cannot be used as asked (schema mismatch, existing episode, bad input)."""


class SchemaMismatchError(DatasetError):
    """The store on disk was written with another schema version or field list."""


class EpisodeExistsError(DatasetError):
    """Writing an episode id that is already complete, without ``overwrite=True``."""


def episode_id(index: int) -> str:
    """The episode id of index `index`: six digits, e.g. ``000042``."""
    if not 0 <= int(index) <= 999_999:
        raise ValueError(f"episode index must be in [0, 999999], got {index}")
    return f"{int(index):06d}"


def fields_spec(fields: Mapping[str, tuple | None]) -> dict[str, list[int] | None]:
    """JSON form of a field table like EPISODE_FIELDS: name → per-sample shape (None: any 1-D
    width, e.g. the keypoints (N, 3K))."""
    return {name: (None if shape is None else [int(s) for s in shape])
            for name, shape in fields.items()}


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


@functools.lru_cache(maxsize=1)
def provenance() -> dict:
    """Versions of the code that writes an episode, and a digest of the package's own source
    (computed once per process, i.e. close to when its modules were imported)."""
    from .. import __version__

    package = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for path in sorted(p for p in package.rglob("*") if p.suffix in (".py", ".yaml")):
        h.update(str(path.relative_to(package)).encode() + b"\0" + path.read_bytes() + b"\0")
    return {
        "versions": {"unireflex_drake": __version__, "drake": _version("drake"),
                     "torch": _version("torch"), "numpy": np.__version__, "zarr": zarr.__version__},
        "source_digest": h.hexdigest(),
    }


def array_digest(value: np.ndarray) -> str:
    """sha256 of an array's dtype, shape and C-order bytes (what 'bit for bit' means here)."""
    value = np.ascontiguousarray(value)
    h = hashlib.sha256(f"{value.dtype.str}{value.shape}".encode())
    h.update(value.tobytes())
    return h.hexdigest()


def field_dtypes(name: str) -> tuple[str, ...]:
    """The dtypes field `name` may be stored with (INTEGER_FIELDS)."""
    return ("int64", "float64") if name in INTEGER_FIELDS else ("float64",)


def dtype_problem(name: str, dtype) -> str | None:
    """"field 'x' has dtype int8, expected float64", or None where `dtype` is allowed."""
    allowed = field_dtypes(name)
    if isinstance(dtype, np.dtype) and dtype.name in allowed:
        return None
    return f"field {name!r} has dtype {dtype}, expected {' or '.join(allowed)}"


def shape_problem(name: str, per_sample: list[int], shape: list | None) -> str | None:
    """"field 'x' has per-sample shape [...], expected [...]", or None where it fits `shape`."""
    if shape is None:
        if len(per_sample) == 1 and per_sample[0] <= MAX_WIDTH:
            return None
        expected = f"[W] (one axis of any width W <= {MAX_WIDTH})"
    elif per_sample == list(shape):
        return None
    else:
        expected = str(list(shape))
    return f"field {name!r} has per-sample shape {per_sample}, expected {expected}"


def check_episode_arrays(arrays: Mapping[str, np.ndarray], spec: Mapping[str, list | None]) -> int:
    """Raises DatasetError unless `arrays` holds exactly the fields of `spec` with the right
    per-sample shapes and dtypes (field_dtypes), one common length N and only finite values;
    returns N."""
    missing, extra = sorted(set(spec) - set(arrays)), sorted(set(arrays) - set(spec))
    if missing or extra:
        raise DatasetError(f"episode arrays must be exactly the store's fields; missing {missing}, "
                           f"unexpected {extra}")
    lengths = {name: np.shape(arrays[name])[0] if np.ndim(arrays[name]) else None
               for name in spec}
    if len(set(lengths.values())) != 1 or None in lengths.values():
        raise DatasetError(f"episode arrays must share one length N along axis 0, got {lengths}")
    if next(iter(lengths.values())) > MAX_SAMPLES:
        raise DatasetError(f"an episode has at most {MAX_SAMPLES} samples, got {lengths}")
    for name, shape in spec.items():
        actual = list(np.shape(arrays[name])[1:])
        if (shape is None and (len(actual) != 1 or actual[0] > MAX_WIDTH)) or (
                shape is not None and actual != shape):
            raise DatasetError(f"field {name!r} has per-sample shape {actual}, the store expects "
                               f"{f'one axis of width <= {MAX_WIDTH}' if shape is None else shape}")
    for name in spec:
        problem = dtype_problem(name, np.asarray(arrays[name]).dtype)
        if problem:
            raise DatasetError(problem)
    for name in spec:
        value = np.asarray(arrays[name])
        if value.dtype.kind in "fc" and not np.isfinite(value).all():
            raise DatasetError(f"field {name!r} has {int(np.count_nonzero(~np.isfinite(value)))} "
                               f"non-finite values; an episode must be finite everywhere")
    return int(next(iter(lengths.values())))


def segment_runs(segment: np.ndarray) -> list[list]:
    """[[name, start, stop], ...] runs of a per-sample label array (stop exclusive)."""
    segment = np.asarray(segment)
    if segment.size == 0:
        return []
    breaks = np.flatnonzero(segment[1:] != segment[:-1]) + 1
    starts = np.r_[0, breaks]
    stops = np.r_[breaks, len(segment)]
    return [[str(segment[a]), int(a), int(b)] for a, b in zip(starts, stops)]


class EpisodeStore:
    """A demonstration store on disk (see the module docstring for the layout).

    `fields` (e.g. ``teleop.demonstration.EPISODE_FIELDS``) is required to create a store and,
    when given for an existing one, must equal the stored field list. Opening a store written
    with another ``SCHEMA_VERSION`` or field list raises SchemaMismatchError naming both.
    ``mode="r"`` opens read-only (the loader's mode); ``"a"`` creates or appends.
    """

    def __init__(self, path: str | Path, fields: Mapping[str, tuple | None] | None = None,
                 mode: str = "a"):
        if mode not in ("r", "a"):
            raise ValueError(f"mode must be 'r' or 'a', got {mode!r}")
        self.path = Path(path)
        self.read_only = mode == "r"
        if self.read_only and not (self.path / "zarr.json").is_file():
            raise FileNotFoundError(f"no dataset store at {self.path} (no zarr.json)")
        if not self.read_only and self.path.exists() and not self.path.is_dir():
            raise DatasetError(f"{self.path} exists and is not a directory")
        if not (self.path / "zarr.json").is_file() and fields is None:
            raise DatasetError(f"creating the store {self.path} needs the field list")
        self.root = zarr.open_group(str(self.path), mode=mode, zarr_format=3)
        expected = None if fields is None else fields_spec(fields)
        meta = self.root.attrs.get(ROOT_KEY)
        if meta is None:
            if self.read_only or any(True for _ in self.root.keys()):
                raise SchemaMismatchError(f"{self.path} is a zarr group but not a unireflex "
                                          f"dataset (its attrs have no {ROOT_KEY!r})")
            if expected is None:
                raise DatasetError(f"creating the store {self.path} needs the field list")
            meta = {"schema_version": SCHEMA_VERSION, "fields": expected}
            self.root.update_attributes({ROOT_KEY: meta})
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise SchemaMismatchError(
                f"{self.path} has dataset schema version {meta.get('schema_version')!r}; this "
                f"code reads and writes version {SCHEMA_VERSION}")
        if expected is not None and meta.get("fields") != expected:
            stored = meta.get("fields") or {}
            differ = sorted(k for k in set(stored) | set(expected) if stored.get(k, "absent")
                            != expected.get(k, "absent"))
            raise SchemaMismatchError(
                f"{self.path} was written with another field list; differing fields (stored vs "
                f"expected): " + ", ".join(f"{k}: {stored.get(k, 'absent')} vs "
                                           f"{expected.get(k, 'absent')}" for k in differ))
        self.fields: dict[str, list[int] | None] = dict(meta["fields"])

    def __repr__(self) -> str:
        return f"EpisodeStore({str(self.path)!r}, tasks={self.tasks()})"

    def tasks(self) -> list[str]:
        return sorted(self.root.group_keys())

    def _episodes(self, task: str, create: bool = False):
        if create:
            group = self.root.require_group(task)
            if group.attrs.get("task") != task:
                group.update_attributes({"task": task})
            return group.require_group(EPISODES)
        if task not in self.root.group_keys() or EPISODES not in self.root[task].group_keys():
            return None
        return self.root[task][EPISODES]

    def episode_ids(self, task: str) -> list[str]:
        """Every episode id present for `task`, complete or not, sorted."""
        episodes = self._episodes(task)
        return [] if episodes is None else sorted(k for k in self._members(episodes, task) if _ID.match(k))

    def episode_group(self, task: str, eid: str):
        """The zarr group of one episode (KeyError if absent)."""
        episodes = self._episodes(task)
        if episodes is None or eid not in self._members(episodes, task):
            raise KeyError(f"no episode {eid!r} of task {task!r} in {self.path}")
        return episodes[eid]

    def _members(self, episodes, task: str) -> list[str]:
        """The episode groups' names; DatasetError if zarr cannot list them (a damaged zarr.json)."""
        try:
            return list(episodes.group_keys())
        except Exception as error:
            raise DatasetError(f"{self.path}: the episodes of task {task!r} cannot be listed, a "
                               f"zarr.json under {self.path / task / EPISODES} is damaged: "
                               f"{type(error).__name__}: {error}") from None

    def is_complete(self, task: str, eid: str) -> bool:
        """Whether the episode exists and its ``complete`` flag (written last) is set."""
        try:
            return self.episode_group(task, eid).attrs.get("complete") is True
        except KeyError:
            return False

    def delete_episode(self, task: str, eid: str) -> None:
        if self.read_only:
            raise DatasetError(f"{self.path} is open read-only")
        del self._episodes(task)[eid]

    def write_episode(self, task: str, eid: str, arrays: Mapping[str, np.ndarray],
                      attrs: Mapping | None = None, overwrite: bool = False) -> None:
        """Writes one episode: the arrays first, the ``complete`` flag last.

        A partial episode of the same id (an interrupted write) is replaced; a complete one raises
        EpisodeExistsError unless `overwrite` (which deletes it first: an interrupted rewrite
        leaves a partial episode, not the old one). `attrs` (JSON-able) are added to the episode's
        own (seed, scenario_yaml, demonstration, ... as the caller gives them; versions and source_digest
        default to this process's ``provenance()``; task, N and digests are set here)."""
        if self.read_only:
            raise DatasetError(f"{self.path} is open read-only")
        if not _ID.match(eid):
            raise ValueError(f"episode id must be six digits (see episode_id), got {eid!r}")
        try:
            n = check_episode_arrays(arrays, self.fields)
        except DatasetError as error:
            raise DatasetError(f"episode {eid} of task {task!r}: {error}") from None
        if self.is_complete(task, eid) and not overwrite:
            raise EpisodeExistsError(
                f"episode {eid} of task {task!r} already exists and is complete in {self.path}; "
                f"pass overwrite=True to replace it")
        episodes = self._episodes(task, create=True)
        if eid in episodes.group_keys():
            del episodes[eid]  # partial (or overwrite asked for): start clean
        meta = {**provenance(), **(attrs or {})}  # the caller's (the worker's) provenance wins
        meta.update(task=task, N=n, digests={k: array_digest(v) for k, v in arrays.items()},
                    written_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"))
        meta.pop("complete", None)
        group = episodes.create_group(eid, attributes=meta)
        for name in self.fields:  # the schema's order
            value = np.ascontiguousarray(arrays[name])
            float_kind = value.dtype.kind == "f"
            array = group.create_array(
                name, shape=value.shape, dtype=value.dtype,
                chunks=(min(TIME_CHUNK, max(1, n)),) + tuple(max(1, d) for d in value.shape[1:]),
                # a chunk file that goes missing reads as NaN (caught as non-finite), not as zeros
                fill_value=np.nan if float_kind else 0)
            array[...] = value
        group.update_attributes({"complete": True})  # last: marks the episode as whole
