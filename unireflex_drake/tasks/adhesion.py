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
from pydrake.systems.framework import LeafSystem

from ..kernels.bonds import body_wrenches, bond_forces, damage_step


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
    """Bonds between free bodies A and B of a plant (see the module docstring).

    .. pydrake_system::

        name: Adhesion
        input_ports:
        - A_state
        - B_state
        output_ports:
        - generalized_forces
        - state

    ``A_state``, ``B_state`` (13 each): the bodies' free-joint states (the state ports of their
    model instances, ``model_instances``: quaternion, position, angular and translational
    velocity; ``kernels/bonds.py``).
    ``generalized_forces`` (the plant's nv): the bonds' pull on both bodies, for the plant's
    ``applied_generalized_force`` input (a vector: no list of spatial forces built per step);
    ``state`` (3,): [fraction of bonds broken, torn flag, total intact bond force [N]].
    Discrete state: the damage of each bond (≥ 1 = broken) and the torn flag.
    """

    def __init__(self, plant, body_A, body_B, points_A, anchors_B, params: AdhesionParams,
                 name: str = "adhesion"):
        super().__init__()
        self.set_name(name)
        params.__post_init__()
        self._p = params
        for body in (body_A, body_B):
            instance = body.model_instance()
            if not body.is_floating_base_body() or (plant.num_positions(instance), plant.num_velocities(
                    instance)) != (7, 6):
                raise ValueError(f"adhesion: body {body.name()!r} must be the one free body of "
                                 f"its model instance")
        # Whose state ports feed A_state and B_state (constants of the construction).
        self.model_instances = (body_A.model_instance(), body_B.model_instance())
        self._velocity_starts = (body_A.floating_velocities_start_in_v(),
                                 body_B.floating_velocities_start_in_v())
        self._points = np.ascontiguousarray(np.asarray(points_A, float).reshape(-1, 3))
        self._anchors = np.ascontiguousarray(np.asarray(anchors_B, float).reshape(-1, 3))
        if self._points.shape != self._anchors.shape:
            raise ValueError(f"adhesion: {len(self._points)} points on A but {len(self._anchors)} "
                             f"anchors on B")
        m = len(self._points)
        self._A_state = self.DeclareVectorInputPort("A_state", 13)
        self._B_state = self.DeclareVectorInputPort("B_state", 13)
        self._damage = self.DeclareDiscreteState(m)
        self._torn = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(params.period, 0.0, self._update)
        self.DeclareVectorOutputPort("generalized_forces", plant.num_velocities(),
                                     self._calc_generalized_forces)
        self.DeclareVectorOutputPort("state", 3, self._calc_state)

    def bond_forces(self, context) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) force of each bond on A (world; zero when broken) and (M, 3) p_i − p_Ao."""
        m = len(self._points)
        f, r_A = np.empty((m, 3)), np.empty((m, 3))
        bond_forces(self._points, self._anchors, self._A_state.Eval(context),
                    self._B_state.Eval(context), self._p.stiffness, self._p.damping,
                    context.get_discrete_state(self._damage).get_value(), f, r_A)
        return f, r_A

    def body_wrenches(self, context) -> np.ndarray:
        """(2, 6): the bonds' spatial force [τ; f] on A and on B about each one's origin, world."""
        f, r_A = self.bond_forces(context)
        out = np.empty((2, 6))
        body_wrenches(f, r_A, self._A_state.Eval(context)[4:7], self._B_state.Eval(context)[4:7],
                      out)
        return out

    def _calc_generalized_forces(self, context, output):
        wrenches = self.body_wrenches(context)
        value = output.get_mutable_value()
        value[:] = 0.0
        for start, wrench in zip(self._velocity_starts, wrenches):
            value[start:start + 6] += wrench

    def _update(self, context, discrete_state):
        f, _ = self.bond_forces(context)
        p = self._p
        total = damage_step(f, context.get_discrete_state(self._damage).get_value(), p.period,
                            p.yield_force, p.yield_time,
                            discrete_state.get_mutable_vector(self._damage).get_mutable_value())
        torn = context.get_discrete_state(self._torn).get_value()[0]
        discrete_state.get_mutable_vector(self._torn).SetAtIndex(
            0, max(torn, float(total > p.tear_force)))

    def _calc_state(self, context, output):
        f, _ = self.bond_forces(context)
        damage = context.get_discrete_state(self._damage).value()
        output.SetFromVector([np.mean(damage >= 1.0), context.get_discrete_state(self._torn).value()[0],
                              np.linalg.norm(f, axis=1).sum()])
