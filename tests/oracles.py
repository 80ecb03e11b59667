"""The readable NumPy formulations of the compiled laws: the oracles that pin twisttilt.kernels bit for bit.

Each function here is the plain-NumPy formulation a kernel replaced, written for reading, not speed: the
actuator laws of models/actuators.py (docs/conventions.md), the sensor tick and fusion of models/sensors.py, and the
x–y inverse kinematics of kinematics.py. The kernels perform the same IEEE operations in the same order (no
fastmath), so the tests compare with ``assert_array_equal``; where NumPy's tan, arctan2, exp or tanh round
differently from libm's, both sides use NumPy's (docs/performance.md). Nothing in src/ imports this module.
"""

from __future__ import annotations

import math

import numpy as np

from twisttilt import kernels
from twisttilt import kinematics as K
from twisttilt.models import actuators as act
from twisttilt.models import sensors as S
from twisttilt.models.signals import Measurement
from twisttilt.rotations import mat2quat_wxyz as mat2quat_fast
from twisttilt.rotations import quat_wxyz2mat

_TWO_PI = 2.0 * math.pi
_INV_TWO_PI = 1.0 / _TWO_PI


def _clip(x, lo, hi) -> np.ndarray:
    """min(max(x, lo), hi), as the laws clip (np.clip's NaN and signed-zero handling is the same here)."""
    return np.minimum(np.maximum(x, lo), hi)


def _f(x) -> np.ndarray:
    return np.asarray(x, dtype=float)


# ---------------------------------------------------------------------------------------------- actuator laws


def joint_loop_step(ref_rad, measured_rad, state: act.JointLoopState, *, gains, dt_s: float, supply_V):
    """Return (volts, new state) of one PID step with clamping anti-windup (Table 5.2; actuators.joint_loop_step)."""
    r = _f(ref_rad)
    y = _f(measured_rad)
    vmax = np.abs(_f(supply_V))
    e = r - y
    raw_rate = (y - state.previous_measured_rad) / dt_s
    a = dt_s / (gains.derivative_filter_s + dt_s)  # backward-Euler first-order low-pass; a = 1 unfiltered
    rate = state.derivative_rad_s + a * (raw_rate - state.derivative_rad_s)
    pd = gains.kp * e - gains.kd * rate
    lim = gains.integral_limit_V
    old = _clip(state.integral_V, -lim, lim)
    trial = _clip(old + gains.ki * e * dt_s, -lim, lim)
    # Clamping: the integral may grow toward a rail only until the output reaches it, never beyond; if the
    # proportional and derivative terms alone already pass the rail it is held.
    integral = np.where(
        (pd + trial > vmax) & (trial > old),
        np.maximum(old, vmax - pd),
        np.where((pd + trial < -vmax) & (trial < old), np.minimum(old, -vmax - pd), trial),
    )
    volts = _clip(pd + integral, -vmax, vmax)
    shape = volts.shape
    new = act.JointLoopState(integral_V=np.broadcast_to(integral, shape).copy(),
                             previous_measured_rad=np.broadcast_to(y, shape).copy(),
                             derivative_rad_s=np.broadcast_to(rate, shape).copy())
    return volts, new


def quantise_duty(duty, resolution: float) -> np.ndarray:
    """The PWM compare register: duty clipped to [−1, 1], rounded to ``resolution`` (half to even), held there."""
    d = _clip(_f(duty), -1.0, 1.0)
    return _clip(np.round(d / resolution) * resolution, -1.0, 1.0)


def duty_to_volts(duty, *, supply_V, resolution: float = act.PWM_RESOLUTION) -> np.ndarray:
    return quantise_duty(duty, resolution) * _f(supply_V)


def volts_to_duty(volts, *, supply_V, resolution: float = act.PWM_RESOLUTION) -> np.ndarray:
    return quantise_duty(_f(volts) / _f(supply_V), resolution)


