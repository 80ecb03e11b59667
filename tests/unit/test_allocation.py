"""Control allocation, 12-input and 6-input schemes (docs/conventions.md; dissertation eq. 5.7–5.17)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import twisttilt
from twisttilt.control.allocation import (
    LOCK_HOLD_COS,
    AllocationResult,
    _arrays,
    allocate_6,
    allocate_12,
    allocation_model,
    parallel_thrust_matrix,
    singular_blend_weight,
    wrench_matrix,
)
from twisttilt.control.qp_allocation import joint_rate_limits
from twisttilt.kinematics import thrust_direction, thrust_vectors_B
from twisttilt.rotations import cross

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True)


@pytest.fixture(scope="module")
def vehicle():
    return twisttilt.load_vehicle()


@pytest.fixture(scope="module")
def arms(vehicle):
    return vehicle.arrays()


@pytest.fixture(scope="module")
def model(vehicle):
    return allocation_model(vehicle)


@pytest.fixture(scope="module")
def damped(vehicle):
    """The dissertation's 6-input allocation: the damped solve alone through φ = π/2 (no blend)."""
    return allocation_model(vehicle, singular_blend_deg=None)


def _hover(vehicle):
    return np.array([0.0, 0.0, vehicle.mass_kg * vehicle.gravity_m_s2, 0.0, 0.0, 0.0])


def _wrench_of(result: AllocationResult, model) -> np.ndarray:
    """U produced by a result's joint angles and speeds, through FK (eq. 4.9) and W (eq. 5.8)."""
    q_B = thrust_vectors_B(result.joint_rad, result.omega_rad_s, arms=model.arms)
    return (model.W @ q_B.reshape(*q_B.shape[:-2], -1, 1))[..., 0]


def _spherical(phi, theta):
    return np.array([np.sin(phi) * np.cos(theta), np.sin(phi) * np.sin(theta), np.cos(phi)])


def _eq_5_15(Cp, Ct, D, phi, theta):
    """Eq. 5.15 exactly as printed in the dissertation (rows ρ, u_τx, u_τy, u_τz; columns ω1² … ω4²)."""
    cf, sf, ct, st_ = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    return np.array(
        [
            [Cp, Cp, Cp, Cp],
            [-Ct * ct * sf, Cp * D * cf + Ct * ct * sf, -Ct * ct * sf, -Cp * D * cf + Ct * ct * sf],
            [-Cp * D * cf - Ct * st_ * sf, Ct * st_ * sf, Cp * D * cf - Ct * st_ * sf, Ct * st_ * sf],
            [Cp * D * sf * st_ - Ct * ct, -Cp * D * sf * ct + Ct * cf, -Cp * D * sf * st_ - Ct * cf,
             Cp * D * sf * ct + Ct * cf],
        ]
    )


# ---------------------------------------------------------------------------------------------- W, W⁺


def test_wrench_matrix_is_built_from_geometry(vehicle, arms):
    """W q equals eq. 4.7–4.8 summed arm by arm, and J_i is eq. 5.9 with the (−1)^i drag sign."""
    W = wrench_matrix(vehicle)
    assert W.shape == (6, 12)
    np.testing.assert_array_equal(W, wrench_matrix(arms))
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4, 3)) * 1e5
    Cp, Ct = arms.thrust_coefficient_N_s2, arms.drag_coefficient_N_m_s2
    u_F = (Cp[:, None] * q).sum(0)
    u_tau = (Cp[:, None] * cross(arms.p_BA_m, q) - (arms.spin * Ct)[:, None] * q).sum(0)
    np.testing.assert_allclose(W @ q.ravel(), np.concatenate([u_F, u_tau]), rtol=1e-12, atol=1e-12)
    # Arms 1, 3 ccw (spin +1), 2, 4 cw: −spin_i = (−1)^i, so J_i = C_p [d_i]× + (−1)^i C_τ I (eq. 5.9).
    D = 0.66
    for i in range(1, 5):
        psi = (i - 1) * np.pi / 2
        d = D * np.array([np.cos(psi), np.sin(psi), 0.0])
        d_x = np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
        J = 8.3e-5 * d_x + (-1) ** i * 2.2e-6 * np.eye(3)
        np.testing.assert_allclose(W[3:, 3 * (i - 1) : 3 * i], J, rtol=0, atol=1e-18)
        np.testing.assert_array_equal(W[:3, 3 * (i - 1) : 3 * i], 8.3e-5 * np.eye(3))


