"""How well a trained reflex reproduces the labels on held-out demonstrations, and the plot of it.

Metrics (``reflex_metrics``), teacher-forced over each window from its chunk start — a diagnostic,
not the result (a reflex is judged in the loop) — on each arm's contact samples (its gate g ≥ ½:
where the gate hands the VIC to the reflex), per task and over all:

- ``F_rel_L1`` = Σ‖F̂_ref − F_ref label‖₁ / Σ‖F_ref label‖₁ over both arms (paper Eq. 8's form);
- ``phi_cos``: mean cosine between Φ_K and the label's diag(K_label) (stage2_data.phi_label),
  over the arm-samples that push (‖F_ref label‖ ≥ ``min_force``; where the arm exerts no force
  the label's direction is that of a sub-millimetre tracking lag);
- ``delta_mm``: mean error of Δx [mm];
- ``free_F_ref_N``: mean ‖F̂_ref‖ where the gate is off (g = 0; its label is 0 there).

``plot_reflex_predictions`` draws one demonstration as deployed: each chunk's reflex outputs for
the C fast steps it is active before the next chunk replaces it. ``held_out(reflex_checkpoint)``
rebuilds what a Stage II run trained and tested on, for a notebook:

    run = held_out("reflex.safetensors")
    run.metrics(); run.plot()  # the first held-out test demonstration
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from unireflex_drake.dataset.loader import ARMS
from unireflex_drake.networks.reflex_gru import REFLEX_SLICES, ReflexGRU
from unireflex_drake.training.stage2 import batch_tensors, teacher_forced
from unireflex_drake.training.stage2_data import TEST, ReflexWindows


def predict(reflex: ReflexGRU, windows: ReflexWindows, z: np.ndarray, ids: Sequence[int],
            batch_size: int = 128) -> np.ndarray:
    """(len(ids), N, 18) teacher-forced reflex outputs of windows `ids`."""
    ids = np.asarray(ids, dtype=np.int64)
    out = np.empty((len(ids), windows.steps, windows.target.shape[-1]), dtype=np.float32)
    reflex.eval()
    with torch.no_grad():
        for s in range(0, len(ids), batch_size):
            out[s:s + batch_size] = teacher_forced(reflex, batch_tensors(windows, z, ids[s:s + batch_size])).numpy()
    return out


def _scores(pred: np.ndarray, target: np.ndarray, gate: np.ndarray, valid: np.ndarray,
            min_force: float) -> dict[str, Any]:
    """Metrics (module docstring) of `pred`/`target` (W, N, 18), each arm's gate (W, N, 2),
    over the samples `valid` (W, N)."""
    F_err = F_ref = delta_err = free_F = 0.0
    contact_samples = free_samples = 0
    cosines = []
    for a, arm in enumerate(ARMS):
        sl = REFLEX_SLICES[arm]
        contact, free = valid & (gate[..., a] >= 0.5), valid & (gate[..., a] == 0.0)
        p, t = pred[contact], target[contact]  # (S, 18)
        F_err += np.abs(p[:, sl["F_ref"]] - t[:, sl["F_ref"]]).sum()
        F_ref += np.abs(t[:, sl["F_ref"]]).sum()
        delta_err += np.linalg.norm(p[:, sl["delta_x"]] - t[:, sl["delta_x"]], axis=1).sum()
        free_F += np.linalg.norm(pred[free][:, sl["F_ref"]], axis=1).sum()
        contact_samples, free_samples = contact_samples + len(p), free_samples + int(free.sum())
        pushing = np.linalg.norm(t[:, sl["F_ref"]], axis=1) >= min_force
        x, y = p[pushing][:, sl["Phi_K"]], t[pushing][:, sl["Phi_K"]]
        cosines.append((x * y).sum(1) / np.maximum(np.linalg.norm(x, axis=1) * np.linalg.norm(y, axis=1), 1e-12))
    cos = np.concatenate(cosines)
    return {"F_rel_L1": float(F_err / F_ref) if F_ref > 0 else float("nan"),
            "phi_cos": float(cos.mean()) if len(cos) else float("nan"),
            "delta_mm": 1e3 * float(delta_err / max(1, contact_samples)),
            "free_F_ref_N": float(free_F / max(1, free_samples)),
            "contact_arm_samples": contact_samples, "pushing_arm_samples": int(len(cos))}


def reflex_metrics(reflex: ReflexGRU, windows: ReflexWindows, z: np.ndarray, ids: Sequence[int],
                   min_force: float = 1.0) -> dict[str, Any]:
    """{"all": scores, "per_task": {task: scores}, "episodes": n} over windows `ids` (module
    docstring)."""
    ids = np.asarray(ids, dtype=np.int64)
    pred, target, gate = predict(reflex, windows, z, ids), windows.target[ids], windows.gate[ids]
    valid = windows.mask[ids]
    tasks = np.array([str(e).split("/")[0] for e in windows.episode[ids]])
    return {"all": _scores(pred, target, gate, valid, min_force),
            "per_task": {t: _scores(pred[tasks == t], target[tasks == t], gate[tasks == t],
                                    valid[tasks == t], min_force) for t in sorted(set(tasks))},
            "episodes": int(len(set(windows.episode[ids])))}


def episode_as_deployed(reflex: ReflexGRU, windows: ReflexWindows, z: np.ndarray, episode: str
                        ) -> dict[str, np.ndarray]:
    """One demonstration's time (M,), predictions and targets (M, 18), gates (M, 2), each chunk
    contributing its first ``chunk_samples`` steps (as the diagram executes it)."""
    ids = np.flatnonzero(windows.episode == episode)
    if not len(ids):
        raise KeyError(f"no windows of episode {episode!r}; e.g. {list(dict.fromkeys(windows.episode))[:3]}")
    ids = ids[np.argsort(windows.start[ids])]
    pred = predict(reflex, windows, z, ids)
    C = windows.chunk_samples
    keep = windows.mask[ids][:, :C]
    take = lambda a: a[:, :C][keep]
    return {"time": take(windows.time[ids]), "pred": take(pred), "target": take(windows.target[ids]),
            "gate": take(windows.gate[ids])}


def plot_reflex_predictions(reflex: ReflexGRU, windows: ReflexWindows, z: np.ndarray, episode: str,
                            path=None):
    """Predicted F_ref and Φ_K against their labels over one (held-out) demonstration, per arm
    (columns) and axis; where that arm's gate is on shaded. Returns the figure; saved to `path`
    if given."""
    import matplotlib.pyplot as plt

    d = episode_as_deployed(reflex, windows, z, episode)
    t = d["time"]
    fig, axes = plt.subplots(4, len(ARMS), figsize=(11, 9), sharex=True, constrained_layout=True)
    for col, arm in enumerate(ARMS):
        sl = REFLEX_SLICES[arm]
        for i, axis in enumerate("xyz"):
            ax = axes[i, col]
            ax.plot(t, d["target"][:, sl["F_ref"]][:, i], "k", lw=1.2, label="g·F_intent (label)")
            ax.plot(t, d["pred"][:, sl["F_ref"]][:, i], "C1", lw=1.0, label="F_ref (reflex)")
            ax.set_ylabel(f"F{axis} [N]")
        ax = axes[3, col]
        for i, axis in enumerate("xyz"):
            ax.plot(t, d["target"][:, sl["Phi_K"]][:, i], color=f"C{i}", lw=1.2, ls="--")
            ax.plot(t, d["pred"][:, sl["Phi_K"]][:, i], color=f"C{i}", lw=1.0, label=f"Φ_K,{axis}")
        ax.set_ylabel("Φ_K (dashed: label)")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel("time [s]")
        axes[0, col].set_title(f"{arm} arm")
        for ax in axes[:, col]:
            ax.fill_between(t, 0, 1, where=d["gate"][:, col] >= 0.5, color="0.9",
                            transform=ax.get_xaxis_transform(), lw=0)
    axes[0, 0].legend(loc="best", fontsize=8)
    axes[3, 0].legend(loc="best", fontsize=8, ncol=3)
    fig.suptitle(f"{episode}: reflex outputs as deployed (chunk every {windows.chunk_samples} steps), "
                 f"gate on shaded")
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


@dataclass
class HeldOut:
    """A trained reflex with the windows and cached latents it was trained and tested on."""

    reflex: ReflexGRU
    backbone: torch.nn.Module
    windows: ReflexWindows
    z: np.ndarray

    def episodes(self, split: int = TEST) -> list[str]:
        """The demonstrations of `split` (default the held-out test split), "task/id"."""
        return list(dict.fromkeys(self.windows.episode[self.windows.indices(split)].tolist()))

    def metrics(self, split: int = TEST) -> dict[str, Any]:
        return reflex_metrics(self.reflex, self.windows, self.z, self.windows.indices(split))

    def plot(self, episode: str | None = None, path=None):
        """``plot_reflex_predictions`` of `episode` (default the first held-out one)."""
        return plot_reflex_predictions(self.reflex, self.windows, self.z,
                                       episode or self.episodes()[0], path)


def held_out(reflex_path, data=None, backbone_path=None, progress: bool = False) -> HeldOut:
    """Rebuild a Stage II run from its reflex checkpoint: the frozen backbone (`backbone_path`,
    default the one recorded), the windows of `data` (default the recorded store) with the
    recorded rates and split, and the latents (from the cache when it is there)."""
    from unireflex_drake.networks.checkpoint import load_checkpoint
    from unireflex_drake.networks.reflex_checkpoint import load_reflex, read_reflex
    from unireflex_drake.training.latent_cache import cached_latents
    from unireflex_drake.training.stage2 import Stage2Config, freeze, windows_for

    meta, _ = read_reflex(reflex_path)
    recorded = meta.get("info", {}).get("stage2")
    if recorded is None:
        raise ValueError(f"{reflex_path} records no Stage II config (info.stage2): not made by train_stage2")
    # The held-out split is the demonstrations' (DAgger rollouts are all train windows: not needed).
    config = Stage2Config(**{**recorded, "data": str(data or recorded["data"]), "dagger": [],
                             "backbone": str(backbone_path or recorded["backbone"])})
    backbone = freeze(load_checkpoint(config.backbone))
    reflex = load_reflex(reflex_path, backbone)
    windows = windows_for(config, backbone)
    z, _ = cached_latents(backbone, windows.obs, windows.task, config.cache_dir or Path(config.out).parent,
                          config.seed, config.latent_batch_size, progress)
    return HeldOut(reflex, backbone, windows, z)
