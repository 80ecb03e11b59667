"""The vehicle file: values and provenance from the dissertation, and clear errors for bad files."""

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from twisttilt import load_vehicle
from twisttilt.vehicle import (
    JointLoopGains,
    VehicleError,
    VehicleFileError,
    builtin_sensor_suites,
    builtin_vehicles,
    load_pose_sensors,
    lumped_mass_properties,
)
from twisttilt.vehicle.loader import vehicle_path
from twisttilt.vehicle.plausibility import plausibility_findings

TABLE_2_1 = {  # part: (mass kg, inertia about its joint axis kg·m²)
    "alpha": (0.251, 9368.3e-6),
    "beta": (0.227, 42.4e-6),
    "propeller": (0.023, 244.9e-6),
}


def test_builtin_vehicle_matches_table_2_1(vehicle):
    assert builtin_vehicles() == ["twist-tilt-quad"]
    assert vehicle.n_arms == 4
    assert vehicle.body.mass_kg == 3.459
    np.testing.assert_allclose(vehicle.body.inertia_kg_m2, [0.13343, 0.13343, 0.26605])
    assert vehicle.mass_kg == pytest.approx(3.459 + 0.225 + 4 * (0.251 + 0.227 + 0.023))
    for arm in vehicle.arms:
        alpha, beta = arm.joints
        assert (alpha.name, alpha.axis, beta.name, beta.axis) == ("alpha", "x", "beta", "y")
        for part, axis in ((alpha.link, "x"), (beta.link, "y"), (arm.rotor.link, "z")):
            key = "propeller" if part.name == "propeller" else part.name.split()[0]
            mass, inertia = TABLE_2_1[key]
            assert part.mass_kg == mass
            # The full tensor is built so that its value about the joint axis equals Table 2.1's.
            assert part.inertia_about_origin_axis(axis) == pytest.approx(inertia, rel=1e-12)


def test_table_5_2_is_each_joints_loop_keyed_by_its_place_in_the_chain(vehicle):
    """Table 5.2 as printed (P, I, D per joint of the chain, read per degree), bit for bit in V/rad."""
    printed = ((6.5, 6.5, 0.09), (18.0, 4.0, 0.3))  # first joint (alpha), second joint (beta)
    u = 180.0 / math.pi
    for arm in vehicle.arms:
        for k, (joint, (p, i, d)) in enumerate(zip(arm.joints, printed, strict=True)):
            assert (joint.loop.kp_V_rad, joint.loop.ki_V_rad_s, joint.loop.kd_V_s_rad) == (p * u, i * u, d * u)
            assert joint.loop.integral_limit_V == 3.0 and joint.loop.derivative_filter_s == 0.004
            prefix = f"arm_types.twist-tilt.joints[{k}].loop."
            assert all(vehicle.provenance[prefix + key].startswith("dissertation Table 5.2")
                       for key in ("kp_V_deg", "ki_V_deg_s", "kd_V_s_deg"))
    g = JointLoopGains.of_joints([a.joints for a in vehicle.arms])
    assert g.kp.shape == g.derivative_filter_s.shape == (4, 2)
    np.testing.assert_array_equal(g.derivative_filter_s, 0.004)  # each joint's own filter ...
    np.testing.assert_array_equal(JointLoopGains.of_joints(vehicle.arms[0].joints, derivative_filter_s=0.0)
                                  .derivative_filter_s, [0.0, 0.0])  # ... unless one is given for all
    np.testing.assert_array_equal(g.kd[2], [0.09 * u, 0.3 * u])
    # A renamed joint keeps its loop: nothing is looked up by the names alpha/beta.
    renamed = dataclasses.replace(vehicle.arms[0].joints[1], name="tilt")
    assert JointLoopGains.of_joints(renamed).kp == 18.0 * u
    with pytest.raises(VehicleError, match="joint tilt: has no position loop"):
        JointLoopGains.of_joints([dataclasses.replace(renamed, loop=None)])


