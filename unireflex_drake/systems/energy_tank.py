"""Energy tank: passivity of the VIC under a time-varying stiffness K(t).

With the storage H = ½ẋᵀΛẋ + ½x̃ᵀK(t)x̃, an impedance controller obeys
Ḣ = −ẋᵀDẋ + ½x̃ᵀK̇x̃ + ẋᵀF_ext: raising K while x̃ ≠ 0 injects ½x̃ᵀK̇x̃ that no port supplied,
so Φ_K (or the gate's blend) could pump energy into a free arm. Following Ferraguti, Secchi and
Fantuzzi, "A tank-based approach to impedance control with variable stiffness" (ICRA 2013), and
Ferraguti et al., "An energy tank-based interactive control architecture for autonomous and
teleoperated robotic surgery" (IEEE T-RO 31(5), 2015), every stiffness change is paid from a
virtual tank of energy E:

- the power the damping dissipates, ẋᵀDẋ, refills the tank (capped at ``max_energy``: the
  rest stays dissipated);
- a step of the translational stiffness from k⁻ to k costs ΔE = ½ Σᵢ (kᵢ − kᵢ⁻) x̃ᵢ²
  (a drop returns energy to the tank);
- a rise that would take E below ``min_energy`` is scaled down (all rising axes by one factor)
  to what the tank holds: K then follows the request only as fast as the tank allows.

So H(t) + E(t) ≤ H(0) + E(0) without external work (the discrete step adds only the plant's
integration error): the stored energy never exceeds its start plus the tank's initial energy.
Discrete, at the plant step, inside ``VariableImpedanceController`` (its state holds E and k⁻).
"""


import math
from dataclasses import dataclass


@dataclass
class EnergyTankConfig:
    """The tank guarding the VIC's stiffness changes (per arm)."""

    # Guard the stiffness changes with the tank; false: K(t) follows Φ_K unguarded (ablation).
    enabled: bool = True
    # Energy in the tank at t = 0 [J].
    initial_energy: float = 0.5
    # The tank's capacity [J]: dissipated energy beyond it is not stored.
    max_energy: float = 1.0
    # The level the tank never goes below [J] (Ferraguti's ε > 0).
    min_energy: float = 0.01

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise ValueError(f"controllers.energy_tank.enabled = {self.enabled!r}; expected "
                             "true/false")
        values = (self.min_energy, self.initial_energy, self.max_energy)
        if not (all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    for v in values) and 0.0 <= values[0] <= values[1] <= values[2]):
            raise ValueError(
                f"controllers.energy_tank (min_energy, initial_energy, max_energy) = {values}; "
                "expected finite 0 <= min_energy <= initial_energy <= max_energy [J]")


def guarded_stiffness(energy: float, k_prev: list[float], k_request: list[float],
                      error: list[float], min_energy: float) -> tuple[list[float], float]:
    """(k, ΔE): the translational stiffness the tank allows this step and the energy it costs.

    Drops are always allowed (they return ½(kᵢ⁻ − kᵢ)x̃ᵢ²); rises are scaled by one factor
    α ∈ [0, 1] so that the tank keeps at least `min_energy`."""
    rise = drop = 0.0
    for kp, kr, e in zip(k_prev, k_request, error):
        de = 0.5 * (kr - kp) * e * e
        if de > 0.0:
            rise += de
        else:
            drop += de
    available = energy - min_energy - drop  # drop <= 0 refills first
    if rise <= available:
        return k_request, rise + drop
    alpha = max(available, 0.0) / rise
    k = [kp + alpha * (kr - kp) if kr > kp else kr for kp, kr in zip(k_prev, k_request)]
    return k, alpha * rise + drop


def tank_update(energy: float, cost: float, dissipated: float, max_energy: float) -> float:
    """The tank after a step: pay `cost` [J], store `dissipated` [J], cap at `max_energy`."""
    return min(energy - cost + dissipated, max_energy)
