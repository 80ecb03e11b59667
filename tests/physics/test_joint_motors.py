"""α and β as two gearmotors (section 4.2 identifies each): the built-in entries, per-joint parameters through the
multibody model, and the single-arm bench's precession coupling with the shared and a distinct β motor
(section 4.3.3.1)."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest

from twisttilt.clock import Rates
from twisttilt.models import actuators as act
from twisttilt.models.effects import Effects
from twisttilt.models.multibody.plant import MultibodyBackend
from twisttilt.scenarios import load_scenario
from twisttilt.sim.bench import fly_bench
from twisttilt.sim.loop import RunConfig
from twisttilt.vehicle.variations import BETA_GEARMOTOR_50_TO_1, with_joint_motor


@pytest.fixture(scope="module")
def beta50(vehicle):
    return with_joint_motor(vehicle, "beta", BETA_GEARMOTOR_50_TO_1, motor_name="beta-gearmotor-50")


def test_the_builtin_vehicle_has_two_equal_gearmotor_entries(vehicle):
    """Two entries (one per joint) with the same values: the flown behaviour of the shared motor is kept."""
    for arm in vehicle.arms:
        alpha, beta = (j.motor for j in arm.joints)
        assert (alpha.name, beta.name) == ("alpha-gearmotor", "beta-gearmotor")
        assert dc.replace(beta, name=alpha.name) == alpha
    assert "same as the alpha motor" in vehicle.provenance["motors.beta-gearmotor.gear_ratio"]


def test_with_joint_motor_changes_one_joint_and_refuses_bad_input(vehicle, beta50):
    for arm in beta50.arms:
        alpha, beta = (j.motor for j in arm.joints)
        assert alpha == vehicle.arms[0].joints[0].motor
        assert (beta.name, beta.gear_ratio, beta.encoder_counts_per_rev) == ("beta-gearmotor-50", 50.0, 3200)
        assert beta.torque_constant_N_m_A == alpha.torque_constant_N_m_A
    assert beta50.provenance["motors.beta-gearmotor-50.gear_ratio"].startswith("assumed alternative")
    from twisttilt.errors import InputError

    with pytest.raises(InputError, match="no joint 'gamma'"):
        with_joint_motor(vehicle, "gamma", {"gear_ratio": 50.0})
    with pytest.raises(InputError, match="unknown gearmotor fields"):
        with_joint_motor(vehicle, "beta", {"gear": 50.0})


def test_each_joint_runs_on_its_own_motor_in_the_multibody_plant(beta50):
    """Per-joint constants reach MuJoCo and the compiled low level: β on 2 V open loop reaches eq. 4.15's steady
    speed N k_t V / R / (N² k_t k_e / R) of its own 50:1 motor (twice the 100:1 speed), with N² J_in armature."""
    bench = MultibodyBackend(beta50, rates=Rates(physics_hz=1000, control_hz=500), initial_pose=np.zeros(6),
                             effects=dc.replace(Effects(), friction=False), seed=0, single_arm=True, low_level_hz=500)
    pl = bench.plant
    alpha, beta = (j.motor for j in beta50.arms[0].joints)
    np.testing.assert_array_equal(pl.motors.N[0, 0], [100.0, 50.0])
    dof = pl.index.joint_qvel[0]
    assert pl.model.dof_armature[dof[1]] == pytest.approx(beta.armature_kg_m2, rel=1e-12)
    assert pl.model.dof_armature[dof[0]] == pytest.approx(alpha.armature_kg_m2, rel=1e-12)
    assert beta.armature_kg_m2 == pytest.approx(alpha.armature_kg_m2 / 4, rel=1e-12)
    hold, _ = bench.actuator_state()
    bench.set_references(hold, np.zeros(1))
    volts = float(act.quantised_volts(np.array(2.0), supply_V=beta.supply_V))
    drive = np.full(hold.shape, np.nan)
    drive[0, 1] = volts
    bench.set_open_loop_volts(drive)
    angles = []
    for _ in range(300):  # 0.6 s (≈ 13 mechanical time constants; ~2.4 rad, inside the ±180° limits)
        bench.advance(bench.physics_per_low, np.zeros(3))
        angles.append(bench.actuator_state()[0][0, 1])
    speed = (angles[-1] - angles[-51]) / 0.1
    expected = beta.torque_per_volt_N_m_V * volts / beta.back_emf_damping_N_m_s_rad
    assert speed == pytest.approx(expected, rel=2e-3)
    assert expected == pytest.approx(2 * volts / (alpha.gear_ratio * alpha.torque_constant_N_m_A), rel=1e-12)


def _held_deflection_deg(vehicle) -> dict[str, float]:
    """Single-arm bench: the held joint's precession deflection (the 75 % run minus the propeller-off run, same
    references) while the other steps 30° and back, and each stepping joint's peak rate."""
    runs = {}
    for sc in ("single-arm-75", "single-arm-off"):
        fr = fly_bench(vehicle, load_scenario(sc), RunConfig(fidelity="multibody")).log.to_frame()
        runs[sc] = fr
    fr75, fr0 = runs["single-arm-75"], runs["single-arm-off"]
    t = fr75["time_s"].to_numpy()
    a75, b75 = (np.degrees(fr75[f"{j}_rad_1"].to_numpy()) for j in ("alpha", "beta"))
    a0, b0 = (np.degrees(fr0[f"{j}_rad_1"].to_numpy()) for j in ("alpha", "beta"))
    alpha_moves, beta_moves = (t >= 1.0) & (t < 7.0), (t >= 7.0) & (t < 13.0)  # the scenarios' steps
    return {
        "beta": float(np.abs(b75 - b0)[alpha_moves].max()), "alpha": float(np.abs(a75 - a0)[beta_moves].max()),
        "alpha_rate": float(np.abs(np.gradient(a75, t))[alpha_moves].max()),
        "beta_rate": float(np.abs(np.gradient(b75, t))[beta_moves].max()),
    }


@pytest.mark.slow
def test_precession_deflection_on_the_bench_with_the_shared_and_the_distinct_beta_motor(vehicle, beta50):
    """Section 4.3.3.1: β is deflected more than α although β turns faster. With one motor for both (the built-in
    values) it is the other way round; with the 50:1 β motor it holds.

    Analytic cross-check of the α deflection with the shared motor: the precession torque J_spin ω β̇ cos β (eq.
    4.24) against the α loop's static stiffness kp · N k_t / R (Table 5.2 P gain), J_spin = propeller + bell."""
    shared, distinct = _held_deflection_deg(vehicle), _held_deflection_deg(beta50)
    print(f"\nshared: {shared}\n50:1 beta: {distinct}")
    assert shared["alpha"] > 1.5 * shared["beta"]
    assert distinct["beta"] > 1.3 * distinct["alpha"] and distinct["beta_rate"] > 1.3 * distinct["alpha_rate"]

    arm = vehicle.arms[0]
    rotor, alpha = arm.rotor, arm.joints[0]
    omega = load_scenario("single-arm-75").bench.propeller_speed_fraction * rotor.max_speed_rad_s
    torque = act.propeller_spin_inertia_kg_m2(rotor) * omega * math.radians(shared["beta_rate"])
    stiffness = alpha.loop.kp_V_rad * alpha.motor.torque_per_volt_N_m_V
    assert shared["alpha"] == pytest.approx(math.degrees(torque / stiffness), rel=0.15)