def test_right_pseudo_inverse(model):
    W, Wp = model.W, model.W_pinv
    np.testing.assert_allclose(Wp, np.linalg.pinv(W), rtol=0, atol=1e-12 * np.abs(Wp).max())
    np.testing.assert_allclose(W @ Wp, np.eye(6), rtol=0, atol=1e-12)
    np.testing.assert_allclose(Wp, W.T @ np.linalg.inv(W @ W.T), rtol=0, atol=1e-12 * np.abs(Wp).max())


@SETTINGS
@given(U=st.tuples(*[st.floats(-100, 100)] * 6))
def test_W_times_pinv_reproduces_U(model, U):
    U = np.array(U)
    np.testing.assert_allclose(model.W @ (model.W_pinv @ U), U, rtol=0, atol=1e-9 * max(1.0, np.abs(U).max()))


@SETTINGS
@given(phi=st.floats(0, np.pi), theta=st.floats(-np.pi, np.pi), rho=st.floats(0.1, 100))
def test_pure_force_gives_equal_parallel_q(model, phi, theta, rho):
    """u_τ = 0: all arms get q_i = u_F / (4 C_p): no internal forces, for any direction of u_F."""
    u_F = rho * _spherical(phi, theta)
    q = (model.W_pinv @ np.concatenate([u_F, np.zeros(3)])).reshape(4, 3)
    np.testing.assert_allclose(q, np.tile(u_F / (4 * 8.3e-5), (4, 1)), rtol=0, atol=1e-9 * rho / 8.3e-5)
    res = allocate_12(np.concatenate([u_F, np.zeros(3)]), None, model=model)
    np.testing.assert_allclose(res.q_B, np.tile(u_F / (4 * 8.3e-5), (4, 1)), rtol=0, atol=1e-9 * rho / 8.3e-5)
    np.testing.assert_allclose(res.omega_rad_s, res.omega_rad_s[0], rtol=1e-12)


# ---------------------------------------------------------------------------------------------- 4×4 matrix


