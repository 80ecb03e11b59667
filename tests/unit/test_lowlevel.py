"""The compiled 500 Hz low level (twisttilt.kernels.low_level_tick) equals the plain-NumPy actuator laws of
tests/oracles.py bit for bit (test_actuators.py pins the public array laws to the same oracles)."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

import oracles
from twisttilt.clock import Rates
from twisttilt.models import actuators as act
from twisttilt.models.effects import Effects
from twisttilt.models.multibody.plant import MultibodyPlant
from twisttilt.vehicle.variations import scaled_vehicle

EFFECTS = {
    "default": Effects(),
    "battery": Effects(battery=True),
    "welded propellers": Effects(gyroscopic=False, battery=True),
    "ideal actuators": Effects.ideal(),
    "ESC brakes, no friction, no encoder": Effects(esc_asymmetry=False, friction=False, encoder_quantization=False),
}


def _plant(vehicle, effects: Effects) -> MultibodyPlant:
    """A plant of three vehicles with different motors, rotors and supplies, in a random state."""
    heavy = scaled_vehicle(vehicle, body_mass=1.05, thrust_coefficient=0.97, drag_coefficient=1.1)
    arms = tuple(dc.replace(a, rotor=dc.replace(a.rotor, motor=dc.replace(a.rotor.motor, resistance_ohm=0.06)),
                            joints=tuple(dc.replace(j, motor=dc.replace(j.motor, resistance_ohm=2.4))
                                         for j in a.joints)) for a in vehicle.arms)
    motors = dc.replace(vehicle, arms=arms, supply=dc.replace(vehicle.supply, nominal_V=23.0))
    plant = MultibodyPlant([vehicle, heavy, motors], rates=Rates(physics_hz=1000), initial_poses=np.zeros((3, 6)),
                           effects=effects, seeds=[0, 1, 2])
    rng = np.random.default_rng(7)
    ix, n = plant.index, plant.n
    jshape = (n, plant.n_arms, plant.n_joints)
    # Small errors and rates, so that most loops stay off the ±7.4 V rail (Table 5.2's gains are stiff), and a few
    # large ones that drive them onto it. In place: the low level holds these arrays.
    q = rng.uniform(-1.5, 1.5, jshape)
    plant.qpos[:, ix.joint_qpos] = q
    rates = rng.normal(0.0, 0.05, jshape)
    rates[0, 0] = 0.0  # the Stribeck sign at rest
    rates[1, 1] = 3.0
    plant.qvel[:, ix.joint_qvel] = rates
    if ix.prop_qvel[0] >= 0:
        plant.qvel[:, ix.prop_qvel] = rng.uniform(0.0, 550.0, (n, plant.n_arms))
    plant.batch.forward()  # MuJoCo's bias forces at this state (the ideal servos' feed-forward)
    plant.joint_ref[...] = q + rng.normal(0.0, 0.004, jshape)
    plant.joint_ref[2, 2] += 1.0
    ls = plant.loop_state
    ls.integral_V[...] = rng.uniform(-2.0, 2.0, jshape)
    ls.integral_V[0, 3] = 3.5  # beyond the ±3 V clamp
    ls.previous_measured_rad[...] = q - rates * plant.low_dt_s + rng.normal(0.0, 1e-4, jshape)
    ls.derivative_rad_s[...] = rates + rng.normal(0.0, 0.02, jshape)
    plant.omega_cmd[...] = rng.uniform(0.0, 550.0, (n, plant.n_arms))
    plant.duty[...] = rng.uniform(0.0, 1.0, (n, plant.n_arms))
    plant.duty[1, 0] = 0.0
    plant.omega_state[...] = rng.uniform(0.0, 550.0, (n, plant.n_arms))
    plant.omega_state[2, 1] = 0.0  # the welded rotor's static friction branch
    plant.terminal_V[...] = rng.uniform(21.0, 24.0, n)
    plant.supply_state.state_of_charge[...] = rng.uniform(0.2, 1.0, n)
    return plant


def _reference_tick(plant: MultibodyPlant) -> dict[str, np.ndarray]:
    """Return what one low-level tick gives with the plain-NumPy laws of tests/oracles.py (the pre-kernel plant)."""
    e, mo, ix, dt = plant.effects, plant.motors, plant.index, plant.low_dt_s
    q, qd = plant.qpos[:, ix.joint_qpos], plant.qvel[:, ix.joint_qvel]
    out: dict[str, np.ndarray] = {}
    if e.ideal_actuators:
        out["joint ctrl"] = plant.joint_ref.copy()
        out["joint torque"] = plant.qfrc_bias[:, ix.joint_qvel].copy()
    else:
        measured = oracles.encoder_angle(q, counts_per_rev=mo.counts) if e.encoder_quantization else q
        volts, loop = oracles.joint_loop_step(plant.joint_ref, measured, plant.loop_state, gains=plant.loop_gains,
                                          dt_s=dt, supply_V=mo.supply_V)
        out["joint ctrl"] = out["joint volts"] = oracles.quantised_volts(volts, supply_V=mo.supply_V)
        out["integral"], out["previous"] = loop.integral_V, loop.previous_measured_rad
        out["rate"] = loop.derivative_rad_s
        if e.friction:
            out["joint torque"] = oracles.stribeck_excess(qd, excess_N_m=mo.stribeck_N_m,
                                                      velocity_rad_s=mo.stribeck_velocity_rad_s,
                                                      smoothing_rad_s=plant.stribeck_eps)
    motor_V = plant.duty * plant.terminal_V[:, None]
    spinning = ix.prop_qvel[0] >= 0
    omega = plant.qvel[:, ix.prop_qvel] if spinning else plant.omega_state.copy()
    p = plant.prop
    if e.esc_asymmetry:
        current = oracles.bldc_current(motor_V, omega, motor=p)
    else:
        current = np.clip((motor_V - p.torque_constant_N_m_A * omega) / p.resistance_ohm, -p.current_limit_A,
                          p.current_limit_A)
    out["prop current"] = current
    arm_supply = oracles.esc_supply_current(plant.duty, current)
    out["ESC supply current"] = arm_supply
    out["ESC supply charge"] = plant.esc_charge_As + arm_supply * dt
    supply_current = arm_supply.sum(-1)
    if e.battery:
        out["terminal"], supply = oracles.supply_step(plant.supply_state, supply_current, supply=plant.supply, dt_s=dt)
        out["soc"], out["drawn"] = supply.state_of_charge, supply.charge_drawn_As
    out["charge"] = plant.charge_As + current * dt
    out["supply charge"] = plant.supply_charge_As + supply_current * dt
    if e.ideal_actuators:
        omega = out["omega state"] = plant.omega_cmd.copy()
    elif not spinning:
        h = dt / 4
        for _ in range(4):
            omega = np.maximum(omega + h * oracles.propeller_speed_derivative(
                omega, motor_V, inertia_kg_m2=plant.prop_inertia, motor=p, drag_coefficient=plant.C_tau), 0.0)
        out["omega state"] = omega
    else:
        out["ESC ctrl"] = motor_V
    out["thrust ctrl"] = plant.C_p * omega * omega
    return out


def _after_tick(plant: MultibodyPlant) -> dict[str, np.ndarray]:
    ix, ls, ss = plant.index, plant.loop_state, plant.supply_state
    return {
        "joint ctrl": plant.ctrl[:, ix.joint_actuator], "joint volts": plant.joint_volts,
        "joint torque": plant.qfrc_applied[:, ix.joint_qvel], "integral": ls.integral_V,
        "previous": ls.previous_measured_rad, "rate": ls.derivative_rad_s, "prop current": plant.prop_current_A,
        "terminal": plant.terminal_V, "soc": ss.state_of_charge, "drawn": ss.charge_drawn_As,
        "charge": plant.charge_As, "supply charge": plant.supply_charge_As, "omega state": plant.omega_state,
        "ESC supply current": plant.esc_current_A, "ESC supply charge": plant.esc_charge_As,
        "ESC ctrl": plant.ctrl[:, ix.prop_actuator], "thrust ctrl": plant.ctrl[:, ix.thrust_actuator],
    }


@pytest.mark.parametrize("effects", list(EFFECTS.values()), ids=list(EFFECTS))
def test_the_compiled_low_level_is_the_actuator_models_bit_for_bit(vehicle, effects):
    plant = _plant(vehicle, effects)
    for tick in range(3):  # the state the kernel wrote is the next tick's input
        want = _reference_tick(plant)
        plant._low_level()
        got = _after_tick(plant)
        for name, value in want.items():
            np.testing.assert_array_equal(got[name], value, err_msg=f"tick {tick}: {name}")


def test_the_compiled_truth_read_is_the_numpy_formulation_bit_for_bit(vehicle):
    """MultibodyPlant's true attitude: the free joint's quaternion normalised with w ≥ 0, and its rotation matrix."""
    from twisttilt.rotations import quat_wxyz2mat

    plant = _plant(vehicle, Effects())
    rng = np.random.default_rng(3)
    raw = rng.normal(size=(plant.n, 4)) * rng.uniform(0.9, 1.1, (plant.n, 1))
    raw[0, 0] = -abs(raw[0, 0])  # w < 0: the sign flips
    plant.qpos[:, plant.index.free_qpos[3:]] = raw
    q = raw * (np.where(raw[:, :1] < 0, -1.0, 1.0) / np.sqrt((raw * raw).sum(-1, keepdims=True)))
    plant._truth_now = None
    _, _, q_got, _, R_got = plant._read_truth()
    np.testing.assert_array_equal(q_got, q)
    np.testing.assert_array_equal(R_got, quat_wxyz2mat(q[:, None])[:, 0])


def test_open_loop_volts_drive_a_joint_to_the_gearmotor_steady_speed(vehicle):
    """The bench's open-loop hook (sysid's friction experiment): β on a constant voltage reaches eq. 4.15's
    no-friction steady speed N k_t V / R / (N² k_t k_e / R); α stays in its closed loop; NaN closes β's again."""
    from twisttilt.models.multibody.plant import MultibodyBackend

    effects = dc.replace(Effects(), friction=False)
    bench = MultibodyBackend(vehicle, rates=Rates(physics_hz=1000, control_hz=500), initial_pose=np.zeros(6),
                             effects=effects, seed=0, single_arm=True, low_level_hz=500)
    hold, _ = bench.actuator_state()
    bench.set_references(hold, np.zeros(1))
    motor = vehicle.arms[0].joints[1].motor
    volts = float(act.quantised_volts(np.array(2.0), supply_V=motor.supply_V))
    drive = np.full(hold.shape, np.nan)
    drive[0, 1] = volts
    bench.set_open_loop_volts(drive)
    angles = []
    for _ in range(500):  # 1 s
        bench.advance(bench.physics_per_low, np.zeros(3))
        angles.append(bench.actuator_state()[0][0].copy())
    angles = np.array(angles)
    speed = (angles[-1, 1] - angles[-101, 1]) / 0.2  # the last 0.2 s
    expected = motor.torque_per_volt_N_m_V * volts / motor.back_emf_damping_N_m_s_rad
    assert speed == pytest.approx(expected, rel=2e-3)
    assert np.abs(angles[:, 0]).max() < np.radians(0.1)  # α held by its loop meanwhile
    bench.set_open_loop_volts(np.full(hold.shape, np.nan))
    for _ in range(1000):  # 2 s back under Table 5.2's β loop
        bench.advance(bench.physics_per_low, np.zeros(3))
    assert abs(bench.actuator_state()[0][0, 1]) < np.radians(0.1)
