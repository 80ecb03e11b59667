"""Every compiled kernel of twisttilt in one file: the actuator laws, the 500 Hz low level, sensors, IK, truth read.

One file because numba's on-disk cache (``cache=True``) tracks only the source file of the kernel it compiles: a
kernel that calls a helper from another file keeps its stale machine code when only the helper changes
(docs/performance.md). So the scalar helpers exist once, here, and every kernel that uses them lives beside them.
This module sits in the bottom layer (it imports nothing from twisttilt): the kinematics below the models use it.

What is here:

- **The actuator laws** (docs/conventions.md; dissertation sections 4.2.2, 4.3.1, 6.4.2, 6.7), each written once as a
  small scalar function: :func:`encoder_angle`, :func:`joint_pid` (PID with clamping anti-windup),
  :func:`pwm_volts` / :func:`pwm_duty` (PWM quantisation), :func:`gearmotor_torque` (eq. 4.10–4.14),
  :func:`stribeck_torque`, :func:`bldc_current`, :func:`esc_supply_current`, :func:`propeller_acceleration`
  (the propeller speed ODE), :func:`steady_voltage` / :func:`esc_duty_for_speed` (the nominal ESC map) and
  :func:`battery_step`. :func:`low_level_tick` and :func:`esc_duty` call them per vehicle; the ``*_ufunc``
  forms are the same functions as float64 NumPy (g)ufuncs (broadcasting; built on first use, cached), which
  :mod:`twisttilt.models.actuators` wraps as the public array API.
- **The 500 Hz low level**, :func:`low_level_tick`, over the multibody plant's ``(n, …)`` batch.
- **The sensor tick and fusion** (:mod:`twisttilt.models.sensors`), the **IK** (:mod:`twisttilt.kinematics`) and
  the multibody plant's **truth read**: their elementwise work, between the matrix products and the
  transcendental functions that stay NumPy's.
- **daqp's C solver called from compiled code**, :func:`daqp_entry` and :func:`daqp_quadprog_rows`: one compiled
  loop solves a batch of small QPs through daqp's ``daqp_quadprog`` (the constrained allocator,
  :mod:`twisttilt.control.qp_allocation`), with the structs of the installed daqp laid out as record dtypes.

Bits: no fastmath, so no contraction into FMAs, and each kernel does the IEEE operations of its NumPy
formulation in the same order (the oracles in tests/oracles.py pin them). ``exp``, ``tanh``, ``tan`` and
``arctan2`` stay NumPy's, computed by the callers around the kernels: NumPy's vectorised versions round some last
bits differently from libm's. Batch = single: each vehicle's arithmetic reads only its own rows, whatever n.
"""

from __future__ import annotations

import contextlib
import ctypes
import warnings
from dataclasses import dataclass

import numba
import numpy as np
from llvmlite import ir
from numba.core import types as nb_types
from numba.extending import intrinsic

# Columns of the per-joint constants (n, n_joints_total, J_COUNT)
J_COUNT_PER_RAD = 0  # encoder counts per rad, counts_per_rev / 2π
J_RAD_PER_COUNT = 1  # 2π / counts_per_rev
J_KP = 2  # V/rad
J_KI = 3  # V/(rad·s)
J_KD = 4  # V·s/rad
J_FILTER = 5  # derivative low-pass factor dt / (τ_f + dt) (1: unfiltered)
J_INTEGRAL_LIMIT = 6  # V
J_RAIL = 7  # |supply_V|, the H-bridge rail in V
J_SUPPLY = 8  # supply_V (signed, as quantised_volts takes it)
J_PWM_STEP = 9  # supply_V · PWM resolution, V per duty step
J_PWM_RESOLUTION = 10  # duty step (actuators.PWM_RESOLUTION)
J_STRIBECK = 11  # −(F_s − F_c), N·m: the Stribeck excess is this × exp(−(ω/v_s)²) × tanh(ω/ε)
J_TORQUE_PER_V = 12  # stall torque per volt at the joint, N k_t / R, N·m/V (the precession feed-forward's scale)
J_COUNT = 13

# Columns of the per-arm propeller constants (n, n_arms, A_COUNT)
A_KT = 0  # torque constant k_t = k_e, N·m/A
A_R = 1  # resistance, Ω
A_I_MAX = 2  # ESC current limit, A
A_I_NO_LOAD = 3  # no-load current I_0, A
A_C_P = 4  # thrust coefficient, N·s²
A_C_TAU = 5  # drag coefficient, N·m·s²
A_INERTIA = 6  # spin inertia (propeller + bell), kg·m²
A_SPIN = 7  # spin sense, +1 ccw (angular velocity along +t), −1 cw
A_COUNT = 8

# Columns of the per-vehicle supply constants (n, S_COUNT)
S_EMPTY_V = 0
S_NOMINAL_V = 1
S_R_INT = 2  # internal resistance, Ω
S_CAPACITY_AH = 3
S_COUNT = 4

# Bits of the ``mode`` argument: which effects the tick models.
MODE_ENCODER = 1  # quantise the measured joint angles
MODE_FRICTION = 2  # add the Stribeck excess torques
MODE_ESC_BRAKES = 4  # the ESC may brake (esc_asymmetry off): current in [−I_max, I_max], not [0, I_max]
MODE_BATTERY = 8  # the supply sags and discharges (else an ideal tether)
MODE_IDEAL = 16  # ideal actuators: joints are servos (ctrl = reference, torque = bias), ω = command
MODE_SPINNING = 32  # the propellers spin in MuJoCo (else ω is a separate state, welded propellers)
MODE_PRECESSION_FF = 64  # the joint loops add the precession feed-forward of eq. 4.24–4.25 (precession_feedforward)

_WELDED_SUBSTEPS = 4


# ---------------------------------------------------------------------------------------------------------------
# Scalar helpers (once: see the module docstring)
# ---------------------------------------------------------------------------------------------------------------


@numba.njit(inline="always")
def _maximum(a: float, b: float) -> float:
    """np.maximum of two floats, to the bit: NaN propagates, and a tie (−0 vs +0) gives b."""
    return a if (a > b or a != a) else b


@numba.njit(inline="always")
def _minimum(a: float, b: float) -> float:
    """np.minimum of two floats, to the bit: NaN propagates, and a tie (−0 vs +0) gives b."""
    return a if (a < b or a != a) else b


@numba.njit(inline="always")
def _clip(x: float, lo: float, hi: float) -> float:
    """min(max(x, lo), hi) as np.minimum(np.maximum(…)) gives it (np.clip costs ~5× more on small arrays)."""
    return _minimum(_maximum(x, lo), hi)


# ---------------------------------------------------------------------------------------------------------------
# The actuator laws, one scalar function each (SI units; the public array API is models/actuators.py)
# ---------------------------------------------------------------------------------------------------------------


@numba.njit(inline="always")
def encoder_angle(true_rad: float, count_per_rad: float, rad_per_count: float) -> float:
    """Return the quadrature encoder's angle in rad: floor(θ · counts/2π) · 2π/counts (section 4.2.2)."""
    return np.floor(true_rad * count_per_rad) * rad_per_count


@numba.njit(inline="always")
def joint_pid(ref_rad, measured_rad, integral_V, previous_rad, rate_rad_s, kp, ki, kd, filter_factor,
              integral_limit_V, rail_V, dt_s):
    """Return (volts V, integral V, filtered rate rad/s) of one joint-loop PID step (Table 5.2, section 4.3.1).

    V = kp·e + ki∫e dt − kd·ẏ_f with e = ref − measured and ẏ_f the backward difference low-passed by
    ``filter_factor`` = dt / (τ_f + dt) (1: unfiltered), saturated at ±``rail_V`` (≥ 0). Clamping anti-windup:
    the integral takes ki·e·dt, held in ±``integral_limit_V``, but grows toward a rail only until the output
    reaches it (and is held where P + D alone pass it); integrating back out of saturation is never blocked.
    """
    e = ref_rad - measured_rad
    raw_rate = (measured_rad - previous_rad) / dt_s
    rate = rate_rad_s + filter_factor * (raw_rate - rate_rad_s)
    pd = kp * e - kd * rate
    old = _clip(integral_V, -integral_limit_V, integral_limit_V)
    trial = _clip(old + ki * e * dt_s, -integral_limit_V, integral_limit_V)
    if (pd + trial > rail_V) and (trial > old):
        integral = _maximum(old, rail_V - pd)
    elif (pd + trial < -rail_V) and (trial < old):
        integral = _minimum(old, -rail_V - pd)
    else:
        integral = trial
    return _clip(pd + integral, -rail_V, rail_V), integral, rate


