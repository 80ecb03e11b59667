"""Actuator models against independent references: ODE integration, the eq. 4.16 transfer function, loops."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import oracles
from twisttilt import load_vehicle
from twisttilt.models.actuators import (
    PWM_RESOLUTION,
    JointLoopState,
    SupplyState,
    bldc_current,
    bldc_steady_speed,
    bldc_steady_voltage,
    duty_to_volts,
    encoder_angle,
    encoder_counts,
    esc_duty_for_speed,
    esc_supply_current,
    gearmotor_torque,
    joint_loop_step,
    propeller_speed_derivative,
    propeller_spin_inertia_kg_m2,
    quantised_volts,
    stribeck_excess,
    stribeck_excess_torque,
    stribeck_smoothing_velocity,
    supply_step,
    volts_to_duty,
)
from twisttilt.vehicle import JointLoopGains

DT = 0.002  # the 500 Hz low-level rate (docs/conventions.md)
STEP = math.radians(20.0)
OUTPUT_INERTIA = {"alpha": 9368.3e-6, "beta": 42.4e-6}  # Table 2.1, about each joint's axis
ALPHA_GRAVITY_N_M = 0.251 * 9.81 * 0.06  # α arm mass × g × 6 cm offset of the beta motor (vehicle file)
CHAIN = load_vehicle().arms[0].joints  # the shipped arm's chain (α, β), each joint with its Table 5.2 loop
JOINT_KINDS = tuple(j.name for j in CHAIN)  # ("alpha", "beta"): the chain order along the last axis


# ---------------------------------------------------------------------------------------------------------
# fixtures
# ---------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def joint_motors(vehicle):
    """Return {joint kind: GearMotor} of arm 1, ordered as JOINT_KINDS (alpha and beta have their own)."""
    motors = {j.name: j.motor for j in vehicle.arms[0].joints}
    assert tuple(motors) == JOINT_KINDS
    assert len({m.supply_V for m in motors.values()}) == 1  # one H-bridge rail
    return motors


@pytest.fixture(scope="module")
def gearmotor(joint_motors):
    """The alpha gearmotor, for the checks of a single motor's models."""
    return joint_motors["alpha"]


@pytest.fixture(scope="module")
def rotor(vehicle):
    return vehicle.arms[0].rotor


@pytest.fixture(scope="module")
def hover_speed(vehicle, rotor):
    return math.sqrt(vehicle.mass_kg * vehicle.gravity_m_s2 / (vehicle.n_arms * rotor.thrust_coefficient_N_s2))


# ---------------------------------------------------------------------------------------------------------
# propeller: ESC + BLDC
# ---------------------------------------------------------------------------------------------------------


def _ode(rotor, motor=None):
    motor = motor or rotor.motor
    J = propeller_spin_inertia_kg_m2(rotor)
    C = rotor.drag_coefficient_N_m_s2

    def f(_t, y, volts):
        return [float(propeller_speed_derivative(y[0], volts, inertia_kg_m2=J, motor=motor, drag_coefficient=C))]

    return f


@pytest.mark.parametrize("volts", [3.0, 9.0, 13.5, 18.0, 24.0])
def test_steady_speed_is_the_fixed_point_of_the_speed_ode(rotor, volts):
    sol = solve_ivp(_ode(rotor), (0.0, 4.0), [0.0], args=(volts,), method="LSODA", rtol=1e-11, atol=1e-9)
    w_ode = sol.y[0, -1]
    w_cf = float(bldc_steady_speed(volts, motor=rotor.motor, drag_coefficient=rotor.drag_coefficient_N_m_s2))
    assert abs(float(_ode(rotor)(0, [w_ode], volts)[0])) < 1e-4  # settled
    assert w_cf == pytest.approx(w_ode, rel=1e-7)


def test_steady_speed_with_the_current_limit_binding(rotor):
    limited = dataclasses.replace(rotor.motor, current_limit_A=15.0)
    C = rotor.drag_coefficient_N_m_s2
    w_cf = float(bldc_steady_speed(24.0, motor=limited, drag_coefficient=C))
    kt = limited.torque_constant_N_m_A
    assert w_cf == pytest.approx(math.sqrt(kt * (15.0 - limited.no_load_current_A) / C), rel=1e-12)
    sol = solve_ivp(_ode(rotor, limited), (0.0, 4.0), [0.0], args=(24.0,), method="LSODA", rtol=1e-11, atol=1e-9)
    assert w_cf == pytest.approx(sol.y[0, -1], rel=1e-7)
    assert float(bldc_current(24.0, w_cf, motor=limited)) == pytest.approx(15.0)


def test_steady_speed_edge_cases(rotor):
    m = rotor.motor
    C = rotor.drag_coefficient_N_m_s2
    # no drag: the quadratic degenerates to the linear motor, ω = k_t(V/R − I0)/(k_t²/R) = (V − R I0)/k_e
    w = bldc_steady_speed(12.0, motor=dataclasses.replace(m, current_limit_A=1e4), drag_coefficient=0.0)
    assert float(w) == pytest.approx((12.0 - m.resistance_ohm * m.no_load_current_A) / m.torque_constant_N_m_A)
    # below R·I0 the no-load loss holds the rotor
    np.testing.assert_array_equal(bldc_steady_speed(np.array([0.0, 0.5 * m.resistance_ohm * m.no_load_current_A]),
                                                    motor=m, drag_coefficient=C), 0.0)
    assert float(propeller_speed_derivative(0.0, 0.5 * m.resistance_ohm * m.no_load_current_A,
                                            inertia_kg_m2=1e-3, motor=m, drag_coefficient=C)) == 0.0


