"""Forward and inverse kinematics of the twist-tilt arm (docs/conventions.md; dissertation eq. 4.1, 4.9)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import oracles
import twisttilt
from twisttilt import kinematics as K
from twisttilt.kinematics import (
    LIMIT_TOL_RAD,
    LOCK_EPS_RAD,
    ik_supported,
    inverse_kinematics,
    inverse_kinematics_B,
    thrust_direction,
    thrust_vectors_B,
)
from twisttilt.rotations import axis_rotation

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True)
Z = np.array([0.0, 0.0, 1.0])
angle = st.floats(-2 * np.pi, 2 * np.pi, allow_nan=False)


@pytest.fixture(scope="module")
def arms():
    return twisttilt.load_vehicle().arrays()


def _limits(arms):
    return {"lower_rad": arms.lower_rad, "upper_rad": arms.upper_rad}


def _chain_reference(axes, angles):
    """t = R_a1(θ1) R_a2(θ2) … ẑ with rotations.axis_rotation: the trusted reference."""
    R = np.eye(3)
    for a, th in zip(axes, angles, strict=True):
        R = R @ axis_rotation(a, th)
    return R @ Z


# ---------------------------------------------------------------------------------------------- FK


@SETTINGS
@given(alpha=angle, beta=angle)
def test_thrust_direction_matches_closed_form_and_rotation_product(alpha, beta):
    t = thrust_direction(np.array([alpha, beta]))
    closed = np.array([np.sin(beta), -np.sin(alpha) * np.cos(beta), np.cos(alpha) * np.cos(beta)])
    np.testing.assert_allclose(t, closed, rtol=0, atol=2e-15)
    ref = axis_rotation("x", alpha) @ axis_rotation("y", beta) @ Z
    np.testing.assert_allclose(t, ref, rtol=0, atol=2e-15)
    assert abs(np.linalg.norm(t) - 1.0) < 2e-15


def test_thrust_direction_general_chain_and_batch():
    rng = np.random.default_rng(1)
    for axes in [("z", "x", "y"), ("y", "x"), ("x",), ("y", "z", "x", "y")]:
        j = rng.uniform(-np.pi, np.pi, size=(5, 3, len(axes)))
        t = thrust_direction(j, joint_axes=axes)
        assert t.shape == (5, 3, 3)
        ref = np.array([[_chain_reference(axes, j[a, b]) for b in range(3)] for a in range(5)])
        np.testing.assert_allclose(t, ref, rtol=0, atol=1e-14)
    # An empty chain (fixed-tilt arm) points along z for any batch shape.
    t = thrust_direction(np.zeros((4, 2, 0)), joint_axes=())
    np.testing.assert_array_equal(t, np.broadcast_to(Z, (4, 2, 3)))
    with pytest.raises(ValueError, match="last axis"):
        thrust_direction(np.zeros(3), joint_axes=("x", "y"))


def test_thrust_vectors_B_is_eq_4_9(arms):
    rng = np.random.default_rng(2)
    j = rng.uniform(-np.pi, np.pi, size=(6, 4, 2))
    w = rng.uniform(0, 550, size=(6, 4))
    q = thrust_vectors_B(j, w, arms=arms)
    for b in range(6):
        for i in range(4):
            ref = w[b, i] ** 2 * arms.R_BA[i] @ _chain_reference(("x", "y"), j[b, i])
            np.testing.assert_allclose(q[b, i], ref, rtol=1e-14, atol=1e-9)
    # Hover posture: every arm thrusts straight up in B.
    np.testing.assert_allclose(
        thrust_vectors_B(np.zeros((4, 2)), np.full(4, 400.0), arms=arms), np.tile([0, 0, 400.0**2], (4, 1)),
        atol=1e-9,
    )


# ---------------------------------------------------------------------------------------------- IK∘FK


def _direction(x, y, z):
    v = np.array([x, y, z])
    return v / np.linalg.norm(v)


unit = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 3).filter(lambda v: np.linalg.norm(v) > 1e-3)


@SETTINGS
@given(v=unit, log_mag=st.floats(-3, 6), prev=st.tuples(*[st.floats(-np.pi, np.pi)] * 8))
def test_ik_inverts_fk_on_random_directions(arms, v, log_mag, prev):
    mag = 10.0**log_mag
    q = np.tile(_direction(*v) * mag, (4, 1))  # the same q_A on the four arms, each with its own prev
    prev = np.reshape(prev, (4, 2))
    joint, omega = inverse_kinematics(q, prev, **_limits(arms))
    np.testing.assert_allclose(omega, np.sqrt(mag), rtol=1e-13)
    q_fk = thrust_direction(joint) * (omega**2)[:, None]
    # Exact, unless the previous α already reaches q to within LOCK_EPS_RAD: then α is held (snapped) and
    # the direction error is below LOCK_EPS_RAD.
    a_p = prev[:, 0]
    snap = np.abs(np.cos(a_p) * q[:, 1] + np.sin(a_p) * q[:, 2]) <= 1.01 * LOCK_EPS_RAD * mag
    # A candidate up to LIMIT_TOL_RAD outside a joint limit counts as inside and is clamped onto it, which
    # turns the direction by at most that angle (e.g. β = −π − 1e-12 clamped to −π).
    at_limit = np.any((joint == arms.lower_rad) | (joint == arms.upper_rad), axis=-1)
    tol = np.where(snap, 1.01 * LOCK_EPS_RAD, np.where(at_limit, 1.01 * LIMIT_TOL_RAD, 1e-12))
    err = np.linalg.norm(q_fk - q, axis=-1)
    assert np.all(err <= tol * mag)
    assert np.all(joint >= arms.lower_rad) and np.all(joint <= arms.upper_rad)


@SETTINGS
@given(
    log_delta=st.floats(-9, -3),
    gamma=st.floats(0, 2 * np.pi),
    sign=st.sampled_from([-1.0, 1.0]),
    prev=st.tuples(*[st.floats(-np.pi, np.pi)] * 2),
)
def test_ik_inverts_fk_near_gimbal_lock(arms, log_delta, gamma, sign, prev):
    """Directions 1e-9 … 1e-3 rad from the α axis (t_x → ±1) are still reproduced to ~LOCK_EPS_RAD."""
    d = 10.0**log_delta
    t = np.array([sign * np.cos(d), np.sin(d) * np.cos(gamma), np.sin(d) * np.sin(gamma)])
    q = 2.5e4 * t
    lim = {"lower_rad": arms.lower_rad[:1], "upper_rad": arms.upper_rad[:1]}
    joint, omega = inverse_kinematics(q[None], np.array([prev]), **lim)
    np.testing.assert_allclose(omega, np.sqrt(2.5e4), rtol=1e-13)
    err = np.linalg.norm(thrust_direction(joint[0]) - t)
    assert err <= 1.5 * LOCK_EPS_RAD
    assert np.all(np.isfinite(joint))


@pytest.mark.parametrize("noise", [0.0, 1e-17, -3e-16])
def test_ik_at_gimbal_lock_holds_alpha(arms, noise):
    prev = np.array([[0.3, 0.1], [-0.7, 2.0], [2.5, -1.0], [-3.0, 0.0]])
    q = np.array([[1.0, noise, 0.0], [-1.0, 0.0, noise], [2.0, noise, noise], [-5.0, noise, -noise]])
    joint, omega = inverse_kinematics(q, prev, **_limits(arms))
    np.testing.assert_allclose(joint[:, 0], prev[:, 0], rtol=0, atol=1e-15)  # α holds its last value
    np.testing.assert_allclose(joint[:, 1], np.sign(q[:, 0]) * np.pi / 2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(thrust_direction(joint) * (omega**2)[:, None], q, atol=1e-14)


def test_ik_zero_thrust_holds_previous_angles(arms):
    prev = np.array([[0.3, -0.2], [1.0, 2.0], [-2.0, 0.5], [3.0, -3.0]])
    for q in [np.zeros((4, 3)), np.full((4, 3), 1e-12), np.array([[0.0, -0.0, 0.0]] * 4)]:
        joint, omega = inverse_kinematics(q, prev, **_limits(arms))
        np.testing.assert_array_equal(joint, prev)
        np.testing.assert_array_equal(omega, 0.0)
    # A previous angle outside the limits is clamped onto them, never returned outside.
    joint, omega = inverse_kinematics(np.zeros((4, 3)), np.array([[4.0, -7.0]] * 4), **_limits(arms))
    np.testing.assert_array_equal(joint, [[np.pi, -np.pi]] * 4)


def test_ik_outputs_are_always_finite(arms):
    q = np.array([[0, 0, 0], [1e150, -1e150, 1e150], [1e-300, 0, 0], [-1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    prev = np.array([[10, -10], [0, 0], [np.pi, np.pi], [-np.pi, -np.pi], [0, 0], [1e3, 1e3]], float)
    joint, omega = inverse_kinematics(q[:, None], prev[:, None], **_limits(arms))
    assert np.all(np.isfinite(joint)) and np.all(np.isfinite(omega))
    assert np.all(joint >= -np.pi) and np.all(joint <= np.pi)


# ---------------------------------------------------------------------------------------------- continuity


def _follow(q_path, prev0, lower, upper):
    """Feed each IK output back as the next prev; return the joint path (N, 2)."""
    prev = np.asarray(prev0, float)[None]
    out = []
    for q in q_path:
        joint, _ = inverse_kinematics(q[None], prev, lower_rad=lower, upper_rad=upper)
        prev = joint
        out.append(joint[0])
    return np.array(out)


@pytest.mark.parametrize("a", [0.0, 0.4, -1.2, 2.9])
def test_ik_is_continuous_through_gimbal_lock(arms, a):
    """Great circles through the α axis, t(s) = (sin s, −sin a cos s, cos a cos s), s ∈ [0, π]."""
    s = np.linspace(0.0, np.pi, 1501)
    h = s[1] - s[0]
    t = np.stack([np.sin(s), -np.sin(a) * np.cos(s), np.cos(a) * np.cos(s)], -1)
    joints = _follow(t, [a, 0.0], arms.lower_rad[:1], arms.upper_rad[:1])
    steps = np.linalg.norm(np.diff(joints, axis=0), axis=-1)
    assert steps.max() <= 1.5 * h
    np.testing.assert_allclose(thrust_direction(joints), t, atol=1e-12)
    np.testing.assert_allclose(joints[:, 0], a, atol=1e-12)  # α never moves: β alone sweeps 0 → π
    np.testing.assert_allclose(joints[-1, 1], np.pi, atol=1e-12)


def test_ik_follows_a_smooth_joint_path_through_gimbal_lock(arms):
    """α(s) changes while β(s) crosses π/2: the IK follows the path with steps of the path's own size."""
    s = np.linspace(0.0, np.pi, 2001)
    path = np.stack([0.5 + 0.8 * np.sin(2 * s), s], -1)
    t = thrust_direction(path)
    joints = _follow(t, path[0], arms.lower_rad[:1], arms.upper_rad[:1])
    path_step = np.linalg.norm(np.diff(path, axis=0), axis=-1).max()
    assert np.linalg.norm(np.diff(joints, axis=0), axis=-1).max() <= 3 * path_step
    np.testing.assert_allclose(thrust_direction(joints), t, atol=1e-12)
    lock = np.abs(np.cos(path[:, 1])) < 1e-12  # the sample exactly at β = π/2: α undefined, held
    assert lock.sum() == 1
    np.testing.assert_allclose(joints[~lock], path[~lock], atol=1e-9)
    np.testing.assert_array_equal(joints[1:][lock[1:], 0], joints[:-1][lock[1:], 0])