@numba.njit(inline="always")
def pwm_volts(volts: float, supply_V: float, step_V: float, resolution: float) -> float:
    """Return the volts the H-bridge applies for ``volts``: the duty rounded to ``resolution`` (half to even),
    held in [−1, 1], times the rail ``supply_V``; ``step_V`` = supply_V · resolution (section 4.3.1)."""
    return _clip(np.rint(volts / step_V) * resolution, -1.0, 1.0) * supply_V


@numba.njit(inline="always")
def pwm_duty(duty: float, resolution: float) -> float:
    """Return the signed duty clipped to [−1, 1] and rounded to a multiple of ``resolution`` (half to even)."""
    return _clip(np.rint(_clip(duty, -1.0, 1.0) / resolution) * resolution, -1.0, 1.0)


@numba.njit(inline="always")
def gearmotor_torque(volts: float, omega_rad_s: float, torque_per_volt: float, back_emf_damping: float) -> float:
    """Return the output-shaft torque N·m = N k_t/R · V − N² k_t k_e/R · ω (eq. 4.10–4.14, L ignored)."""
    return torque_per_volt * volts - back_emf_damping * omega_rad_s


@numba.njit(inline="always")
def stribeck_torque(neg_excess_N_m: float, exp_factor: float, tanh_factor: float) -> float:
    """Return the Stribeck excess N·m = −(F_s − F_c) · exp(−(ω/v_s)²) · tanh(ω/ε) from its factors.

    The caller passes ``neg_excess_N_m`` = −(F_s − F_c) and the two factors computed with NumPy's exp and tanh
    (their last bits differ from libm's; docs/performance.md).
    """
    return neg_excess_N_m * exp_factor * tanh_factor


@numba.njit(inline="always")
def bldc_current(motor_V: float, omega_rad_s: float, kt: float, resistance_ohm: float, lower_A: float,
                 limit_A: float) -> float:
    """Return the BLDC motor current A = clip((V − k_e ω)/R, lower, I_max) (eq. 4.10; k_e = k_t).

    ``lower_A`` = 0 is the ESC that cannot brake, −I_max one that can.
    """
    return _clip((motor_V - kt * omega_rad_s) / resistance_ohm, lower_A, limit_A)


@numba.njit(inline="always")
def esc_supply_current(duty: float, motor_current_A: float) -> float:
    """Return the supply current A of an ideal ESC: clip(duty, 0, 1) × motor current (power conserved)."""
    return _clip(duty, 0.0, 1.0) * motor_current_A


@numba.njit(inline="always")
def propeller_acceleration(omega_rad_s, motor_V, kt, resistance_ohm, limit_A, no_load_A, drag, inertia_kg_m2):
    """Return dω/dt rad/s² = (k_t i − C_τ ω|ω| − k_t I_0 sgn ω) / J of the propeller (section 4.3.1, Fig. 4.6).

    i = :func:`bldc_current` in [0, I_max] (no braking); the no-load loss k_t I_0 is Coulomb friction: at ω = 0
    it holds the rotor until the drive exceeds it.
    """
    drive = kt * bldc_current(motor_V, omega_rad_s, kt, resistance_ohm, 0.0, limit_A) - (
        drag * omega_rad_s * np.abs(omega_rad_s))
    loss = kt * no_load_A
    if omega_rad_s != 0:
        net = drive - loss * np.sign(omega_rad_s)
    else:
        net = np.sign(drive) * _maximum(np.abs(drive) - loss, 0.0)
    return net / inertia_kg_m2


@numba.njit(inline="always")
def steady_voltage(omega_rad_s: float, kt: float, resistance_ohm: float, drag: float, no_load_A: float) -> float:
    """Return the motor volts V = k_e ω + R (C_τ ω² / k_t + I_0) that hold ω > 0 steady (0 for ω ≤ 0)."""
    v = kt * omega_rad_s + resistance_ohm * (drag * omega_rad_s * omega_rad_s / kt + no_load_A)
    return v if omega_rad_s > 0 else 0.0


@numba.njit(inline="always")
def esc_duty_for_speed(omega_rad_s, kt, resistance_ohm, drag, no_load_A, nominal_V):
    """Return the ESC duty clip(:func:`steady_voltage` / V_nominal, 0, 1): the nominal PWM→speed map (§6.7)."""
    return _clip(steady_voltage(omega_rad_s, kt, resistance_ohm, drag, no_load_A) / nominal_V, 0.0, 1.0)


@numba.njit(inline="always")
def battery_step(state_of_charge, drawn_As, current_A, empty_V, nominal_V, internal_ohm, capacity_Ah, dt_s):
    """Return (terminal V, state of charge, charge drawn A·s) after drawing ``current_A`` for ``dt_s`` (§6.4.2).

    V = V_oc(SoC) − R_int I with V_oc = V_empty + SoC (V_nominal − V_empty) at the step's start SoC; then
    SoC −= I dt / (3600 · capacity), held in [0, 1] (coulomb counting); the charge drawn integrates I dt.
    """
    v_oc = empty_V + state_of_charge * (nominal_V - empty_V)
    soc = _clip(state_of_charge - current_A * dt_s / (3600.0 * capacity_Ah), 0.0, 1.0)
    return v_oc - internal_ohm * current_A, soc, drawn_As + current_A * dt_s


# The same laws as NumPy ufuncs over broadcast float64 arrays: ``kernels.<law>_ufunc`` (sysid calls them on large
# arrays in least-squares loops). Signatures are given, so that they are real NumPy ufuncs (a call costs ~1 µs;
# numba's lazily typed DUFunc costs ~30 µs and its dynamic gufunc ~350 µs a call, too much for the 500 Hz tests).
# Each is built on its first use (module __getattr__), from the cache after the first time: building all twelve
# when this module is imported cost ~0.8 s to every process that imports the kinematics.


def _scalar_signature(inputs: int, outputs: int = 0) -> str:
    """Return the numba signature of a float64 ufunc (``outputs`` = 0) or of a gufunc on scalars."""
    if outputs == 0:
        return "float64(" + ", ".join(["float64"] * inputs) + ")"
    return "void(" + ", ".join(["float64"] * inputs + ["float64[:]"] * outputs) + ")"


def _encoder_angle_elementwise(true_rad, count_per_rad, rad_per_count):
    return encoder_angle(true_rad, count_per_rad, rad_per_count)


def _joint_pid_elementwise(ref_rad, measured_rad, integral_V, previous_rad, rate_rad_s, kp, ki, kd, filter_factor,
                           integral_limit_V, rail_V, dt_s, volts_out, integral_out, rate_out):
    volts_out[0], integral_out[0], rate_out[0] = joint_pid(
        ref_rad, measured_rad, integral_V, previous_rad, rate_rad_s, kp, ki, kd, filter_factor, integral_limit_V,
        rail_V, dt_s)


def _pwm_volts_elementwise(volts, supply_V, step_V, resolution):
    return pwm_volts(volts, supply_V, step_V, resolution)


def _pwm_duty_elementwise(duty, resolution):
    return pwm_duty(duty, resolution)


def _gearmotor_torque_elementwise(volts, omega_rad_s, torque_per_volt, back_emf_damping):
    return gearmotor_torque(volts, omega_rad_s, torque_per_volt, back_emf_damping)


def _stribeck_torque_elementwise(neg_excess_N_m, exp_factor, tanh_factor):
    return stribeck_torque(neg_excess_N_m, exp_factor, tanh_factor)


def _bldc_current_elementwise(motor_V, omega_rad_s, kt, resistance_ohm, lower_A, limit_A):
    return bldc_current(motor_V, omega_rad_s, kt, resistance_ohm, lower_A, limit_A)


def _esc_supply_current_elementwise(duty, motor_current_A):
    return esc_supply_current(duty, motor_current_A)


def _propeller_acceleration_elementwise(omega_rad_s, motor_V, kt, resistance_ohm, limit_A, no_load_A, drag,
                                        inertia_kg_m2):
    return propeller_acceleration(omega_rad_s, motor_V, kt, resistance_ohm, limit_A, no_load_A, drag, inertia_kg_m2)


def _steady_voltage_elementwise(omega_rad_s, kt, resistance_ohm, drag, no_load_A):
    return steady_voltage(omega_rad_s, kt, resistance_ohm, drag, no_load_A)


def _esc_duty_for_speed_elementwise(omega_rad_s, kt, resistance_ohm, drag, no_load_A, nominal_V):
    return esc_duty_for_speed(omega_rad_s, kt, resistance_ohm, drag, no_load_A, nominal_V)