def test_hover_needs_about_13_A_of_motor_current(rotor, hover_speed):
    m = rotor.motor
    C = rotor.drag_coefficient_N_m_s2
    duty = float(esc_duty_for_speed(hover_speed, motor=m, drag_coefficient=C, nominal_supply_V=24.0))
    volts = duty * 24.0
    i_motor = float(bldc_current(volts, hover_speed, motor=m))
    i_supply = float(esc_supply_current(duty, i_motor))
    print(f"\nhover: ω = {hover_speed:.1f} rad/s, duty {duty:.3f}, motor {volts:.2f} V / {i_motor:.2f} A, "
          f"supply {i_supply:.2f} A per arm, drag {C * hover_speed**2:.3f} N·m")
    assert 400 < hover_speed < 420  # docs/conventions.md, parameters: ≈ 410 rad/s
    assert 10.0 <= i_motor <= 16.0
    # the steady current balances the drag and the no-load loss exactly
    assert m.torque_constant_N_m_A * i_motor == pytest.approx(C * hover_speed**2
                                                              + m.torque_constant_N_m_A * m.no_load_current_A)
    assert i_supply == pytest.approx(duty * i_motor)  # ideal ESC: power in = power out
    assert i_supply * 24.0 == pytest.approx(volts * i_motor)


def test_nominal_esc_map_inverts_the_steady_state(rotor):
    m = rotor.motor
    C = rotor.drag_coefficient_N_m_s2
    w = np.linspace(20.0, 600.0, 59)
    duty = esc_duty_for_speed(w, motor=m, drag_coefficient=C, nominal_supply_V=24.0)
    assert np.all((duty > 0) & (duty < 1)) and np.all(np.diff(duty) > 0)
    np.testing.assert_allclose(bldc_steady_speed(duty * 24.0, motor=m, drag_coefficient=C), w, rtol=1e-10)
    w_max = float(bldc_steady_speed(24.0, motor=m, drag_coefficient=C))
    assert w_max > 550.0  # the 550 rad/s of section 2.1 is within reach of a fresh 24 V supply
    assert float(esc_duty_for_speed(w_max * 1.1, motor=m, drag_coefficient=C, nominal_supply_V=24.0)) == 1.0
    np.testing.assert_array_equal(esc_duty_for_speed(np.array([0.0, -5.0]), motor=m, drag_coefficient=C,
                                                     nominal_supply_V=24.0), 0.0)


def test_a_sagging_supply_lowers_the_speed_for_the_same_duty(vehicle, rotor, hover_speed):
    m = rotor.motor
    C = rotor.drag_coefficient_N_m_s2
    nominal = vehicle.supply.nominal_V
    duty = esc_duty_for_speed(hover_speed, motor=m, drag_coefficient=C, nominal_supply_V=nominal)
    supplies = np.linspace(nominal, vehicle.supply.empty_V, 12)
    w = bldc_steady_speed(duty * supplies, motor=m, drag_coefficient=C)
    assert w[0] == pytest.approx(hover_speed, rel=1e-10)
    assert np.all(np.diff(w) < 0)
    w90 = float(bldc_steady_speed(duty * 0.9 * nominal, motor=m, drag_coefficient=C))
    thrust_loss = 1 - (w90 / hover_speed) ** 2
    print(f"\nat 90 % supply the hover duty gives {w90:.1f} rad/s ({thrust_loss:.1%} less thrust)")
    assert w90 < 0.95 * hover_speed


def _time_to_63(rotor, w0, w1):
    """Time for a duty step from steady ω0 to the duty of steady ω1 to cover 63.2 % of the way."""
    m = rotor.motor
    C = rotor.drag_coefficient_N_m_s2
    volts = float(esc_duty_for_speed(w1, motor=m, drag_coefficient=C, nominal_supply_V=24.0)) * 24.0
    target = w0 + (1 - math.exp(-1)) * (w1 - w0)

    def reached(_t, y, _v):
        return y[0] - target

    reached.terminal = True
    sol = solve_ivp(_ode(rotor), (0.0, 2.0), [w0], args=(volts,), events=reached, rtol=1e-10, atol=1e-9,
                    max_step=1e-3)
    assert sol.t_events[0].size == 1
    return float(sol.t_events[0][0]), volts


def test_esc_spin_down_is_passive_and_slower_than_spin_up(rotor, hover_speed):
    """Fig. 4.6: the ESC drives spin-up with up to 40 A but cannot brake; drag alone spins the rotor down."""
    wh = hover_speed
    t_up, _ = _time_to_63(rotor, wh, 1.2 * wh)
    t_down, v_down = _time_to_63(rotor, wh, 0.8 * wh)
    t_back_down, _ = _time_to_63(rotor, 1.2 * wh, wh)
    t_back_up, _ = _time_to_63(rotor, 0.8 * wh, wh)
    print(f"\n63 % times: hover→+20 % {1e3 * t_up:.1f} ms, hover→−20 % {1e3 * t_down:.1f} ms "
          f"(ratio {t_down / t_up:.2f}); +20 %→hover {1e3 * t_back_down:.1f} ms, −20 %→hover "
          f"{1e3 * t_back_up:.1f} ms (ratio {t_back_down / t_back_up:.2f})")
    assert float(bldc_current(v_down, wh, motor=rotor.motor)) == 0.0  # the current clamps: no braking
    assert t_down / t_up >= 2.0
    assert t_back_down > t_back_up
    # spin-down from hover is the pure drag-and-loss decay J ω̇ = −C ω² − k_t I0 (closed form)
    J = propeller_spin_inertia_kg_m2(rotor)
    C = rotor.drag_coefficient_N_m_s2
    a = math.sqrt(rotor.motor.torque_constant_N_m_A * rotor.motor.no_load_current_A / C)
    w63 = wh + (1 - math.exp(-1)) * (0.8 * wh - wh)
    t_closed = J / (C * a) * (math.atan(wh / a) - math.atan(w63 / a))
    assert t_down == pytest.approx(t_closed, rel=1e-5)


