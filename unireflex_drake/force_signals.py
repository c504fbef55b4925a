"""The force signal a force-aware backbone observes (``networks.force_aware``), from a logged
episode: what ``diagram`` feeds the same backbone in the loop."""

from __future__ import annotations

import numpy as np

from .networks.force_aware import FORCE_SIGNALS
from .station.bimanual_station import ARMS, StationConfig, arm_base_pose
from .systems.external_joint_torque import external_joint_torque, flange_chain

# The logged fields each signal is made from.
SIGNAL_FIELDS = {"wrench": ("wrench",), "joint_torque": ("wrench", "state")}


def episode_signal(name: str, arrays: dict, station: StationConfig | None = None) -> np.ndarray:
    """(N, C) signal `name` at every sample of an episode's `arrays` (``wrench`` (N, 2, 6),
    ``state`` (N, 2, 14)), both arms, left first: the wrenches, or each arm's τ_ext = J(q)ᵀ·W
    with the arms based as `station` places them (default: ``StationConfig()``)."""
    if name not in FORCE_SIGNALS:
        raise ValueError(f"unknown force signal {name!r}; known: {sorted(FORCE_SIGNALS)}")
    wrench = np.asarray(arrays["wrench"], float)  # (N, 2, 6)
    if name == "wrench":
        return wrench.reshape(len(wrench), -1)
    station = station or StationConfig()
    q = np.asarray(arrays["state"], float)[..., :7]  # (N, 2, 7)
    out = np.empty((len(wrench), len(ARMS), 7))
    for a, arm in enumerate(ARMS):
        chain = flange_chain(arm_base_pose(station, arm))
        for i in range(len(wrench)):
            out[i, a] = external_joint_torque(chain, q[i, a], wrench[i, a])
    return out.reshape(len(wrench), -1)
