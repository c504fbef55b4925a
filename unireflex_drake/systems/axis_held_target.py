"""The pose target held at the hand along a push direction: force control along one axis.

Table 2's ``manual`` schedule, and so the DAgger expert, on a task whose script says so
(``TeleopScript.hold_axis_at_hand``: Plug Charger's insertion). Under the VIC's spring a chunk
target deeper than the hand presses with K·depth on top of F_ref — on a socket's face that is
17–21 N whose friction pins the plug beside the hole (issue 15's Plug trace). Holding the
target's component along the push direction at the hand wherever it is deeper leaves the press
to F_ref alone (hybrid force/position control: the spring keeps the other two axes and the
orientation, and a target that pulls the hand back is kept as it is).
"""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..pose import POSE_DIM


def axis_held_offset(target: np.ndarray, hand: np.ndarray, push: np.ndarray) -> np.ndarray:
    """(…, 3) Δx = max(d, 0)·push, d = (target − hand)·push: target − [Δx; 0] is held at the hand
    along the unit `push` (3,) where it is deeper (`target`, `hand` (…, POSE_DIM) or (…, 3): only
    their positions are read)."""
    return _offset(np.asarray(target, float), np.asarray(hand, float), _unit(push))


def _unit(push) -> np.ndarray:
    push = np.asarray(push, float)
    if push.shape != (3,) or not np.isclose(np.linalg.norm(push), 1.0):
        raise ValueError(f"push must be a unit (3,) direction, got {push!r}")
    return push


def _offset(target: np.ndarray, hand: np.ndarray, push: np.ndarray) -> np.ndarray:
    depth = np.einsum("...i,i->...", target[..., :3] - hand[..., :3], push)
    return np.maximum(depth, 0.0)[..., None] * push


class AxisHeldTarget(LeafSystem):
    """``target`` with its position moved back to the hand along `push` where it is deeper.

    .. pydrake_system::

        name: AxisHeldTarget
        input_ports:
        - target
        - tcp_pose
        output_ports:
        - target

    Ports are POSE_DIM poses ([position; 6D rotation]); stateless, direct feedthrough."""

    def __init__(self, push: np.ndarray):
        super().__init__()
        self._push = _unit(push)  # validated once, not per step
        self._target = self.DeclareVectorInputPort("target", POSE_DIM)
        self._hand = self.DeclareVectorInputPort("tcp_pose", POSE_DIM)
        self.DeclareVectorOutputPort("target", POSE_DIM, self._calc)

    def _calc(self, context, output: BasicVector) -> None:
        target = self._target.Eval(context).copy()
        target[:3] -= _offset(target, self._hand.Eval(context), self._push)
        output.SetFromVector(target)
