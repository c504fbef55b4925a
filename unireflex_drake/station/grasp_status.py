"""Whether each hand holds something: the gripper's own sensing (a closed gripper with an object
between its fingers), part of what the slow policy observes."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem


class GraspStatus(LeafSystem):
    """Holds, per arm, 1.0 while the arm's grasp is closed, else 0.0 (left, right).

    .. pydrake_system::

        name: GraspStatus
        output_ports:
        - grasp_status

    ``grasp_status`` is (2,). The values live in the Context's discrete state, with no update
    event: ``BimanualStation.set_grasp`` writes them together with the weld constraint, so the
    status always mirrors the constraints (it is never computed from anything else). A new
    Context holds `initial` (the layout's start status).
    """

    def __init__(self, initial, name: str = "grasp_status"):
        super().__init__()
        self.set_name(name)
        initial = np.asarray(initial, float)
        if initial.shape != (2,) or not np.isin(initial, (0.0, 1.0)).all():
            raise ValueError(f"initial grasp status must be (2,) of 0/1, got {initial.tolist()}")
        self._status = self.DeclareDiscreteState(initial)
        self.DeclareStateOutputPort("grasp_status", self._status)

    def set_held(self, context, arm_index: int, held: bool) -> None:
        """Writes the status of arm `arm_index` (0 left, 1 right) in this system's `context`."""
        context.get_mutable_discrete_state(self._status).SetAtIndex(arm_index, float(held))
