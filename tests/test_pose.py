"""pose.interpolate_pose: the position on the line, the rotation on the geodesic (slerp)."""

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from unireflex_drake.pose import interpolate_pose, pose_from_transform, rotation_from_6d

R_A = RotationMatrix(RollPitchYaw(0.3, -0.2, 1.0))
AXIS = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])  # in a's frame


@pytest.mark.parametrize("angle", [0.0, 1e-8, 0.2, 2.0, 3.1])
@pytest.mark.parametrize("s", [0.0, 0.25, 0.7, 1.0])
def test_the_rotation_turns_a_fraction_s_of_the_way_about_the_relative_axis(angle, s):
    a = pose_from_transform(RigidTransform(R_A, [0.1, -0.2, 0.3]))
    R_B = R_A.multiply(RotationMatrix(AngleAxis(angle, AXIS)))
    b = pose_from_transform(RigidTransform(R_B, [1.1, 0.8, -0.7]))
    pose = interpolate_pose(a, b, s)
    expected = R_A.multiply(RotationMatrix(AngleAxis(s * angle, AXIS))).matrix()
    np.testing.assert_allclose(rotation_from_6d(pose[3:]), expected, atol=1e-12)
    np.testing.assert_allclose(pose[:3], [0.1 + s, -0.2 + s, 0.3 - s], atol=1e-15)
    # the result is itself a rotation's two columns: unit, orthogonal
    assert np.linalg.norm(pose[3:6]) == pytest.approx(1.0) and abs(pose[3:6] @ pose[6:]) < 1e-12


def test_unnormalised_rotations_are_orthonormalised_first():
    a = pose_from_transform(RigidTransform(R_A, [0, 0, 0]))
    b = pose_from_transform(RigidTransform(R_A.multiply(RotationMatrix(AngleAxis(0.4, AXIS))), [0, 0, 0]))
    scaled = a.copy()
    scaled[3:6] *= 3.0
    scaled[6:] += 0.5 * a[3:6]  # not orthogonal: Gram-Schmidt removes it
    np.testing.assert_allclose(interpolate_pose(scaled, b, 0.5), interpolate_pose(a, b, 0.5), atol=1e-12)


def test_half_a_turn_apart_keeps_the_first_rotation_and_degenerate_input_raises():
    a = pose_from_transform(RigidTransform(R_A, [0, 0, 0]))
    b = pose_from_transform(RigidTransform(R_A.multiply(RotationMatrix(AngleAxis(np.pi, AXIS))), [0, 0, 1]))
    pose = interpolate_pose(a, b, 0.5)
    np.testing.assert_allclose(pose[3:], a[3:], atol=1e-12)
    assert pose[2] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="zero first column"):
        interpolate_pose(np.zeros(9), b, 0.5)