def _battery_step_elementwise(state_of_charge, drawn_As, current_A, empty_V, nominal_V, internal_ohm, capacity_Ah, dt_s,
                              terminal_out, soc_out, drawn_out):
    terminal_out[0], soc_out[0], drawn_out[0] = battery_step(
        state_of_charge, drawn_As, current_A, empty_V, nominal_V, internal_ohm, capacity_Ah, dt_s)


_ARRAY_LAWS = {  # name: (element function, inputs, outputs, gufunc layout or None for a ufunc)
    "encoder_angle_ufunc": (_encoder_angle_elementwise, 3, 0, None),
    "pwm_volts_ufunc": (_pwm_volts_elementwise, 4, 0, None),
    "pwm_duty_ufunc": (_pwm_duty_elementwise, 2, 0, None),
    "gearmotor_torque_ufunc": (_gearmotor_torque_elementwise, 4, 0, None),
    "stribeck_torque_ufunc": (_stribeck_torque_elementwise, 3, 0, None),
    "bldc_current_ufunc": (_bldc_current_elementwise, 6, 0, None),
    "esc_supply_current_ufunc": (_esc_supply_current_elementwise, 2, 0, None),
    "propeller_acceleration_ufunc": (_propeller_acceleration_elementwise, 8, 0, None),
    "steady_voltage_ufunc": (_steady_voltage_elementwise, 5, 0, None),
    "esc_duty_for_speed_ufunc": (_esc_duty_for_speed_elementwise, 6, 0, None),
    "joint_pid_ufunc": (_joint_pid_elementwise, 12, 3, "(),(),(),(),(),(),(),(),(),(),(),()->(),(),()"),
    "battery_step_ufunc": (_battery_step_elementwise, 8, 3, "(),(),(),(),(),(),(),()->(),(),()"),
}


def __getattr__(name: str):
    """Return the array form ``<law>_ufunc`` of a law, built and cached on first use (see the comment above)."""
    if name not in _ARRAY_LAWS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    element, inputs, outputs, layout = _ARRAY_LAWS[name]
    if layout is None:
        ufunc = numba.vectorize([_scalar_signature(inputs)], cache=True)(element)
    else:
        ufunc = numba.guvectorize([_scalar_signature(inputs, outputs)], layout, cache=True)(element)
    globals()[name] = ufunc
    return ufunc


# ---------------------------------------------------------------------------------------------------------------
# The multibody plant's 500 Hz low level
# ---------------------------------------------------------------------------------------------------------------
#
# One tick of every vehicle of a MultibodyPlant: encoder → joint PID → PWM volts; ESC motor volts, BLDC current,
# supply current and battery; coulomb counters; the welded-propeller ODE (four Euler substeps); the thrust
# controls C_p ω². The outer loop runs over the vehicles, and vehicle i's arithmetic reads only its own rows.
# Array layout: joints flattened arm by arm (n, n_arms · n_joints); arms (n, n_arms); per vehicle (n,); the
# constant tables are packed along a last axis indexed by the J_*, A_* and S_* constants above.

@numba.njit(cache=True)
def low_level_tick(
    state, joint_cols, arm_cols, arm_joints, joint_par, arm_par, supply_par, mode, dt_s,
    joint_ref, open_loop_V, qfrc_bias, stribeck_exp, stribeck_tanh,
    integral_V, previous_rad, rate_rad_s, feedforward_V, joint_volts,
    duty, omega_cmd, omega_state, prop_current_A, charge_As, esc_current_A, esc_charge_As,
    terminal_V, supply_charge_As, state_of_charge, supply_drawn_As,
):
    """Run one low-level tick of every vehicle, in place (see the comment above; why compiled: docs/performance.md).

    ``state`` ``(n, nstate)``: MuJoCo's state rows, read (joint angles and rates, rotor speeds) and written
    (controls, joint torques). ``joint_cols`` ``(5, J)`` int: state columns of the joint angles, joint rates,
    joint actuator controls and joint torques (qfrc_applied), then the joints' dofs (columns of ``qfrc_bias``);
    ``arm_cols`` ``(3, A)`` int: rotor speeds, ESC controls, thrust controls (−1 where the model has none);
    ``arm_joints`` ``(A, 2)`` int: each arm's α and β joint among the ``J`` (−1: not an x–y arm, no feed-forward).
    ``joint_par`` ``(n, J, J_COUNT)``, ``arm_par`` ``(n, A, A_COUNT)``, ``supply_par`` ``(n, S_COUNT)``: constants.
    ``mode``: ``MODE_*`` bits. ``dt_s``: the low-level period.

    Inputs: ``joint_ref`` ``(n, J)`` rad; ``open_loop_V`` ``(n, J)`` V, NaN where the loop is closed (else the
    joint gets these volts, PWM-quantised, in place of its PID's; the PID state still advances); ``qfrc_bias``
    ``(n, nv)`` N·m (ideal actuators: MuJoCo's bias forces);
    ``stribeck_exp``, ``stribeck_tanh`` ``(n, J)`` (friction: exp(−(ω/v_s)²) and tanh(ω/ε)); ``duty`` ``(n, A)``,
    the ESC duty; ``omega_cmd`` ``(n, A)`` rad/s. State, updated: the joint loops' ``integral_V``,
    ``previous_rad`` and ``rate_rad_s`` ``(n, J)``; ``feedforward_V`` ``(n, J)``, the precession feed-forward added
    to each joint's PID this tick (0 without ``MODE_PRECESSION_FF``); ``omega_state`` ``(n, A)`` rad/s (welded or
    ideal propellers);
    ``charge_As`` ``(n, A)`` (motor side) and ``esc_charge_As`` ``(n, A)`` (each ESC's supply side); ``terminal_V``,
    ``supply_charge_As``, ``state_of_charge``, ``supply_drawn_As`` ``(n,)``. Outputs: ``joint_volts`` ``(n, J)`` V,
    ``prop_current_A`` ``(n, A)`` A (motor side) and ``esc_current_A`` ``(n, A)`` A (what each ESC draws from the
    supply, duty × motor current; their sum over the arms is the supply current).
    """
    n, nj = joint_ref.shape
    na = duty.shape[1]
    encoder = (mode & MODE_ENCODER) != 0
    friction = (mode & MODE_FRICTION) != 0
    brakes = (mode & MODE_ESC_BRAKES) != 0
    battery = (mode & MODE_BATTERY) != 0
    ideal = (mode & MODE_IDEAL) != 0
    spinning = (mode & MODE_SPINNING) != 0
    precession = (mode & MODE_PRECESSION_FF) != 0
    h = dt_s / _WELDED_SUBSTEPS
    for i in range(n):
        # ---- precession feed-forward (eq. 4.24–4.25): the link carrying the rotor (angular momentum
        # h = spin J_p ω t) turns at Ω = α̇ x_A + β̇ y_α, which takes the torque Ω × h from the joints; its parts
        # along the joint axes are (Ω × h)·x_A = spin J_p ω β̇ cos β on α and (Ω × h)·y_α = −spin J_p ω α̇ cos β on
        # β. The MyRIO knows ω only as commanded, and the joint rates and β from the encoders (last tick's).
        if precession:
            for a in range(na):
                ja, jb = arm_joints[a, 0], arm_joints[a, 1]
                if ja < 0:
                    continue
                hp = arm_par[i, a, A_SPIN] * arm_par[i, a, A_INERTIA] * omega_cmd[i, a] * np.cos(previous_rad[i, jb])
                feedforward_V[i, ja] = hp * rate_rad_s[i, jb] / joint_par[i, ja, J_TORQUE_PER_V]
                feedforward_V[i, jb] = -hp * rate_rad_s[i, ja] / joint_par[i, jb, J_TORQUE_PER_V]
        # ---- joints: encoder → PID (+ feed-forward) → PWM-quantised volts, or ideal servos
        for j in range(nj):
            if ideal:
                state[i, joint_cols[2, j]] = joint_ref[i, j]
                state[i, joint_cols[3, j]] = qfrc_bias[i, joint_cols[4, j]]
                continue
            p = joint_par[i, j]
            y = state[i, joint_cols[0, j]]
            if encoder:
                y = encoder_angle(y, p[J_COUNT_PER_RAD], p[J_RAD_PER_COUNT])
            volts, integral, rate = joint_pid(
                joint_ref[i, j], y, integral_V[i, j], previous_rad[i, j], rate_rad_s[i, j], p[J_KP], p[J_KI],
                p[J_KD], p[J_FILTER], p[J_INTEGRAL_LIMIT], p[J_RAIL], dt_s)
            if precession:
                # Added after the PID's own rail clamp: its anti-windup sees the PID part (the feed-forward lasts
                # only while a joint moves).
                volts = _clip(volts + feedforward_V[i, j], -p[J_RAIL], p[J_RAIL])
            if open_loop_V[i, j] == open_loop_V[i, j]:  # not NaN: driven open loop (bench experiments)
                volts = open_loop_V[i, j]
            integral_V[i, j] = integral
            previous_rad[i, j] = y
            rate_rad_s[i, j] = rate
            volts = pwm_volts(volts, p[J_SUPPLY], p[J_PWM_STEP], p[J_PWM_RESOLUTION])
            joint_volts[i, j] = volts
            state[i, joint_cols[2, j]] = volts
            if friction:
                state[i, joint_cols[3, j]] = stribeck_torque(p[J_STRIBECK], stribeck_exp[i, j], stribeck_tanh[i, j])

        # ---- ESCs and propeller motors
        volts_now = terminal_V[i]
        supply_current = 0.0
        for a in range(na):
            p = arm_par[i, a]
            motor_V = duty[i, a] * volts_now
            omega = state[i, arm_cols[0, a]] if spinning else omega_state[i, a]
            current = bldc_current(motor_V, omega, p[A_KT], p[A_R], -p[A_I_MAX] if brakes else 0.0, p[A_I_MAX])
            prop_current_A[i, a] = current
            arm_supply = esc_supply_current(duty[i, a], current)
            esc_current_A[i, a] = arm_supply
            esc_charge_As[i, a] += arm_supply * dt_s
            supply_current += arm_supply  # from 0.0, as NumPy's sum over the arms
            if spinning and not ideal:
                state[i, arm_cols[1, a]] = motor_V
            elif ideal:
                omega_state[i, a] = omega_cmd[i, a]
            else:  # welded propellers: Euler substeps of the ESC + rotor ODE, ω held ≥ 0 (the ESC cannot reverse)
                w = omega_state[i, a]
                for _ in range(_WELDED_SUBSTEPS):
                    w = _maximum(w + h * propeller_acceleration(w, motor_V, p[A_KT], p[A_R], p[A_I_MAX],
                                                                p[A_I_NO_LOAD], p[A_C_TAU], p[A_INERTIA]), 0.0)
                omega_state[i, a] = w
            if not spinning or ideal:
                omega = omega_state[i, a]
            state[i, arm_cols[2, a]] = p[A_C_P] * omega * omega
            charge_As[i, a] += current * dt_s

        # ---- supply: the battery sags with the current drawn this tick (else an ideal tether)
        if battery:
            s = supply_par[i]
            terminal_V[i], state_of_charge[i], supply_drawn_As[i] = battery_step(
                state_of_charge[i], supply_drawn_As[i], supply_current, s[S_EMPTY_V], s[S_NOMINAL_V], s[S_R_INT],
                s[S_CAPACITY_AH], dt_s)
        supply_charge_As[i] += supply_current * dt_s