@pytest.mark.parametrize("which", ["alpha", "beta"])
def test_ik_is_continuous_through_the_180_degree_wrap(which):
    """With joints free over ±3π the IK never takes the atan2 cut at ±180°: α (or β) just keeps turning."""
    s = np.linspace(0.0, 2.5 * np.pi, 3001)
    h = s[1] - s[0]
    zero = np.zeros_like(s)
    if which == "alpha":  # t = Rx(s) ẑ
        t = np.stack([zero, -np.sin(s), np.cos(s)], -1)
    else:  # t = Ry(s) ẑ, through gimbal lock at π/2 and 3π/2 as well
        t = np.stack([np.sin(s), zero, np.cos(s)], -1)
    lim = np.full((1, 2), 3 * np.pi)
    joints = _follow(t, [0.0, 0.0], -lim, lim)
    assert np.linalg.norm(np.diff(joints, axis=0), axis=-1).max() <= 1.5 * h
    np.testing.assert_allclose(thrust_direction(joints), t, atol=1e-12)
    k = 0 if which == "alpha" else 1
    np.testing.assert_allclose(joints[:, k], s, atol=1e-9)
    np.testing.assert_allclose(joints[:, 1 - k], 0.0, atol=1e-9)


def test_ik_reconfigures_once_at_a_180_degree_limit(arms):
    """With the vehicle's ±180° limits, α cannot pass π: one forced reconfiguration, inside the limits."""
    s = np.linspace(0.0, 2 * np.pi, 2001)
    h = s[1] - s[0]
    t = np.stack([np.zeros_like(s), -np.sin(s), np.cos(s)], -1)
    joints = _follow(t, [0.0, 0.0], arms.lower_rad[:1], arms.upper_rad[:1])
    steps = np.linalg.norm(np.diff(joints, axis=0), axis=-1)
    assert np.sum(steps > 1.5 * h) == 1
    assert np.all(np.abs(joints) <= np.pi)
    np.testing.assert_allclose(thrust_direction(joints), t, atol=1e-12)


