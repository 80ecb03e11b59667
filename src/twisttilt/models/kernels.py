"""The multibody plant's 500 Hz low level as one compiled kernel over the ``(n, …)`` batch (numba).

:func:`low_level_tick` does, for every vehicle of a :class:`~twisttilt.models.multibody.plant.MultibodyPlant`, what the
reference models of :mod:`twisttilt.models.actuators` do in one low-level tick: encoder quantization
(:func:`~twisttilt.models.actuators.encoder_angle`) → joint PID with clamping anti-windup
(:func:`~twisttilt.models.actuators.joint_loop_step`) → PWM-quantised H-bridge volts
(:func:`~twisttilt.models.actuators.quantised_volts`); the ESCs' motor volts, the BLDC current
(:func:`~twisttilt.models.actuators.bldc_current`), the supply current
(:func:`~twisttilt.models.actuators.esc_supply_current`)
and the battery (:func:`~twisttilt.models.actuators.supply_step`); the coulomb counters; the welded-propeller ODE
(:func:`~twisttilt.models.actuators.propeller_speed_derivative`, four Euler substeps); the thrust controls ``C_p ω²``.
It reads the joint angles and rates and the rotor speeds from MuJoCo's state rows and writes the controls and
joint torques back into them, in place.

Why compiled: at n = 1 a NumPy call costs about a microsecond whatever its size, and the tick took ~70 of them
(≈ 33 ms per simulated second, a third of a run); the kernel takes a few microseconds. It performs the same
floating-point operations in the same order as the reference functions (no fastmath, so no contraction into
FMAs), hence the same bits (tests/test_lowlevel.py). The exception is the Stribeck excess, whose ``exp`` and
``tanh`` come from NumPy (their last bits differ from libm's): the plant evaluates them before the call and
passes the two factors in.

Batch = single: the outer loop runs over the vehicles and each vehicle's arithmetic depends on nothing but its
own rows, so vehicle i of a batch gets the bits of its single run, whatever n.

Array layout: joints flattened arm by arm, ``(n, n_arms · n_joints)``; arms ``(n, n_arms)``; per-vehicle ``(n,)``.
Constant tables are packed along a last axis indexed by the ``J_*``, ``A_*`` and ``S_*`` constants below.
"""

from __future__ import annotations

import numba
import numpy as np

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
J_COUNT = 12

# Columns of the per-arm propeller constants (n, n_arms, A_COUNT)
A_KT = 0  # torque constant k_t = k_e, N·m/A
A_R = 1  # resistance, Ω
A_I_MAX = 2  # ESC current limit, A
A_I_NO_LOAD = 3  # no-load current I_0, A
A_C_P = 4  # thrust coefficient, N·s²
A_C_TAU = 5  # drag coefficient, N·m·s²
A_INERTIA = 6  # spin inertia (propeller + bell), kg·m²
A_COUNT = 7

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

_WELDED_SUBSTEPS = 4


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
    """actuators._clip: min(max(x, lo), hi)."""
    return _minimum(_maximum(x, lo), hi)


