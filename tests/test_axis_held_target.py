"""AxisHeldTarget (the manual schedule's and the DAgger expert's target on an insertion): the
pose target held at the hand along the push where it is deeper, everything else as it was
(its place in Plug Charger's manual diagram: test_diagram.py)."""

import numpy as np
import pytest
from unireflex_drake.systems.axis_held_target import AxisHeldTarget, axis_held_offset

PUSH = np.array([0.0, -0.6, -0.8])


def _pose(position):
    return np.r_[position, 1, 0, 0, 0, 1, 0]


@pytest.mark.parametrize("depth, held", [(0.02, True), (-0.01, False), (0.0, False)])
def test_the_target_is_held_at_the_hand_only_where_it_is_deeper(depth, held):
    hand = np.array([0.5, 0.1, 0.2])
    across = np.array([0.003, 0.004, -0.003])  # ⟂ PUSH
    target = _pose(hand + depth * PUSH + across)
    system = AxisHeldTarget(PUSH)
    context = system.CreateDefaultContext()
    system.GetInputPort("target").FixValue(context, target)
    system.GetInputPort("tcp_pose").FixValue(context, _pose(hand))
    out = system.GetOutputPort("target").Eval(context)
    expected = hand + across + (0.0 if held else depth * PUSH)
    np.testing.assert_allclose(out[:3], expected, atol=1e-15)
    np.testing.assert_array_equal(out[3:], target[3:])  # the orientation is the chunk's
    np.testing.assert_allclose(axis_held_offset(target, _pose(hand), PUSH), max(depth, 0) * PUSH, atol=1e-15)


def test_a_push_that_is_not_a_unit_direction_is_refused():
    with pytest.raises(ValueError, match="unit"):
        AxisHeldTarget(2 * PUSH)
