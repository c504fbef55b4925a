"""Net contact force between pairs of bodies, from the plant's contact results (ground truth
for success tests — never what a policy sees)."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import LeafSystem


class ObjectContactForces(LeafSystem):
    """For each pair (A, B): the total contact force on body A from body B, world frame.

    .. pydrake_system::

        name: ObjectContactForces
        input_ports:
        - contact_results
        output_ports:
        - forces

    ``forces`` is (3·P,) ``[f_0, f_1, …]`` for the P pairs in the order given. Hydroelastic
    and point contacts are both counted.
    """

    def __init__(self, plant, pairs, name: str = "object_contact_forces"):
        super().__init__()
        self.set_name(name)
        self._pairs = [(int(a.index()), int(b.index())) for a, b in pairs]
        self._body_of_geometry = {}
        for a, b in pairs:
            for body in (a, b):
                for g in plant.GetCollisionGeometriesForBody(body):
                    self._body_of_geometry[g] = int(body.index())
        self._results = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        self.DeclareVectorOutputPort("forces", 3 * len(self._pairs), self._calc,
                                     {self._results.ticket()})

    def _calc(self, context, output):
        results = self._results.Eval(context)
        on = {}  # (receiving body, other body) -> force
        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            m = self._body_of_geometry.get(surface.id_M())
            n = self._body_of_geometry.get(surface.id_N())
            if m is None or n is None:
                continue
            f = info.F_Ac_W().translational()  # on the body of geometry M
            on[(m, n)] = on.get((m, n), 0.0) + f
            on[(n, m)] = on.get((n, m), 0.0) - f
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            a, b = int(info.bodyA_index()), int(info.bodyB_index())
            f = info.contact_force()  # on body B
            on[(b, a)] = on.get((b, a), 0.0) + f
            on[(a, b)] = on.get((a, b), 0.0) - f
        output.SetFromVector(np.concatenate(
            [np.zeros(3) + on.get(pair, 0.0) for pair in self._pairs]) if self._pairs else [])
