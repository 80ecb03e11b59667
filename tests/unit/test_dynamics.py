"""Design model: analytic solutions, conservation laws and RK4 convergence."""

import numpy as np
import pytest

from twisttilt.models.design.dynamics import (
    body_origin_kinematics,
    design_plant,
    rk4_step,
    rotor_wrench_B,
    state_at_rest,
    state_derivative,
)
from twisttilt.rotations import quat_wxyz2mat


@pytest.fixture(scope="module")
def plant(vehicle):
    return design_plant(vehicle)


def _run(x, U, plant, dt, n, F=None):
    F = np.zeros(3) if F is None else F
    for _ in range(n):
        x = rk4_step(x, U, F, dt, plant=plant)
    return x


def test_free_fall_is_exact(plant):
    x = _run(state_at_rest([0, 0, 0], plant=plant), np.zeros(6), plant, 0.01, 100)
    np.testing.assert_allclose(x[0:3], [0, 0, -0.5 * 9.81 * 1.0**2], atol=1e-12)
    np.testing.assert_allclose(x[3:6], [0, 0, -9.81], atol=1e-12)


def test_hover_wrench_holds_and_external_force_accelerates(plant):
    U = np.array([0, 0, plant.mass_kg * 9.81, 0, 0, 0])
    x = _run(state_at_rest([0, 0, 1], plant=plant), U, plant, 0.01, 200)
    np.testing.assert_allclose(x[0:3], [0, 0, 1], atol=1e-12)
    F = np.array([2.0, -1.0, 0])
    x = _run(state_at_rest([0, 0, 1], plant=plant), U, plant, 0.01, 100, F)
    np.testing.assert_allclose(x[0:3], [0.5 * 2 / plant.mass_kg, -0.5 / plant.mass_kg, 1], atol=1e-12)


def test_rotor_wrench_at_hover_is_thrust_up(plant):
    omega = np.full(4, 400.0)
    U = rotor_wrench_B(np.zeros((4, 2)), omega, plant=plant)
    np.testing.assert_allclose(U[:3], [0, 0, 4 * 8.3e-5 * 400**2], rtol=1e-12, atol=1e-12)
    # Equal speeds, alternating spin: drag torques cancel.
    np.testing.assert_allclose(U[3:], 0, atol=1e-12)


def test_torque_free_rotation_conserves_angular_momentum_and_energy(plant):
    x = state_at_rest([0, 0, 0], plant=plant)
    x[10:13] = [0.3, -0.2, 1.5]  # tumbling about all axes
    I = plant.inertia_com_B_kg_m2
    U = np.array([0, 0, plant.mass_kg * 9.81, 0, 0, 0])

    def momentum(x):
        return quat_wxyz2mat(x[6:10]) @ I @ x[10:13]

    def energy(x):
        return 0.5 * x[10:13] @ I @ x[10:13]

    L0, E0 = momentum(x), energy(x)
    x = _run(x, U, plant, 0.005, 2000)
    np.testing.assert_allclose(momentum(x), L0, rtol=1e-8, atol=1e-10)
    assert energy(x) == pytest.approx(E0, rel=1e-8)


def test_constant_torque_about_principal_axis(plant):
    tau = 0.5
    U = np.array([0, 0, plant.mass_kg * 9.81, 0, 0, tau])
    x = _run(state_at_rest([0, 0, 0], plant=plant), U, plant, 0.01, 100)
    Izz = plant.inertia_com_B_kg_m2[2, 2]
    assert x[12] == pytest.approx(tau / Izz, rel=1e-10)
    yaw = 2 * np.arctan2(x[9], x[6])
    assert yaw == pytest.approx(0.5 * tau / Izz, rel=1e-8)


def test_rk4_is_fourth_order(plant):
    x0 = state_at_rest([0, 0, 0], plant=plant)
    x0[10:13] = [2.0, -1.0, 3.0]
    U = np.array([1.0, 2.0, 60.0, 0.3, -0.2, 0.1])
    ref = _run(x0.copy(), U, plant, 0.0005, 2000)
    errs = [np.linalg.norm(_run(x0.copy(), U, plant, 1.0 / n, n) - ref) for n in (25, 50)]
    order = np.log2(errs[0] / errs[1])
    assert 3.6 < order < 4.4, errs


def test_offset_centre_of_mass_gives_gravity_torque_about_b(vehicle):
    plant = design_plant(vehicle, offset_masses=True)
    c = plant.com_B_m
    assert np.linalg.norm(c[:2]) > 1e-3
    # A pure thrust m g through B, body level: the body feels the moment (B − C) × F about C,
    # which is the gravity moment c × (m g) about B of eq. 4.6.
    U = np.array([0, 0, plant.mass_kg * 9.81, 0, 0, 0])
    x = state_at_rest([0, 0, 1], plant=plant)
    dx = state_derivative(x, U, np.zeros(3), plant=plant)
    tau_expected = -np.cross(c, U[:3])
    np.testing.assert_allclose(plant.inertia_com_B_kg_m2 @ dx[10:13], tau_expected, atol=1e-12)
    p_WB, _, _ = body_origin_kinematics(x, plant=plant)
    np.testing.assert_allclose(p_WB, [0, 0, 1], atol=1e-12)


def test_batch_equals_loop(plant):
    rng = np.random.default_rng(3)
    X = np.stack([state_at_rest(rng.normal(size=3), plant=plant) for _ in range(6)])
    X[:, 10:13] = rng.normal(size=(6, 3))
    U = rng.normal(size=(6, 6)) + np.array([0, 0, 55, 0, 0, 0])
    F = rng.normal(size=(6, 3))
    batch = rk4_step(X.copy(), U, F, 0.01, plant=plant)
    loop = np.stack([rk4_step(X[i].copy(), U[i], F[i], 0.01, plant=plant) for i in range(6)])
    # Stacked matrix products may sum in another order than single ones: equal to the last ulp.
    np.testing.assert_allclose(batch, loop, rtol=0, atol=1e-15)