# Columns of the ESC map constants (n, n_arms, E_COUNT): the controller's nominal PWM→speed map (docs/conventions.md)
E_KT = 0  # torque constant k_t = k_e, N·m/A
E_R = 1  # resistance, Ω
E_C_TAU = 2  # drag coefficient, N·m·s²
E_I_NO_LOAD = 3  # no-load current I_0, A
E_NOMINAL_V = 4  # nominal supply voltage, V (> 0)
E_COUNT = 5


@numba.njit(cache=True)
def esc_duty(omega_cmd, esc_par, duty):
    """Write :func:`esc_duty_for_speed` of every vehicle and arm into ``duty`` ``(n, A)``, in place.

    ``omega_cmd`` ``(n, A)`` rad/s; ``esc_par`` ``(n, A, E_COUNT)``.
    """
    n, na = omega_cmd.shape
    for i in range(n):
        for a in range(na):
            p = esc_par[i, a]
            duty[i, a] = esc_duty_for_speed(omega_cmd[i, a], p[E_KT], p[E_R], p[E_C_TAU], p[E_I_NO_LOAD],
                                            p[E_NOMINAL_V])


# ---------------------------------------------------------------------------------------------------------------
# Pose sensors (models/sensors.py): the tick's elementwise work around the attitude product, and the fusion's
# ---------------------------------------------------------------------------------------------------------------

# Layout of one packed sample (last axis): position 0:3, quaternion 3:7 (w first), velocity 7:10, gyro 10:13,
# valid flag 13. One tick's standard normals per sensor are aligned with it, so that the additive noise is one
# multiply-add: position noise 0:3, attitude rotation vector 3:6, dropout 6, velocity noise 7:10, gyro noise
# 10:13, burst transition 13.
SAMPLE_WIDTH = 14
SAMPLE_VALID = 13
DRAW_WIDTH = 14
DRAW_DROP = 6
DRAW_BURST = 13


@numba.njit(cache=True)
def assemble_samples(p, q, v, w, lever_W, wxr_W):
    """Return the packed exact samples ``(M, n, 14)``: p + R r_i, q, v + R (w × r_i), w, valid = 1."""
    m, n, _ = lever_W.shape
    s = np.empty((m, n, SAMPLE_WIDTH))
    for i in range(m):
        for j in range(n):
            for c in range(3):
                s[i, j, c] = p[i, c] + lever_W[i, j, c]
                s[i, j, 7 + c] = v[i, c] + wxr_W[i, j, c]
                s[i, j, 10 + c] = w[i, c]
            for c in range(4):
                s[i, j, 3 + c] = q[i, c]
            s[i, j, SAMPLE_VALID] = 1.0
    return s


@numba.njit(cache=True)
def add_sensor_noise(sample, z, std):
    """Add ``z · std`` to ``sample`` ``(M, n, 14)`` in place; return the unit quaternions ``(M, n, 4)`` (w first)
    of the noise rotation vectors δ (draw columns 3:6). ``std`` ``(1, 14)`` or ``(M, 14)``: per-column stds."""
    m, n, k = sample.shape
    exp = np.empty((m, n, 4))
    for i in range(m):
        s = std[i if std.shape[0] > 1 else 0]
        for j in range(n):
            th2 = 0.0
            for c in range(k):
                d = z[i, j, c] * s[c]
                sample[i, j, c] += d
                if 3 <= c < 6:
                    th2 += d * d
            th = np.sqrt(th2)
            half = 0.5 * th
            exp[i, j, 0] = np.cos(half)
            # the vector part is δ · sin(θ/2)/θ; at θ = 0 it is 0 whatever the (clamped) ratio
            f = np.sin(half) / (th if (th > 1e-300 or th != th) else 1e-300)
            for c in range(3):
                exp[i, j, 1 + c] = (z[i, j, 3 + c] * s[3 + c]) * f
    return exp


@numba.njit(cache=True)
def deliver_samples(sample, noisy, z, pending, head, held, age, burst, noise, dropouts, z_stay, z_enter, z_drop):
    """Return (pending, held, age, valid, burst) after this tick's samples ``(M, n, 14)`` entered the link.

    ``noisy`` ``(M, n, 4)``: the noisy attitudes, written into the quaternion slot when ``noise``; ``z``: the
    tick's normals, whose dropout and burst columns decide when ``dropouts``. ``pending`` ``(M, L, n, 14)`` with
    slot ``head`` the oldest, ``held`` ``(M, n, 14)``, ``age`` ``(M, n)`` int, ``burst`` ``(M, n)`` bool: the state
    passed in, left unchanged (new arrays come back).
    """
    m, n = sample.shape[:2]
    L = pending.shape[1]
    new_pending = pending.copy()
    new_held = np.empty_like(held)
    new_age = np.empty_like(age)
    new_burst = burst.copy()
    valid = np.empty((m, n), dtype=np.bool_)
    for i in range(m):
        for j in range(n):
            if noise:
                for c in range(4):
                    sample[i, j, 3 + c] = noisy[i, j, c]
            if dropouts:
                b = z[i, j, DRAW_BURST] < (z_stay if burst[i, j] else z_enter)
                new_burst[i, j] = b
                sample[i, j, SAMPLE_VALID] = 0.0 if (b or z[i, j, DRAW_DROP] < z_drop) else 1.0
            if L:
                out = pending[i, head, j]  # the oldest sample in flight arrives
                new_pending[i, head, j] = sample[i, j]
            else:
                out = sample[i, j]
            ok = out[SAMPLE_VALID] > 0.5
            valid[i, j] = ok
            new_held[i, j] = out if ok else held[i, j]
            new_age[i, j] = 0 if ok else age[i, j] + 1
    return new_pending, new_held, new_age, valid, new_burst


