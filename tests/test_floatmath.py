"""The float-specialised math of the control loop (``dt2c_drake.floatmath``) against Drake
and scipy."""

import math
import sys

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw
from scipy.spatial.transform import Rotation

from dt2c_drake.floatmath import (
    all_finite,
    axis_angle,
    cross,
    mat_vec,
    norm,
    quaternion,
    rigid_inverse,
)

rotation_vectors = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(
    lambda v: np.linalg.norm(v) > 1e-6)


@settings(max_examples=200, deadline=None)
@given(axis=rotation_vectors, angle=st.floats(0.0, math.pi),
       scale=st.sampled_from([1.0, 1e-9, 0.0]), near_pi=st.booleans())
def test_axis_angle_matches_eigen_angle_axis(axis, angle, scale, near_pi):
    """theta in [0, pi] and theta u as Eigen's AngleAxis, also at and near 0 and pi."""
    angle = math.pi - 1e-9 * angle if near_pi else angle * scale
    # Eigen's AngleAxis (the reference) refuses the axis of a rotation by a subnormal angle
    assume(angle == 0.0 or angle >= sys.float_info.min)
    R = Rotation.from_rotvec(angle * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()
    expected = AngleAxis(R)
    theta, u = axis_angle(R.tolist())
    assert 0.0 <= theta <= math.pi
    assert theta == pytest.approx(expected.angle(), abs=1e-12)
    assert np.linalg.norm(u) == pytest.approx(1.0)
    np.testing.assert_allclose(theta * np.array(u), expected.angle() * expected.axis(),
                               atol=1e-12)
    assert axis_angle(R)[0] == theta  # numpy rows work too


@settings(max_examples=200, deadline=None)
@given(axis=rotation_vectors, angle=st.floats(0.0, math.pi), near_pi=st.booleans())
def test_quaternion_is_the_rotations_unit_quaternion(axis, angle, near_pi):
    angle = math.pi - 1e-9 * angle if near_pi else angle
    rotation = Rotation.from_rotvec(angle * np.asarray(axis) / np.linalg.norm(axis))
    w, x, y, z = quaternion(rotation.as_matrix().tolist())
    expected = rotation.as_quat()  # x, y, z, w
    sign = 1.0 if np.dot([x, y, z, w], expected) > 0.0 else -1.0  # q and -q: same rotation
    np.testing.assert_allclose(sign * np.array([x, y, z, w]), expected, atol=1e-12)


def test_axis_angle_of_the_identity_is_zero_about_x():
    assert axis_angle(np.eye(3).tolist()) == (0.0, (1.0, 0.0, 0.0))


def test_mat_vec_cross_norm_and_all_finite():
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    v = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(mat_vec(R.tolist(), v.tolist()), R @ v, atol=1e-15)
    w = np.array([0.3, 0.7, -1.1])
    np.testing.assert_array_equal(cross(v.tolist(), w.tolist()), np.cross(v, w))
    assert norm(v.tolist()) == pytest.approx(np.linalg.norm(v), rel=1e-15)
    assert all_finite(np.arange(9.0))
    with np.errstate(over="ignore"):  # the sum overflows: the exact test decides
        assert all_finite(np.array([1e308, 1e308]))
    for bad in (np.nan, np.inf, -np.inf):
        assert not all_finite(np.array([0.0, bad, 1.0]))




@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6))
def test_rigid_inverse_is_drakes(pose):
    X = RigidTransform(RollPitchYaw(*pose[:3]), pose[3:]).GetAsMatrix4()
    np.testing.assert_allclose(rigid_inverse(X), RigidTransform(X).inverse().GetAsMatrix4(),
                               atol=1e-14)