# ---------------------------------------------------------------------------------------------- limits


def test_ik_respects_joint_limits_and_clamps_when_unreachable():
    lower, upper = np.array([[-0.5, -0.5]]), np.array([[0.5, 0.5]])
    # Reachable: inside the limits, exact.
    t = thrust_direction(np.array([0.3, -0.2]))
    joint, _ = inverse_kinematics(t[None], np.zeros((1, 2)), lower_rad=lower, upper_rad=upper)
    np.testing.assert_allclose(joint, [[0.3, -0.2]], atol=1e-14)
    # Unreachable (α = 1): the nearest candidate (α = 1, β = 0) is clamped to α = 0.5.
    t = thrust_direction(np.array([1.0, 0.0]))
    joint, _ = inverse_kinematics(t[None], np.zeros((1, 2)), lower_rad=lower, upper_rad=upper)
    np.testing.assert_allclose(joint, [[0.5, 0.0]], atol=1e-14)
    # Only branch 2 lies inside: β ∈ [1, 4] excludes β1 = 0.5, β2 = π − 0.5 is inside.
    lower, upper = np.array([[-np.pi, 1.0]]), np.array([[np.pi, 4.0]])
    t = thrust_direction(np.array([0.7, 0.5]))
    joint, _ = inverse_kinematics(t[None], np.array([[0.7, 0.5]]), lower_rad=lower, upper_rad=upper)
    np.testing.assert_allclose(joint, [[0.7 - np.pi, np.pi - 0.5]], atol=1e-14)
    np.testing.assert_allclose(thrust_direction(joint[0]), t, atol=1e-14)