@numba.njit(cache=True)
def fuse_weights(valid, packed, age):
    """Return (weights, sign-aligned weights ``(M, n)``, n_valid, none valid, stale ticks ``(M,)``) of the fusion.

    ``valid`` ``(M, n)`` bool, ``packed`` ``(M, n, ≥ 13)`` (quaternions in columns 3:7), ``age`` ``(M, n)`` int.
    Weight i is used_i / Σ used (used: valid, or every sensor when none is); the signed weight is negated where
    the sensor's quaternion points away (negative dot product) from the reference sensor's: sensor 0 for up to
    two sensors, else the first used one. Stale ticks: the youngest reading's age.
    """
    m, n = valid.shape
    wt = np.empty((m, n))
    signed = np.empty((m, n))
    n_valid = np.empty(m, dtype=np.int64)
    none = np.empty(m, dtype=np.bool_)
    stale = np.empty(m, dtype=age.dtype)
    for i in range(m):
        count = 0
        for j in range(n):
            count += 1 if valid[i, j] else 0
        n_valid[i] = count
        none[i] = count == 0
        used = n if count == 0 else count
        ref = -1
        for j in range(n):
            u = valid[i, j] or count == 0
            wt[i, j] = (1.0 if u else 0.0) / used
            if u and ref < 0:
                ref = j
        if n <= 2:
            ref = 0
        youngest = age[i, 0]
        for j in range(n):
            dot = 0.0
            for c in range(3, 7):
                dot += packed[i, j, c] * packed[i, ref, c]
            signed[i, j] = -wt[i, j] if dot < 0 else wt[i, j]
            youngest = min(youngest, age[i, j])
        stale[i] = youngest
    return wt, signed, n_valid, none, stale


@numba.njit(cache=True)
def normalised_outer(q):
    """Return the ``(M, 16)`` outer products q̂ q̂ᵀ (flattened) of the quaternions ``q`` ``(M, 4)`` normalised."""
    m = q.shape[0]
    out = np.empty((m, 16))
    u = np.empty(4)
    for i in range(m):
        ss = 0.0
        for c in range(4):
            ss += q[i, c] * q[i, c]
        nrm = np.sqrt(ss)
        for c in range(4):
            u[c] = q[i, c] / nrm
        for a in range(4):
            for b in range(4):
                out[i, 4 * a + b] = u[a] * u[b]
    return out


# ---------------------------------------------------------------------------------------------------------------
# The multibody plant's truth read
# ---------------------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def unit_quaternions(q_raw):
    """Return (q ``(n, 4)``, q qᵀ flattened ``(n, 16)``): the quaternions ``q_raw`` normalised with w ≥ 0.

    q = q_raw · (±1 / |q_raw|), then the outer products of rotations.quat_wxyz2mat, in NumPy's operation order.
    """
    n = q_raw.shape[0]
    q = np.empty((n, 4))
    outer = np.empty((n, 16))
    for i in range(n):
        ss = 0.0
        for c in range(4):
            ss += q_raw[i, c] * q_raw[i, c]
        f = (-1.0 if q_raw[i, 0] < 0 else 1.0) / np.sqrt(ss)
        for c in range(4):
            q[i, c] = q_raw[i, c] * f
        for a in range(4):
            for b in range(4):
                outer[i, 4 * a + b] = q[i, a] * q[i, b]
    return q, outer


# ---------------------------------------------------------------------------------------------------------------
# Inverse kinematics of the x–y chain (kinematics.ik_xy): three kernels around NumPy's tan and arctan2
# ---------------------------------------------------------------------------------------------------------------

_TWO_PI = 2.0 * np.pi
_INV_TWO_PI = 1.0 / _TWO_PI
IK_OUTSIDE_PENALTY_RAD2 = 1e12
"""Added to the squared joint-space distance of an IK branch per joint outside its limits, rad²."""


@numba.njit(cache=True)
def ik_clip_prev(prev, lower, upper):
    """Return (P, α_p/2): ``prev`` ``(M, n, 2)`` clipped to the limits ``(n, 2)``, and half its α ``(M, n)``."""
    m, n, _ = prev.shape
    P = np.empty_like(prev)
    half = np.empty((m, n))
    for i in range(m):
        for a in range(n):
            for j in range(2):
                P[i, a, j] = _clip(prev[i, a, j], lower[a, j], upper[a, j])
            half[i, a] = 0.5 * P[i, a, 0]
    return P, half


@numba.njit(cache=True)
def ik_planes(q, tan_half, lock_eps_rad):
    """Return (num, den ``(M, n, 2)``, r ``(M, n)``): the arguments of the two arctan2 of the IK, and |q|.

    ``q`` ``(M, n, 3)``; ``tan_half`` ``(M, n)`` = tan(α_p/2). (y1, z1) are (q_y, q_z) seen in the frame Rx(α_p);
    num/den are (−y1, z1) for Δα and (q_x, ρ) for β1, with y1 snapped to 0 within ``lock_eps_rad`` of the lock.
    """
    m, n, _ = q.shape
    num = np.empty((m, n, 2))
    den = np.empty((m, n, 2))
    r = np.empty((m, n))
    for i in range(m):
        for a in range(n):
            t = tan_half[i, a]
            i2 = 2.0 / (1.0 + t * t)  # rotations.sin_cos
            sa = i2 * t
            ca = i2 - 1.0
            qx, qy, qz = q[i, a, 0], q[i, a, 1], q[i, a, 2]
            y1 = ca * qy + sa * qz
            z1 = ca * qz - sa * qy
            rho2 = y1 * y1 + z1 * z1
            rho = np.sqrt(rho2)
            rr = np.sqrt(qx * qx + rho2)
            if not np.abs(y1) > lock_eps_rad * rr:
                y1 = 0.0
                rho = np.abs(z1)
            num[i, a, 0] = -y1
            den[i, a, 0] = z1
            num[i, a, 1] = qx
            den[i, a, 1] = rho
            r[i, a] = rr
    return num, den, r


@numba.njit(cache=True)
def ik_branches(P, angles, r, lower, upper, cand_lower, cand_upper, full_range, zero_eps_rad2_s2):
    """Return (joint ``(M, n, 2)``, ω ``(M, n)``, clamped ``(M, n)``) from ``angles`` = (Δα1, β1) ``(M, n, 2)``.

    Both branches (α1, β1) and (α1 + π, π − β1), each joint on its 2π wrap nearest to ``P``, the nearer inside
    the limits (``cand_*`` ``(n, 4)`` in the layout (α, α, β, β)), clamped; zero thrust (``r`` ≤
    ``zero_eps_rad2_s2``, when ≥ 0) holds ``P``. ω = √r (unused for unit directions).
    """
    m, n, _ = P.shape
    joint = np.empty_like(P)
    omega = np.empty((m, n))
    clamped = np.empty((m, n), dtype=np.bool_)
    D = np.empty(4)
    X = np.empty(4)
    for i in range(m):
        for a in range(n):
            a_p, b_p = P[i, a, 0], P[i, a, 1]
            # columns (α1 − α_p, α2 − α_p, β1 − β_p, β2 − β_p), branch 2 = (α1 + π, π − β1)
            D[0] = angles[i, a, 0]
            D[1] = D[0] + np.pi
            beta1 = angles[i, a, 1]
            D[2] = beta1 - b_p
            D[3] = (-beta1 - b_p) + np.pi
            for c in range(4):
                d = D[c] - _TWO_PI * np.rint(D[c] * _INV_TWO_PI)
                p4 = a_p if c < 2 else b_p
                x = d + p4
                if x > cand_upper[a, c]:
                    x = x - _TWO_PI
                if x < cand_lower[a, c]:
                    x = x + _TWO_PI
                X[c] = x
                d = x - p4
                D[c] = d * d
            c1 = D[0] + D[2]
            c2 = D[1] + D[3]
            if not full_range:  # a branch with a joint outside its limits is penalised per joint outside
                for c in range(4):
                    D[c] = 1.0 if (X[c] > cand_upper[a, c] or X[c] < cand_lower[a, c]) else 0.0
                c1 += (D[0] + D[2]) * IK_OUTSIDE_PENALTY_RAD2
                c2 += (D[1] + D[3]) * IK_OUTSIDE_PENALTY_RAD2
            second = c2 < c1
            alpha = X[1] if second else X[0]
            beta = X[3] if second else X[2]
            clamp = False if full_range else _minimum(c1, c2) >= 0.5 * IK_OUTSIDE_PENALTY_RAD2
            zero = zero_eps_rad2_s2 >= 0.0 and r[i, a] <= zero_eps_rad2_s2
            if zero:
                joint[i, a, 0], joint[i, a, 1] = a_p, b_p
            else:
                joint[i, a, 0] = _clip(alpha, lower[a, 0], upper[a, 0])
                joint[i, a, 1] = _clip(beta, lower[a, 1], upper[a, 1])
            omega[i, a] = np.sqrt(0.0 if zero else r[i, a])
            clamped[i, a] = clamp and not zero
    return joint, omega, clamped