def quantised_volts(volts, *, supply_V, resolution: float = act.PWM_RESOLUTION) -> np.ndarray:
    """duty_to_volts(volts_to_duty(volts)) in one pass, in the operation order of the 500 Hz loop."""
    v_max = _f(supply_V)
    return _clip(np.round(_f(volts) / (v_max * resolution)) * resolution, -1.0, 1.0) * v_max


def encoder_angle(true_rad, *, counts_per_rev) -> np.ndarray:
    """floor(θ · counts / 2π) · 2π / counts: the count below the true angle (section 4.2.2)."""
    return np.floor(_f(true_rad) * (counts_per_rev / _TWO_PI)) * (_TWO_PI / counts_per_rev)


def gearmotor_torque(volts, omega_out_rad_s, *, motor) -> np.ndarray:
    """N k_t/R · V − N² k_t k_e/R · ω (eq. 4.10–4.14)."""
    return motor.torque_per_volt_N_m_V * _f(volts) - motor.back_emf_damping_N_m_s_rad * _f(omega_out_rad_s)


def stribeck_excess(omega_rad_s, *, excess_N_m, velocity_rad_s, smoothing_rad_s) -> np.ndarray:
    """−ΔF · exp(−(ω/v_s)²) · tanh(ω/ε) (section 4.2.2)."""
    w = _f(omega_rad_s)
    return -excess_N_m * np.exp(-((w / velocity_rad_s) ** 2)) * np.tanh(w / smoothing_rad_s)


def bldc_current(motor_V, omega_rad_s, *, motor, brakes: bool = False) -> np.ndarray:
    """clip((V − k_e ω)/R, 0 or −I_max, I_max) (eq. 4.10 for the BLDC; ``brakes``: an ESC that can brake)."""
    i = (_f(motor_V) - motor.torque_constant_N_m_A * _f(omega_rad_s)) / motor.resistance_ohm
    return _clip(i, -motor.current_limit_A if brakes else 0.0, motor.current_limit_A)


def esc_supply_current(duty, motor_current_A) -> np.ndarray:
    """clip(duty, 0, 1) × motor current (ideal ESC)."""
    return _clip(_f(duty), 0.0, 1.0) * _f(motor_current_A)


def bldc_steady_voltage(omega_rad_s, *, motor, drag_coefficient) -> np.ndarray:
    """k_e ω + R (C_τ ω² / k_t + I_0) for ω > 0, else 0."""
    kt = motor.torque_constant_N_m_A
    w = _f(omega_rad_s)
    v = kt * w + motor.resistance_ohm * (drag_coefficient * w * w / kt + motor.no_load_current_A)
    return np.where(w > 0, v, 0.0)


def esc_duty_for_speed(omega_rad_s, *, motor, drag_coefficient, nominal_supply_V) -> np.ndarray:
    """clip(V_ss(ω) / V_nominal, 0, 1): the controller's nominal PWM→speed map (section 6.7)."""
    v = bldc_steady_voltage(omega_rad_s, motor=motor, drag_coefficient=drag_coefficient)
    return _clip(v / nominal_supply_V, 0.0, 1.0)


def propeller_speed_derivative(omega, motor_V, *, inertia_kg_m2, motor, drag_coefficient) -> np.ndarray:
    """(k_t i − C_τ ω|ω| − k_t I_0 sgn ω) / J, the no-load loss as Coulomb friction (section 4.3.1)."""
    w = _f(omega)
    kt = motor.torque_constant_N_m_A
    drive = kt * bldc_current(motor_V, w, motor=motor) - drag_coefficient * w * np.abs(w)
    loss = kt * motor.no_load_current_A
    net = np.where(w != 0, drive - loss * np.sign(w), np.sign(drive) * np.maximum(np.abs(drive) - loss, 0.0))
    return net / inertia_kg_m2


