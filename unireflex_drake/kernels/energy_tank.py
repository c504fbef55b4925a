"""The energy tank's two steps, compiled (the model and its config: ``systems/energy_tank.py``)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def guarded_stiffness(energy, k_prev, k_request, error, min_energy):
    """(k (3,), ΔE): the translational stiffness the tank allows this step and the energy it
    costs. Drops are always allowed (they return ½(kᵢ⁻ − kᵢ)x̃ᵢ²); rises are scaled by one
    factor α ∈ [0, 1] so that the tank keeps at least `min_energy`."""
    rise = drop = 0.0
    for i in range(3):
        de = 0.5 * (k_request[i] - k_prev[i]) * error[i] * error[i]
        if de > 0.0:
            rise += de
        else:
            drop += de
    available = energy - min_energy - drop  # drop <= 0 refills first
    k = np.empty(3)
    if rise <= available:
        k[:] = k_request[:3]
        return k, rise + drop
    alpha = max(available, 0.0) / rise
    for i in range(3):
        kp, kr = k_prev[i], k_request[i]
        k[i] = kp + alpha * (kr - kp) if kr > kp else kr
    return k, alpha * rise + drop


@njit(cache=True)
def tank_update(energy, cost, dissipated, max_energy):
    """The tank after a step: pay `cost` [J], store `dissipated` [J], cap at `max_energy`."""
    return min(energy - cost + dissipated, max_energy)
