"""Small SDF-text builders for primitive-geometry models (tools, tables, task objects)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ContactMaterial:
    """Proximity properties of one collision geometry (SAP / hydroelastic)."""

    compliant: bool  # compliant hydroelastic (True) or rigid hydroelastic (False)
    hydroelastic_modulus: float = 5e5  # [Pa], compliant geometry only
    hunt_crossley_dissipation: float = 5.0  # [s/m]
    mu_static: float = 0.6
    mu_dynamic: float = 0.5

    def sdf(self) -> str:
        kind = "<drake:compliant_hydroelastic/>" if self.compliant else "<drake:rigid_hydroelastic/>"
        modulus = (f"<drake:hydroelastic_modulus>{self.hydroelastic_modulus}"
                   f"</drake:hydroelastic_modulus>" if self.compliant else "")
        return (f"<drake:proximity_properties>{kind}{modulus}"
                f"<drake:hunt_crossley_dissipation>{self.hunt_crossley_dissipation}"
                f"</drake:hunt_crossley_dissipation><drake:mu_static>{self.mu_static}</drake:mu_static>"
                f"<drake:mu_dynamic>{self.mu_dynamic}</drake:mu_dynamic></drake:proximity_properties>")


def fmt(values) -> str:
    """Space-separated full-precision numbers."""
    return " ".join(f"{float(v):.17g}" for v in values)


def box_inertia_sdf(mass: float, size, com=(0.0, 0.0, 0.0)) -> str:
    """<inertial> of a solid box of `size` (x, y, z) centred at `com`."""
    x, y, z = size
    ixx, iyy, izz = (mass / 12 * (y * y + z * z), mass / 12 * (x * x + z * z),
                     mass / 12 * (x * x + y * y))
    return (f"<inertial><pose>{fmt(com)} 0 0 0</pose><mass>{mass}</mass><inertia>"
            f"<ixx>{ixx}</ixx><iyy>{iyy}</iyy><izz>{izz}</izz><ixy>0</ixy><ixz>0</ixz><iyz>0</iyz>"
            f"</inertia></inertial>")


def box_visual_sdf(name: str, size, center, rgba, rpy=(0.0, 0.0, 0.0)) -> str:
    return (f"<visual name='{name}'><pose>{fmt(center)} {fmt(rpy)}</pose><geometry><box><size>"
            f"{fmt(size)}</size></box></geometry><material><diffuse>{fmt(rgba)}</diffuse>"
            f"</material></visual>")


def box_collision_sdf(name: str, size, center, material: ContactMaterial,
                      rpy=(0.0, 0.0, 0.0)) -> str:
    return (f"<collision name='{name}'><pose>{fmt(center)} {fmt(rpy)}</pose><geometry><box><size>"
            f"{fmt(size)}</size></box></geometry>{material.sdf()}</collision>")


def model_sdf(model_name: str, link_name: str, body: str, extra: str = "") -> str:
    """A one-link model; `extra` holds frames and other model-level elements."""
    return (f"<?xml version='1.0'?><sdf version='1.9'><model name='{model_name}'>"
            f"<link name='{link_name}'>{body}</link>{extra}</model></sdf>")