# ---------------------------------------------------------------------------------------------------------
# joint position loops closed with the linear motor model (eq. 4.15–4.16)
# ---------------------------------------------------------------------------------------------------------


def _plant(motors):
    """Return (J, B, K, load) per joint kind, ordered as JOINT_KINDS, from {kind: GearMotor}."""
    J = np.array([OUTPUT_INERTIA[k] + motors[k].armature_kg_m2 for k in JOINT_KINDS])
    B = np.array([motors[k].back_emf_damping_N_m_s_rad + motors[k].viscous_N_m_s_rad for k in JOINT_KINDS])
    K = np.array([motors[k].torque_per_volt_N_m_V for k in JOINT_KINDS])
    load = np.array([ALPHA_GRAVITY_N_M if k == "alpha" else 0.0 for k in JOINT_KINDS])
    return J, B, K, load


def _zoh(J, B, dt):
    """Exact zero-order-hold discretisation of J θ̈ = u − B θ̇ per joint: x⁺ = Φ x + Γ u, x = (θ, θ̇)."""
    Phi = np.empty((J.size, 2, 2))
    Gam = np.empty((J.size, 2))
    for n in range(J.size):
        M = np.zeros((3, 3))
        M[0, 1] = 1.0
        M[1, 1] = -B[n] / J[n]
        M[1, 2] = 1.0 / J[n]
        E = expm(M * dt)
        Phi[n], Gam[n] = E[:2, :2], E[:2, 2]
    return Phi, Gam


def _simulate(motors, *, ref, T, gains=None, hold_until=0.0, sensor=None, actuator=None, controller=None):
    """Simulate both joints (α, β) from rest at 0 under the 500 Hz loop; return (t, θ, volts).

    The plant is eq. 4.15–4.16 (J_tot θ̈ = N k_t/R V − (N² k_t k_e/R + b_out) θ̇ − τ_g), integrated exactly
    between control ticks (the voltage is held). α starts in equilibrium against gravity (integrator
    preloaded with the holding voltage). Before ``hold_until`` the joints are blocked at 0.
    """
    gains = gains or JointLoopGains.of_joints(CHAIN, derivative_filter_s=0.0)
    J, B, K, load = _plant(motors)
    rail = motors["alpha"].supply_V
    Phi, Gam = _zoh(J, B, DT)
    n = round(T / DT)
    x = np.zeros((2, 2))
    state = JointLoopState.initial(np.zeros(2), integral_V=load / K)
    sensor = sensor or (lambda th: th)
    actuator = actuator or (lambda v: v)
    step = controller or (lambda r, y, s: joint_loop_step(r, y, s, gains=gains, dt_s=DT, supply_V=rail))
    t = np.arange(n + 1) * DT
    theta = np.empty((n + 1, 2))
    volts = np.empty((n, 2))
    theta[0] = x[:, 0]
    for k in range(n):
        v, state = step(np.broadcast_to(ref, (2,)), sensor(x[:, 0]), state)
        v = actuator(v)
        volts[k] = v
        x = np.einsum("nij,nj->ni", Phi, x) + Gam * (K * v - load)[:, None]
        if t[k + 1] <= hold_until:
            x[:] = 0.0
        theta[k + 1] = x[:, 0]
    return t, theta, volts


def _metrics(t, y, y0, y1):
    s = (y - y0) / (y1 - y0)
    overshoot = 100.0 * (s.max() - 1.0)
    rise = t[np.argmax(s >= 0.9)] - t[np.argmax(s >= 0.1)]
    return overshoot, rise


def _continuous_step(motors, kind, T):
    """Reference: eq. 4.16 with the continuous PID (derivative on the measurement), scipy's step response."""
    J, B, K, _ = _plant(motors)
    i = JOINT_KINDS.index(kind)
    g = JointLoopGains.of_joints(CHAIN[JOINT_KINDS.index(kind)], derivative_filter_s=0.0)
    num = [K[i] * g.kp, K[i] * g.ki]
    den = [J[i], B[i] + K[i] * g.kd, K[i] * g.kp, K[i] * g.ki]
    t = np.linspace(0.0, T, 20001)
    _, y = signal.step((num, den), T=t)
    return t, y


def test_small_steps_match_the_continuous_closed_loop_of_eq_4_16(joint_motors):
    """Below the rail the 500 Hz sampled loop is the linear eq. 4.16 loop (within two samples of rise time)."""
    small = math.radians(0.2)
    t, th, v = _simulate(joint_motors, ref=small, T=6.0)
    assert np.abs(v).max() < joint_motors["alpha"].supply_V  # linear: the rail is never reached
    for i, kind in enumerate(JOINT_KINDS):
        os_, rise = _metrics(t, th[:, i], 0.0, small)
        tc, yc = _continuous_step(joint_motors, kind, 6.0)
        os_c, rise_c = _metrics(tc, yc, 0.0, 1.0)
        assert os_ == pytest.approx(os_c, abs=2.0)
        assert abs(rise - rise_c) <= 2 * DT