def supply_step(state: act.SupplyState, current_A, *, supply, dt_s: float, ideal: bool = False,
                nominal_V: float = act.DEFAULT_SUPPLY_V):
    """Return (terminal volts, new state): ideal tether, or V_oc(SoC) − R_int I and coulomb counting (§6.4.2)."""
    i = _f(current_A)
    soc = _f(state.state_of_charge)
    shape = np.broadcast_shapes(i.shape, soc.shape, np.shape(state.charge_drawn_As))
    charge = np.broadcast_to(_f(state.charge_drawn_As) + i * dt_s, shape).copy()
    if supply is None or ideal:
        v = np.full(shape, float(nominal_V if supply is None else supply.nominal_V))
        return v, act.SupplyState(state_of_charge=np.broadcast_to(soc, shape).copy(), charge_drawn_As=charge)
    v_oc = supply.empty_V + soc * (supply.nominal_V - supply.empty_V)
    v = np.broadcast_to(v_oc - supply.internal_resistance_ohm * i, shape).copy()
    new_soc = _clip(soc - i * dt_s / (3600.0 * supply.capacity_Ah), 0.0, 1.0)
    return v, act.SupplyState(state_of_charge=np.broadcast_to(new_soc, shape).copy(), charge_drawn_As=charge)


# ---------------------------------------------------------------------------------------------- sensors


def exact_samples(p_WB_m, v_WB_m_s, R_WB, w_WB_B_rad_s, params: S.SensorParams, q_WB_wxyz=None) -> np.ndarray:
    """sensors._exact_samples as plain NumPy (the reference of its kernel): the packed noise-free samples
    ``(..., n, 14)`` of all sensors (valid flag set).

    ``q_WB_wxyz`` (unit, w ≥ 0) is R_WB's quaternion when the caller has it: it saves mat2quat_wxyz.
    """
    batch = p_WB_m.shape[:-1]
    n = params._mount.shape[0]
    RT = R_WB.swapaxes(-1, -2)
    s = np.empty((*batch, n, S._SAMPLE))
    s[..., S._P] = p_WB_m[..., None, :] + params._mount @ RT
    # Products with the vehicle axis as the rows of one 2-D matrix product would let BLAS pick kernels by the
    # batch size, so a vehicle's last bits would depend on n: they are stacked per vehicle (1 × k rows).
    s[..., S._Q] = mat2quat_fast(R_WB[..., None, :, :]) if q_WB_wxyz is None else q_WB_wxyz[..., None, :]
    wxr = (w_WB_B_rad_s[..., None, :] @ params._skew_cols).reshape(*batch, n, 3)  # w × r_i in B
    s[..., S._V] = v_WB_m_s[..., None, :] + wxr @ RT
    s[..., S._W] = w_WB_B_rad_s[..., None, :]
    s[..., S._OK] = 1.0
    return s


