"""daqp's C solver called from compiled code (kernels.daqp_quadprog_rows) against daqp's own Python ``solve``.

The compiled loop hands daqp's ``daqp_quadprog`` the same arrays and settings as ``daqp.solve``, through record
dtypes that restate daqp 0.11.0's structs: a wrong offset would show as a different answer, flag or iteration
count. Cross-checks: random feasible and infeasible QPs of the constrained allocator's sizes (6 variables and 20
rows for the exact solve, 12 and 20 for the degraded one), and the allocator's outputs on a pitch flip (exact,
degraded and rewinding rows) by the compiled path and by the Python path it replaces.
"""

from __future__ import annotations

import warnings

import daqp
import numpy as np
import pytest

from twisttilt import kernels
from twisttilt.control.qp_allocation import allocate_12_qp, qp_allocation_model

BIG = 1e30  # daqp's infinity


def _random_qps(rng, m, nx, nc, infeasible):
    """Return (H, f, A, bupper, blower) of m QPs: feasible around a random point, or with a contradictory pair."""
    L = rng.normal(size=(m, nx, nx))
    H = L @ L.transpose(0, 2, 1) + 0.1 * np.eye(nx)
    f = rng.normal(size=(m, nx)) * 3.0
    A = rng.normal(size=(m, nc, nx))
    x_in = rng.normal(size=(m, nx)) * 0.3
    Ax = np.einsum("mij,mj->mi", A, x_in)
    bu = Ax + rng.uniform(0.0, 0.5, size=(m, nc))
    bl = Ax - rng.uniform(0.0, 0.5, size=(m, nc))
    # One-sided rows (daqp's infinity on the other side), as the allocator's cone rows.
    one_sided = rng.random((m, nc)) < 0.4
    upper_only = rng.random((m, nc)) < 0.5
    bl[one_sided & upper_only] = -BIG
    bu[one_sided & ~upper_only] = BIG
    if infeasible:  # row 0 asks A_0 x ≥ A_0 x_in + 1, row 1 = −row 0 asks A_0 x ≤ A_0 x_in − 1: no x does both
        A[:, 1] = -A[:, 0]
        bl[:, 0], bu[:, 0] = Ax[:, 0] + 1.0, BIG
        bl[:, 1], bu[:, 1] = -Ax[:, 0] + 1.0, BIG
    return H, f, np.ascontiguousarray(A), bu, bl


@pytest.fixture(scope="module")
def entry():
    e = kernels.daqp_entry()
    if e is None:
        pytest.fail("daqp's C entry point did not load for the pinned daqp (see the warning)")
    return e


@pytest.mark.parametrize("nx", [6, 12])
@pytest.mark.parametrize("infeasible", [False, True])
def test_compiled_solve_equals_daqp_solve(entry, nx, infeasible):
    rng = np.random.default_rng(10 * nx + infeasible)
    m, nc = 200, 20
    H, f, A, bu, bl = _random_qps(rng, m, nx, nc, infeasible)
    sense = np.zeros(nc, dtype=np.int32)
    x, lam, stats = np.zeros((m, nx)), np.zeros((m, nc)), np.zeros((m, kernels.DAQP_STATS))
    kernels.daqp_quadprog_rows(*entry.args, H, f, A, bu, bl, sense, x, lam, stats)
    flags = []
    for k in range(m):
        xk, fval, flag, info = daqp.solve(H[k], f[k], A[k], bu[k], bl[k], sense)
        flags.append(flag)
        assert stats[k, 0] == flag and stats[k, 1] == info["iterations"], k
        assert 0 < stats[k, 2] < 0.1  # setup + solve time, s
        if flag == 1:  # the same C code on the same numbers: the same bits
            np.testing.assert_array_equal(x[k], xk)
            np.testing.assert_array_equal(lam[k], info["lam"])
            assert stats[k, 3] == fval
        else:  # not optimal: the outputs are left as they were
            assert not x[k].any() and not lam[k].any()
    flags = np.array(flags)
    if infeasible:
        assert np.all(flags == -1)  # daqp's "infeasible"
    else:
        assert np.all(flags == 1)
        active = np.abs(lam) > 1e-12
        assert active.any(axis=1).mean() > 0.5  # the limits shape most answers (not a trivial unconstrained set)
        # KKT of the returned point: H x + f + Aᵀ λ = 0 and the bounds hold.
        grad = np.einsum("mij,mj->mi", H, x) + f + np.einsum("mji,mj->mi", A, lam)
        assert np.abs(grad).max() < 1e-8
        Ax = np.einsum("mij,mj->mi", A, x)
        assert np.all(Ax <= bu + 1e-6) and np.all(Ax >= bl - 1e-6)