# ---------------------------------------------------------------------------------------------- run loop


@numba.njit(cache=True)
def inside_bounds(p_WB_m, R_WB, max_distance_m, cos_max_tilt):
    """Return True when every vehicle ``(n, 3)`` m, ``(n, 3, 3)`` is within ``max_distance_m`` of the origin along
    each axis and tilted less than the angle whose cosine is ``cos_max_tilt`` (R_zz above it); NaN gives False.

    The run loop's common case in one call (two NumPy reductions cost ~6 µs a tick at n = 1).
    """
    for i in range(p_WB_m.shape[0]):
        for c in range(3):
            if not abs(p_WB_m[i, c]) < max_distance_m:
                return False
        if not R_WB[i, 2, 2] > cos_max_tilt:
            return False
    return True


@numba.njit(cache=True)
def inside_tracking(p_WB_m, R_WB, p_ref_W_m, R_ref_WB, cos_bound, position2_bound_m2):
    """Return True when every vehicle ``(n, 3)`` m, ``(n, 3, 3)`` is within its tracking bounds of the one reference
    ``(3,)``, ``(3, 3)``: ``(tr(R_refᵀR) − 1)/2 ≥ cos_bound`` (geodesic angle at most the bound) and
    ``|p − p_ref|² ≤ position2_bound_m2``; NaN gives False. The tracking watch's common case in one call (the
    NumPy form costs ~14 µs a tick at n = 1).
    """
    for i in range(p_WB_m.shape[0]):
        tr = 0.0
        for r in range(3):
            for c in range(3):
                tr += R_ref_WB[r, c] * R_WB[i, r, c]
        if not 0.5 * (tr - 1.0) >= cos_bound:
            return False
        d2 = 0.0
        for c in range(3):
            d = p_WB_m[i, c] - p_ref_W_m[c]
            d2 += d * d
        if not d2 <= position2_bound_m2:
            return False
    return True


# ---------------------------------------------------------------------------------------------- high-level laws


@numba.njit(cache=True)
def half_vee_antisym(M):
    """Return ½ vee(M − Mᵀ) ``(..., 3)`` of C-contiguous ``(..., 3, 3)`` matrices (the attitude error, eq. 5.5)."""
    m = M.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 3))
    for i in range(m.shape[0]):
        out[i, 0] = 0.5 * (m[i, 2, 1] - m[i, 1, 2])
        out[i, 1] = 0.5 * (m[i, 0, 2] - m[i, 2, 0])
        out[i, 2] = 0.5 * (m[i, 1, 0] - m[i, 0, 1])
    return out.reshape(M.shape[:-1])


@numba.njit(cache=True)
def thrust_vectors_rows(tan_half, R_BA_block_T, omega2):
    """Return the body-frame thrust vectors ``(m, n, 3)`` ω² R_BA t of x–y arms from tan(θ/2) ``(m, n, 2)`` of the
    joint angles (α, β) (NumPy's tan: its last bits) and the squared speeds ``(m, n)``: sine and cosine as
    :func:`twisttilt.rotations.sin_cos` forms them, t = (sin β, −sin α cos β, cos α cos β) (eq. 4.1), and the arm
    rotations as ``block_diagonal(R_BA).T`` ``(3n, 3n)``. The operations of the NumPy formulation (the forward
    kinematics, then one product with the block matrix, whose off-block zeros add nothing); C-contiguous inputs."""
    m, n = tan_half.shape[0], tan_half.shape[1]
    out = np.empty((m, n, 3))
    t = np.empty(3)
    for i in range(m):
        for a in range(n):
            ta, tb = tan_half[i, a, 0], tan_half[i, a, 1]
            ia, ib = 2.0 / (1.0 + ta * ta), 2.0 / (1.0 + tb * tb)
            sa, ca, sb, cb = ia * ta, ia - 1.0, ib * tb, ib - 1.0
            t[0] = sb
            t[1] = -(sa * cb)
            t[2] = ca * cb
            for k in range(3):
                acc = t[0] * R_BA_block_T[3 * a, 3 * a + k]
                acc += t[1] * R_BA_block_T[3 * a + 1, 3 * a + k]
                acc += t[2] * R_BA_block_T[3 * a + 2, 3 * a + k]
                out[i, a, k] = acc * omega2[i, a]
    return out


@numba.njit(cache=True)
def position_law_rows(p, v, R, p_ref, v_ref, integral, kp, ki, kd, state_limit, mass_kg, gravity_m_s2, dt_s):
    """Return (u_F ``(m, 3)`` N in B, new integrator ``(m, 3)`` m·s) of the position law (eq. 5.1, 5.3–5.4) for
    C-contiguous rows ``(m, 3)`` / ``(m, 3, 3)``; gains ``(3,)``. The operations of the NumPy formulation in its
    order: ``e_p = p − p_d``, the clamped integrator, ``a = −K_p e_p − K_i ∫e − K_v e_v + g ẑ``, u_F = m Rᵀa (the
    sum over j of ``R[j, i] a[j]`` in index order, as ``np.einsum`` adds it)."""
    m = p.shape[0]
    u = np.empty((m, 3))
    out_int = np.empty((m, 3))
    a = np.empty(3)
    for k in range(m):
        for c in range(3):
            e_p = p[k, c] - p_ref[k, c]
            e_v = v[k, c] - v_ref[k, c]
            lim = state_limit[c]
            it = _clip(integral[k, c] + e_p * dt_s, -lim, lim)
            out_int[k, c] = it
            a[c] = -kp[c] * e_p - ki[c] * it - kd[c] * e_v
        a[2] += gravity_m_s2
        for i in range(3):
            s = R[k, 0, i] * a[0]
            s += R[k, 1, i] * a[1]
            s += R[k, 2, i] * a[2]
            u[k, i] = mass_kg * s
    return u, out_int


@numba.njit(cache=True)
def attitude_law_rows(M, R, w, w_ref_W, integral, kp, ki, kd, state_limit, filter_weight, filtered, filter_mode,
                      inertia, com_skew_T, weight_N, dt_s):
    """Return (u_τ ``(m, 3)`` N·m in B, new integrator ``(m, 3)`` rad·s, filtered rate error ``(m, 3)`` rad/s) of
    the attitude law (eq. 5.2, 5.5–5.6) for C-contiguous rows: ``M = R_dᵀR`` ``(m, 3, 3)`` and ``R_d Ω_d``
    ``(m, 3)`` (the matrix products, which NumPy hands to BLAS, stay the caller's), R ``(m, 3, 3)``, Ω ``(m, 3)``.

    e_R = ½ vee(M − Mᵀ); e_Ω = Ω − Rᵀ(R_d Ω_d); the clamped integrator; h = Ω × IΩ; τ_g = −(g m) (R[2, :] @
    [c]×ᵀ) with ``weight_N`` = −g m; the rate low-pass (``filter_mode`` 0: none, 1: no previous value,
    ``ē = e (1 − a)``, 2: ``ē = a ē₋₁ + (1 − a) e``); u_τ = h − τ_g − K_R e_R − K_i ∫e_R − K_Ω ē. Each the
    operations of the NumPy formulation in its order (sums in index order).
    """
    m = R.shape[0]
    u = np.empty((m, 3))
    out_int = np.empty((m, 3))
    out_w = np.empty((m, 3))
    e_R = np.empty(3)
    Iw = np.empty(3)
    for k in range(m):
        e_R[0] = 0.5 * (M[k, 2, 1] - M[k, 1, 2])
        e_R[1] = 0.5 * (M[k, 0, 2] - M[k, 2, 0])
        e_R[2] = 0.5 * (M[k, 1, 0] - M[k, 0, 1])
        for i in range(3):
            s = w_ref_W[k, 0] * R[k, 0, i]
            s += w_ref_W[k, 1] * R[k, 1, i]
            s += w_ref_W[k, 2] * R[k, 2, i]
            e_w = w[k, i] - s
            if filter_mode == 1:
                e_w = e_w * (1.0 - filter_weight[i])
            elif filter_mode == 2:
                e_w = filter_weight[i] * filtered[k, i] + (1.0 - filter_weight[i]) * e_w
            out_w[k, i] = e_w
            lim = state_limit[i]
            out_int[k, i] = _clip(integral[k, i] + e_R[i] * dt_s, -lim, lim)
            s = w[k, 0] * inertia[i, 0]
            s += w[k, 1] * inertia[i, 1]
            s += w[k, 2] * inertia[i, 2]
            Iw[i] = s
        for i in range(3):
            j, l = (i + 1) % 3, (i + 2) % 3
            h = w[k, j] * Iw[l] - w[k, l] * Iw[j]
            s = R[k, 2, 0] * com_skew_T[0, i]
            s += R[k, 2, 1] * com_skew_T[1, i]
            s += R[k, 2, 2] * com_skew_T[2, i]
            tau_g = weight_N * s
            u[k, i] = h - tau_g - kp[i] * e_R[i] - ki[i] * out_int[k, i] - kd[i] * out_w[k, i]
    return u, out_int, out_w