def test_geometry_and_spin_follow_design_conventions(vehicle):
    arrays = vehicle.arrays()
    np.testing.assert_allclose(
        arrays.p_BA_m, [[0.66, 0, 0], [0, 0.66, 0], [-0.66, 0, 0], [0, -0.66, 0]], atol=1e-12
    )
    np.testing.assert_array_equal(arrays.spin, [1, -1, 1, -1])
    assert arrays.thrust_coefficient_N_s2 == pytest.approx([8.3e-5] * 4)


def test_every_number_carries_provenance(vehicle):
    lines = vehicle_path("twist-tilt-quad").read_text().splitlines()
    n_values = sum(bool(re.search(r"=\s*\{\s*value\s*=", ln)) for ln in lines if not ln.lstrip().startswith("#"))
    assert n_values >= 20
    # Every {value, source} entry in the file was read and its source recorded under its dotted key.
    assert len(vehicle.provenance) == n_values
    for key, source in vehicle.provenance.items():
        assert source.startswith(("dissertation", "assumed", "fitted")), key
        if source.startswith("assumed"):
            assert len(source) > len("assumed: ") + 10, f"{key}: an assumption needs a reason"


def test_myrio_offset_gives_plus_roll_minus_pitch_bias(vehicle):
    mp = lumped_mass_properties(vehicle)
    # Gravity torque about B of the offset centre of mass, body level: c × (0, 0, -m g).
    tau = np.cross(mp.com_B_m, [0, 0, -mp.mass_kg * 9.81])
    assert tau[0] > 0 and tau[1] < 0
    centred = lumped_mass_properties(vehicle, offset_masses=False)
    np.testing.assert_allclose(centred.com_B_m, 0, atol=1e-12)
    # Lumped inertia: symmetric vehicle, roll = pitch, and arms at D dominate.
    I = centred.inertia_origin_B_kg_m2
    assert I[0, 0] == pytest.approx(I[1, 1])
    assert I[2, 2] == pytest.approx(0.26605 + 4 * 0.501 * 0.66**2, rel=0.02)


def test_vehicle_with_three_arms_loads(tmp_path):
    """Nothing assumes four arms: a tricopter made by editing the file loads and has 3 arms."""
    text = vehicle_path("twist-tilt-quad").read_text()
    head, *arms = text.split("[[arms]]")
    tri = head + "".join(
        "[[arms]]" + re.sub(r"azimuth_deg = \{ value = [0-9.]+", f"azimuth_deg = {{ value = {a}", blk)
        for blk, a in zip(arms[:3], (0.0, 120.0, 240.0), strict=True)
    )
    p = tmp_path / "tri.toml"
    p.write_text(tri)
    v = load_vehicle(p)
    assert v.n_arms == 3
    np.testing.assert_allclose(lumped_mass_properties(v).com_B_m[:2], [0.0 + (-0.09 * 0.225) / v.mass_kg] * 2,
                               atol=1e-3)


def _mutated(tmp_path: Path, old: str, new: str) -> Path:
    text = vehicle_path("twist-tilt-quad").read_text()
    assert old in text, old
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize(
    ("old", "new", "expect"),
    [
        ("mass_kg = { value = 3.459", "mass_kg = { value = -3.459", r"body\.mass_kg.*outside.*kg"),
        ('mass_kg = { value = 3.459, source = "dissertation Table 2.1 (body)" }', "", r"body\.mass_kg.*missing"),
        ("distance_m = { value = 0.66", 'distance_m = { value = "far"', r"distance_m.*finite number in m"),
        ('source = "dissertation Table 2.1 (body)"', 'source = "my guess"', r"body\.mass_kg.*source must start"),
        ("mass_kg = { value = 3.459", "mas_kg = 1\nmass_kg = { value = 3.459", r"body\.mas_kg.*unknown key"),
        ('spin = "cw"', 'spin = "sideways"', r"arms\[1\]\.spin.*'ccw', 'cw'"),
        ('axis = "x"', 'axis = "q"', r"joints\[0\]\.axis.*'x', 'y', 'z'"),
        ("value = [0.006, 0.006]", "value = [0.0001, 0.0001]", r"triangle inequality"),
        ("value = [-180.0, 180.0]", "value = [180.0, -180.0]", r"limits_deg.*lower limit"),
        ("principal_inertia_kg_m2 = { value = [0.13343, 0.13343, 0.26605]",
         "principal_inertia_kg_m2 = { value = [0.13343, 0.13343]", r"list of 3 numbers"),
        ("schema = 1", "schema = 1\n[broken", r"not a valid TOML"),
        ("kd_V_s_deg = { value = 0.3", "kd_V_s_deg = { value = -0.3", r"joints\[1\]\.loop\.kd_V_s_deg.*outside"),
        ("kp_V_deg = { value = 6.5", "kq_V_deg = 1\nkp_V_deg = { value = 6.5", r"joints\[0\]\.loop\.kq_V_deg.*unknown"),
    ],
)
def test_bad_vehicle_file_names_file_key_and_expectation(tmp_path, old, new, expect):
    p = _mutated(tmp_path, old, new)
    with pytest.raises(VehicleFileError) as info:
        load_vehicle(p)
    msg = str(info.value)
    assert str(p) in msg
    assert re.search(expect, msg), msg
    assert "\n" not in msg


