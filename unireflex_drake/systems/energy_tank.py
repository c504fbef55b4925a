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
Discrete, at the plant step, inside ``VariableImpedanceController`` (its state holds E and k⁻);
the two steps are the compiled ``guarded_stiffness`` and ``tank_update`` of
``kernels/energy_tank.py``.
"""


import math
from dataclasses import dataclass

from ..kernels.energy_tank import guarded_stiffness, tank_update  # noqa: F401 (re-exported)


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
