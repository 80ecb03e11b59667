"""Low-level actuator models of the twist-tilt vehicle, run by the Python side at the 500 Hz control rate.

What lives here (docs/conventions.md; dissertation sections 4.1, 4.2.2, 4.3.1, 5.1, 6.4.2, 6.7):

- the α/β joint position loops (PID, Table 5.2; output in volts, errors in rad) with voltage saturation at
  the 7.4 V rail and clamping anti-windup;
- the H-bridge PWM map duty ↔ volts and the quadrature-encoder quantization, both of which section 4.3.1
  puts into the simulation model;
- the Stribeck excess friction torque that MuJoCo's ``frictionloss`` (pure Coulomb) does not include;
- the propeller ESC + brushless motor: steady state, the controller's *nominal* PWM→speed map, motor and
  supply current, and a reference ODE of the propeller speed;
- the propeller supply: ideal tether or a sagging battery with coulomb counting.

Every function takes arrays with leading batch axes (one vehicle, one arm or one joint is a batch of shape
``()``), keyword-only parameters, and returns new state instead of mutating it. SI units throughout. The
propeller and supply functions read their parameter objects only arithmetically, so a ``motor``/``supply``
whose attributes are arrays broadcastable against the batch gives per-vehicle parameters (a multibody batch).

Each law is written once, as a compiled scalar function in :mod:`twisttilt.kernels` that the multibody plant's
500 Hz tick calls; the functions here are its array form (a NumPy ufunc over the broadcast arguments), so the
tests, sysid and the flying plant run the same arithmetic (tests/oracles.py pins it to plain NumPy).

Physics shared with the MuJoCo model (docs/models.md), which must match these functions exactly:

- gearmotor: MuJoCo ``general`` actuator, ctrl = volts, gain ``N k_t / R``, velocity bias ``−N² k_t k_e / R``,
  ``armature = N² J_in``, ``damping = b_out``, ``frictionloss = F_c`` (:func:`gearmotor_torque` is the
  same map, eq. 4.10–4.14 with L ignored);
- propeller: MuJoCo ``general`` actuator, ctrl = average motor volts = duty × supply, gain ``k_t / R``,
  velocity bias ``−k_t² / R``, ``forcerange = [0, k_t I_max]`` (the ESC cannot brake, current is limited),
  ``frictionloss = k_t I_0`` (no-load loss), drag ``C_τ ω²`` (:func:`propeller_speed_derivative`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twisttilt import kernels
from twisttilt.vehicle.params import GearMotor, JointLoopGains, PropellerMotor, Rotor, Supply

PWM_RESOLUTION = 1.0e-3
"""Duty-cycle step of the H-bridge PWM (assumed: 1/1000 of full scale; the dissertation gives none)."""

DEFAULT_SUPPLY_V = 24.0
"""Propeller supply voltage when a vehicle has no ``[supply]`` table (dissertation section 2.2: 24 V)."""

_TWO_PI = 2.0 * math.pi


def _f(x) -> np.ndarray:
    return np.asarray(x, dtype=float)


# ----------------------------------------------------------------------------------------------------------
# Joint position loops (Table 5.2; the gains are the vehicle's, see twisttilt.vehicle.params.JointLoopGains)
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class JointLoopState:
    """Memory of the joint loops, each field shaped like the joint batch.

    ``integral_V`` is the integral term ki∫e dt in volts (stored in volts so that it is bounded by the
    rail and survives a gain change bumplessly); ``previous_measured_rad`` the last measured angle (the
    derivative acts on the measurement, so a reference step gives no derivative kick);
    ``derivative_rad_s`` the (filtered) measured rate.
    """

    integral_V: np.ndarray
    previous_measured_rad: np.ndarray
    derivative_rad_s: np.ndarray

    @classmethod
    def initial(cls, measured_rad, *, integral_V=0.0) -> JointLoopState:
        """Return the state of a loop that starts at rest at ``measured_rad`` (shape of the batch)."""
        y = _f(measured_rad)
        return cls(
            integral_V=np.broadcast_to(_f(integral_V), y.shape).copy(),
            previous_measured_rad=y.copy(),
            derivative_rad_s=np.zeros_like(y),
        )


def joint_loop_step(
    ref_rad, measured_rad, state: JointLoopState, *, gains: JointLoopGains, dt_s: float, supply_V
) -> tuple[np.ndarray, JointLoopState]:
    """Return (motor volts ``(...)`` V, saturated at ±supply_V, new state) of one 500 Hz PID step (Table 5.2).

    V = kp·e + ki∫e dt − kd·ẏ_f, e = ref − measured (rad, not wrapped: the encoders count turns),
    ẏ_f the measured rate (backward difference, optionally low-passed with ``gains.derivative_filter_s``).
    The output saturates at ±``supply_V`` (the 7.4 V H-bridge rail; section 4.3.1 "saturation in voltage").

    Anti-windup is clamping (conditional integration): the integral takes this step's ki·e·dt, but where
    that would push the output past a rail it grows only until the output sits on the rail (and is held
    where P + D alone pass it); it is also held inside ±``gains.integral_limit_V``. Integrating back out of
    saturation is never blocked. The voltage then goes through :func:`volts_to_duty` /
    :func:`duty_to_volts` to the motor.
    """
    if dt_s <= 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    y = _f(measured_rad)
    args = (_f(ref_rad), y, state.integral_V, state.previous_measured_rad, state.derivative_rad_s, gains.kp,
            gains.ki, gains.kd, dt_s / (gains.derivative_filter_s + dt_s), gains.integral_limit_V,
            np.abs(_f(supply_V)), dt_s)
    shape = np.broadcast_shapes(*(np.shape(x) for x in args))
    volts, integral, rate = np.empty(shape), np.empty(shape), np.empty(shape)
    kernels.joint_pid_ufunc(*args, volts, integral, rate)
    previous = y if y.shape == shape else np.broadcast_to(y, shape).copy()
    return volts, JointLoopState(integral_V=integral, previous_measured_rad=previous, derivative_rad_s=rate)


# ----------------------------------------------------------------------------------------------------------
# H-bridge PWM map and encoder (section 4.3.1)
# ----------------------------------------------------------------------------------------------------------


def _quantise_duty(duty, resolution: float) -> np.ndarray:
    if not resolution > 0:
        raise ValueError(f"PWM resolution must be > 0, got {resolution}")
    return kernels.pwm_duty_ufunc(duty, resolution)


def duty_to_volts(duty, *, supply_V, resolution: float = PWM_RESOLUTION) -> np.ndarray:
    """Return the average H-bridge output ``(...)`` V for a signed duty in [−1, 1] (section 4.3.1 map).

    The duty is clipped to [−1, 1] and rounded to the nearest multiple of ``resolution`` (the PWM compare
    register holds a whole number of steps; round-half-to-even at exact ties), then scaled by the rail:
    V = duty_q · supply_V. The sign selects the bridge diagonal (direction).
    """
    return _quantise_duty(duty, resolution) * _f(supply_V)


def volts_to_duty(volts, *, supply_V, resolution: float = PWM_RESOLUTION) -> np.ndarray:
    """Return the signed duty ``(...)`` in [−1, 1], quantised, that the controller writes for ``volts``.

    duty = clip(V / supply_V, −1, 1) rounded to ``resolution``; ``duty_to_volts`` of it is within half a
    PWM step (``resolution · supply_V / 2``) of ``volts`` inside the rail.
    """
    return _quantise_duty(_f(volts) / _f(supply_V), resolution)


def quantised_volts(volts, *, supply_V, resolution: float = PWM_RESOLUTION) -> np.ndarray:
    """Return ``duty_to_volts(volts_to_duty(volts))`` ``(...)`` V in one pass: what the H-bridge really applies."""
    v_max = _f(supply_V)
    return kernels.pwm_volts_ufunc(volts, v_max, v_max * resolution, resolution)


def encoder_counts(true_rad, *, counts_per_rev: int) -> np.ndarray:
    """Return the quadrature-counter reading ``(...)`` (integer-valued float) of an output-shaft angle.

    The counter changes by one at each edge; with edges at multiples of 2π/counts_per_rev and zero at an
    edge, the count at angle θ is floor(θ · counts / 2π), for either sign of θ (a count is lost only after
    the shaft has passed the edge below it; edge hysteresis is ignored).
    """
    if np.any(np.asarray(counts_per_rev) < 1):
        raise ValueError(f"counts_per_rev must be ≥ 1, got {counts_per_rev}")
    return np.floor(_f(true_rad) * (counts_per_rev / _TWO_PI))


def encoder_angle(true_rad, *, counts_per_rev: int) -> np.ndarray:
    """Return the measured angle ``(...)`` rad: the true angle floored to the count below (section 4.2.2).

    θ_meas = floor(θ / q) · q with q = 2π / counts_per_rev, so the error θ_meas − θ lies in (−q, 0]: the
    reading lags by up to one count and is biased by −q/2 on average (see :func:`encoder_counts`).
    """
    if np.any(np.asarray(counts_per_rev) < 1):
        raise ValueError(f"counts_per_rev must be ≥ 1, got {counts_per_rev}")
    return kernels.encoder_angle_ufunc(true_rad, counts_per_rev / _TWO_PI, _TWO_PI / counts_per_rev)


# ----------------------------------------------------------------------------------------------------------
# Gearmotor: reference torque map and the Stribeck excess (eq. 4.10–4.14, section 4.2.2)
# ----------------------------------------------------------------------------------------------------------


def gearmotor_torque(volts, omega_out_rad_s, *, motor: GearMotor) -> np.ndarray:
    """Return the motor torque on the output shaft ``(...)`` N·m: N k_t/R · V − N² k_t k_e/R · ω (eq. 4.10–4.14).

    This is exactly the MuJoCo ``general`` actuator (gain, velocity bias); the inductance lag, armature
    N² J_in, viscous b_out and Coulomb friction act separately (filter, armature, damping, frictionloss).
    """
    return kernels.gearmotor_torque_ufunc(volts, omega_out_rad_s, motor.torque_per_volt_N_m_V,
                motor.back_emf_damping_N_m_s_rad)


def gearmotor_no_load_speed(*, motor: GearMotor, volts: float | None = None) -> float:
    """Return the output-shaft no-load speed in rad/s of ``motor`` at ``volts`` (default its rail ``supply_V``).

    Steady state of eq. 4.10–4.14 with no load torque and no friction: back-EMF balances the applied voltage,
    ``ω_nl = V / (N k_e)`` (k_e = k_t in SI). It is the fastest a joint can follow a set-point: the rate limit
    the constrained allocator puts on each joint (:mod:`twisttilt.control.qp_allocation`).
    """
    v = motor.supply_V if volts is None else float(volts)
    return v / (motor.gear_ratio * motor.torque_constant_N_m_A)


def stribeck_smoothing_velocity(*, motor: GearMotor, inertia_kg_m2: float, dt_s: float) -> float:
    """Return a sign-smoothing velocity scale ε in rad/s for :func:`stribeck_excess_torque` that cannot chatter.

    Near ω = 0 the smoothed excess acts like a damper of slope c = ΔF/ε. Applied explicitly and held over a
    control period dt, a damper is monotone (no sign flip per step) while c·dt/J ≤ 1; this returns
    ε = max(v_s / 10, 2 ΔF dt / J), i.e. c·dt/J ≤ ½, with J the joint's total inertia (including N² J_in).
    """
    if inertia_kg_m2 <= 0 or dt_s <= 0:
        raise ValueError("inertia and dt must be > 0")
    return max(0.1 * motor.stribeck_velocity_rad_s, 2.0 * motor.stribeck_N_m * dt_s / inertia_kg_m2)


def stribeck_excess_torque(omega_rad_s, *, motor: GearMotor, smoothing_rad_s: float | None = None) -> np.ndarray:
    """Return the Stribeck excess friction torque on the joint ``(...)`` N·m (section 4.2.2's Stribeck model).

    τ = −(F_s − F_c) · exp(−(ω/v_s)²) · tanh(ω/ε), with F_s − F_c = ``motor.stribeck_N_m`` and
    v_s = ``motor.stribeck_velocity_rad_s``. The Coulomb part F_c is MuJoCo's ``frictionloss`` and is *not*
    included; together they give the Stribeck curve F_c + (F_s − F_c) e^{−(ω/v_s)²} for |ω| ≫ ε.

    The sign is smoothed by tanh(ω/ε) so that the torque, applied as an extra joint torque held over a
    2 ms control period, does not chatter around ω = 0 (a discontinuous sign flips every step). The default
    ε = v_s/10 keeps most of the breakaway peak; :func:`stribeck_smoothing_velocity` gives the value that is
    provably chatter-free for a given joint inertia and period. At ω = 0 the excess is 0: static holding is
    MuJoCo's frictionloss (F_c); the excess only resists once the joint moves.
    """
    eps = 0.1 * motor.stribeck_velocity_rad_s if smoothing_rad_s is None else float(smoothing_rad_s)
    if not eps > 0:
        raise ValueError(f"smoothing_rad_s must be > 0, got {smoothing_rad_s}")
    return stribeck_excess(omega_rad_s, excess_N_m=motor.stribeck_N_m, velocity_rad_s=motor.stribeck_velocity_rad_s,
                           smoothing_rad_s=eps)


def stribeck_excess(omega_rad_s, *, excess_N_m, velocity_rad_s, smoothing_rad_s) -> np.ndarray:
    """Return −ΔF·exp(−(ω/v_s)²)·tanh(ω/ε) ``(...)`` N·m with per-joint parameter arrays (see above).

    exp and tanh are NumPy's, as in the plant's 500 Hz tick (libm rounds some last bits differently).
    """
    w = _f(omega_rad_s)
    return kernels.stribeck_torque_ufunc(-_f(excess_N_m), np.exp(-((w / velocity_rad_s) ** 2)),
                np.tanh(w / smoothing_rad_s))


# ----------------------------------------------------------------------------------------------------------
# Propeller ESC + brushless motor (sections 2.2, 4.3.1; Fig. 4.6)
# ----------------------------------------------------------------------------------------------------------


def propeller_spin_inertia_kg_m2(rotor: Rotor) -> float:
    """Return the inertia about the spin axis in kg·m²: propeller (Table 2.1) plus the motor's bell."""
    bell = rotor.motor.rotor_inertia_kg_m2 if rotor.motor is not None else 0.0
    return rotor.link.inertia_about_origin_axis("z") + bell


def bldc_current(motor_V, omega_rad_s, *, motor: PropellerMotor) -> np.ndarray:
    """Return the motor current ``(...)`` A = clip((V − k_e ω)/R, 0, I_max) (eq. 4.10 for the BLDC).

    The lower clip is the ESC that cannot brake (no regenerative current), the upper its current limit;
    k_t·(this) is the MuJoCo actuator force with ``forcerange = [0, k_t I_max]``. The no-load current I_0 is
    part of it (spent on the no-load loss torque k_t I_0).
    """
    return kernels.bldc_current_ufunc(motor_V, omega_rad_s, motor.torque_constant_N_m_A, motor.resistance_ohm,
                0.0, motor.current_limit_A)


def esc_supply_current(duty, motor_current_A) -> np.ndarray:
    """Return the current drawn from the supply ``(...)`` A = duty × motor current (ideal ESC).

    An ideal (lossless) ESC conserves power: V_supply · I_supply = V_motor · I_motor with
    V_motor = duty · V_supply, so I_supply = duty · I_motor. Switching and conduction losses are ignored.
    """
    return kernels.esc_supply_current_ufunc(duty, motor_current_A)


def bldc_steady_speed(motor_V, *, motor: PropellerMotor, drag_coefficient: float) -> np.ndarray:
    """Return the steady propeller speed ``(...)`` rad/s at average motor voltage ``motor_V`` (closed form).

    Solves k_t·i = C_τ ω² + k_t I_0 with i = (V − k_e ω)/R (k_e = k_t), the fixed point of
    :func:`propeller_speed_derivative`:  C_τ ω² + (k_t²/R) ω − k_t (V/R − I_0) = 0, taken in the
    cancellation-free form ω = 2c / (b + √(b² + 4 C_τ c)), c = k_t (V/R − I_0), b = k_t²/R (also valid for
    C_τ = 0). Below V = R·I_0 the motor does not turn (0). Where that fixed point would need more than
    I_max, the speed is the current-limited one, ω = √(k_t (I_max − I_0) / C_τ).
    """
    kt = motor.torque_constant_N_m_A
    R = motor.resistance_ohm
    C = float(drag_coefficient)
    if C < 0:
        raise ValueError(f"drag coefficient must be ≥ 0, got {C}")
    c = np.maximum(kt * (_f(motor_V) / R - motor.no_load_current_A), 0.0)
    b = kt * kt / R
    omega = 2.0 * c / (b + np.sqrt(b * b + 4.0 * C * c))
    if C > 0:
        omega_limit = math.sqrt(max(kt * (motor.current_limit_A - motor.no_load_current_A), 0.0) / C)
        omega = np.minimum(omega, omega_limit)
    return omega


def bldc_steady_voltage(omega_rad_s, *, motor: PropellerMotor, drag_coefficient: float) -> np.ndarray:
    """Return the average motor voltage ``(...)`` V that holds ``omega_rad_s`` steady (inverse of the above).

    V = k_e ω + R (C_τ ω² / k_t + I_0) for ω > 0, 0 for ω ≤ 0. Speeds above the current-limited speed
    cannot be held by any voltage; the formula is then only the voltage of the unlimited motor.
    """
    return kernels.steady_voltage_ufunc(omega_rad_s, motor.torque_constant_N_m_A, motor.resistance_ohm,
                drag_coefficient, motor.no_load_current_A)


def esc_duty_for_speed(
    omega_rad_s, *, motor: PropellerMotor, drag_coefficient: float, nominal_supply_V: float
) -> np.ndarray:
    """Return the ESC duty ``(...)`` in [0, 1] of the controller's *nominal* PWM→speed map (section 4.3.1).

    duty = clip(V_ss(ω) / V_nominal, 0, 1): the inverse of :func:`bldc_steady_speed` at the nominal supply
    voltage, i.e. the map "done with a battery that was freshly charged" (section 6.7). The plant applies
    motor volts = duty × *actual* supply voltage, so a sagging battery reaches a lower speed for the same
    duty (section 6.4.2). Speeds the nominal supply cannot reach give duty 1.
    """
    if np.any(np.asarray(nominal_supply_V) <= 0):
        raise ValueError(f"nominal supply must be > 0, got {nominal_supply_V}")
    return kernels.esc_duty_for_speed_ufunc(omega_rad_s, motor.torque_constant_N_m_A, motor.resistance_ohm,
                drag_coefficient, motor.no_load_current_A, nominal_supply_V)


def propeller_speed_derivative(
    omega, motor_V, *, inertia_kg_m2: float, motor: PropellerMotor, drag_coefficient: float
) -> np.ndarray:
    """Return dω/dt ``(...)`` rad/s² of the propeller: (k_t i − C_τ ω|ω| − k_t I_0 sgn ω) / J (reference ODE).

    i = :func:`bldc_current` (≥ 0: no braking; ≤ I_max), drag C_τ ω|ω| (= C_τ ω² for ω ≥ 0, the only range
    an ESC that cannot reverse reaches), the no-load loss k_t I_0 as Coulomb friction (MuJoCo's
    frictionloss): for ω > 0 it is −k_t I_0; at ω = 0 it holds the rotor until the drive exceeds k_t I_0.
    Spin-up is driven by up to k_t I_max, spin-down only by drag and the no-load loss: Fig. 4.6's asymmetry.
    """
    if np.any(np.asarray(inertia_kg_m2) <= 0):
        raise ValueError(f"inertia must be > 0, got {inertia_kg_m2}")
    return kernels.propeller_acceleration_ufunc(omega, motor_V, motor.torque_constant_N_m_A,
                motor.resistance_ohm, motor.current_limit_A, motor.no_load_current_A, drag_coefficient, inertia_kg_m2)


# ----------------------------------------------------------------------------------------------------------
# Propeller supply: ideal tether or battery (sections 6.4.2, 6.7)
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SupplyState:
    """Battery memory, each field shaped like the batch: state of charge in [0, 1] and charge drawn in A·s."""

    state_of_charge: np.ndarray
    charge_drawn_As: np.ndarray

    @classmethod
    def full(cls, shape: tuple[int, ...] = ()) -> SupplyState:
        """Return a freshly charged supply (SoC 1, nothing drawn) of batch ``shape``."""
        return cls(state_of_charge=np.ones(shape), charge_drawn_As=np.zeros(shape))


def supply_step(
    state: SupplyState,
    current_A,
    *,
    supply: Supply | None,
    dt_s: float,
    ideal: bool = False,
    nominal_V: float = DEFAULT_SUPPLY_V,
) -> tuple[np.ndarray, SupplyState]:
    """Return (terminal voltage ``(...)`` V, new state) after drawing ``current_A`` for ``dt_s``.

    - ``supply=None`` (no ``[supply]`` table) or ``ideal=True`` (the tether of section 6.7, treated as
      ideal): constant voltage (``nominal_V``, resp. ``supply.nominal_V``); the SoC does not change.
    - battery: V = V_oc(SoC) − R_int · I with V_oc = V_empty + SoC (V_nominal − V_empty) (linear), SoC taken
      at the start of the step; then SoC −= I dt / (3600 · capacity_Ah) (coulomb counting), held in [0, 1].

    ``current_A`` is the supply current held over the step (the sum of :func:`esc_supply_current` over
    the arms, typically from the previous control tick). The charge drawn (A·s, Table 6.1's quantity)
    always integrates exactly I·dt.
    """
    if dt_s <= 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    i = _f(current_A)
    soc = _f(state.state_of_charge)
    shape = np.broadcast_shapes(i.shape, soc.shape, np.shape(state.charge_drawn_As))
    if supply is None or ideal:
        charge = np.broadcast_to(_f(state.charge_drawn_As) + i * dt_s, shape).copy()
        v = np.full(shape, float(nominal_V if supply is None else supply.nominal_V))
        return v, SupplyState(state_of_charge=np.broadcast_to(soc, shape).copy(), charge_drawn_As=charge)
    args = (soc, state.charge_drawn_As, i, supply.empty_V, supply.nominal_V, supply.internal_resistance_ohm,
            supply.capacity_Ah, dt_s)
    shape = np.broadcast_shapes(shape, *(np.shape(x) for x in args[3:]))
    v, new_soc, charge = np.empty(shape), np.empty(shape), np.empty(shape)
    kernels.battery_step_ufunc(*args, v, new_soc, charge)
    return v, SupplyState(state_of_charge=new_soc, charge_drawn_As=charge)


__all__ = [
    "DEFAULT_SUPPLY_V", "PWM_RESOLUTION", "JointLoopGains", "JointLoopState", "SupplyState",
    "bldc_current", "bldc_steady_speed", "bldc_steady_voltage", "duty_to_volts", "encoder_angle",
    "encoder_counts", "esc_duty_for_speed", "esc_supply_current", "gearmotor_no_load_speed", "gearmotor_torque",
    "joint_loop_step",
    "propeller_speed_derivative", "propeller_spin_inertia_kg_m2", "stribeck_excess_torque",
    "stribeck_smoothing_velocity", "supply_step", "volts_to_duty",
]