def test_joint_loops_rise_on_the_rail_with_slight_overshoot_like_fig_4_8(joint_motors):
    """A 20° step: the stiff Table 5.2 loops (read per degree) drive the motor on the 7.4 V rail, so the angle
    rises along a slope (section 4.3.3: "the rise time slope and slight overshoot"), then settles exactly."""
    T = 30.0  # β's PI zero nearly cancels a slow closed-loop pole: a long, tiny tail
    t, th, v = _simulate(joint_motors, ref=STEP, T=T)
    rail = joint_motors["alpha"].supply_V
    assert np.all(np.abs(v) <= rail)
    report = []
    for i, kind in enumerate(JOINT_KINDS):
        os_, rise = _metrics(t, th[:, i], 0.0, STEP)
        on_rail_s = DT * np.count_nonzero(np.abs(v[:, i]) >= rail - 1e-9)
        report.append(f"{kind}: overshoot {os_:.1f} % rise {1e3 * rise:.0f} ms, {1e3 * on_rail_s:.0f} ms on the rail, "
                      f"error at {T:.0f} s {np.degrees(abs(th[-1, i] - STEP)) * 3600:.2f}″")
        assert on_rail_s >= 0.02  # the slope: the motor runs at full voltage for part of the rise
        assert 0.02 <= rise <= 0.6
        assert os_ <= 25.0  # slight
        # zero steady error thanks to the integral (α holds against gravity)
        assert abs(th[-1, i] - STEP) < 1e-3 * STEP
    assert _metrics(t, th[:, 0], 0.0, STEP)[0] >= 1.0  # α overshoots visibly, as in Fig. 4.8
    print("\n" + "\n".join(report))


def _sampled_loop_pole_radius(motor, output_inertia, gains):
    """Return max |z| of the 500 Hz PID on the ZOH plant J θ̈ = K V − B θ̇ (eq. 4.16, linear range, unfiltered D).

    State (θ, θ̇, integral term in V, previous θ); the integral takes this step's error as joint_loop_step does.
    """
    J = output_inertia + motor.armature_kg_m2
    B = motor.back_emf_damping_N_m_s_rad + motor.viscous_N_m_s_rad
    Phi, Gam = _zoh(np.array([J]), np.array([B]), DT)
    Gam = Gam[0] * motor.torque_per_volt_N_m_V
    kp, ki, kd = (float(g) for g in (gains.kp, gains.ki, gains.kd))
    # V_k = kp e_k + (I_{k-1} + ki e_k dt) − kd (θ_k − θ_{k−1}) / dt with e_k = −θ_k (reference 0)
    v = np.array([-kp - ki * DT - kd / DT, 0.0, 1.0, kd / DT])
    A = np.zeros((4, 4))
    A[:2, :2] = Phi[0]
    A[:2] += np.outer(Gam, v)
    A[2] = [-ki * DT, 0.0, 1.0, 0.0]
    A[3] = [1.0, 0.0, 0.0, 0.0]
    return np.abs(np.linalg.eigvals(A)).max()


def test_the_beta_loop_needs_the_reflected_rotor_inertia_at_500_hz(joint_motors):
    """Why the vehicle file's N² J_in = 0.02 kg·m² dominates β (42.4 kg·mm² of its own): Table 5.2's β D gain,
    read per degree (17 V·s/rad), makes the sampled loop unstable when β's inertia is a quarter of that.

    The pole radius of the sampled linear loop is the analytic check; the simulated 0.2° step (joint_loop_step
    on the exact ZOH plant) shows the same: it settles with the file's rotor, and with a quarter of the rotor
    inertia it oscillates until the 7.4 V rail bounds it (a limit cycle, not a motor).
    """
    gains = JointLoopGains.of_joints(CHAIN[1], derivative_filter_s=0.0)
    small = math.radians(0.2)
    radii = {}
    for label, k in (("file", 1.0), ("quarter rotor", 0.25)):
        file_beta = joint_motors["beta"]
        beta = dataclasses.replace(file_beta, rotor_inertia_kg_m2=k * file_beta.rotor_inertia_kg_m2)
        motors = dict(joint_motors, beta=beta)
        radii[label] = _sampled_loop_pole_radius(beta, OUTPUT_INERTIA["beta"], gains)
        t, th, v = _simulate(motors, ref=small, T=2.0)
        late = t[1:] > 1.5
        print(f"\nβ loop, {label}: pole radius {radii[label]:.4f}, late |V| max {np.abs(v[late, 1]).max():.2f} V, "
              f"late ptp {np.degrees(np.ptp(th[1:][late, 1])):.3f}°")
        if k == 1.0:
            assert np.abs(v[:, 1]).max() < beta.supply_V  # linear throughout
            assert abs(th[-1, 1] - small) < 0.01 * small  # settled
        else:
            assert np.abs(v[late, 1]).max() == pytest.approx(beta.supply_V)  # still hitting the rail at the end
            assert np.ptp(th[1:][late, 1]) > 0.5 * small  # a sustained oscillation of the order of the step
    # Stable (the largest radius is the slow real PI pole, 0.9996) against unstable.
    assert radii["file"] < 1.0 < radii["quarter rotor"]