def sensor_step(
    p_WB_m: np.ndarray, v_WB_m_s: np.ndarray, R_WB: np.ndarray, w_WB_B_rad_s: np.ndarray,
    state: S.SensorState, *, params: S.SensorParams,
    rng: np.random.Generator | list | S.NormalBlocks | None,
    noise_scale: float | np.ndarray | None = None, q_WB_wxyz: np.ndarray | None = None,
) -> tuple:
    """sensors.sensor_step as plain NumPy (before its kernels): the reference they must equal bit for bit.

    The same arguments (float arrays) and the same returns as sensor_step; no argument checks.
    """
    n, L = params.n_sensors, params.delay_ticks
    batch = state.burst.shape[:-1]
    sample = exact_samples(p_WB_m, v_WB_m_s, R_WB, w_WB_B_rad_s, params, q_WB_wxyz)
    burst = state.burst
    if params.random:
        z = S._draw(rng, batch, n)
        if params.noise:
            std = params._noise_scale
            if noise_scale is not None:
                std = std * np.asarray(noise_scale, dtype=float)[..., None, None]
            dz = z * std
            # body-side small rotation q ⊗ Exp(δ) (all sensors share the body attitude of sensor 0's slot)
            Lt = (sample[..., :1, S._Q] @ S._QLT).reshape(*batch, 4, 4)
            sample += dz  # position, velocity and gyro noise (the quaternion slot is overwritten next)
            sample[..., S._Q] = quat_exp(dz[..., S._ROTVEC]) @ Lt
        if params.dropouts:
            burst = z[..., S._BURST] < np.where(burst, params._z_stay, params._z_enter)
            sample[..., S._OK] = ~(burst | (z[..., S._DROP] < params._z_drop))
    if L:
        h = state.head
        out = state.pending[..., h, :, :]
        pending = state.pending.copy()
        pending[..., h, :, :] = sample
        head = (h + 1) % L
    else:
        pending, head, out = state.pending, 0, sample
    ok = out[..., S._OK] > 0.5
    held = np.where(ok[..., None], out, state.held)
    age = np.where(ok, 0, state.age_ticks + 1)
    readings = S.SensorReadings(packed=held, valid=ok, age_ticks=age)
    return readings, S.SensorState(pending=pending, head=head, held=held, age_ticks=age, burst=burst)


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Return the unit quaternions (w first) of rotation vectors ``(..., 3)``."""
    th = np.sqrt((rotvec * rotvec).sum(-1, keepdims=True))
    # the vector part is rotvec · sin(θ/2)/θ; at θ = 0 it is 0 whatever the (clamped) ratio
    return np.concatenate([np.cos(0.5 * th), rotvec * (np.sin(0.5 * th) / np.maximum(th, 1e-300))], -1)


def fuse(
    readings: S.SensorReadings, *, params: S.SensorParams, previous: Measurement | None = None
) -> tuple:
    """sensors.fuse as plain NumPy (before its kernels): the reference they must equal bit for bit (no checks)."""
    valid = readings.valid
    n = valid.shape[-1]
    n_valid = valid.sum(-1)
    none = n_valid == 0
    # weights: the valid sensors equally; with none valid, all held readings equally
    used = valid | none[..., None]
    wt = used / used.sum(-1, keepdims=True)
    packed = readings.packed
    q = packed[..., S._Q]
    # Sign-align the quaternions with a reference before averaging: with two sensors sensor 0 will do (if it
    # is not used its sign is irrelevant, and so is the other's); with more, the first used one.
    ref = q[..., :1, :] if n <= 2 else (wt.argmax(-1)[..., None] == np.arange(n))[..., None, :] @ q
    qm = (np.where((q * ref).sum(-1) < 0, -wt, wt)[..., None, :] @ q)[..., 0, :]
    R = quat_wxyz2mat((qm / np.sqrt((qm * qm).sum(-1, keepdims=True)))[..., None, :])[..., 0, :, :]
    mean = (wt[..., None, :] @ packed)[..., 0, :]
    w_B = mean[..., S._W]
    lever = (wt[..., None, :] @ params._mount_skew)[..., 0, :]  # (..., 12): r̄ and Σ wt_i [r_i]× (stacked)
    r_bar = lever[..., :3]
    wxr = (w_B[..., None, :] @ lever[..., 3:].reshape(*lever.shape[:-1], 3, 3))  # (..., 1, 3) w × r̄
    lever_W = np.concatenate([r_bar[..., None, :], wxr], -2) @ R.swapaxes(-1, -2)
    p_B = mean[..., S._P] - lever_W[..., 0, :]
    v_B = mean[..., S._V] - lever_W[..., 1, :]
    if previous is not None and none.any():
        a = none[..., None]
        p_B = np.where(a, previous.p_WB_m, p_B)
        v_B = np.where(a, previous.v_WB_m_s, v_B)
        R = np.where(a[..., None], previous.R_WB, R)
        w_B = np.where(a, previous.w_WB_B_rad_s, w_B)
    stale = readings.age_ticks.min(-1)
    return Measurement(p_WB_m=p_B, v_WB_m_s=v_B, R_WB=R, w_WB_B_rad_s=w_B), S.FuseInfo(n_valid, stale)


# ---------------------------------------------------------------------------------------------- IK


def ik_xy(
    q_A: np.ndarray,
    prev_joint_rad: np.ndarray,
    limits: K.JointLimits,
    zero_eps_rad2_s2: float | None = K.ZERO_EPS_RAD2_S2,
    lock_eps_rad: float = K.LOCK_EPS_RAD,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Return (joint_rad (..., n, 2), omega_rad_s (..., n), clamped (..., n) bool): x–y chain IK.

    ``zero_eps_rad2_s2=None`` skips the zero-thrust test and ω (returned as None), for unit directions.
    Written with few numpy calls on tiny arrays: this runs at 100 Hz on batch shape ().
    """
    q = np.asarray(q_A, dtype=float)
    # The joints cannot be outside their limits; measuring distances from a clipped prev also bounds them.
    P = np.minimum(np.maximum(prev_joint_rad, limits.lower_rad), limits.upper_rad)
    a_p = P[..., 0]
    sa, ca = K.sin_cos(a_p)
    qx, qy, qz = q[..., 0], q[..., 1], q[..., 2]
    # Work relative to the previous α: (y1, z1) are (q_y, q_z) seen in the frame Rx(α_p). Branch 1 is
    # α = α_p + atan2(−y1, z1), β = atan2(q_x, |(y1, z1)|); y1 = 0 means that α_p itself reaches q. At gimbal
    # lock y1 = z1 = 0, so branch 1 or branch 2 (Δα = ±π, +π) keeps α = α_p: α holds its last value.
    y1 = ca * qy + sa * qz
    z1 = ca * qz - sa * qy
    # sqrt of sums of squares, not hypot (3.4× slower here): thrusts are far from overflow and underflow, and
    # sqrt(fl(z²)) = |z| exactly in binary floating point, which the lock snap below relies on.
    rho2 = y1 * y1 + z1 * z1
    rho = np.sqrt(rho2)
    r = np.sqrt(qx * qx + rho2)  # |q|
    # Directions within lock_eps_rad of the plane reachable with α = α_p snap onto it (α held; this also
    # absorbs rounding such as R_ABᵀ x̂ = (−1, 1e-16, 0) for the exact lock).
    keep = np.abs(y1) > lock_eps_rad * r
    y1 = np.where(keep, y1, 0.0)
    rho = np.where(keep, rho, np.abs(z1))
    # Candidates relative to prev, columns (α1 − α_p, α2 − α_p, β1 − β_p, β2 − β_p) with branch 2 =
    # (α1 + π, π − β1), written column by column into one array (no (…, 3) @ (3, 4) product).
    D = np.empty((*y1.shape, 4))
    np.arctan2(-y1, z1, out=D[..., 0])  # Δα = α1 − α_p ∈ [−π, π]
    np.add(D[..., 0], np.pi, out=D[..., 1])
    beta1 = np.arctan2(qx, rho)  # β1; accurate near gimbal lock, unlike asin(t_x)
    b_p = P[..., 1]
    np.subtract(beta1, b_p, out=D[..., 2])
    np.negative(beta1, out=beta1)
    np.subtract(beta1, b_p, out=D[..., 3])
    D[..., 3] += np.pi
    # Both branches, each joint on its 2π wrap nearest to prev (distance and box limits are separable per
    # joint, so this is the nearest of all wraps); since prev lies inside the limits, one 2π step brings a
    # wrap that left them back inside whenever the joint's range spans 2π.
    D -= _TWO_PI * np.rint(D * _INV_TWO_PI)
    P4 = np.repeat(P, 2, axis=-1)  # (α_p, α_p, β_p, β_p)
    X = D + P4
    np.subtract(X, _TWO_PI, out=X, where=X > limits.cand_upper_rad)
    np.add(X, _TWO_PI, out=X, where=X < limits.cand_lower_rad)
    D = X - P4
    D *= D
    cost = D[..., :2] + D[..., 2:]  # (..., n, 2): squared joint-space distance of branch 1, 2
    if not limits.full_range:
        outside = ((X > limits.cand_upper_rad) | (X < limits.cand_lower_rad)).astype(float)
        cost += (outside[..., :2] + outside[..., 2:]) * kernels.IK_OUTSIDE_PENALTY_RAD2
    c1, c2 = cost[..., 0], cost[..., 1]
    # Nearest branch inside the limits, else the nearest of all, clamped onto the limits.
    chosen = np.where((c2 < c1)[..., None], X[..., 1::2], X[..., 0::2])
    joint = np.minimum(np.maximum(chosen, limits.lower_rad), limits.upper_rad)
    if limits.full_range:
        clamped = np.zeros(r.shape, dtype=bool)
    else:
        clamped = np.minimum(c1, c2) >= 0.5 * kernels.IK_OUTSIDE_PENALTY_RAD2
    if zero_eps_rad2_s2 is None:
        return joint, None, clamped
    zero = r <= zero_eps_rad2_s2
    joint = np.where(zero[..., None], P, joint)
    omega = np.sqrt(np.where(zero, 0.0, r))
    return joint, omega, np.greater(clamped, zero)  # clamped and not zero