# ---------------------------------------------------------------------------------------------- 6-input allocation
# The elementwise work of control.allocation.allocate_6 (eq. 5.12–5.17) between its NumPy matrix products, SVD and
# arctan2, which stay NumPy's (BLAS rounds with FMAs; a loop here would not give its bits). ~25 NumPy calls on
# (1, 4)-sized arrays cost ~25 µs a tick at n = 1; these four calls ~4 µs (docs/performance.md).


@numba.njit(cache=True)
def count_within(x, center, half_width):
    """Return how many of ``x`` ``(m,)`` satisfy ``|x − center| < half_width`` (NaN: not within), as NumPy's
    ``np.abs(x - center) < half_width`` decides each; one call instead of four NumPy calls and a reduction."""
    k = 0
    for i in range(x.shape[0]):
        if abs(x[i] - center) < half_width:
            k += 1
    return k


@numba.njit(cache=True)
def parallel_direction(uF, eps):
    """Return (ρ ``(m,)``, n ``(m, 3)``, |n_xy| ``(m,)``) of C-contiguous forces ``(m, 3)`` N: ρ = |u_F| (as nested
    hypot), n = u_F / max(ρ, eps), or ẑ where ρ ≤ eps, and hypot(n_x, n_y) (φ's numerator, eq. 5.13)."""
    m = uF.shape[0]
    rho = np.empty(m)
    n_B = np.empty((m, 3))
    n_xy = np.empty(m)
    for i in range(m):
        r = np.hypot(np.hypot(uF[i, 0], uF[i, 1]), uF[i, 2])
        rho[i] = r
        if r <= eps:
            n_B[i, 0] = 0.0
            n_B[i, 1] = 0.0
            n_B[i, 2] = 1.0
        else:
            d = _maximum(r, eps)
            for c in range(3):
                n_B[i, c] = uF[i, c] / d
        n_xy[i] = np.hypot(n_B[i, 0], n_B[i, 1])
    return rho, n_B, n_xy


@numba.njit(cache=True)
def parallel_system(lin, A0_scaled, U, row_scale, rho):
    """Return (A_s ``(m, 4, n)``, n in every arm frame ``(m, n, 3)``, b_s ``(m, 4)``) of the row-scaled system
    A_s ω² = b_s (eq. 5.15): A_s = A0_s + the first 4n columns of ``lin`` ``(m, 7n)`` (the last 3n are the arm-frame
    directions), b_s = (ρ, u_τ / L) from ``U`` ``(m, 6)`` and ``row_scale`` ``(4,)``."""
    m = lin.shape[0]
    n = A0_scaled.shape[1]
    A_s = np.empty((m, 4, n))
    n_A = np.empty((m, n, 3))
    b_s = np.empty((m, 4))
    for i in range(m):
        for r in range(4):
            for k in range(n):
                A_s[i, r, k] = A0_scaled[r, k] + lin[i, r * n + k]
        for k in range(n):
            for c in range(3):
                n_A[i, k, c] = lin[i, 4 * n + 3 * k + c]
        b_s[i, 0] = rho[i]
        for r in range(1, 4):
            b_s[i, r] = U[i, 2 + r] * row_scale[r]
    return A_s, n_A, b_s


@numba.njit(cache=True)
def damped_coefficients(bU, s, ratio):
    """Return (c ``(m, k)``, singular ``(m,)``) of the damped SVD solve: with τ = ratio σ_max,
    c = (Uᵀb) σ / max(σ, τ)² (the exact inverse's coefficients when σ_min ≥ τ) and singular = σ_min < τ;
    ``bU`` = bᵀU ``(m, k)``, ``s`` the singular values ``(m, k)``, descending."""
    m, k = s.shape
    c = np.empty((m, k))
    singular = np.empty(m, dtype=np.bool_)
    for i in range(m):
        tau = s[i, 0] * ratio
        singular[i] = s[i, k - 1] < tau
        for j in range(k):
            d = _maximum(s[i, j], tau)
            c[i, j] = bU[i, j] * (s[i, j] / (d * d))
    return c, singular


@numba.njit(cache=True)
def clip_squared_speeds(omega2, clip_low, clip_high, omega2_max):
    """Return (ω² clipped to [0, ω²_max] ``(m, n)``, ω ``(m, n)`` rad/s, clipped ``(m, n)``: outside
    [clip_low, clip_high], the tolerance band of ``saturated``), per-arm bounds ``(n,)``."""
    m, n = omega2.shape
    out = np.empty((m, n))
    w = np.empty((m, n))
    clipped = np.empty((m, n), dtype=np.bool_)
    for i in range(m):
        for k in range(n):
            x = omega2[i, k]
            clipped[i, k] = (x < clip_low[k]) | (x > clip_high[k])
            y = _minimum(_maximum(x, 0.0), omega2_max[k])
            out[i, k] = y
            w[i, k] = np.sqrt(y)
    return out, w, clipped


# --- daqp's C entry point, called from compiled code -------------------------------------------------------------
#
# daqp's Python ``solve`` costs ~5 µs of Python around a ~1–4 µs C solve, and a batch needs one Python call per
# row. :func:`daqp_quadprog_rows` calls the same C function, ``daqp_quadprog(DAQPResult*, DAQPProblem*,
# DAQPSettings*)``, from one compiled loop, with the same inputs and settings as ``daqp.solve``'s defaults: the
# same code on the same numbers, so the same answers bit for bit (tests/unit/test_daqp_kernel.py checks it against
# ``daqp.solve``). The structs below are those of daqp 0.11.0's csrc/include/types.h and api.h (c_float = double,
# x86-64 alignment); another daqp version may lay them out otherwise, so :func:`daqp_entry` accepts only the
# versions in DAQP_LAYOUT_VERSIONS and checks one solve against ``daqp.solve`` before it hands the entry out.

DAQP_LAYOUT_VERSIONS: tuple[str, ...] = ("0.11.0",)
"""daqp releases whose DAQPProblem, DAQPSettings and DAQPResult match the record dtypes below."""
_I4, _PTR, _F8 = np.int32, np.uint64, np.float64
DAQP_PROBLEM = np.dtype([
    ("n", _I4), ("m", _I4), ("ms", _I4), ("H", _PTR), ("f", _PTR), ("A", _PTR), ("bupper", _PTR), ("blower", _PTR),
    ("sense", _PTR), ("break_points", _PTR), ("nh", _I4), ("problem_type", _I4),
], align=True)
"""DAQPProblem (80 bytes): min ½xᵀHx + fᵀx s.t. blower ≤ [x_:ms; A x] ≤ bupper, pointers as integers."""
DAQP_SETTINGS = np.dtype([
    ("primal_tol", _F8), ("dual_tol", _F8), ("zero_tol", _F8), ("pivot_tol", _F8), ("progress_tol", _F8),
    ("cycle_tol", _I4), ("iter_limit", _I4), ("fval_bound", _F8), ("eps_prox", _F8), ("eta_prox", _F8),
    ("rho_soft", _F8), ("rel_subopt", _F8), ("abs_subopt", _F8), ("sing_tol", _F8), ("refactor_tol", _F8),
    ("time_limit", _F8), ("w_soft", _F8), ("eq_reduction", _I4), ("presolve", _I4),
], align=True)
"""DAQPSettings (136 bytes); its field names are ``daqp.solve``'s keyword arguments."""
DAQP_RESULT = np.dtype([
    ("x", _PTR), ("lam", _PTR), ("fval", _F8), ("soft_slack", _F8), ("exitflag", _I4), ("iter", _I4),
    ("nodes", _I4), ("solve_time", _F8), ("setup_time", _F8),
], align=True)
"""DAQPResult (64 bytes): x and lam point at the caller's buffers."""
DAQP_STATS = 4
"""Columns of :func:`daqp_quadprog_rows`' ``stats``: exit flag, iterations, setup + solve time (s), cost."""


