"""Rotation helpers against SciPy's Rotation (a trusted second implementation)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from twisttilt.rotations import (
    axis_rotation,
    cross,
    euler_rates2body_rates,
    euler_zyx2mat,
    mat2euler_zyx,
    mat2quat_wxyz,
    quat_wxyz2mat,
    skew,
    vee,
)

finite = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(arrays(float, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_quaternion_matrix_round_trip_matches_scipy(q):
    q = q / np.linalg.norm(q)
    R = quat_wxyz2mat(q)
    np.testing.assert_allclose(R, Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix(), atol=1e-12)
    q2 = mat2quat_wxyz(R)
    assert abs(abs(np.dot(q, q2)) - 1) < 1e-10


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_euler_zyx_matches_scipy_intrinsic_ZYX(roll, pitch, yaw):
    R = euler_zyx2mat(np.array([roll, pitch, yaw]))
    np.testing.assert_allclose(R, Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(mat2euler_zyx(R), [roll, pitch, yaw], atol=1e-9)


def test_axis_rotations_and_skew():
    a = 0.7
    np.testing.assert_allclose(axis_rotation("x", a), Rotation.from_rotvec([a, 0, 0]).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(axis_rotation("y", a), Rotation.from_rotvec([0, a, 0]).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(axis_rotation("z", a), Rotation.from_rotvec([0, 0, a]).as_matrix(), atol=1e-15)
    rng = np.random.default_rng(0)
    v, w = rng.normal(size=(2, 5, 3))
    np.testing.assert_allclose(skew(v) @ w[..., None], np.cross(v, w)[..., None], atol=1e-14)
    np.testing.assert_allclose(cross(v, w), np.cross(v, w), atol=1e-14)
    np.testing.assert_allclose(vee(skew(v)), v)


def test_euler_rates_to_body_rates_matches_finite_difference():
    rpy = np.array([0.3, -0.4, 1.1])
    rate = np.array([0.2, -0.5, 0.7])
    h = 1e-6
    R0, R1 = euler_zyx2mat(rpy - h * rate), euler_zyx2mat(rpy + h * rate)
    # Ṙ = R [w]× → [w]× = Rᵀ Ṙ
    W = euler_zyx2mat(rpy).T @ (R1 - R0) / (2 * h)
    np.testing.assert_allclose(euler_rates2body_rates(rpy, rate), vee(W), atol=1e-8)


def test_mat2quat_handles_half_turns_and_returns_w_non_negative():
    rots = [Rotation.random(500, random_state=5),
            Rotation.from_rotvec(np.pi * Rotation.random(100, random_state=6).apply([1.0, 0, 0]))]
    for rot in rots:
        q = mat2quat_wxyz(rot.as_matrix())
        assert np.all(q[..., 0] >= 0)
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-14)
        np.testing.assert_allclose(quat_wxyz2mat(q), rot.as_matrix(), atol=1e-14)
