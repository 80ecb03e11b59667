"""--vary specs: parsing with clear errors, reproducible draws, and the plant vehicle each draw makes."""

import dataclasses as dc

import numpy as np
import pytest

from twisttilt.clock import Rates
from twisttilt.models import actuators as act
from twisttilt.models.effects import Effects
from twisttilt.rotations import mat2euler_zyx
from twisttilt.vehicle import lumped_mass_properties
from twisttilt.vehicle.variations import (
    PARAMETERS,
    VariationError,
    draw_variations,
    parse_variation,
    parse_variations,
    sensor_noise_scale,
    varied_vehicle,
)


@pytest.mark.parametrize(("spec", "name", "half", "relative", "column"), [
    ("mass=±5%", "mass", 0.05, True, "mass_factor"),
    ("cp=+-3%", "cp", 0.03, True, "cp_factor"),
    ("com_x=±5mm", "com_x", 0.005, False, "com_x_offset_m"),
    (" com_z = +/- 1.5 cm ", "com_z", 0.015, False, "com_z_offset_m"),
    ("supply_V=±1V", "supply_V", 1.0, False, "supply_V_offset_V"),
    ("supply_V=±10%", "supply_V", 0.1, True, "supply_V_factor"),
    ("sensor_noise=±50%", "sensor_noise", 0.5, True, "sensor_noise_factor"),
    ("joint_friction=±2e1%", "joint_friction", 0.2, True, "joint_friction_factor"),
])
def test_specs_parse_to_fractions_or_si_offsets(spec, name, half, relative, column):
    v = parse_variation(spec)
    assert (v.name, v.relative, v.column, v.spec) == (name, relative, column, spec)
    assert v.half_width == pytest.approx(half, rel=1e-15)


@pytest.mark.parametrize(("spec", "expected"), [
    ("mass=5%", "expected NAME=±X%"),           # no ±
    ("mass", "expected NAME=±X%"),
    ("weight=±5%", "unknown parameter 'weight'"),
    ("com_x=±5%", "com_x takes ±Xmm or ±Xcm or ±Xm"),
    ("mass=±5kg", "unit 'kg' is not one mass takes; expected ±X%"),
    ("cp=±100%", "below ±100 %"),
])
def test_bad_specs_name_the_spec_what_was_expected_and_the_known_names(spec, expected):
    with pytest.raises(VariationError) as e:
        parse_variation(spec)
    msg = str(e.value)
    assert repr(spec) in msg and expected in msg
    if "expected NAME" in expected or "unknown" in expected:
        assert all(n in msg for n in PARAMETERS)


def test_a_parameter_varies_at_most_once():
    with pytest.raises(VariationError, match=r"'mass=±2%'.*already varied by 'mass=±5%'"):
        parse_variations(["mass=±5%", "cp=±1%", "mass=±2%"])


def test_a_draw_of_one_parameter_does_not_depend_on_the_others_or_their_order():
    both = parse_variations(["cp=±3%", "mass=±5%"])
    alone = parse_variations(["mass=±5%"])
    a = draw_variations(both, np.random.default_rng(7))
    b = draw_variations(alone, np.random.default_rng(7))
    c = draw_variations(tuple(reversed(both)), np.random.default_rng(7))
    assert a["mass_factor"] == b["mass_factor"] and a == c
    assert set(a) == {"mass_factor", "cp_factor"}


def test_draws_are_uniform_on_the_stated_interval():
    vs = parse_variations(["mass=±5%", "com_y=±4mm"])
    rng = np.random.default_rng(1)
    d = [draw_variations(vs, rng) for _ in range(4000)]
    m = np.array([x["mass_factor"] for x in d])
    y = np.array([x["com_y_offset_m"] for x in d])
    assert m.min() >= 0.95 and m.max() < 1.05 and y.min() >= -0.004 and y.max() < 0.004
    # Uniform on ±w: mean 0, variance w²/3. Standard errors: w/√(3n) ≈ 0.009 w and ≈ 0.011 (w²/3) for n = 4000.
    assert abs(m.mean() - 1.0) < 0.04 * 0.05 and abs(y.mean()) < 0.04 * 0.004
    assert np.var(m) == pytest.approx(0.05**2 / 3, rel=0.05) and np.var(y) == pytest.approx(0.004**2 / 3, rel=0.05)


