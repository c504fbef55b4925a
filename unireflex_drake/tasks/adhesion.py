"""An adhesive joint between two bodies that yields under sustained pull and tears under
excessive force — the glue of a sticky note.

M bonds join points p_i on body A (the note) to anchors q_i on body B (the support), both fixed
in their bodies. An intact bond is a spring-damper on the separation d_i = p_i − q_i (world):
f_i = −k d_i − c ḋ_i on A (and −f_i on B); the glue layer also carries the note's weight (the
task filters the note–support collision, so the thin note needs no contact model). Each bond accumulates damage while its force exceeds the
yield force, D_i += Δt·(‖f_i‖ − f_yield)/(f_yield·τ_yield), and breaks for good at D_i ≥ 1: a
bond held at 2·f_yield breaks after τ_yield, one just below f_yield never does. If the total
intact bond force ever exceeds `tear_force` the note is torn (flag latched).
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import LeafSystem



@dataclass
class AdhesionParams:
    """Bond stiffness and strength (per bond)."""

    # Spring stiffness [N/m] and damping [N s/m] of one intact bond.
    stiffness: float = 500.0
    damping: float = 2.0
    # Force above which a bond accumulates damage [N], and the time it survives at twice it [s].
    yield_force: float = 0.4
    yield_time: float = 0.15
    # Total intact bond force that tears the note [N].
    tear_force: float = 20.0
    # Update period of the damage state [s].
    period: float = 0.001

    def __post_init__(self):
        if min(self.stiffness, self.yield_force, self.yield_time, self.tear_force, self.period) <= 0 \
                or self.damping < 0:
            raise ValueError(f"adhesion parameters must be positive (damping >= 0), got {self}")


class Adhesion(LeafSystem):
    """Bonds between body A and body B (see the module docstring).

    .. pydrake_system::

        name: Adhesion
        input_ports:
        - body_poses
        - body_spatial_velocities
        output_ports:
        - spatial_forces
        - state

    ``spatial_forces``: ExternallyAppliedSpatialForce list for the plant; ``state`` (3,):
    [fraction of bonds broken, torn flag, total intact bond force [N]]. Discrete state: the
    damage of each bond (≥ 1 = broken) and the torn flag.
    """

    def __init__(self, body_A, body_B, points_A, anchors_B, params: AdhesionParams,
                 name: str = "adhesion"):
        super().__init__()
        self.set_name(name)
        params.__post_init__()
        self._p = params
        self._A, self._B = body_A.index(), body_B.index()
        self._points = np.asarray(points_A, float).reshape(-1, 3)
        self._anchors = np.asarray(anchors_B, float).reshape(-1, 3)
        m = len(self._points)
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._velocities = self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()]))
        self._damage = self.DeclareDiscreteState(m)
        self._torn = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(params.period, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_forces)
        self.DeclareVectorOutputPort("state", 3, self._calc_state)

    def bond_forces(self, context) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) force of each bond on A (world; zero when broken) and (M, 3) p_i − p_Ao."""
        poses, velocities = self._poses.Eval(context), self._velocities.Eval(context)
        X_A, X_B = poses[self._A], poses[self._B]
        V_A, V_B = velocities[self._A], velocities[self._B]
        R_A, R_B = X_A.rotation().matrix(), X_B.rotation().matrix()
        r_A = self._points @ R_A.T  # (M, 3) from A's origin, world
        r_B = self._anchors @ R_B.T
        d = (X_A.translation() + r_A) - (X_B.translation() + r_B)
        v = (V_A.translational() + np.cross(V_A.rotational(), r_A)) \
            - (V_B.translational() + np.cross(V_B.rotational(), r_B))
        f = -self._p.stiffness * d - self._p.damping * v
        intact = context.get_discrete_state(self._damage).value() < 1.0
        return f * intact[:, None], r_A

    def _calc_forces(self, context, output):
        f, r_A = self.bond_forces(context)
        poses = self._poses.Eval(context)
        r_B = r_A + (poses[self._A].translation() - poses[self._B].translation())  # from B's origin
        on_A, on_B = ExternallyAppliedSpatialForce(), ExternallyAppliedSpatialForce()
        on_A.body_index, on_A.p_BoBq_B = self._A, np.zeros(3)  # about each body's origin
        on_A.F_Bq_W = SpatialForce(np.cross(r_A, f).sum(axis=0), f.sum(axis=0))
        on_B.body_index, on_B.p_BoBq_B = self._B, np.zeros(3)
        on_B.F_Bq_W = SpatialForce(-np.cross(r_B, f).sum(axis=0), -f.sum(axis=0))
        output.set_value([on_A, on_B])

    def _update(self, context, discrete_state):
        f, _ = self.bond_forces(context)
        magnitude = np.linalg.norm(f, axis=1)
        p = self._p
        damage = context.get_discrete_state(self._damage).value() + p.period * np.maximum(
            magnitude - p.yield_force, 0.0) / (p.yield_force * p.yield_time)
        discrete_state.set_value(self._damage, damage)
        torn = context.get_discrete_state(self._torn).value()[0]
        discrete_state.set_value(self._torn, [max(torn, float(magnitude.sum() > p.tear_force))])

    def _calc_state(self, context, output):
        f, _ = self.bond_forces(context)
        damage = context.get_discrete_state(self._damage).value()
        output.SetFromVector([np.mean(damage >= 1.0), context.get_discrete_state(self._torn).value()[0],
                              np.linalg.norm(f, axis=1).sum()])