def test_unknown_vehicle_name_lists_the_builtins():
    with pytest.raises(VehicleFileError, match=r"unknown vehicle 'nope'.*twist-tilt-quad"):
        load_vehicle("nope")


def test_pose_sensor_suite_is_data_with_one_mount_per_sensor():
    """The sensors' mounts, noise, latency and dropouts come from one shipped file, every number with a source."""
    suite = load_pose_sensors()
    assert builtin_sensor_suites() == ["crazyflie-lighthouse"]
    lines = Path(suite.source).read_text().splitlines()
    n_values = sum(bool(re.search(r"=\s*\{\s*value\s*=", ln)) for ln in lines if not ln.lstrip().startswith("#"))
    assert len(suite.provenance) == n_values == 11
    assert all(src.startswith(("dissertation", "assumed")) for src in suite.provenance.values())
    assert [s.name for s in suite.sensors] == ["crazyflie1", "crazyflie2"]
    # Opposite plates on the x = -y diagonal, 0.15 m from B, on top of the 4 cm half-height frame box.
    a = 0.15 / math.sqrt(2.0)
    assert suite.mount_B_m == ((a, -a, 0.04), (-a, a, 0.04))
    assert (suite.rate_hz, suite.latency_ticks) == (100, 2)
    assert suite.attitude_noise_std_rad == math.radians(0.2) and suite.gyro_noise_std_rad_s == math.radians(0.5)


def test_the_vehicle_names_its_pose_sensors(vehicle, tmp_path):
    assert vehicle.pose_sensors == load_pose_sensors("crazyflie-lighthouse")
    text = vehicle_path("twist-tilt-quad").read_text()
    (tmp_path / "mine.toml").write_text(Path(vehicle.pose_sensors.source).read_text().replace(
        "value = [0.10606601717798211, -0.10606601717798211, 0.04]", "value = [0.1, -0.1, 0.05]"))
    p = tmp_path / "v.toml"
    p.write_text(text.replace('pose_sensors = "crazyflie-lighthouse"', 'pose_sensors = "mine.toml"'))
    assert load_vehicle(p).pose_sensors.mount_B_m[0] == (0.1, -0.1, 0.05)  # relative to the vehicle file
    p.write_text(text.replace('pose_sensors = "crazyflie-lighthouse"', 'pose_sensors = "nope"'))
    with pytest.raises(VehicleFileError, match=rf"{p}: key 'pose_sensors': unknown pose-sensor suite 'nope'"):
        load_vehicle(p)


def test_bad_pose_sensor_file_names_file_and_key(tmp_path):
    text = Path(load_pose_sensors().source).read_text()
    p = tmp_path / "s.toml"
    p.write_text(text.replace("latency_ticks = { value = 2,", "latency_ticks = { value = 2.5,"))
    with pytest.raises(VehicleFileError, match=rf"{p}: key 'link\.latency_ticks': expected a whole number"):
        load_pose_sensors(p)
    with pytest.raises(VehicleFileError, match=r"unknown pose-sensor suite 'nope'.*crazyflie-lighthouse"):
        load_pose_sensors("nope")