def test_no_variation_gives_the_nominal_vehicle(vehicle):
    assert varied_vehicle(vehicle, (), {}) == vehicle
    assert sensor_noise_scale((), {}) == 1.0


def test_mass_and_centre_of_mass_change_the_lumped_properties_as_the_parallel_axis_rule_says(vehicle):
    vs = parse_variations(["mass=±10%", "com_x=±1cm", "com_z=±1cm"])
    drawn = {"mass_factor": 1.08, "com_x_offset_m": 0.006, "com_z_offset_m": -0.003}
    plant = varied_vehicle(vehicle, vs, drawn)
    mb = vehicle.body.mass_kg
    assert plant.body.mass_kg == pytest.approx(1.08 * mb, rel=1e-15)
    np.testing.assert_allclose(plant.body.inertia_kg_m2, 1.08 * np.array(vehicle.body.inertia_kg_m2), rtol=1e-15)
    assert plant.mass_kg == pytest.approx(vehicle.mass_kg + 0.08 * mb, rel=1e-14)
    nominal = lumped_mass_properties(vehicle)
    varied = lumped_mass_properties(plant)
    # Total first moment: the nominal one, plus the extra body mass at the nominal body CoM, plus the new body mass
    # times the offset.
    c0 = np.asarray(vehicle.body.com_m)
    moment = nominal.mass_kg * nominal.com_B_m + 0.08 * mb * c0 + 1.08 * mb * np.array([0.006, 0.0, -0.003])
    np.testing.assert_allclose(varied.com_B_m, moment / varied.mass_kg, rtol=0, atol=1e-15)
    assert "randomised copy" in next(iter(plant.provenance.values()))


def test_rotor_motor_and_supply_parameters_change_on_every_arm(vehicle):
    specs = ["cp=±3%", "ctau=±10%", "joint_kt=±5%", "joint_resistance=±5%", "joint_friction=±20%",
             "joint_inertia=±10%", "prop_kv=±5%", "prop_resistance=±10%", "supply_V=±2V", "sensor_noise=±50%"]
    vs = parse_variations(specs)
    drawn = draw_variations(vs, np.random.default_rng(3))
    plant = varied_vehicle(vehicle, vs, drawn)
    f = drawn
    for a0, a1 in zip(vehicle.arms, plant.arms, strict=True):
        assert a1.rotor.thrust_coefficient_N_s2 == a0.rotor.thrust_coefficient_N_s2 * f["cp_factor"]
        assert a1.rotor.drag_coefficient_N_m_s2 == a0.rotor.drag_coefficient_N_m_s2 * f["ctau_factor"]
        assert a1.rotor.motor.kv_rpm_V == a0.rotor.motor.kv_rpm_V * f["prop_kv_factor"]
        assert a1.rotor.motor.resistance_ohm == a0.rotor.motor.resistance_ohm * f["prop_resistance_factor"]
        for j0, j1 in zip(a0.joints, a1.joints, strict=True):
            m0, m1 = j0.motor, j1.motor
            assert m1.torque_constant_N_m_A == m0.torque_constant_N_m_A * f["joint_kt_factor"]
            assert m1.resistance_ohm == m0.resistance_ohm * f["joint_resistance_factor"]
            assert m1.rotor_inertia_kg_m2 == m0.rotor_inertia_kg_m2 * f["joint_inertia_factor"]
            for name in ("viscous_N_m_s_rad", "coulomb_N_m", "stribeck_N_m"):
                assert getattr(m1, name) == getattr(m0, name) * f["joint_friction_factor"]
            assert m1.gear_ratio == m0.gear_ratio and m1.supply_V == m0.supply_V  # the 7.4 V rail is not varied
    s0, s1 = vehicle.supply, plant.supply
    assert s1.nominal_V == s0.nominal_V + f["supply_V_offset_V"]
    assert s1.empty_V / s1.nominal_V == pytest.approx(s0.empty_V / s0.nominal_V, rel=1e-15)
    assert sensor_noise_scale(vs, drawn) == f["sensor_noise_factor"]