def test_ik_other_chains_are_not_implemented(arms):
    assert ik_supported(("x", "y")) and not ik_supported(("y", "x")) and not ik_supported(())
    with pytest.raises(NotImplementedError, match="x', 'y'"):
        inverse_kinematics(np.ones((4, 3)), np.zeros((4, 2)), **_limits(arms), joint_axes=("y", "x"))
    with pytest.raises(NotImplementedError):
        other = dataclasses.replace(arms, joint_axes=("x",))
        inverse_kinematics_B(np.ones((4, 3)), np.zeros((4, 2)), arms=other)


def test_ik_in_body_frame_reproduces_q_B(arms):
    rng = np.random.default_rng(3)
    q_B = rng.normal(size=(50, 4, 3)) * 1e5
    joint, omega = inverse_kinematics_B(q_B, np.zeros((50, 4, 2)), arms=arms)
    np.testing.assert_allclose(thrust_vectors_B(joint, omega, arms=arms), q_B, rtol=0, atol=1e-9)


def test_ik_batch_equals_loop(arms):
    rng = np.random.default_rng(4)
    q = rng.normal(size=(7, 5, 4, 3)) * 1e4
    q[0, 0] = 0.0  # zero thrust
    q[1, 1, :, 1:] = 0.0  # exact gimbal lock
    prev = rng.uniform(-np.pi, np.pi, size=(7, 5, 4, 2))
    joint, omega = inverse_kinematics(q, prev, **_limits(arms))
    assert joint.shape == (7, 5, 4, 2) and omega.shape == (7, 5, 4)
    for a in range(7):
        for b in range(5):
            j1, w1 = inverse_kinematics(q[a, b], prev[a, b], **_limits(arms))
            np.testing.assert_array_equal(joint[a, b], j1)
            np.testing.assert_array_equal(omega[a, b], w1)