def test_rejects_strided_input(entry):
    H = np.tile(np.eye(6), (2, 1, 1))
    f = np.zeros((2, 12))[:, ::2]  # a strided view: its row address is not a packed vector
    A = np.zeros((2, 1, 6))
    b = np.zeros((2, 1))
    with pytest.raises(ValueError, match="C-contiguous"):
        kernels.daqp_quadprog_rows(*entry.args, H, f, A, b, b, np.zeros(1, np.int32),
                                   np.zeros((2, 6)), np.zeros((2, 1)), np.zeros((2, kernels.DAQP_STATS)))


def _flip_rows(qm, mg, K=400):
    """Return (U (K, 6), prev (K, 4, 2)) of a fast pitch flip, each from the joints the previous call commanded."""
    th = np.linspace(0.0, 2 * np.pi, K)
    U = np.stack([-mg * np.sin(th), 0 * th, mg * np.cos(th), 0.02 * th, 0 * th, 0 * th], -1)
    prev = np.zeros((K, 4, 2))
    for k in range(K - 1):
        prev[k + 1] = allocate_12_qp(U[k], prev[k], model=qm, thrust_vectors=False).joint_rad
    return U, prev


_FIELDS = ("joint_rad", "omega_rad_s", "q_B", "q_qp_B", "wrench_residual", "saturated", "active_limits",
           "degraded", "given_up", "iterations", "unloaded", "rate_clamped", "rewinding", "homing")


def test_allocator_equals_the_python_solve_path(vehicle, entry):
    """Every output of allocate_12_qp but the measured solve time is the same, bit for bit, by the compiled solve
    and by daqp.solve from Python, on exact, degraded and rewinding rows, batched and one vehicle at a time."""
    qm = qp_allocation_model(vehicle, dt_s=0.01)
    mg = vehicle.mass_kg * vehicle.gravity_m_s2
    U, prev = _flip_rows(qm, mg)
    compiled = allocate_12_qp(U, prev, model=qm)
    singles = [allocate_12_qp(U[k], prev[k], model=qm) for k in (0, 150, 250)]
    with kernels.daqp_from_python():
        python = allocate_12_qp(U, prev, model=qm)
    assert kernels.daqp_entry() is entry  # restored
    assert compiled.degraded.any() and (~compiled.degraded).any() and compiled.rewinding.any()
    assert compiled.active_limits.any()
    for name in _FIELDS:
        np.testing.assert_array_equal(getattr(compiled, name), getattr(python, name), err_msg=name)
    assert np.all(compiled.solve_time_s > 0) and np.all(python.solve_time_s > 0)
    for k, one in zip((0, 150, 250), singles, strict=True):
        for name in _FIELDS:
            np.testing.assert_array_equal(getattr(one, name), getattr(python, name)[k], err_msg=name)


def test_unknown_daqp_layout_falls_back_with_one_warning(vehicle, monkeypatch):
    monkeypatch.setattr(kernels, "_DAQP_ENTRY", [])
    monkeypatch.setattr(kernels, "DAQP_LAYOUT_VERSIONS", ("0.0.0",))
    qm = qp_allocation_model(vehicle, dt_s=0.01)
    U = np.array([0.0, 0.0, vehicle.mass_kg * vehicle.gravity_m_s2, 0.0, 0.0, 0.0])
    with pytest.warns(RuntimeWarning, match="struct layout known only for 0.0.0"):
        r = allocate_12_qp(U, None, model=qm)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per process: the second call is silent
        r2 = allocate_12_qp(U, None, model=qm)
    assert not r.degraded and r.iterations >= 1
    np.testing.assert_array_equal(r.joint_rad, r2.joint_rad)