@numba.njit(cache=True)
def low_level_tick(
    state, joint_cols, arm_cols, joint_par, arm_par, supply_par, mode, dt_s,
    joint_ref, open_loop_V, qfrc_bias, stribeck_exp, stribeck_tanh,
    integral_V, previous_rad, rate_rad_s, joint_volts,
    duty, omega_cmd, omega_state, prop_current_A, charge_As,
    terminal_V, supply_charge_As, state_of_charge, supply_drawn_As,
):
    """Run one low-level tick of every vehicle, in place (see the module docstring).

    ``state`` ``(n, nstate)``: MuJoCo's state rows, read (joint angles and rates, rotor speeds) and written
    (controls, joint torques). ``joint_cols`` ``(5, J)`` int: state columns of the joint angles, joint rates,
    joint actuator controls and joint torques (qfrc_applied), then the joints' dofs (columns of ``qfrc_bias``);
    ``arm_cols`` ``(3, A)`` int: rotor speeds, ESC controls, thrust controls (−1 where the model has none).
    ``joint_par`` ``(n, J, J_COUNT)``, ``arm_par`` ``(n, A, A_COUNT)``, ``supply_par`` ``(n, S_COUNT)``: constants.
    ``mode``: ``MODE_*`` bits. ``dt_s``: the low-level period.

    Inputs: ``joint_ref`` ``(n, J)`` rad; ``open_loop_V`` ``(n, J)`` V, NaN where the loop is closed (else the
    joint gets these volts, PWM-quantised, in place of its PID's; the PID state still advances); ``qfrc_bias``
    ``(n, nv)`` N·m (ideal actuators: MuJoCo's bias forces);
    ``stribeck_exp``, ``stribeck_tanh`` ``(n, J)`` (friction: exp(−(ω/v_s)²) and tanh(ω/ε)); ``duty`` ``(n, A)``,
    the ESC duty; ``omega_cmd`` ``(n, A)`` rad/s. State, updated: the joint loops' ``integral_V``,
    ``previous_rad`` and ``rate_rad_s`` ``(n, J)``; ``omega_state`` ``(n, A)`` rad/s (welded or ideal propellers);
    ``charge_As`` ``(n, A)``; ``terminal_V``, ``supply_charge_As``, ``state_of_charge``, ``supply_drawn_As``
    ``(n,)``. Outputs: ``joint_volts`` ``(n, J)`` V, ``prop_current_A`` ``(n, A)`` A.
    """
    n, nj = joint_ref.shape
    na = duty.shape[1]
    encoder = (mode & MODE_ENCODER) != 0
    friction = (mode & MODE_FRICTION) != 0
    brakes = (mode & MODE_ESC_BRAKES) != 0
    battery = (mode & MODE_BATTERY) != 0
    ideal = (mode & MODE_IDEAL) != 0
    spinning = (mode & MODE_SPINNING) != 0
    h = dt_s / _WELDED_SUBSTEPS
    for i in range(n):
        # ---- joints: encoder → PID (actuators.joint_loop_step) → PWM-quantised volts, or ideal servos
        for j in range(nj):
            if ideal:
                state[i, joint_cols[2, j]] = joint_ref[i, j]
                state[i, joint_cols[3, j]] = qfrc_bias[i, joint_cols[4, j]]
                continue
            p = joint_par[i, j]
            y = state[i, joint_cols[0, j]]
            if encoder:
                y = np.floor(y * p[J_COUNT_PER_RAD]) * p[J_RAD_PER_COUNT]
            vmax = p[J_RAIL]
            e = joint_ref[i, j] - y
            raw_rate = (y - previous_rad[i, j]) / dt_s
            rate = rate_rad_s[i, j] + p[J_FILTER] * (raw_rate - rate_rad_s[i, j])
            pd = p[J_KP] * e - p[J_KD] * rate
            lim = p[J_INTEGRAL_LIMIT]
            old = _clip(integral_V[i, j], -lim, lim)
            trial = _clip(old + p[J_KI] * e * dt_s, -lim, lim)
            if (pd + trial > vmax) and (trial > old):
                integral = _maximum(old, vmax - pd)
            elif (pd + trial < -vmax) and (trial < old):
                integral = _minimum(old, -vmax - pd)
            else:
                integral = trial
            volts = _clip(pd + integral, -vmax, vmax)
            if open_loop_V[i, j] == open_loop_V[i, j]:  # not NaN: driven open loop (bench experiments)
                volts = open_loop_V[i, j]
            integral_V[i, j] = integral
            previous_rad[i, j] = y
            rate_rad_s[i, j] = rate
            # actuators.quantised_volts: the MyRIO writes a quantised duty, the H-bridge applies duty × rail
            v_max = p[J_SUPPLY]
            volts = _clip(np.rint(volts / p[J_PWM_STEP]) * p[J_PWM_RESOLUTION], -1.0, 1.0) * v_max
            joint_volts[i, j] = volts
            state[i, joint_cols[2, j]] = volts
            if friction:
                state[i, joint_cols[3, j]] = p[J_STRIBECK] * stribeck_exp[i, j] * stribeck_tanh[i, j]

        # ---- ESCs and propeller motors (actuators.bldc_current, esc_supply_current)
        volts_now = terminal_V[i]
        supply_current = 0.0
        for a in range(na):
            p = arm_par[i, a]
            motor_V = duty[i, a] * volts_now
            omega = state[i, arm_cols[0, a]] if spinning else omega_state[i, a]
            raw = (motor_V - p[A_KT] * omega) / p[A_R]
            current = _clip(raw, -p[A_I_MAX] if brakes else 0.0, p[A_I_MAX])
            prop_current_A[i, a] = current
            drawn = _clip(duty[i, a], 0.0, 1.0) * current
            supply_current += drawn  # from 0.0, as NumPy's sum over the arms
            if spinning and not ideal:
                state[i, arm_cols[1, a]] = motor_V
            elif ideal:
                omega_state[i, a] = omega_cmd[i, a]
            else:  # welded propellers: integrate the ESC + rotor ODE here (actuators.propeller_speed_derivative)
                w = omega_state[i, a]
                kt = p[A_KT]
                loss = kt * p[A_I_NO_LOAD]
                for _ in range(_WELDED_SUBSTEPS):
                    i_motor = _clip((motor_V - kt * w) / p[A_R], 0.0, p[A_I_MAX])
                    drive = kt * i_motor - p[A_C_TAU] * w * np.abs(w)
                    if w != 0:
                        net = drive - loss * np.sign(w)
                    else:
                        net = np.sign(drive) * _maximum(np.abs(drive) - loss, 0.0)
                    w = _maximum(w + h * (net / p[A_INERTIA]), 0.0)
                omega_state[i, a] = w
            if not spinning or ideal:
                omega = omega_state[i, a]
            state[i, arm_cols[2, a]] = p[A_C_P] * omega * omega
            charge_As[i, a] += current * dt_s

        # ---- supply (actuators.supply_step): the battery sags with the current drawn this tick
        if battery:
            s = supply_par[i]
            soc = state_of_charge[i]
            supply_drawn_As[i] = supply_drawn_As[i] + supply_current * dt_s
            v_oc = s[S_EMPTY_V] + soc * (s[S_NOMINAL_V] - s[S_EMPTY_V])
            terminal_V[i] = v_oc - s[S_R_INT] * supply_current
            state_of_charge[i] = _clip(soc - supply_current * dt_s / (3600.0 * s[S_CAPACITY_AH]), 0.0, 1.0)
        supply_charge_As[i] += supply_current * dt_s