# ---------------------------------------------------------------------------------------------- compiled IK


@pytest.mark.parametrize("limited", [False, True], ids=["full range", "limited joints"])
@pytest.mark.parametrize("zero_eps", [K.ZERO_EPS_RAD2_S2, None], ids=["thrust", "unit directions"])
def test_the_compiled_ik_is_the_numpy_formulation_bit_for_bit(arms, limited, zero_eps):
    """kinematics.ik_xy (compiled kernels around NumPy's tan and arctan2) equals the plain NumPy IK it replaced."""
    rng = np.random.default_rng(11)
    q = rng.normal(size=(300, 4, 3)) * 10.0 ** rng.uniform(-6, 6, size=(300, 4, 1))
    q[0] = 0.0  # zero thrust
    q[1, :, 1:] = 0.0  # exact gimbal lock
    q[2, :, 1:] = rng.normal(size=(4, 2)) * 1e-17  # rounding noise at the lock
    q[3, :, 0] = 0.0  # β = 0
    q[4] = [[1e150, -1e150, 1e150], [1e-300, 0, 0], [-1, 0, 0], [0, 0, -1]]
    prev = rng.uniform(-4.0, 4.0, size=(300, 4, 2))  # some outside the limits
    prev[5] = np.pi
    lower, upper = (arms.lower_rad, arms.upper_rad) if not limited else (
        np.tile([-1.0, -2.0], (4, 1)), np.tile([1.2, 0.5], (4, 1)))
    limits = K.joint_limits(lower, upper)
    assert limits.full_range is not limited
    got = K.ik_xy(q, prev, limits, zero_eps)
    want = oracles.ik_xy(q, prev, limits, zero_eps)
    for g, w, name in zip(got, want, ("joint", "omega", "clamped"), strict=True):
        if w is None:
            assert g is None
        else:
            np.testing.assert_array_equal(g, w, err_msg=name)
    # broadcasting: one q for every prev, and one prev row for every q
    for qq, pp in ((q[:1], prev), (q, prev[:1]), (q[:, :1], prev[:, :1])):
        for g, w in zip(K.ik_xy(qq, pp, limits, zero_eps), oracles.ik_xy(qq, pp, limits, zero_eps), strict=True):
            if w is not None:
                np.testing.assert_array_equal(g, w)


@pytest.mark.parametrize("shape", [(4, 2), (1, 4, 2), (9, 4, 2), (2, 3, 4, 2)])
def test_thrust_vectors_are_their_numpy_formulation_bit_for_bit(vehicle, shape):
    """kinematics.thrust_vectors_B_xy (one compiled call) against the NumPy forward kinematics and block product,
    angles on ±π, 0 and gimbal lock included, and each one's sum against its arm's R_BA t ω² (the physics)."""
    import oracles
    from twisttilt.control.allocation import allocation_model
    from twisttilt.kinematics import thrust_direction, thrust_vectors_B_xy

    model = allocation_model(vehicle)
    rng = np.random.default_rng(3)
    j = rng.uniform(-np.pi, np.pi, shape)
    j.flat[:4] = (0.0, np.pi, -np.pi, 0.5 * np.pi)
    w2 = rng.uniform(0.0, 3e5, shape[:-1])
    got = thrust_vectors_B_xy(j, w2, model.R_BA_block_T)
    np.testing.assert_array_equal(got, oracles.thrust_vectors_B_xy(j, w2, model.R_BA_block_T))
    R_BA = np.stack([arm.R_BA for arm in vehicle.arms])
    want = np.einsum("aij,...aj->...ai", R_BA, thrust_direction(j)) * w2[..., None]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