# ---------------------------------------------------------------------------------------------- plausibility


def _arm(vehicle, k, **changes):
    arms = list(vehicle.arms)
    arms[k] = dataclasses.replace(arms[k], **changes)
    return dataclasses.replace(vehicle, arms=tuple(arms))


def test_the_shipped_vehicle_is_plausible(vehicle):
    assert plausibility_findings(vehicle) == ()


def test_each_plausibility_check_fires_on_its_example(vehicle):
    def codes(v):
        return {f.code for f in plausibility_findings(v)}

    # Propellers wider than the spacing of neighbouring rotors (0.66 m arms 90° apart: centres 0.933 m apart).
    rotor = dataclasses.replace(vehicle.arms[0].rotor, diameter_m=1.0)
    big = dataclasses.replace(vehicle, arms=tuple(dataclasses.replace(a, rotor=rotor) for a in vehicle.arms))
    assert codes(big) == {"rotors-overlap"}
    # Two rotors at one place: arm 2 moved onto arm 1.
    a0 = vehicle.arms[0]
    same = _arm(vehicle, 1, azimuth_rad=a0.azimuth_rad, distance_m=a0.distance_m, height_m=a0.height_m)
    assert "rotors-coincide" in codes(same)
    # A 3.5 kg body with 999 kg·m² inertia (grams-as-kilograms style slip): radius of gyration ~17 m.
    body = dataclasses.replace(vehicle.body, inertia_kg_m2=(999.0, 999.0, 999.0))
    assert codes(dataclasses.replace(vehicle, body=body)) == {"inertia-too-large"}
    # C_p 100× too small: the rotors cannot lift the vehicle.
    weak = dataclasses.replace(vehicle, arms=tuple(dataclasses.replace(a, rotor=dataclasses.replace(
        a.rotor, thrust_coefficient_N_s2=a.rotor.thrust_coefficient_N_s2 / 100)) for a in vehicle.arms))
    found = plausibility_findings(weak)
    assert [f.code for f in found] == ["cannot-hover"] and "thrust-to-weight 0.0" in found[0].message


def test_the_command_line_warns_about_an_implausible_vehicle_and_strict_refuses_it(tmp_path, capsys):
    from twisttilt.app.cli import main

    text = vehicle_path("twist-tilt-quad").read_text()
    p = tmp_path / "wide.toml"
    p.write_text(re.sub(r"diameter_m = \{ value = [0-9.e-]+", "diameter_m = { value = 1.0", text, count=1))
    assert main(["--strict", "fly", "--vehicle", str(p), "--fidelity", "design", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "overlap" in err[0] and str(p) in err[0] and not (tmp_path / "o").exists()


def test_a_fit_far_from_the_base_vehicle_is_named_and_a_near_one_is_not(vehicle):
    """fit_findings: C_p 1000× (grams under a [kg] header) is reported with its key; ±20 % is a real vehicle."""
    from twisttilt.vehicle.plausibility import fit_findings
    from twisttilt.vehicle.variations import scaled_vehicle

    assert fit_findings(vehicle, vehicle) == ()
    assert fit_findings(scaled_vehicle(vehicle, thrust_coefficient=1.2, body_mass=0.8), vehicle) == ()
    slipped = fit_findings(scaled_vehicle(vehicle, thrust_coefficient=1000.0), vehicle)
    keys = sorted({f.message.split(" = ")[0].removeprefix("fitted ") for f in slipped})
    assert len(keys) == len(vehicle.arms) and all(k.endswith("rotor.thrust_coefficient_N_s2") for k in keys)
    assert all(f.code == "fit-far-from-base" and "1e+03×" in f.message for f in slipped)
    assert len(fit_findings(scaled_vehicle(vehicle, drag_coefficient=1e-3), vehicle)) == len(vehicle.arms)