def test_a_draw_that_makes_an_impossible_supply_is_an_error_naming_it(vehicle):
    vs = parse_variations(["supply_V=±30V"])
    with pytest.raises(VariationError, match="supply_V drew"):
        varied_vehicle(vehicle, vs, {"supply_V_offset_V": -25.0})


def test_a_low_supply_lowers_the_rotor_speed_because_the_esc_map_stays_nominal(vehicle):
    """The ESC's PWM→speed map is the controller's (nominal 24 V): the same duty on 0.9 × 24 V reaches the lower
    steady speed of bldc_steady_speed(duty · 21.6 V), as a sagging battery does (section 6.4.2)."""
    from twisttilt.models.multibody.plant import MultibodyBackend

    plant = varied_vehicle(vehicle, parse_variations(["supply_V=±20%"]), {"supply_V_factor": 0.9})
    effects = dc.replace(Effects(), gyroscopic=False)  # ω as a separate ODE state: the ESC + rotor alone
    rates = Rates(physics_hz=1000, control_hz=100)
    speeds = {}
    for name, veh in (("nominal", vehicle), ("low", plant)):
        b = MultibodyBackend(veh, rates=rates, initial_pose=np.zeros(6), effects=effects, seed=0, platform=True,
                             nominal_vehicle=vehicle)
        b.set_references(np.zeros((4, 2)), np.full(4, 300.0))  # below hover thrust: it stays on the platform
        b.advance(1500, np.zeros(3))
        speeds[name] = (b.rotor_speeds(), b.plant.duty[0].copy(), float(b.plant.terminal_V[0]))
    (w_n, duty_n, v_n), (w_l, duty_l, v_l) = speeds["nominal"], speeds["low"]
    np.testing.assert_array_equal(duty_n, duty_l)  # the controller's map does not know the supply
    assert v_n == vehicle.supply.nominal_V and v_l == pytest.approx(0.9 * vehicle.supply.nominal_V, rel=1e-15)
    motor, ctau = vehicle.arms[0].rotor.motor, vehicle.arms[0].rotor.drag_coefficient_N_m_s2
    np.testing.assert_allclose(w_n, 300.0, rtol=2e-3)
    np.testing.assert_allclose(w_l, act.bldc_steady_speed(duty_l * v_l, motor=motor, drag_coefficient=ctau), rtol=2e-3)
    assert np.all(w_l < 0.95 * w_n)


def test_sensor_noise_scale_scales_every_noise_std_of_the_multibody_sensors(vehicle):
    """Same seed, noise × 2.5: what the controller measures minus the truth is 2.5 times larger (the same
    normal draws, scaled; small-angle attitude noise maps linearly through the sensors' lever arms)."""
    from twisttilt.models.multibody.plant import MultibodyBackend

    rates = Rates(physics_hz=1000, control_hz=100)
    effects = dc.replace(Effects(), latency=False, dropouts=False)
    err = {}
    for k in (1.0, 2.5):
        b = MultibodyBackend(vehicle, rates=rates, initial_pose=np.zeros(6), effects=effects, seed=0, platform=True,
                             sensor_noise_scale=k)
        b.advance(10, np.zeros(3))
        m, t = b.observe(), b.true_state()
        err[k] = (m.p_WB_m - t.p_WB_m, mat2euler_zyx(t.R_WB.T @ m.R_WB))
    # Second-order terms of the ~1e-3 rad rotation noise leave ~0.3 % of nonlinearity in the fused pose.
    np.testing.assert_allclose(err[2.5][0], 2.5 * err[1.0][0], rtol=1e-2)
    np.testing.assert_allclose(err[2.5][1], 2.5 * err[1.0][1], rtol=1e-2)
    assert np.all(np.abs(err[1.0][0]) > 0) and np.all(np.abs(err[1.0][1]) > 0)