def test_joint_loops_with_encoder_and_pwm_quantisation(joint_motors):
    """The full 500 Hz pipeline (encoder floor, duty rounding) keeps the Fig. 4.8 shape."""
    cpr = np.array([joint_motors[k].encoder_counts_per_rev for k in JOINT_KINDS])
    q = 2 * math.pi / cpr
    rail = joint_motors["alpha"].supply_V

    def actuator(v):
        return duty_to_volts(volts_to_duty(v, supply_V=rail), supply_V=rail)

    t, th, v = _simulate(joint_motors, ref=STEP, T=8.0,
                         sensor=lambda th: encoder_angle(th, counts_per_rev=cpr), actuator=actuator)
    t0, th0, _ = _simulate(joint_motors, ref=STEP, T=8.0)
    for i in range(2):
        os_, rise = _metrics(t, th[:, i], 0.0, STEP)
        os0, rise0 = _metrics(t0, th0[:, i], 0.0, STEP)
        assert os_ == pytest.approx(os0, abs=2.0)
        assert rise == pytest.approx(rise0, rel=0.1)
        assert abs(th[-1, i] - STEP) <= 2 * q[i]  # within the encoder's resolution (reading lags by < 1 count)
    np.testing.assert_allclose(np.round(v / (rail * PWM_RESOLUTION)) * rail * PWM_RESOLUTION, v, atol=1e-12)


def test_anti_windup_after_a_long_saturation(joint_motors):
    """Blocked for 2 s at a 60° error, the loop saturates; released, it overshoots about as a fresh step."""
    big = math.radians(60.0)
    T, hold = 8.0, 2.0
    t_free, th_free, _ = _simulate(joint_motors, ref=big, T=T - hold)
    t_blk, th_blk, v_blk = _simulate(joint_motors, ref=big, T=T, hold_until=hold)
    assert np.all(np.abs(v_blk) <= joint_motors["alpha"].supply_V + 1e-12)
    k0 = int(hold / DT)
    rail = joint_motors["alpha"].supply_V
    np.testing.assert_allclose(np.abs(v_blk[k0 - 250 : k0 - 1]), rail)  # saturated while blocked

    # a windup-prone reference controller: the same PID, saturated output, but an unclamped integral
    g = JointLoopGains.of_joints(CHAIN, derivative_filter_s=0.0)

    def naive(r, y, s):
        e = r - y
        integral = s.integral_V + g.ki * e * DT
        rate = (y - s.previous_measured_rad) / DT
        u = np.clip(g.kp * e + integral - g.kd * rate, -joint_motors["alpha"].supply_V, joint_motors["alpha"].supply_V)
        return u, JointLoopState(integral, y.copy(), rate)

    t_nv, th_nv, _ = _simulate(joint_motors, ref=big, T=T, hold_until=hold, controller=naive)
    lines = []
    for i, kind in enumerate(JOINT_KINDS):
        os_free, _ = _metrics(t_free, th_free[:, i], 0.0, big)
        os_aw, _ = _metrics(t_blk[k0:], th_blk[k0:, i], 0.0, big)
        os_nv, _ = _metrics(t_nv[k0:], th_nv[k0:, i], 0.0, big)
        lines.append(f"{kind}: free {os_free:.1f} %, after 2 s blocked {os_aw:.1f} % (naive {os_nv:.1f} %)")
        assert os_aw <= os_free + 5.0
        assert os_nv > os_aw + 20.0
        assert abs(th_blk[-1, i] - big) < 0.01 * big
    print("\n" + "\n".join(lines))


def test_joint_loop_saturation_and_derivative_on_measurement():
    g = JointLoopGains.of_joints(CHAIN, derivative_filter_s=0.0)
    rng = np.random.default_rng(1)
    ref = rng.uniform(-10, 10, (50, 4, 2))
    y = rng.uniform(-10, 10, (50, 4, 2))
    s = JointLoopState(rng.uniform(-3, 3, (50, 4, 2)), rng.uniform(-10, 10, (50, 4, 2)), np.zeros((50, 4, 2)))
    v, _ = joint_loop_step(ref, y, s, gains=g, dt_s=DT, supply_V=7.4)
    assert np.all(np.abs(v) <= 7.4) and np.any(np.abs(v) == 7.4)
    # a reference step gives no derivative kick: only P (and this step's I)
    s0 = JointLoopState.initial(np.zeros(2))
    e = 1e-3  # rad: small enough to stay off the rail with the stiff Table 5.2 gains
    v, s1 = joint_loop_step(np.full(2, e), np.zeros(2), s0, gains=g, dt_s=DT, supply_V=7.4)
    np.testing.assert_allclose(v, g.kp * e + g.ki * e * DT)
    np.testing.assert_allclose(s1.integral_V, g.ki * e * DT)
    # a measured move gives −kd ẏ; the low-pass takes a fraction dt/(τ + dt) of it
    d = 1e-4
    v, _ = joint_loop_step(np.full(2, d), np.full(2, d), s0, gains=g, dt_s=DT, supply_V=7.4)
    np.testing.assert_allclose(v, -g.kd * d / DT)
    gf = JointLoopGains.of_joints(CHAIN, derivative_filter_s=3 * DT)
    v, s2 = joint_loop_step(np.full(2, d), np.full(2, d), s0, gains=gf, dt_s=DT, supply_V=7.4)
    np.testing.assert_allclose(s2.derivative_rad_s, 0.25 * d / DT)
    # the integral clamp
    s3 = JointLoopState.initial(np.zeros(2), integral_V=2.9999)
    _, s4 = joint_loop_step(np.full(2, e), np.zeros(2), s3, gains=g, dt_s=DT, supply_V=7.4)
    np.testing.assert_allclose(s4.integral_V, 3.0)
    with pytest.raises(ValueError):
        JointLoopGains.of_joints(dataclasses.replace(CHAIN[0], loop=None))
    with pytest.raises(ValueError):
        JointLoopGains(kp=-1.0, ki=0.0, kd=0.0)