# ------------------------------------------------------------------------- the high-level laws (control/laws.py)


def position_law(p, v, R, p_ref, v_ref, integral, *, gains, model, dt_s):
    """Eq. 5.1, 5.3–5.4 in NumPy: (u_F in B ``(..., 3)``, the clamped integrator ``(..., 3)``)."""
    e_p = p - p_ref
    e_v = v - v_ref
    integral = _clip(integral + e_p * dt_s, -gains.integral_state_limit, gains.integral_state_limit)
    a_W = -gains.kp * e_p - gains.ki * integral - gains.kd * e_v
    a_W[..., 2] += model.gravity_m_s2
    return model.mass_kg * np.einsum("...ji,...j->...i", R, a_W), integral


def attitude_law(R, w, R_ref, w_ref_B, integral, *, gains, model, dt_s, rate_filtered=None):
    """Eq. 5.2, 5.5–5.6 in NumPy: (u_τ ``(..., 3)``, the clamped integrator, the low-passed rate error)."""
    M = np.swapaxes(R_ref, -1, -2) @ R
    e_R = 0.5 * (M[..., [2, 0, 1], [1, 2, 0]] - M[..., [1, 2, 0], [2, 0, 1]])
    w_ref_W = (R_ref @ w_ref_B[..., None])[..., 0]
    e_w = w - np.einsum("...j,...ji->...i", w_ref_W, R)
    integral = _clip(integral + e_R * dt_s, -gains.integral_state_limit, gains.integral_state_limit)
    Iw = np.einsum("...j,ij->...i", w, model.inertia_B_kg_m2)
    h = w[..., [1, 2, 0]] * Iw[..., [2, 0, 1]] - w[..., [2, 0, 1]] * Iw[..., [1, 2, 0]]
    tau_g = (-model.gravity_m_s2 * model.mass_kg) * np.einsum("...j,jk->...k", R[..., 2, :], model.com_skew_T)
    if gains.filters_rate:
        a = gains.rate_filter_weight(dt_s)
        e_w = e_w * (1.0 - a) if rate_filtered is None else a * rate_filtered + (1.0 - a) * e_w
    return h - tau_g - gains.kp * e_R - gains.ki * integral - gains.kd * e_w, integral, e_w


def thrust_vectors_B_xy(joint_rad, omega2_rad2_s2, R_BA_block_T):
    """The body-frame thrust vectors of x–y arms in NumPy: ω² R_BA (sin β, −sin α cos β, cos α cos β) as one
    product with the block-diagonal arm rotations (what kernels.thrust_vectors_rows replaced)."""
    from twisttilt.rotations import sin_cos

    s, c = sin_cos(joint_rad)
    t = np.stack([s[..., 1], -(s[..., 0] * c[..., 1]), c[..., 0] * c[..., 1]], axis=-1)
    flat = t.reshape(*t.shape[:-2], R_BA_block_T.shape[0])
    return np.einsum("...j,jk->...k", flat, R_BA_block_T).reshape(t.shape) * omega2_rad2_s2[..., None]