@SETTINGS
@given(
    phi=st.floats(0, np.pi),
    theta=st.floats(-np.pi, np.pi),
    w2=st.tuples(*[st.floats(0, 3e5)] * 4),
)
def test_parallel_matrix_equals_general_map(vehicle, model, phi, theta, w2):
    """Under the parallel constraint q_i = ω_i² n, W q = [C_p Σω² n; A(φ, θ)[1:] ω²] and A[0] ω² = |u_F|."""
    w2 = np.array(w2)
    n = _spherical(phi, theta)
    A = parallel_thrust_matrix(vehicle, phi, theta)
    U = model.W @ (w2[:, None] * n).ravel()
    scale = 8.3e-5 * max(1.0, w2.sum())
    np.testing.assert_allclose(U[:3], 8.3e-5 * w2.sum() * n, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(U[3:], A[1:] @ w2, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(A[0] @ w2, np.linalg.norm(U[:3]), rtol=0, atol=1e-12 * scale)


def test_parallel_matrix_vs_eq_5_15_as_printed(vehicle):
    """All entries match eq. 5.15 but row 4, column 1: printed C_τ cθ, derived C_τ cφ (a typo)."""
    Cp, Ct, D = 8.3e-5, 2.2e-6, 0.66
    rng = np.random.default_rng(1)
    phi, theta = rng.uniform(0, np.pi, 50), rng.uniform(-np.pi, np.pi, 50)
    A = parallel_thrust_matrix(vehicle, phi, theta)
    assert A.shape == (50, 4, 4)
    typo = np.zeros((4, 4), bool)
    typo[3, 0] = True
    for k in range(50):
        printed = _eq_5_15(Cp, Ct, D, phi[k], theta[k])
        np.testing.assert_allclose(A[k][~typo], printed[~typo], rtol=0, atol=1e-18)
        # The printed entry is wrong wherever cos θ ≠ cos φ …
        if abs(np.cos(theta[k]) - np.cos(phi[k])) > 0.05:
            assert abs(A[k, 3, 0] - printed[3, 0]) > 0.05 * Ct
        # … and right with cφ, as in columns 2–4 and in eq. 5.16–5.17.
        fixed = Cp * D * np.sin(phi[k]) * np.sin(theta[k]) - Ct * np.cos(phi[k])
        np.testing.assert_allclose(A[k, 3, 0], fixed, rtol=0, atol=1e-18)


def test_parallel_matrix_singular_forms_eq_5_16_and_5_17(vehicle):
    Cp, Ct, D = 8.3e-5, 2.2e-6, 0.66
    for theta in [0.0, 0.3, 1.0, -2.0, np.pi]:
        c, s = np.cos(theta), np.sin(theta)
        eq_5_16 = np.array(
            [[Cp] * 4, [-Ct * c, Ct * c, -Ct * c, Ct * c], [-Ct * s, Ct * s, -Ct * s, Ct * s],
             [Cp * D * s, -Cp * D * c, -Cp * D * s, Cp * D * c]]
        )
        A = parallel_thrust_matrix(vehicle, np.pi / 2, theta)
        np.testing.assert_allclose(A, eq_5_16, rtol=0, atol=1e-18)
    eq_5_17 = np.array([[Cp] * 4, [-Ct, Ct, -Ct, Ct], [0, 0, 0, 0], [0, -Cp * D, 0, Cp * D]])
    np.testing.assert_allclose(parallel_thrust_matrix(vehicle, np.pi / 2, 0.0), eq_5_17, rtol=0, atol=1e-18)


@pytest.mark.parametrize("theta", [0.0, 0.4, np.pi / 4, 2.0, -1.3])
def test_rank_3_only_at_phi_half_pi(vehicle, theta):
    def rank(phi):
        A = parallel_thrust_matrix(vehicle, phi, theta)
        return np.linalg.matrix_rank(A, tol=1e-9 * np.linalg.norm(A, 2))

    assert rank(np.pi / 2) == 3
    for phi in [0.0, 0.5, 1.3, np.pi / 2 - 0.05, np.pi / 2 + 0.05, 2.5, np.pi]:
        assert rank(phi) == 4


# ---------------------------------------------------------------------------------------------- 6-input


@pytest.mark.parametrize("theta", [0.0, 0.7, np.pi / 2, -2.5, np.pi])
def test_allocate_6_flags_the_singularity_and_stays_finite(damped, theta):
    model = damped
    n = _spherical(np.pi / 2, theta)  # force in the body xy-plane: φ = π/2 exactly
    for tau in [np.zeros(3), np.array([0.3, -0.2, 0.1]), np.array([0.0, 0.0, 5.0])]:
        res = allocate_6(np.concatenate([30.0 * n, tau]), np.zeros((4, 2)), model=model)
        assert res.singular
        for f in dataclasses.fields(res):
            assert np.all(np.isfinite(getattr(res, f.name)))
        np.testing.assert_allclose(res.phi_rad, np.pi / 2, atol=1e-15)
    # With u_τ = 0 the wanted wrench lies in the matrix's range and is still produced exactly.
    res = allocate_6(np.concatenate([30.0 * n, np.zeros(3)]), np.zeros((4, 2)), model=model)
    np.testing.assert_allclose(_wrench_of(res, model), np.concatenate([30.0 * n, np.zeros(3)]), atol=1e-9)
    # Away from φ = π/2 the flag is off.
    for phi in [0.0, 0.8, np.pi / 2 - 0.03, np.pi / 2 + 0.03, 3.0]:
        res = allocate_6(np.concatenate([30.0 * _spherical(phi, theta), np.zeros(3)]), None, model=model)
        assert not res.singular


def test_allocate_6_is_continuous_across_the_singularity(damped):
    """The damped solve fades the lost direction out: ω² stays finite and continuous as φ crosses π/2."""
    model = damped
    phis = np.linspace(np.pi / 2 - 0.05, np.pi / 2 + 0.05, 4001)
    u_F = 30.0 * np.stack([np.sin(phis), 0 * phis, np.cos(phis)], -1)
    U = np.concatenate([u_F, np.tile([0.1, 0.1, 0.05], (phis.size, 1))], -1)
    res = allocate_6(U, np.zeros((phis.size, 4, 2)), model=model)
    w2 = res.omega_rad_s**2
    assert np.all(np.isfinite(w2)) and res.singular.any() and not res.singular.all()
    assert np.abs(np.diff(w2, axis=0)).max() < 0.02 * 30.0 / (4 * 8.3e-5)


def test_singular_blend_weight_is_a_c1_step():
    inner, outer = np.radians(5.0), np.radians(25.0)
    d = np.radians(np.array([0.0, 4.9, 5.0, 15.0, 25.0, 30.0]))
    w = singular_blend_weight(np.pi / 2 + d, inner_rad=inner, outer_rad=outer)
    np.testing.assert_allclose(w, [1, 1, 1, 0.5, 0, 0], atol=1e-12)
    np.testing.assert_array_equal(w, singular_blend_weight(np.pi / 2 - d, inner_rad=inner, outer_rad=outer))
    h = 1e-7  # one-sided slopes at both ends of the band vanish (C¹)
    for edge in (inner, outer):
        for side in (-1, 1):
            slope = (singular_blend_weight(np.pi / 2 + edge + side * h, inner_rad=inner, outer_rad=outer)
                     - singular_blend_weight(np.pi / 2 + edge, inner_rad=inner, outer_rad=outer)) / h
            assert abs(slope) < 1e-5


@pytest.mark.parametrize("theta", [0.0, 0.7, np.pi / 2, -2.5])
def test_allocate_6_keeps_six_axes_through_the_singularity(model, damped, theta):
    """Issue 12: across φ = π/2 the blended 6-input allocation still produces the whole wrench (all six axes
    controllable, the map full rank in effect), where the damped solve gives up the lost torque axis."""
    tau = np.array([0.3, -0.2, 0.1])
    phis = np.radians(np.linspace(55.0, 125.0, 141))
    U = np.concatenate([30.0 * np.stack([_spherical(p, theta) for p in phis]), np.tile(tau, (phis.size, 1))], -1)
    res = allocate_6(U, np.zeros((phis.size, 4, 2)), model=model)
    for f in dataclasses.fields(res):
        assert np.all(np.isfinite(getattr(res, f.name)))
    assert not res.saturated.any()
    np.testing.assert_allclose(_wrench_of(res, model), U, rtol=0, atol=1e-9 * 30.0)
    near = np.abs(phis - np.pi / 2) < np.radians(25.0)
    np.testing.assert_array_equal(res.singular, near)
    # Outside the band the blend is not computed: the dissertation's allocation, to the bit.
    ref = allocate_6(U[~near], np.zeros((int((~near).sum()), 4, 2)), model=damped)
    np.testing.assert_array_equal(res.joint_rad[~near], ref.joint_rad)
    np.testing.assert_array_equal(res.omega_rad_s[~near], ref.omega_rad_s)
    # The damped solve alone misses the torque about the lost axis at φ = π/2.
    mid = int(np.argmin(np.abs(phis - np.pi / 2)))
    lost = allocate_6(U[mid], None, model=damped)
    assert np.abs(_wrench_of(lost, damped) - U[mid]).max() > 0.05


@pytest.mark.parametrize("theta", [0.0, 0.7, np.pi / 2])
def test_allocate_6_blend_is_continuous_along_a_slow_sweep(vehicle, theta):
    """As u_F turns through φ = π/2 (a slow pitch-over, 0.05° per 100 Hz call) with the previous joints fed back,
    every joint moves at most what its gearmotor reaches in one period, also where arms 1 and 3 pass their gimbal
    lock (θ = 0: thrust along their α axes, where the IK's α would swing by 140° within 1°); the wrench is exact
    on every call that no limit shaped, and close on those that the joint steps did. Within LOCK_HOLD_COS of a
    lock α's step fades to zero (held at the lock): those calls, and only those, may miss the wrench a little."""
    step = joint_rate_limits(vehicle) * 0.01
    model = allocation_model(vehicle, joint_step_rad=step)
    phis = np.radians(np.arange(40.0, 140.0, 0.05))
    prev = np.zeros((4, 2))
    joints, saturated, errors, in_band = [], [], [], []
    for p in phis:
        U = np.concatenate([30.0 * _spherical(p, theta), [0.05, 0.1, -0.05]])
        res = allocate_6(U, prev, model=model)
        in_band.append(np.abs(np.cos(prev[:, 1])).min() < LOCK_HOLD_COS)
        prev = res.joint_rad
        joints.append(prev)
        saturated.append(bool(res.saturated))
        errors.append(np.abs(_wrench_of(res, model) - U))
    dj = np.abs(np.diff(np.array(joints), axis=0))
    assert np.all(dj <= step * (1 + 1e-12))
    saturated, errors = np.array(saturated), np.array(errors)
    assert errors[~saturated].max() < 1e-12 * 30.0 * 100
    assert not (saturated & ~np.array(in_band)).any()  # no call outside an arm's lock band is shaped
    assert saturated.mean() < (0.25 if theta in (0.0, np.pi / 2) else 0.05)  # the ±10° band of 100° swept
    assert errors[:, :3].max() < 0.005 * 30.0 and errors[:, 3:].max() < 0.1


@SETTINGS
@given(
    rho=st.floats(20, 80),
    phi=st.floats(0, 1.2),
    theta=st.floats(-np.pi, np.pi),
    tau=st.tuples(*[st.floats(-0.5, 0.5)] * 3),
)
def test_allocate_6_reproduces_U(model, rho, phi, theta, tau):
    U = np.concatenate([rho * _spherical(phi, theta), tau])
    res = allocate_6(U, np.zeros((4, 2)), model=model)
    assume(not res.singular and not res.saturated)
    np.testing.assert_allclose(_wrench_of(res, model), U, rtol=0, atol=1e-9 * rho)
    np.testing.assert_allclose(res.q_B, thrust_vectors_B(res.joint_rad, res.omega_rad_s, arms=model.arms),
                               rtol=0, atol=1e-9 * np.abs(res.q_B).max())
    # All four thrusts along n = u_F / ρ, and (φ, θ) is eq. 5.13–5.14.
    np.testing.assert_allclose(
        (model.arms.R_BA @ thrust_direction(res.joint_rad)[..., None])[..., 0], np.tile(U[:3] / rho, (4, 1)),
        atol=1e-9,
    )
    np.testing.assert_allclose(res.phi_rad, np.arccos(U[2] / rho), atol=1e-7)
    if phi > 1e-6:
        np.testing.assert_allclose(np.cos(res.theta_rad - theta), 1.0, atol=1e-12)


def test_allocate_6_zero_wrench_and_saturation(model):
    prev = np.array([[0.1, -0.2], [0.3, 0.0], [0.0, 0.0], [-0.1, 0.1]])
    res = allocate_6(np.zeros(6), prev, model=model)
    np.testing.assert_array_equal(res.omega_rad_s, 0.0)
    assert not res.singular and not res.saturated and res.phi_rad == 0 and res.theta_rad == 0
    np.testing.assert_allclose(res.joint_rad, 0.0, atol=1e-15)  # n = ẑ at ρ → 0
    res = allocate_6(np.array([0, 0, 1e4, 0, 0, 0.0]), None, model=model)  # beyond 4 × 25 N
    assert res.saturated
    np.testing.assert_allclose(res.omega_rad_s, model.omega_max_rad_s)
    res = allocate_6(np.array([0, 0, 5.0, 0, 0, 3.0]), None, model=model)  # yaw needs ω² < 0 on two arms
    assert res.saturated and np.all(res.omega_rad_s >= 0) and np.any(res.omega_rad_s == 0)


# ---------------------------------------------------------------------------------------------- 12-input


@SETTINGS
@given(
    rho=st.floats(0.5, 80),
    phi=st.floats(0, np.pi),
    theta=st.floats(-np.pi, np.pi),
    tau=st.tuples(*[st.floats(-3, 3)] * 3),
)
def test_allocate_12_reproduces_U(model, rho, phi, theta, tau):
    U = np.concatenate([rho * _spherical(phi, theta), tau])
    res = allocate_12(U, np.zeros((4, 2)), model=model)
    assume(not res.saturated)
    np.testing.assert_allclose(_wrench_of(res, model), U, rtol=0, atol=1e-9 * max(rho, 1.0))
    np.testing.assert_allclose(res.q_B, (model.W_pinv @ U).reshape(4, 3), rtol=0, atol=1e-9 * rho / 8.3e-5)
    assert not res.singular and res.phi_rad == 0 and res.theta_rad == 0


def test_allocate_12_zero_wrench_and_saturation(model):
    prev = np.array([[0.1, -0.2], [0.3, 0.0], [0.0, 0.0], [-0.1, 0.1]])
    res = allocate_12(np.zeros(6), prev, model=model)
    np.testing.assert_array_equal(res.joint_rad, prev)  # zero thrust holds the joints
    np.testing.assert_array_equal(res.omega_rad_s, 0.0)
    assert not res.saturated
    res = allocate_12(np.array([0, 0, 1e4, 0, 0, 0.0]), None, model=model)
    assert res.saturated
    np.testing.assert_allclose(res.omega_rad_s, model.omega_max_rad_s)


# ---------------------------------------------------------------------------------------------- sign table


@pytest.mark.parametrize("scheme", [allocate_12, allocate_6])
def test_sign_table_roll_and_pitch(vehicle, model, scheme):
    """docs/conventions.md, sign checks: +τ_x needs ω2↑ ω4↓; +τ_y needs ω3↑ ω1↓ (at hover force)."""
    U0 = _hover(vehicle)
    w0 = scheme(U0, None, model=model).omega_rad_s
    np.testing.assert_allclose(w0, w0[0], rtol=1e-12)
    w = scheme(U0 + np.array([0, 0, 0, 0.05, 0, 0]), None, model=model).omega_rad_s - w0
    assert w[1] > 0.1 and w[3] < -0.1 and abs(w[0]) < 0.01 * w[1] and abs(w[2]) < 0.01 * w[1]
    w = scheme(U0 + np.array([0, 0, 0, 0, 0.05, 0]), None, model=model).omega_rad_s - w0
    assert w[2] > 0.1 and w[0] < -0.1 and abs(w[1]) < 0.01 * w[2] and abs(w[3]) < 0.01 * w[2]


def test_sign_table_yaw_6_input(vehicle, model):
    """Section 6.4.2: +τ_z in the 6-input scheme needs ω2, ω4 ↑ and ω1, ω3 ↓ (drag torque only)."""
    U0 = _hover(vehicle)
    w0 = allocate_6(U0, None, model=model).omega_rad_s
    res = allocate_6(U0 + np.array([0, 0, 0, 0, 0, 0.05]), None, model=model)
    w = res.omega_rad_s - w0
    assert w[1] > 0 and w[3] > 0 and w[0] < 0 and w[2] < 0
    np.testing.assert_allclose(res.joint_rad, 0.0, atol=1e-15)  # thrusts stay vertical


def test_sign_table_yaw_12_input(vehicle, model, arms):
    """+τ_z in the 12-input scheme tilts the α arms: tangential thrust, the four ω nearly equal."""
    U0 = _hover(vehicle)
    tau_z = 0.5
    res = allocate_12(U0 + np.array([0, 0, 0, 0, 0, tau_z]), None, model=model)
    alpha, beta = res.joint_rad[:, 0], res.joint_rad[:, 1]
    assert np.all(alpha < -1e-3)  # t_y = −sin α cos β > 0: thrust along +ψ̂ at every arm
    assert np.all(np.abs(beta) < 0.05 * np.abs(alpha))
    w = res.omega_rad_s
    assert (w.max() - w.min()) / w.mean() < 0.03
    q_A = (np.swapaxes(arms.R_BA, -1, -2) @ res.q_B[..., None])[..., 0]
    tangential = 8.3e-5 * 0.66 * q_A[:, 1].sum()  # Σ C_p (d_i × q_i)_z
    assert 0.9 * tau_z < tangential <= 1.0001 * tau_z


# ---------------------------------------------------------------------------------------------- batch, misc


def _mixed_wrenches(vehicle, shape):
    rng = np.random.default_rng(7)
    U = np.concatenate([rng.normal(size=(*shape, 3)) * 20, rng.normal(size=(*shape, 3)) * 0.3], -1)
    U[..., 2] += vehicle.mass_kg * vehicle.gravity_m_s2
    U[0, 0] = 0.0  # zero wrench
    U[1, 1] = [30.0, 0, 0, 0.1, 0.2, 0.3]  # singular for the 6-input scheme
    U[2, 2] = [0, 0, 1e4, 0, 0, 0]  # saturated
    U[3, 3] = _hover(vehicle)
    return U


@pytest.mark.parametrize("scheme", [allocate_12, allocate_6])
def test_allocate_batch_equals_loop(vehicle, model, scheme):
    U = _mixed_wrenches(vehicle, (7, 5))
    prev = np.random.default_rng(8).uniform(-np.pi, np.pi, size=(7, 5, 4, 2))
    res = scheme(U, prev, model=model)
    assert res.joint_rad.shape == (7, 5, 4, 2) and res.q_B.shape == (7, 5, 4, 3)
    assert res.saturated.shape == res.singular.shape == res.phi_rad.shape == (7, 5)
    for a in range(7):
        for b in range(5):
            one = scheme(U[a, b], prev[a, b], model=model)
            for f in dataclasses.fields(res):
                got, want = getattr(res, f.name)[a, b], getattr(one, f.name)
                np.testing.assert_array_equal(got, want, err_msg=f.name)


@pytest.mark.parametrize("scheme", [allocate_12, allocate_6])
def test_allocate_never_returns_nan(vehicle, model, scheme):
    U = np.array(
        [
            np.zeros(6),
            -np.zeros(6),
            [0, 0, -30.0, 0, 0, 0],  # φ = π: thrust pointing down
            [30.0, 0, 0, 0, 0, 0],  # φ = π/2 exactly
            [0, 1e-12, 0, 0, 0, 1.0],  # ρ → 0 with torque
            [1e6, -1e6, 1e6, 1e3, -1e3, 1e3],
            [0, 0, 55.0, 1e-300, 0, 0],
        ]
    )
    res = scheme(U, None, model=model)
    for f in dataclasses.fields(res):
        assert np.all(np.isfinite(getattr(res, f.name))), f.name
    assert np.all(np.abs(res.joint_rad) <= np.pi) and np.all(res.omega_rad_s <= model.omega_max_rad_s)


def test_model_accepts_arm_arrays(vehicle, arms):
    m = allocation_model(arms)
    np.testing.assert_array_equal(m.W, allocation_model(vehicle).W)
    assert _arrays(m) is m.arms and _arrays(arms) is arms
    with pytest.raises(TypeError):
        _arrays("twist-tilt-quad")


def test_count_within_decides_each_row_as_numpy_does():
    """kernels.count_within (the 6-input blend's cheap first test) counts exactly NumPy's |x − c| < w rows,
    NaN and the band's edges included."""
    from twisttilt.kernels import count_within

    rng = np.random.default_rng(5)
    c, w = 0.5 * np.pi, np.radians(25.0)
    x = np.concatenate([rng.uniform(0, np.pi, 500), [np.nan, c - w, c + w, np.nextafter(c + w, 0), c]])
    assert count_within(x, c, w) == int(np.count_nonzero(np.abs(x - c) < w))
    assert count_within(np.array([0.0, np.pi]), c, w) == 0


def test_allocate_6_blend_holds_alpha_at_an_arms_gimbal_lock(vehicle):
    """Arms 1 and 3 in gimbal lock (thrust along their α axes: u_F along x_B, φ = π/2, θ = 0): a small sideways
    turn of u_F would swing the IK's α far; the blend holds α there (its step scaled by |cos β| / LOCK_HOLD_COS),
    moves β within one period's step, and the speeds keep the thrust the wrench asks along the direction reached.
    Away from every lock (θ = π/4) nothing is held: the joints are the rate-limited IK's, as before."""
    step = joint_rate_limits(vehicle) * 0.01
    model = allocation_model(vehicle, joint_step_rad=step)
    U0 = np.array([30.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # φ = π/2, θ = 0: n = x_B
    prev = allocate_6(U0, None, model=allocation_model(vehicle)).joint_rad  # the arms exactly along n
    locked = np.abs(np.cos(prev[:, 1])) < 1e-9
    assert locked.tolist() == [True, False, True, False]
    U = np.concatenate([30.0 * _spherical(np.pi / 2 + 0.02, 0.3), [0.0, 0.0, 0.0]])  # 1.1° down, 17° sideways
    free = allocate_6(U, prev, model=allocation_model(vehicle))  # no joint-step model: the IK's α
    res = allocate_6(U, prev, model=model)
    assert np.abs(free.joint_rad[locked, 0] - prev[locked, 0]).min() > 0.5  # the IK alone swings α by > 29°
    np.testing.assert_allclose(res.joint_rad[locked, 0], prev[locked, 0], atol=1e-12)  # held
    assert np.all(np.abs(res.joint_rad - prev) <= step * (1 + 1e-12))
    assert res.saturated  # the held α shaped the answer, and says so
    # Off every lock the hold does nothing: the same steps as the rate limit alone would give.
    prev45 = allocate_6(np.concatenate([30.0 * _spherical(np.pi / 2, np.pi / 4), np.zeros(3)]), None,
                        model=allocation_model(vehicle)).joint_rad
    assert np.abs(np.cos(prev45[:, 1])).min() > LOCK_HOLD_COS
    U45 = np.concatenate([30.0 * _spherical(np.pi / 2 + 0.01, np.pi / 4 + 0.01), np.zeros(3)])
    want = allocate_6(U45, prev45, model=allocation_model(vehicle)).joint_rad
    got = allocate_6(U45, prev45, model=model).joint_rad
    np.testing.assert_allclose(got, prev45 + np.clip(want - prev45, -step, step), atol=1e-12)
