"""Held-out seeds: an evaluation episode's scenario seed must be one that no model it runs was
trained on — a training seed draws the very layout the policy was fitted to.

The training seeds come from the checkpoints (Stage I and Stage II record each task's episode
seeds in ``info.data``) and, where a checkpoint predates that record, from the dataset it was
trained on; the shipped checkpoints predate it and were trained on ``SHIPPED_TRAINING_SEEDS``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Sequence

# The seeds of the shipped checkpoints' training episodes: `unireflex collect` with seed0 0, 80
# episodes of every task (data/demos.zarr; its episodes' seeds are 0…79 for each of the five
# tasks, read from the store when the checkpoints were trained). Those files predate the seeds
# record; a regenerated checkpoint carries its own.
SHIPPED_TRAINING_SEEDS = tuple(range(80))


class TrainingSeedError(ValueError):
    """An evaluation seed is one a model or dataset was trained on."""


def checkpoint_seeds(path: str | Path) -> dict[str, list[int]] | None:
    """task -> the seeds a backbone or reflex checkpoint was trained on; None if it records
    none. A shipped file (it carries no content digest of its own, and loads only as one of
    ``SHIPPED_CONTENT_DIGESTS``) predates the record: ``SHIPPED_TRAINING_SEEDS``."""
    from ..networks import reflex_checkpoint
    from ..networks.checkpoint import CheckpointError, read_checkpoint
    from ..networks.checkpoint_digest import DIGEST_KEY
    from ..networks.conditioning import TASK_NAMES

    try:
        meta, _ = reflex_checkpoint.read_reflex(path)
        seeds = meta.get("info", {}).get("data", {}).get("seeds")
    except CheckpointError as error:
        if reflex_checkpoint.FORMAT_KEY not in str(error):
            raise
        meta, _ = read_checkpoint(path)  # not a reflex: a backbone (or an error naming the file)
        tasks = meta.get("info", {}).get("data", {}).get("tasks", {})
        seeds = {t: c["seeds"] for t, c in tasks.items() if "seeds" in c}
    if seeds:
        return {t: [int(s) for s in v] for t, v in seeds.items()}
    if DIGEST_KEY not in meta:
        return {task: list(SHIPPED_TRAINING_SEEDS) for task in TASK_NAMES}
    return None


def dataset_seeds(store: str | Path, tasks: Sequence[str] | None = None) -> dict[str, list[int]]:
    """task -> the seeds of the store's episodes."""
    from ..dataset import EpisodeStore, load
    from ..dataset.loader import episode_seeds

    names = EpisodeStore(store, mode="r").tasks() if tasks is None else list(tasks)
    return {t: episode_seeds(load(store, t, fields=("time",)).episodes) for t in names}


def check_heldout(episodes: Iterable[tuple[str, int]], checkpoints: Iterable[str | Path] = (),
                  store: str | Path | None = None) -> None:
    """Raises TrainingSeedError naming the first (task, seed) of `episodes` that any of
    `checkpoints` or the dataset `store` was trained on, or a checkpoint whose training seeds
    are not known (neither recorded nor a shipped file) when no `store` says them."""
    used: dict[str, dict[str, set[int]]] = {}
    for path in dict.fromkeys(str(p) for p in checkpoints):
        seeds = checkpoint_seeds(path)
        if seeds is None:
            if store is None:
                raise TrainingSeedError(
                    f"{path} does not record its training seeds; pass the dataset it was "
                    f"trained on (--data) so the evaluation seeds can be checked against it")
            continue
        used[path] = {t: set(v) for t, v in seeds.items()}
    if store is not None:
        used[str(store)] = {t: set(v) for t, v in dataset_seeds(store).items()}
    for task, seed in episodes:
        for source, seeds in used.items():
            if int(seed) in seeds.get(task, ()):
                raise TrainingSeedError(
                    f"seed {seed} of {task} is a training seed of {source} (it trained on "
                    f"{_ranges(seeds[task])}); evaluate on held-out seeds (e.g. from 2000)")


def _ranges(seeds: set[int]) -> str:
    """'0–79, 100' for {0, …, 79, 100}."""
    out, values = [], sorted(seeds)
    start = prev = values[0]
    for v in values[1:] + [None]:
        if v is not None and v == prev + 1:
            prev = v
            continue
        out.append(f"{start}–{prev}" if prev > start else f"{start}")
        if v is not None:
            start = prev = v
    return ", ".join(out)
