"""The ESC's supply side (Table 6.1's quantity) on the multibody plant: energy balance against the BLDC model's
electrical power, the per-arm columns summing to the supply's, and that the supply-side charge is not invariant
where the motor-side one is (equal Σω²)."""

from __future__ import annotations

import numpy as np
import pytest

from twisttilt.clock import Rates
from twisttilt.models import actuators as act
from twisttilt.models.effects import Effects
from twisttilt.models.multibody.plant import MultibodyBackend


def _bench(vehicle, effects: Effects) -> MultibodyBackend:
    """The single-arm bench (housing fixed), arm held at its zero angles, propeller spinning."""
    return MultibodyBackend(vehicle, rates=Rates(physics_hz=1000, control_hz=500), initial_pose=np.zeros(6),
                            effects=effects, seed=0, single_arm=True, low_level_hz=500)


def test_supply_power_is_the_motor_electrical_power_tick_by_tick(vehicle):
    """Per 500 Hz tick and arm: V_supply·I_supply = V_motor·I_motor (the ESC conserves power; the model has no ESC
    losses) = R·I² + k_e·ω·I (copper loss + back-EMF power, eq. 4.10) where the current is not clipped, with a
    sagging battery; Σ over the ticks of I_supply·dt is the logged supply-side charge."""
    bench = _bench(vehicle, Effects(battery=True))
    pl = bench.plant
    motor = vehicle.arms[0].rotor.motor
    kt, R = motor.torque_constant_N_m_A, motor.resistance_ohm
    hold, _ = bench.actuator_state()
    dt = pl.low_dt_s
    checked, charge = 0, 0.0
    for k in range(1500):  # 3 s: spin-up at the current limit, a step down (coasting, I = 0) and back up
        omega_cmd = 250.0 if k < 700 else (150.0 if k < 1000 else 350.0)
        bench.set_references(hold, np.full(1, omega_cmd))
        omega_before = float(pl.rotor_speeds()[0, 0])
        v_supply = float(pl.terminal_V[0])  # the voltage this tick's ESC sees (the battery sags after it)
        duty = float(pl.duty[0, 0])
        bench.advance(bench.physics_per_low, np.zeros(3))
        i_motor, i_supply = float(pl.prop_current_A[0, 0]), float(pl.esc_current_A[0, 0])
        charge += i_supply * dt
        assert v_supply * i_supply == pytest.approx(duty * v_supply * i_motor, rel=1e-12, abs=1e-12)
        if 1e-6 < i_motor < motor.current_limit_A - 1e-6:
            assert v_supply * i_supply == pytest.approx(R * i_motor**2 + kt * omega_before * i_motor, rel=1e-9)
            checked += 1
        assert pl.esc_charge_As[0, 0] == pytest.approx(charge, rel=1e-12)
        assert pl.supply_charge_As[0] == pytest.approx(pl.esc_charge_As[0].sum(), rel=1e-12)
    assert checked > 1000  # most ticks are in the unclipped range; the rest are spin-up (I_max) or coasting (0)
    assert pl.supply_state.state_of_charge[0] < 1.0  # the battery really was drawn from


def _steady_charge(bench, hold, omega_rad_s: float, settle_s: float, window_s: float) -> tuple[float, float]:
    """Hold ``omega_rad_s``, let it settle, return (motor-side, supply-side) charge of the next ``window_s``."""
    pl = bench.plant
    bench.set_references(hold, np.full(1, omega_rad_s))
    ticks = lambda s: round(s / pl.low_dt_s)  # noqa: E731
    bench.advance(ticks(settle_s) * bench.physics_per_low, np.zeros(3))
    q0 = pl.charge_As[0, 0], pl.esc_charge_As[0, 0]
    bench.advance(ticks(window_s) * bench.physics_per_low, np.zeros(3))
    return pl.charge_As[0, 0] - q0[0], pl.esc_charge_As[0, 0] - q0[1]


def test_equal_sum_of_squared_speeds_keeps_the_motor_charge_not_the_supply_charge(vehicle):
    """Constructed case: 1 s at ω_a plus 1 s at ω_b against 2 s at ω_c with ω_a² + ω_b² = 2 ω_c² (the same Σω²).

    Steady state (eq. 4.10 with the drag C_τ ω² and no-load I_0): I_motor = C_τ ω²/k_t + I_0 is affine in ω², so
    the motor-side charges agree; I_supply = duty · I_motor = (k_e ω + R I_motor) I_motor / V is not, and the
    uneven pair draws more. Both are checked against those closed forms (brute force on the multibody plant)."""
    bench = _bench(vehicle, Effects(sensor_noise=False))
    hold, _ = bench.actuator_state()
    rotor = vehicle.arms[0].rotor
    motor, C = rotor.motor, rotor.drag_coefficient_N_m_s2
    w_a, w_b = 250.0, 450.0
    w_c = float(np.sqrt((w_a**2 + w_b**2) / 2.0))
    got = {w: _steady_charge(bench, hold, w, settle_s=1.5, window_s=1.0) for w in (w_a, w_b, w_c)}
    V = vehicle.supply.nominal_V

    def steady(w):
        i_m = C * w**2 / motor.torque_constant_N_m_A + motor.no_load_current_A
        v_m = float(act.bldc_steady_voltage(w, motor=motor, drag_coefficient=C))
        return i_m, v_m / V * i_m

    for w, (q_motor, q_supply) in got.items():
        i_m, i_s = steady(w)
        assert q_motor == pytest.approx(i_m * 1.0, rel=2e-3), w
        assert q_supply == pytest.approx(i_s * 1.0, rel=2e-3), w
    motor_pair, motor_even = got[w_a][0] + got[w_b][0], 2.0 * got[w_c][0]
    supply_pair, supply_even = got[w_a][1] + got[w_b][1], 2.0 * got[w_c][1]
    assert motor_pair == pytest.approx(motor_even, rel=2e-3)  # invariant with Σω²
    expected = (steady(w_a)[1] + steady(w_b)[1]) / (2.0 * steady(w_c)[1]) - 1.0
    assert expected > 0.05
    assert supply_pair / supply_even - 1.0 == pytest.approx(expected, rel=0.02)  # not invariant, by this much
