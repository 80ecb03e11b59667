"""The joint-aware constrained 12-input allocator (control/qp_allocation.py, issue 12 item 3).

Cross-checks: the pseudo-inverse allocator (no limit active), scipy's SLSQP on the same QP (limits active),
the gearmotor torque law (rate limit), the stated priority of the degraded solve, and the commanded joints
of a slow pitch flip (continuity, through ±180° and gimbal lock).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import minimize

from twisttilt.control import controller_params, controller_step, initial_memory
from twisttilt.control.allocation import allocate_6, allocate_12
from twisttilt.control.qp_allocation import (
    GIVE_UP_TOL,
    TORQUE_PRIORITY,
    allocate_6_qp,
    allocate_12_qp,
    allocation_qp,
    handover_angle_rad,
    joint_rate_limits,
    qp_allocation_model,
)
from twisttilt.control.schemes import Reference
from twisttilt.models.actuators import gearmotor_no_load_speed, gearmotor_torque
from twisttilt.models.signals import Measurement

DT = 0.01


@pytest.fixture(scope="module")
def qm(vehicle):
    return qp_allocation_model(vehicle, dt_s=DT)


@pytest.fixture(scope="module")
def mg(vehicle):
    return vehicle.mass_kg * vehicle.gravity_m_s2


def _near_hover(mg, rng, k):
    return np.array([0.0, 0.0, mg, 0.0, 0.0, 0.0]) + rng.normal(size=(k, 6)) * [0.5, 0.5, 2.0, 0.05, 0.05, 0.05]


def test_rate_limit_is_the_gearmotor_no_load_speed(vehicle):
    rates = joint_rate_limits(vehicle)
    motor = vehicle.arms[0].joints[0].motor
    w = gearmotor_no_load_speed(motor=motor)
    assert w == pytest.approx(motor.supply_V / (motor.gear_ratio * motor.torque_constant_N_m_A))
    # At the no-load speed the gearmotor law (eq. 4.10–4.14) gives no torque at the rail voltage.
    assert float(gearmotor_torque(motor.supply_V, w, motor=motor)) == pytest.approx(0.0, abs=1e-12)
    assert rates.shape == (4, 2) and np.all(rates == w)


def test_equals_pinv_in_steady_state_when_no_limit_is_active(vehicle, qm, mg):
    rng = np.random.default_rng(1)
    for U in _near_hover(mg, rng, 20):
        ref = allocate_12(U, None, model=qm.base)
        res = allocate_12_qp(U, ref.joint_rad, model=qm)  # the joints already where W⁺U puts them
        assert not res.saturated and not res.active_limits.any() and not res.degraded
        np.testing.assert_allclose(res.q_qp_B, ref.q_B, rtol=0, atol=1e-9 * qm.scale_rad2_s2)
        np.testing.assert_allclose(res.joint_rad, ref.joint_rad, rtol=0, atol=1e-9)
        np.testing.assert_allclose(res.omega_rad_s, ref.omega_rad_s, rtol=1e-12)
        np.testing.assert_allclose(res.wrench_residual, 0.0, atol=1e-9)


def test_equals_pinv_without_motion_term_from_nearby_joints(vehicle, mg):
    qm0 = qp_allocation_model(vehicle, dt_s=DT, motion_weight=0.0)
    rng = np.random.default_rng(2)
    for U in _near_hover(mg, rng, 20):
        prev = allocate_12(U + rng.normal(size=6) * 0.1, None, model=qm0.base).joint_rad
        res = allocate_12_qp(U, prev, model=qm0)
        ref = allocate_12(U, prev, model=qm0.base)
        assert not res.active_limits.any()
        np.testing.assert_allclose(res.q_qp_B.reshape(-1), qm0.base.W_pinv @ U, atol=1e-9 * qm0.scale_rad2_s2)
        np.testing.assert_allclose(res.joint_rad, ref.joint_rad, atol=1e-9)


def test_limits_hold_and_wrench_is_exact_when_feasible_vs_slsqp(vehicle, qm, mg):
    prev = np.zeros((4, 2))  # hover joints; a lateral force that needs more than one period of tilt
    U = np.array([4.0, -2.0, mg, 0.3, -0.2, 0.1])
    res = allocate_12_qp(U, prev, model=qm)
    ref = allocate_12(U, prev, model=qm.base)
    assert not res.degraded and res.saturated and res.active_limits.any()
    # The pseudo-inverse answer moves joints farther than the gearmotors can in one period; the QP's does not.
    step = qm.joint_rate_rad_s * DT
    assert np.any(np.abs(ref.joint_rad - prev) > step + 1e-6)
    assert np.all(np.abs(res.joint_rad - prev) <= step + 1e-15)
    assert np.all(res.omega_rad_s <= qm.base.omega_max_rad_s)
    # Exact wrench from the QP's thrusts; the commands (after the exact rate clamp) within the linearisation.
    np.testing.assert_allclose(qm.base.W @ res.q_qp_B.reshape(-1), U, atol=1e-9 * mg)
    assert np.max(np.abs(res.wrench_residual)) < 0.02 * mg
    # Second solver: SLSQP on the same cost and rows, in x = q / s with the equality W x = U / s.
    P = allocation_qp(U, prev, model=qm)
    W = qm.base.W * qm.scale_rad2_s2
    lam = qm.motion_weight
    S, G, lo, hi = P.S[0], P.G[0], P.lower[0], P.upper[0]

    def cost(x):
        return 0.5 * x @ x + 0.5 * lam * np.sum((S @ x) ** 2)

    finite_lo, finite_hi = np.isfinite(lo), np.isfinite(hi)
    cons = [
        {"type": "eq", "fun": lambda x: W @ x - U},
        {"type": "ineq", "fun": lambda x: (G @ x - lo)[finite_lo]},
        {"type": "ineq", "fun": lambda x: (hi - G @ x)[finite_hi]},
    ]
    sol = minimize(cost, P.x0[0], constraints=cons, method="SLSQP", options={"ftol": 1e-14, "maxiter": 5000})
    assert sol.success
    x_qp = res.q_qp_B.reshape(-1) / qm.scale_rad2_s2
    assert np.all(G @ x_qp >= lo - 1e-9) and np.all(G @ x_qp <= hi + 1e-9)
    assert cost(x_qp) == pytest.approx(sol.fun, rel=1e-7)
    np.testing.assert_allclose(x_qp, sol.x, atol=1e-5)


def test_degraded_solve_gives_up_force_before_torque(vehicle, qm, mg):
    prev = np.zeros((4, 2))
    U = np.array([20.0, 0.0, mg, 0.5, 0.3, 0.1])  # 20 N sideways cannot be reached in one period from hover
    res = allocate_12_qp(U, prev, model=qm)
    assert res.degraded and res.saturated
    assert res.given_up[0]  # Fx given up ...
    assert not res.given_up[3:].any()  # ... torque kept
    r = qm.base.W @ res.q_qp_B.reshape(-1) - U
    tol = GIVE_UP_TOL * np.mean(qm.base.arms.thrust_coefficient_N_s2) * qm.scale_rad2_s2
    assert np.all(np.abs(r[3:]) / qm.base.arm_length_m < tol)
    assert abs(r[0]) > 1.0
    # The weighted problem's own optimum, by SLSQP: same residual split (torque ≈ 0, force given up).
    P = allocation_qp(U, prev, model=qm)
    Ws = qm.W_scaled
    b = U * qm.wrench_row_scale
    w = np.array([1, 1, 1, TORQUE_PRIORITY, TORQUE_PRIORITY, TORQUE_PRIORITY])
    G, lo, hi = P.G[0], P.lower[0], P.upper[0]
    fl, fh = np.isfinite(lo), np.isfinite(hi)

    def cost(x):
        e = Ws @ x - b
        return 0.5 * np.sum(w * e * e) + 0.5e-4 * (x @ x + qm.motion_weight * np.sum((P.S[0] @ x) ** 2))

    cons = [{"type": "ineq", "fun": lambda x: (G @ x - lo)[fl]}, {"type": "ineq", "fun": lambda x: (hi - G @ x)[fh]}]
    sol = minimize(cost, P.x0[0] * 0.9, constraints=cons, method="SLSQP", options={"ftol": 1e-15, "maxiter": 1000})
    x_qp = res.q_qp_B.reshape(-1) / qm.scale_rad2_s2
    assert cost(x_qp) <= sol.fun * (1 + 1e-6)
    np.testing.assert_allclose(Ws @ x_qp - b, Ws @ sol.x - b, atol=1e-4)


def test_zero_wrench_holds_the_joints(qm):
    prev = np.array([[0.3, -0.2], [0.1, 0.0], [-1.0, 2.0], [0.0, 0.5]])
    res = allocate_12_qp(np.zeros(6), prev, model=qm)
    np.testing.assert_array_equal(res.joint_rad, prev)
    np.testing.assert_array_equal(res.omega_rad_s, 0.0)
    assert np.all(np.isfinite(res.wrench_residual))


def _flip(U_seq, prev, alloc):
    """Allocate ``U_seq`` in turn, each call from the joints (and the transits, when the allocator has them) the
    previous one commanded, as the controller memory carries them."""
    joints, res, transit = [], [], None
    for U in U_seq:
        r = alloc(U, prev, transit)
        prev = r.joint_rad
        transit = getattr(r, "transit_rad", None)
        joints.append(prev)
        res.append(r)
    return np.array(joints), res


def test_slow_pitch_flip_keeps_joint_commands_continuous(vehicle, qm, mg):
    """Force direction rotating once about y_B in 20 s (18°/s): through β = ±90° (arms 1, 3 in gimbal lock)
    and the ±180° joint limits. No joint step larger than rate × dt, where the pseudo-inverse rewinds by 2π."""
    K = 2000
    th = np.linspace(0.0, 2 * np.pi, K)
    U_seq = np.stack([-mg * np.sin(th), 0 * th, mg * np.cos(th), 0 * th, 0 * th, 0 * th], -1)
    joints, res = _flip(U_seq, np.zeros((4, 2)),
                        lambda U, p, t: allocate_12_qp(U, p, model=qm, thrust_vectors=False, transit_rad=t))
    steps = np.abs(np.diff(np.concatenate([np.zeros((1, 4, 2)), joints]), axis=0))
    assert steps.max() <= qm.joint_rate_rad_s.max() * DT + 1e-12
    pinv, _ = _flip(U_seq, np.zeros((4, 2)), lambda U, p, t: allocate_12(U, p, model=qm.base))
    assert np.abs(np.diff(pinv, axis=0)).max() > 3.0  # the pseudo-inverse path jumps by π or more
    # Honest status: a tick that misses the wrench says so (saturated or degraded), or drew α toward mid-range
    # at gimbal lock (homing), which costs little: the direction moves by |cos β| Δα at most.
    resid = np.array([np.abs(r.wrench_residual).max() for r in res])
    flagged = np.array([bool(r.saturated) for r in res])
    homing = np.array([bool(r.homing.any()) for r in res])
    assert np.all((flagged | homing)[resid > 1e-6 * mg])
    assert homing.any() and np.all(resid[homing & ~flagged] < 0.02 * mg)
    assert np.all(np.isfinite(joints)) and np.median(resid) < 1e-9 * mg
    # Through gimbal lock (90°) arms 1 and 3 swing α half a turn (lock transits) with the wrench exact, and leave the
    # lock on the branch whose β heads back to mid-range: at 180° only arms 2 and 4 sit on a limit, and they cross to
    # their twins one at a time (limit transits), the others carrying the wrench. No arm is unloaded to rewind.
    tr = np.array([r.transiting for r in res])
    deg = np.degrees(th)
    lock = tr.any(axis=1) & (deg < 120)
    assert np.array_equal(tr[lock].any(axis=0), [True, False, True, False]) and np.all(resid[lock] < 1e-6 * mg)
    assert np.all(np.abs(joints[np.argmin(np.abs(deg - 170)), [0, 2], 1]) < np.pi / 2)  # near branch after the lock
    limit = tr & (deg >= 120)[:, None]
    assert np.array_equal(limit.any(axis=0), [False, True, False, True]) and limit.sum(axis=1).max() == 1
    assert not any(r.rewinding.any() for r in res)
    # The deficit while an arm crosses: its thrust is mostly radial half-way.
    assert np.mean(resid > 0.11 * mg) < 0.005 and resid.max() < 0.2 * mg
    # Once both have crossed (past 230°) all four arms rest on limits (1 and 3 on α = −π, 2 and 4 on β = π) and the
    # wrench is exact but for arms 1 and 3 taking turns a step off their limit (the IK hops to the twin branch for a
    # direction a hair past it, the rate clamp moves one step): about 1.5 % of mg, flagged. (Known; keeping such an
    # arm on its limit instead lost the multibody 360° pitch, whose arms those hops help leave the limits.)
    moving = tr.any(axis=1)
    late = th > np.radians(230)
    assert not moving[late].any()
    assert np.all(resid[late] < 0.02 * mg) and np.all((flagged | homing)[late & (resid > 1e-6 * mg)])


def test_batch_equals_single_calls(qm, mg):
    rng = np.random.default_rng(3)
    flip = [[mg * 0.05, 0, -mg, 0, 0, 0]]  # from joints pinned at ±180°: degraded, arms rewind
    U = np.concatenate([_near_hover(mg, rng, 5), [[20.0, 0, mg, 0.5, 0.3, 0.1], [0.0] * 6], flip])
    prev = rng.uniform(-0.3, 0.3, size=(len(U), 4, 2))
    prev[-1] = [[0, -np.pi], [-np.pi, 0], [0, np.pi], [np.pi, 0]]
    batch = allocate_12_qp(U, prev, model=qm)
    for k in range(len(U)):
        one = allocate_12_qp(U[k], prev[k], model=qm)
        for name in ("joint_rad", "omega_rad_s", "q_B", "q_qp_B", "wrench_residual", "saturated", "active_limits",
                     "degraded", "given_up", "iterations", "unloaded", "rate_clamped", "rewinding", "homing"):
            np.testing.assert_array_equal(getattr(batch, name)[k], getattr(one, name), err_msg=name)


def test_controller_option(vehicle, mg):
    assert controller_params(vehicle, scheme="12-input").allocator == "pinv"  # the default is unchanged
    params = controller_params(vehicle, scheme="12-input", allocator="qp")
    assert controller_params(vehicle, scheme="6-input", allocator="qp").qp is not None  # its hand-over past 65°
    with pytest.raises(ValueError, match="allocator"):
        controller_params(vehicle, scheme="12-input", allocator="lsq")
    z = np.zeros(3)
    meas = Measurement(p_WB_m=z, v_WB_m_s=z, R_WB=np.eye(3), w_WB_B_rad_s=z)
    ref = Reference(p_W_m=z, v_W_m_s=z, rpy_rad=z, rpy_rate_rad_s=z)
    cmd, mem = controller_step(meas, ref, initial_memory(params), params=params)
    base = controller_params(vehicle, scheme="12-input")
    cmd0, _ = controller_step(meas, ref, initial_memory(base), params=base)
    np.testing.assert_allclose(cmd.joint_rad, cmd0.joint_rad, atol=1e-9)  # hover: no limit, same answer
    np.testing.assert_allclose(cmd.omega_rad_s, cmd0.omega_rad_s, rtol=1e-9)
    assert mem.joint_rad.shape == (4, 2)


def test_daqp_is_imported_on_first_use_only():
    probe = ("import sys, twisttilt.app.cli, twisttilt.control, twisttilt.control.qp_allocation; "
             "print('daqp' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


# ---- the 6-input scheme's hand-over to the constrained allocator past its blend band (allocate_6_qp) ----


@pytest.fixture(scope="module")
def params6(vehicle):
    return controller_params(vehicle, scheme="6-input", allocator="qp", dt_s=DT)


def test_inverted_thrust_needs_a_joint_at_its_limit(vehicle):
    """Why the 6-input scheme hands over: −z_A is reached only at (α, β) = (±π, 0) or (0, ±π), brute force."""
    from twisttilt.kinematics import thrust_direction

    g = np.linspace(-np.pi, np.pi, 721)
    A, B = np.meshgrid(g, g, indexing="ij")
    t = thrust_direction(np.stack([A, B], -1))
    close = t[..., 2] < -1 + 1e-9
    edge = (np.abs(np.abs(A) - np.pi) < 1e-12) | (np.abs(np.abs(B) - np.pi) < 1e-12)
    assert close.any() and np.all(edge[close])
    # Within a joint range of ±150° no direction is closer than 30° to −z_A (cos β cos α ≥ −cos 30°).
    inner = (np.abs(A) <= np.radians(150)) & (np.abs(B) <= np.radians(150))
    assert t[..., 2][inner].min() == pytest.approx(-np.cos(np.radians(30)), abs=1e-9)


def test_six_input_qp_is_the_6_input_allocation_below_the_band(params6, mg):
    rng = np.random.default_rng(5)
    for U in _near_hover(mg, rng, 10):
        a = allocate_6_qp(U, None if rng.random() < 0.3 else np.zeros((4, 2)), model6=params6.allocation,
                          model=params6.qp)
        b = allocate_6(U, np.zeros((4, 2)), model=params6.allocation)
        for name in ("joint_rad", "omega_rad_s", "q_B", "saturated", "singular", "phi_rad", "theta_rad"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert not a.degraded and a.solve_time_s == 0 and a.iterations == 0
        # The residual reported is that of the 6-input commands: exact away from the band, unless ω was clipped.
        assert np.abs(a.wrench_residual).max() < 1e-9 * mg or a.saturated


def test_six_input_qp_hands_over_past_the_band_and_flags_singular(params6, mg):
    prev = np.zeros((4, 2))
    for deg in (66.0, 90.0, 135.0, 180.0):
        a = np.radians(deg)
        U = np.array([0.0, -mg * np.sin(a), mg * np.cos(a), 0.0, 0.0, 0.0])
        r = allocate_6_qp(U, prev, model6=params6.allocation, model=params6.qp)
        q = allocate_12_qp(U, prev, model=params6.qp)
        assert r.singular and r.phi_rad == pytest.approx(a)
        for name in ("joint_rad", "omega_rad_s", "q_B", "saturated", "wrench_residual", "degraded", "iterations"):
            np.testing.assert_array_equal(getattr(r, name), getattr(q, name), err_msg=name)
    assert handover_angle_rad(params6.allocation) == pytest.approx(np.radians(65.0))


def test_six_input_qp_slow_roll_flip_and_back_is_continuous_and_resumes_6_input(params6, mg):
    """u_F rolls to −z_B and back in 2 × 20 s: the joints never step more than rate × dt (the 6-input IK alone
    would jump by up to π on the way back), the hand-over is flagged, and at the end the 6-input allocation
    is back in charge, bit for bit."""
    K = 2000
    th = np.concatenate([np.linspace(0.0, np.pi, K), np.linspace(np.pi, 0.0, K), np.zeros(200)])
    U_seq = np.stack([0 * th, -mg * np.sin(th), mg * np.cos(th), 0 * th, 0 * th, 0 * th], -1)
    joints, res = _flip(U_seq, np.zeros((4, 2)), lambda U, p, t: allocate_6_qp(
        U, p, model6=params6.allocation, model=params6.qp, thrust_vectors=False, transit_rad=t))
    steps = np.abs(np.diff(np.concatenate([np.zeros((1, 4, 2)), joints]), axis=0))
    assert steps.max() <= params6.qp.step_rad.max() * (1 + 1e-9)
    singular = np.array([bool(r.singular) for r in res])
    past = th >= np.radians(65.0)
    assert np.all(singular[past])
    assert not singular[-1] and res[-1].solve_time_s == 0
    six = allocate_6(U_seq[-1], joints[-2], model=params6.allocation)
    np.testing.assert_array_equal(res[-1].joint_rad, six.joint_rad)
    resid = np.array([np.abs(r.wrench_residual).max() for r in res])
    assert np.median(resid) < 1e-9 * mg and np.all(np.isfinite(joints))


def test_six_input_qp_batch_equals_single_calls(params6, mg):
    rng = np.random.default_rng(4)
    U = np.concatenate([_near_hover(mg, rng, 3), [[0.0, -mg, 0.0, 0, 0, 0], [0.0, 0.0, -mg, 0.1, 0, 0]]])
    prev = rng.uniform(-0.02, 0.02, size=(len(U), 4, 2))  # within one period's travel of the hover joints
    batch = allocate_6_qp(U, prev, model6=params6.allocation, model=params6.qp)
    assert batch.singular.tolist() == [False, False, False, True, True]
    for k in range(len(U)):
        one = allocate_6_qp(U[k], prev[k], model6=params6.allocation, model=params6.qp)
        for name in ("joint_rad", "omega_rad_s", "q_B", "wrench_residual", "saturated", "singular", "degraded",
                     "iterations", "active_limits", "phi_rad"):
            np.testing.assert_array_equal(getattr(batch, name)[k], getattr(one, name), err_msg=name)


def test_a_batch_with_rows_in_transit_equals_single_calls(qm, mg):
    """Rows planning a transit take the step-by-step path and the others the compiled one: each row still equals
    its own call (batch = single), with the transit memory carried per row."""
    K = 2000
    th = np.linspace(0.0, 2 * np.pi, K)
    U_seq = np.stack([-mg * np.sin(th), 0 * th, mg * np.cos(th), 0 * th, 0 * th, 0 * th], -1)
    prev, transit, rows = np.zeros((4, 2)), None, []
    for U in U_seq:
        r = allocate_12_qp(U, prev, model=qm, transit_rad=transit)
        rows.append((U, prev, np.full((4, 2), np.nan) if transit is None else transit))
        prev, transit = r.joint_rad, r.transit_rad
    moving = [k for k in range(K) if np.isfinite(rows[k][2]).any()]
    assert moving  # some calls were made mid-transit
    pick = [*moving[:3], 10, 500, 1500, K - 1]
    U_b = np.stack([rows[k][0] for k in pick])
    p_b = np.stack([rows[k][1] for k in pick])
    t_b = np.stack([rows[k][2] for k in pick])
    batch = allocate_12_qp(U_b, p_b, model=qm, transit_rad=t_b)
    for j, k in enumerate(pick):
        one = allocate_12_qp(rows[k][0], rows[k][1], model=qm, transit_rad=rows[k][2])
        for name in ("joint_rad", "omega_rad_s", "q_B", "wrench_residual", "saturated", "degraded", "transiting",
                     "transit_rad", "rewinding", "iterations"):
            np.testing.assert_array_equal(getattr(batch, name)[j], getattr(one, name), err_msg=name)


def test_lock_branch_finishes_an_alpha_swing_with_the_same_thrust_direction(qm):
    """At gimbal lock a far-branch IK target (|β| > 90°) of an arm whose α has swung away from mid-range is moved
    to its twin (α ± π, ±π − β): brute-forced against the thrust direction, the twin points the same way (exactly
    inside the limits, within |cos β| times the clipped excess on the α limit); an arm resting near mid-range (a
    90° hold), a twin too far past the limit or farther than π − LOCK_BRANCH_RAD, and targets on the near branch
    or away from the lock are left alone."""
    from twisttilt.control.qp_allocation import LOCK_BRANCH_RAD, _lock_branch
    from twisttilt.kinematics import thrust_direction

    lim = qm.base.limits
    home = qm.home_alpha_rad
    cos_lock = qm.lock_homing_cos
    d = np.radians
    cases = [  # (prev α, prev β), far-branch target (α, β), expected to move
        ((d(-60), d(-90.0)), (d(10.0), d(-90.4)), True),  # 6-input 360° seed 2: α at −60° when β crossed
        ((d(-60), d(-90.0)), (d(-5.0), d(-90.4)), True),  # twin at −185°: taken clipped onto −180°
        ((d(5.0), d(-90.0)), (d(10.0), d(-90.4)), False),  # resting near mid-range: continuous branch kept
        ((d(40.0), d(-90.0)), (d(10.0), d(-90.4)), True),  # swinging the other way: twin 190° clipped to 180°
        ((d(-60), d(-90.0)), (d(-40.0), d(-90.4)), False),  # twins −220° (40° past the limit) and 140° (200° away)
        ((d(-60), d(-80.0)), (d(-60.0), d(-80.0)), False),  # near branch already
        ((d(-60), d(-120.0)), (d(0.0), d(-120.0)), False),  # far from the lock: |cos β| = 0.5
    ]
    for (p, target, moves) in cases:
        joint = np.zeros((1, 4, 2))
        joint[0, 0] = target
        prev = np.zeros((1, 4, 2))
        prev[0, 0] = p
        clamped = np.zeros((1, 4), dtype=bool)
        _lock_branch(joint, clamped, prev, home, lim.lower_rad, lim.upper_rad, cos_lock)
        out = joint[0, 0]
        if not moves:
            np.testing.assert_array_equal(out, target)
            continue
        assert abs(out[1]) < np.pi / 2 and abs(out[0] - p[0]) < np.pi - LOCK_BRANCH_RAD
        excess = min(abs(out[0] - (target[0] + da)) for da in (-np.pi, np.pi))  # the clip onto the α limit, rad
        angle = np.arccos(np.clip(thrust_direction(out) @ thrust_direction(np.array(target)), -1, 1))
        assert angle <= abs(np.cos(target[1])) * excess + 1e-12
        assert bool(clamped[0, 0]) == (excess > 0)
        np.testing.assert_array_equal(joint[0, 1:], 0.0)  # other arms untouched


def test_an_arm_pinned_on_its_limit_by_a_hair_keeps_its_thrust(qm, mg):
    """Inverted, every arm on a ±180° limit (1 and 3 on α, 2 and 4 on β, the corner a noise-free roll flip reached):
    each arm can push sideways one way only, all the same way, so a 1 mN sideways force is infeasible. The degraded
    solve gives up that millinewton; no arm is unloaded to rewind (which gave up 5.9 N of lift on the design model),
    because the wanted directions are a hair, not REWIND_MIN_ANGLE_RAD, past the limits."""
    prev = np.array([[-np.pi, 0.0], [0.0, np.pi], [np.pi, 0.0], [0.0, -np.pi]])
    r = allocate_12_qp([0.0, -1e-3, -mg, 0.0, 0.0, 0.0], prev, model=qm)
    assert r.degraded and not r.rewinding.any()
    assert np.abs(r.wrench_residual[:3]).max() < 2e-3 and np.abs(r.wrench_residual[3:]).max() < 1e-6
    np.testing.assert_allclose(r.joint_rad, prev, atol=qm.step_rad.max() + 1e-12)  # within a step of the limits


def test_a_transit_heads_somewhere_better_than_where_the_arm_points(qm):
    """An arm on its α limit with the wanted thrust 16° past it: the twin chosen for its transit points closer to the
    wanted direction than the arm does now and is half a turn away (a twin within TWIN_TOL_RAD of the wanted
    direction once included the arm's own joints: that "transit" arrived at once and its cool-down blocked the real
    ones for a second)."""
    from twisttilt.control.qp_allocation import _twin_choice
    from twisttilt.kinematics import thrust_direction

    lim = qm.base.limits
    p = np.array([-np.pi, 0.0])
    q_A = thrust_direction(np.array([-np.pi - np.radians(16.0), 0.0]))
    target = np.array([-np.radians(16.0), np.pi])  # the limited IK's answer: the twin branch (α + π, π − β)
    out = _twin_choice(p, target, q_A, lim.lower_rad[1], lim.upper_rad[1])
    assert thrust_direction(out) @ q_A > thrust_direction(p) @ q_A
    assert np.max(np.abs(out - p)) > np.pi / 2


def test_a_hold_at_gimbal_lock_starts_no_lock_transit(qm, mg):
    """A 90° pitch hold wobbling ±2° about the lock (arms 1 and 3 at β = ±90°) starts no α half-turn: a lock transit
    needs the wanted direction LOCK_SWITCH_RAD (3°) past the lock, a direction passing through, as in a flip."""
    th = np.concatenate([np.linspace(0.0, np.pi / 2, 300),
                         np.pi / 2 + np.radians(2.0) * np.sin(2 * np.pi * 0.5 * DT * np.arange(1500))])
    U_seq = np.stack([-mg * np.sin(th), 0 * th, mg * np.cos(th), 0 * th, 0 * th, 0 * th], -1)
    _, res = _flip(U_seq, np.zeros((4, 2)),
                   lambda U, p, t: allocate_12_qp(U, p, model=qm, thrust_vectors=False, transit_rad=t))
    assert not any(r.transiting.any() for r in res)
    assert max(np.abs(r.wrench_residual).max() for r in res) < 0.02 * mg