def test_joint_loop_batch_equals_loop():
    rng = np.random.default_rng(7)
    shape = (6, 4, 2)
    g = JointLoopGains.of_joints(CHAIN, derivative_filter_s=0.004)
    per_kind = [JointLoopGains.of_joints(j, derivative_filter_s=0.004) for j in CHAIN]
    supply = rng.uniform(6.0, 8.0, shape)
    state = JointLoopState(rng.uniform(-2, 2, shape), rng.uniform(-1, 1, shape), rng.uniform(-1, 1, shape))
    singles = np.empty(shape, dtype=object)
    for idx in np.ndindex(shape):
        singles[idx] = JointLoopState(state.integral_V[idx], state.previous_measured_rad[idx],
                                      state.derivative_rad_s[idx])
    for _ in range(5):
        ref = rng.uniform(-2, 2, shape)
        y = rng.uniform(-2, 2, shape)
        v, state = joint_loop_step(ref, y, state, gains=g, dt_s=DT, supply_V=supply)
        for idx in np.ndindex(shape):
            vs, singles[idx] = joint_loop_step(ref[idx], y[idx], singles[idx], gains=per_kind[idx[-1]], dt_s=DT,
                                               supply_V=supply[idx])
            assert vs.shape == ()
            assert float(vs) == v[idx]
            assert float(singles[idx].integral_V) == state.integral_V[idx]
            assert float(singles[idx].derivative_rad_s) == state.derivative_rad_s[idx]


# ---------------------------------------------------------------------------------------------------------
# PWM map, encoder, Stribeck
# ---------------------------------------------------------------------------------------------------------


def test_duty_volts_map():
    d = np.array([-1.5, -1.0, -0.12345, 0.0, 0.0004, 0.0006, 0.5, 0.9996, 2.0])
    np.testing.assert_allclose(duty_to_volts(d, supply_V=7.4),
                               7.4 * np.array([-1.0, -1.0, -0.123, 0.0, 0.0, 0.001, 0.5, 1.0, 1.0]), atol=1e-12)
    v = np.linspace(-7.4, 7.4, 1001)
    back = duty_to_volts(volts_to_duty(v, supply_V=7.4), supply_V=7.4)
    assert np.max(np.abs(back - v)) <= 0.5 * PWM_RESOLUTION * 7.4 + 1e-12
    np.testing.assert_allclose(volts_to_duty(np.array([-20.0, 20.0]), supply_V=7.4), [-1.0, 1.0])
    np.testing.assert_allclose(duty_to_volts(0.3, supply_V=7.4, resolution=0.25), 0.25 * 7.4)
    with pytest.raises(ValueError):
        duty_to_volts(0.3, supply_V=7.4, resolution=0.0)


def test_encoder_quantisation_floors_to_the_count_below(gearmotor):
    cpr = gearmotor.encoder_counts_per_rev
    q = 2 * math.pi / cpr
    theta = np.random.default_rng(3).uniform(-20.0, 20.0, 100_000)
    err = encoder_angle(theta, counts_per_rev=cpr) - theta
    assert np.all(err <= 1e-12) and np.all(err > -q - 1e-12)
    assert np.mean(err) == pytest.approx(-q / 2, rel=0.02)
    np.testing.assert_array_equal(encoder_counts(np.array([0.0, 0.4 * q, 1.0001 * q, -0.1 * q, -1.5 * q]),
                                                 counts_per_rev=cpr), [0, 0, 1, -1, -2])
    assert float(encoder_angle(2 * math.pi, counts_per_rev=cpr)) == pytest.approx(2 * math.pi)


def test_stribeck_excess_shape(gearmotor):
    vs = gearmotor.stribeck_velocity_rad_s
    w = np.linspace(-10 * vs, 10 * vs, 2001)
    tau = stribeck_excess_torque(w, motor=gearmotor)
    np.testing.assert_allclose(tau, -stribeck_excess_torque(-w, motor=gearmotor), atol=1e-15)  # odd
    assert float(stribeck_excess_torque(0.0, motor=gearmotor)) == 0.0
    assert np.all(tau * w <= 0)  # dissipative
    far = np.abs(w) > 0.5 * vs  # tanh ≈ ±1: the Stribeck curve's excess over Coulomb
    np.testing.assert_allclose(np.abs(tau[far]), gearmotor.stribeck_N_m * np.exp(-((w[far] / vs) ** 2)),
                               rtol=1e-4)
    assert np.max(np.abs(tau)) > 0.8 * gearmotor.stribeck_N_m  # most of the breakaway peak is kept
    np.testing.assert_allclose(gearmotor_torque(1.0, 0.5, motor=gearmotor),
                               gearmotor.torque_per_volt_N_m_V - 0.5 * gearmotor.back_emf_damping_N_m_s_rad)


def _coast(motor, J, eps, w0=0.02, T=1.0):
    """Coast a joint on back-EMF damping (exact) + Stribeck excess held over each 2 ms tick; return ω."""
    B = motor.back_emf_damping_N_m_s_rad + motor.viscous_N_m_s_rad
    a = math.exp(-B * DT / J)
    w = [w0]
    for _ in range(int(T / DT)):
        tau = float(stribeck_excess_torque(w[-1], motor=motor, smoothing_rad_s=eps))
        w.append(a * w[-1] + (1 - a) * tau / B)
    return np.array(w)