# Columns of the ESC map constants (n, n_arms, E_COUNT): the controller's nominal PWM→speed map (DESIGN.md §5)
E_KT = 0  # torque constant k_t = k_e, N·m/A
E_R = 1  # resistance, Ω
E_C_TAU = 2  # drag coefficient, N·m·s²
E_I_NO_LOAD = 3  # no-load current I_0, A
E_NOMINAL_V = 4  # nominal supply voltage, V (> 0)
E_COUNT = 5


@numba.njit(cache=True)
def esc_duty(omega_cmd, esc_par, duty):
    """Write :func:`~twisttilt.models.actuators.esc_duty_for_speed` of every vehicle and arm into ``duty`` ``(n, A)``.

    ``omega_cmd`` ``(n, A)`` rad/s; ``esc_par`` ``(n, A, E_COUNT)``. duty = clip(V_ss(ω) / V_nominal, 0, 1) with
    V_ss = k_e ω + R (C_τ ω² / k_t + I_0) for ω > 0 and 0 otherwise, in that function's operation order.
    """
    n, na = omega_cmd.shape
    for i in range(n):
        for a in range(na):
            p = esc_par[i, a]
            w = omega_cmd[i, a]
            kt = p[E_KT]
            v = kt * w + p[E_R] * (p[E_C_TAU] * w * w / kt + p[E_I_NO_LOAD])
            if not w > 0:
                v = 0.0
            duty[i, a] = _clip(v / p[E_NOMINAL_V], 0.0, 1.0)