@dataclass(frozen=True, slots=True)
class DaqpEntry:
    """daqp's ``daqp_quadprog`` as compiled code calls it (:func:`daqp_entry`)."""

    address: int  # the C function's address
    settings: np.ndarray  # (1,) DAQP_SETTINGS: daqp.solve's default settings
    problem: np.ndarray  # (1,) DAQP_PROBLEM: scratch the compiled loop fills per row
    result: np.ndarray  # (1,) DAQP_RESULT: scratch daqp writes per row
    library: object  # the ctypes handle that keeps the shared library loaded

    def __post_init__(self) -> None:
        if not self.address:
            raise ValueError("daqp_quadprog's address is null")
        for name, dtype in (("settings", DAQP_SETTINGS), ("problem", DAQP_PROBLEM), ("result", DAQP_RESULT)):
            a = getattr(self, name)
            if a.dtype != dtype or a.shape != (1,):
                raise ValueError(f"{name} must be (1,) of its record dtype, got {a.dtype} {a.shape}")

    @property
    def args(self) -> tuple:
        """The first four arguments of :func:`daqp_quadprog_rows`: (address, settings, problem, result)."""
        return self.address, self.settings, self.problem, self.result


@intrinsic
def _call_ptr3(typingctx, fn, a, b, c):
    """Call the C function at address ``fn`` (void f(void*, void*, void*)) with the addresses a, b, c."""
    for t in (fn, a, b, c):
        if not isinstance(t, nb_types.Integer):
            return None

    def codegen(context, builder, signature, args):
        vp = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [vp, vp, vp])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(x, vp) for x in args[1:]])
        return context.get_dummy_value()

    return nb_types.void(fn, a, b, c), codegen


@numba.njit(cache=True)
def daqp_quadprog_rows(fn, settings, problem, result, H, f, A, bupper, blower, sense, x, lam, stats):
    """Solve every row's QP ``min ½ xᵀ H[r] x + f[r]ᵀ x`` s.t. ``blower[r] ≤ A[r] x ≤ bupper[r]`` with daqp's C
    ``daqp_quadprog`` at address ``fn``, in place; ``fn, settings, problem, result`` = :attr:`DaqpEntry.args`
    (the structs are arguments, not globals, so that a change of their layout changes this function's type
    signature and no caller keeps stale machine code from numba's cache).

    ``H`` ``(m, nx, nx)``, ``f`` ``(m, nx)``, ``A`` ``(m, nc, nx)``, ``bupper``/``blower`` ``(m, nc)`` (daqp's
    infinity is 1e30), ``sense`` ``(nc,)`` int32 (shared by the rows, as daqp.solve's argument), all C-contiguous.
    Writes ``x[r]`` ``(nx,)`` and the multipliers ``lam[r]`` ``(nc,)`` only where the exit flag is 1 (optimal),
    and ``stats[r]`` = (exit flag, iterations, setup + solve time in s, optimal cost) ``(m, DAQP_STATS)``.
    Each row is one ``daqp.solve(H[r], f[r], A[r], bupper[r], blower[r], sense)`` with its default settings.
    """
    if not (H.flags.c_contiguous and f.flags.c_contiguous and A.flags.c_contiguous and bupper.flags.c_contiguous
            and blower.flags.c_contiguous and sense.flags.c_contiguous):
        raise ValueError("daqp_quadprog_rows: H, f, A, bupper, blower and sense must be C-contiguous")
    m, nx = f.shape
    nc = bupper.shape[1]
    xs = np.empty(nx)
    ls = np.empty(max(nc, 1))
    p = problem[0]
    r = result[0]
    p.n = nx
    p.m = nc
    p.ms = nc - A.shape[1]
    p.sense = sense.ctypes.data if nc > 0 else 0
    p.break_points = 0
    p.nh = 0
    p.problem_type = 0  # a QP (1: an affine variational inequality)
    for k in range(m):
        p.H = H[k].ctypes.data
        p.f = f[k].ctypes.data
        p.A = A[k].ctypes.data if A.shape[1] > 0 else 0
        p.bupper = bupper[k].ctypes.data if nc > 0 else 0
        p.blower = blower[k].ctypes.data if nc > 0 else 0
        # daqp.solve's result: its buffers, every other field 0
        r.x = xs.ctypes.data
        r.lam = ls.ctypes.data if nc > 0 else 0
        r.fval = 0.0
        r.soft_slack = 0.0
        r.exitflag = 0
        r.iter = 0
        r.nodes = 0
        r.solve_time = 0.0
        r.setup_time = 0.0
        _call_ptr3(fn, result.ctypes.data, problem.ctypes.data, settings.ctypes.data)
        stats[k, 0] = r.exitflag
        stats[k, 1] = r.iter
        stats[k, 2] = r.setup_time + r.solve_time
        stats[k, 3] = r.fval
        if r.exitflag == 1:
            for i in range(nx):
                x[k, i] = xs[i]
            for i in range(nc):
                lam[k, i] = ls[i]


_DAQP_ENTRY: list = []  # [DaqpEntry or None] once looked up


def daqp_entry() -> DaqpEntry | None:
    """Return the :class:`DaqpEntry` of the installed daqp, or None (with one warning) where it cannot be used.

    None when daqp's version is not one of DAQP_LAYOUT_VERSIONS, its library has no ``daqp_quadprog``, its
    ``solve`` lacks a settings field, or one compiled solve does not reproduce ``daqp.solve``: callers then use
    ``daqp.solve`` from Python (same answers, slower). Looked up once per process.
    """
    if not _DAQP_ENTRY:
        entry, why = _load_daqp_entry()
        if entry is None:
            warnings.warn(f"daqp's C solver is not called from compiled code ({why}): using daqp.solve from Python",
                          RuntimeWarning, stacklevel=2)
        _DAQP_ENTRY.append(entry)
    return _DAQP_ENTRY[0]


@contextlib.contextmanager
def daqp_from_python():
    """Within this context :func:`daqp_entry` returns None, so callers solve with ``daqp.solve`` from Python (the
    path it replaces): for benchmarks and cross-checks of the two."""
    daqp_entry()  # look the entry up (and warn) outside, so leaving restores it
    saved = _DAQP_ENTRY[0]
    _DAQP_ENTRY[0] = None
    try:
        yield
    finally:
        _DAQP_ENTRY[0] = saved


def _load_daqp_entry() -> tuple[DaqpEntry | None, str]:
    import importlib.metadata
    import inspect

    import daqp  # lazy: the light entry points must not import it

    version = importlib.metadata.version("daqp")
    if version not in DAQP_LAYOUT_VERSIONS:
        return None, f"daqp {version}: struct layout known only for {', '.join(DAQP_LAYOUT_VERSIONS)}"
    try:
        lib = ctypes.CDLL(daqp.__file__)
        address = ctypes.cast(lib.daqp_quadprog, ctypes.c_void_p).value
        params = inspect.signature(daqp.solve).parameters
        settings = np.zeros(1, DAQP_SETTINGS)
        for name in DAQP_SETTINGS.names:
            settings[name] = params[name].default
        entry = DaqpEntry(address=address or 0, settings=settings, problem=np.zeros(1, DAQP_PROBLEM),
                          result=np.zeros(1, DAQP_RESULT), library=lib)
    except (OSError, AttributeError, KeyError, TypeError, ValueError) as e:
        return None, f"{type(e).__name__}: {e}"
    # One check solve (two rows, one constraint active): the compiled call must give daqp.solve's answer.
    H = np.array([[[2.0, 0.5], [0.5, 1.0]], [[1.0, 0.0], [0.0, 3.0]]])
    f = np.array([[-1.0, -1.0], [1.0, -2.0]])
    A = np.array([[[1.0, 1.0], [1.0, -1.0], [0.0, 1.0]]] * 2)
    bu = np.array([[0.5, 1.0, 1e30], [1.0, 2.0, 0.25]])
    bl = np.array([[-1e30, -1.0, 0.0], [-1.0, -1e30, -1e30]])
    sense = np.zeros(3, dtype=np.int32)
    x, lam, stats = np.zeros((2, 2)), np.zeros((2, 3)), np.zeros((2, DAQP_STATS))
    daqp_quadprog_rows(*entry.args, H, f, A, bu, bl, sense, x, lam, stats)
    for k in range(2):
        xk, fval, flag, info = daqp.solve(H[k], f[k], A[k], bu[k], bl[k], sense)
        if not (flag == stats[k, 0] == 1 and np.array_equal(xk, x[k]) and np.array_equal(info["lam"], lam[k])
                and info["iterations"] == stats[k, 1] and fval == stats[k, 3]):
            return None, f"the check solve differs from daqp.solve (row {k})"
    return entry, ""