def test_stribeck_smoothing_does_not_chatter(gearmotor):
    J = OUTPUT_INERTIA["beta"] + gearmotor.armature_kg_m2
    eps = stribeck_smoothing_velocity(motor=gearmotor, inertia_kg_m2=J, dt_s=DT)
    assert eps * 1.0 >= 0.1 * gearmotor.stribeck_velocity_rad_s
    w = _coast(gearmotor, J, eps)
    assert np.all(w > 0) and np.all(np.diff(w) <= 0)  # decays monotonically to rest, no sign flip
    w_bad = _coast(gearmotor, J, 1e-6)  # a (nearly) discontinuous sign chatters at 500 Hz
    assert np.count_nonzero(np.diff(np.sign(w_bad[len(w_bad) // 2:])) != 0) > 100


# ---------------------------------------------------------------------------------------------------------
# supply
# ---------------------------------------------------------------------------------------------------------


def test_battery_counts_charge_and_sags(vehicle):
    sup = vehicle.supply
    state = SupplyState.full()
    i, dt, n = 30.0, 0.002, 5000  # 10 s at 30 A
    volts = []
    for _ in range(n):
        v, state = supply_step(state, i, supply=sup, dt_s=dt)
        volts.append(float(v))
    assert float(state.charge_drawn_As) == pytest.approx(i * dt * n, rel=1e-12)
    assert float(state.state_of_charge) == pytest.approx(1 - i * dt * n / (3600 * sup.capacity_Ah), rel=1e-12)
    assert volts[0] == pytest.approx(sup.nominal_V - sup.internal_resistance_ohm * i)
    assert np.all(np.diff(volts) < 0)  # the open-circuit voltage falls with the charge drawn
    currents = np.array([0.0, 10.0, 20.0, 40.0, 80.0])
    v, _ = supply_step(SupplyState.full(currents.shape), currents, supply=sup, dt_s=dt)
    assert np.all(np.diff(v) < 0)
    np.testing.assert_allclose(v, sup.nominal_V - sup.internal_resistance_ohm * currents)
    # empty: V_oc = V_empty, SoC held at 0
    v, s = supply_step(SupplyState(np.array(1e-9), np.array(0.0)), 100.0, supply=sup, dt_s=1.0)
    assert float(s.state_of_charge) == 0.0
    v, s = supply_step(s, 0.0, supply=sup, dt_s=1.0)
    assert float(v) == pytest.approx(sup.empty_V)


def test_ideal_supply_is_constant(vehicle):
    state = SupplyState.full()
    for _ in range(10):
        v1, state = supply_step(state, 50.0, supply=None, dt_s=0.1)
        assert float(v1) == 24.0
    assert float(state.charge_drawn_As) == pytest.approx(50.0)
    assert float(state.state_of_charge) == 1.0
    v2, _ = supply_step(state, 50.0, supply=vehicle.supply, dt_s=0.1, ideal=True)
    assert float(v2) == vehicle.supply.nominal_V


def test_supply_batch_equals_loop(vehicle):
    rng = np.random.default_rng(11)
    shape = (6, 4, 2)
    state = SupplyState(rng.uniform(0.2, 1.0, shape), rng.uniform(0, 1000, shape))
    singles = {idx: SupplyState(state.state_of_charge[idx], state.charge_drawn_As[idx]) for idx in np.ndindex(shape)}
    for _ in range(4):
        current = rng.uniform(0, 60, shape)
        v, state = supply_step(state, current, supply=vehicle.supply, dt_s=0.002)
        for idx in np.ndindex(shape):
            vs, singles[idx] = supply_step(singles[idx], current[idx], supply=vehicle.supply, dt_s=0.002)
            assert float(vs) == v[idx]
            assert float(singles[idx].state_of_charge) == state.state_of_charge[idx]
            assert float(singles[idx].charge_drawn_As) == state.charge_drawn_As[idx]


# ---------------------------------------------------------------------------------------------------------
# the compiled laws are their plain-NumPy formulations (tests/oracles.py), bit for bit
# ---------------------------------------------------------------------------------------------------------


def _per_vehicle(motor, rng, n):
    """A motor namespace whose parameters are ``(n, 1)`` arrays around ``motor``'s (a batch of vehicles)."""
    names = ("torque_constant_N_m_A", "resistance_ohm", "current_limit_A", "no_load_current_A")
    return SimpleNamespace(**{k: getattr(motor, k) * rng.uniform(0.9, 1.1, (n, 1)) for k in names})


def _assert_same(got, want):
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape and got.dtype == want.dtype
    np.testing.assert_array_equal(got, want)


# A compiled comparison with a NaN raises the invalid-operation flag (NumPy's own comparisons are quiet): the same
# values, plus NumPy's "invalid value encountered" warning for NaN inputs (docs/performance.md).
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_every_array_law_is_its_numpy_formulation_bit_for_bit(vehicle, gearmotor, rotor):
    """The public API (twisttilt.kernels' ufuncs) equals tests/oracles.py on broadcast batches, edge values included:
    zero, negative and non-finite inputs, PWM ties, encoder edges, the rails and per-vehicle parameter arrays."""
    rng = np.random.default_rng(17)
    n = 5
    edges = np.array([0.0, -0.0, 1e-300, -1e-300, np.inf, -np.inf, np.nan])
    # joint loops: two kinds × a batch, some on the rail, the integral beyond its clamp
    gains = JointLoopGains.of_joints(CHAIN, derivative_filter_s=0.004)
    shape = (n, 4, 2)
    state = JointLoopState(integral_V=rng.uniform(-4.0, 4.0, shape), previous_measured_rad=rng.normal(0, 0.5, shape),
                           derivative_rad_s=rng.normal(0.0, 2.0, shape))
    measured = state.previous_measured_rad + rng.normal(0.0, 0.01, shape)
    ref = measured + rng.normal(0.0, 0.02, shape) * 10.0 ** rng.integers(-2, 3, shape)
    for supply_V in (7.4, rng.uniform(6.0, 8.0, (n, 1, 1))):
        for g in (gains, JointLoopGains.of_joints(CHAIN[1])):
            got, got_state = joint_loop_step(ref, measured, state, gains=g, dt_s=DT, supply_V=supply_V)
            want, want_state = oracles.joint_loop_step(ref, measured, state, gains=g, dt_s=DT, supply_V=supply_V)
            _assert_same(got, want)
            for name in ("integral_V", "previous_measured_rad", "derivative_rad_s"):
                _assert_same(getattr(got_state, name), getattr(want_state, name))
    # one joint: shape ()
    one = JointLoopState.initial(0.1)
    _assert_same(joint_loop_step(0.2, 0.1, one, gains=gains, dt_s=DT, supply_V=7.4)[0],
                 oracles.joint_loop_step(0.2, 0.1, one, gains=gains, dt_s=DT, supply_V=7.4)[0])
    # PWM and encoder: ties of the duty rounding, encoder edges, beyond the rails
    volts = np.concatenate([rng.uniform(-9.0, 9.0, 200), (np.arange(-20, 21) + 0.5) * 7.4 * PWM_RESOLUTION, edges])
    for supply in (7.4, -7.4, rng.uniform(6.0, 8.0, (3, 1))):
        _assert_same(quantised_volts(volts, supply_V=supply), oracles.quantised_volts(volts, supply_V=supply))
        _assert_same(volts_to_duty(volts, supply_V=supply), oracles.volts_to_duty(volts, supply_V=supply))
        _assert_same(duty_to_volts(volts / 7.4, supply_V=supply), oracles.duty_to_volts(volts / 7.4, supply_V=supply))
    counts = gearmotor.encoder_counts_per_rev
    angles = np.concatenate([rng.uniform(-7.0, 7.0, 200), np.arange(-5, 6) * (2.0 * math.pi / counts), edges])
    for c in (counts, 4):
        _assert_same(encoder_angle(angles, counts_per_rev=c), oracles.encoder_angle(angles, counts_per_rev=c))
    # gearmotor and Stribeck
    w = np.concatenate([rng.normal(0.0, 2.0, 200), edges])
    _assert_same(gearmotor_torque(volts[:, None], w, motor=gearmotor),
                 oracles.gearmotor_torque(volts[:, None], w, motor=gearmotor))
    excess = rng.uniform(0.0, 0.05, (3, 1))
    _assert_same(stribeck_excess(w, excess_N_m=excess, velocity_rad_s=0.3, smoothing_rad_s=0.03),
                 oracles.stribeck_excess(w, excess_N_m=excess, velocity_rad_s=0.3, smoothing_rad_s=0.03))
    # propeller, ESC and supply, with one motor and with per-vehicle arrays
    omega = np.concatenate([rng.uniform(-50.0, 900.0, (40,)), edges])
    motor_V = np.concatenate([rng.uniform(-2.0, 26.0, (40,)), edges])[:, None]
    duty = np.concatenate([rng.uniform(-0.2, 1.2, (40,)), edges])
    J = propeller_spin_inertia_kg_m2(rotor)
    C = rotor.drag_coefficient_N_m_s2
    for motor in (rotor.motor, _per_vehicle(rotor.motor, rng, 47)):
        _assert_same(bldc_current(motor_V, omega, motor=motor), oracles.bldc_current(motor_V, omega, motor=motor))
        _assert_same(propeller_speed_derivative(omega, motor_V, inertia_kg_m2=J, motor=motor, drag_coefficient=C),
                     oracles.propeller_speed_derivative(omega, motor_V, inertia_kg_m2=J, motor=motor,
                                                        drag_coefficient=C))
        _assert_same(bldc_steady_voltage(omega, motor=motor, drag_coefficient=C),
                     oracles.bldc_steady_voltage(omega, motor=motor, drag_coefficient=C))
        for nominal in (24.0, rng.uniform(20.0, 25.0, (47, 1))):
            _assert_same(esc_duty_for_speed(omega, motor=motor, drag_coefficient=C, nominal_supply_V=nominal),
                         oracles.esc_duty_for_speed(omega, motor=motor, drag_coefficient=C, nominal_supply_V=nominal))
    _assert_same(esc_supply_current(duty, motor_V), oracles.esc_supply_current(duty, motor_V))
    supply = vehicle.supply
    current = np.concatenate([rng.uniform(-5.0, 80.0, 40), edges])
    soc = SupplyState(state_of_charge=rng.uniform(-0.1, 1.1, (47,)), charge_drawn_As=rng.uniform(0, 900.0, (47,)))
    batch = SimpleNamespace(empty_V=rng.uniform(19, 20, (47,)), nominal_V=24.0, internal_resistance_ohm=0.05,
                            capacity_Ah=5.0)  # per-vehicle parameters
    for s, st_, i in ((supply, soc, current), (supply, SupplyState.full(), 12.0), (None, soc, current),
                      (batch, soc, current)):
        for ideal in (False, True):
            (v1, s1), (v2, s2) = (f(st_, i, supply=s, dt_s=DT, ideal=ideal) for f in (supply_step, oracles.supply_step))
            _assert_same(v1, v2)
            _assert_same(s1.state_of_charge, s2.state_of_charge)
            _assert_same(s1.charge_drawn_As, s2.charge_drawn_As)
