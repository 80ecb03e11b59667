"""Section 4.2 fits against a known synthetic truth: accuracy, uncertainty, noise, ill-conditioning, writer."""

from __future__ import annotations

import itertools
import math
import tomllib

import numpy as np
import pytest

from twisttilt import load_vehicle
from twisttilt.models.actuators import bldc_steady_speed, esc_duty_for_speed, propeller_spin_inertia_kg_m2
from twisttilt.sysid import fits, synth
from twisttilt.sysid.csvio import read_bench_table, write_bench_csv
from twisttilt.sysid.result import BenchDataError, IllConditionedFit
from twisttilt.sysid.writer import (
    SysidTargets,
    VehicleWriteError,
    base_text,
    replace_values,
    write_fitted_vehicle,
    write_vehicle_text,
)
from twisttilt.vehicle.loader import VehicleFileError

TYPE, BLDC = "twist-tilt", "propeller-bldc"
GEARS = {"alpha": "alpha-gearmotor", "beta": "beta-gearmotor"}  # the built-in vehicle: a gearmotor per joint
GEAR = GEARS["alpha"]
# Stated tolerances at noise scale 1 (relative error against truth). C_p, C_tau within 2 %, the motor
# constants (k_t, Kv) and L within 3 % (each joint's motor from its own files); the ESC's derived quantities are
# looser where they are differences (R from the small ω² term of the map, the bell inertia = spin inertia − propeller).
TOLERANCE = {
    f"arm_types.{TYPE}.rotor.thrust_coefficient_N_s2": 0.02,
    f"arm_types.{TYPE}.rotor.drag_coefficient_N_m_s2": 0.02,
    **{k: tol for m in GEARS.values() for k, tol in ((f"motors.{m}.torque_constant_N_m_A", 0.03),
                                                    (f"motors.{m}.inductance_H", 0.03),
                                                    (f"motors.{m}.encoder_counts_per_rev", 0.0))},
    f"motors.{BLDC}.kv_rpm_V": 0.03,
    f"motors.{BLDC}.resistance_ohm": 0.08,
    f"motors.{BLDC}.no_load_current_A": 0.05,
    f"motors.{BLDC}.rotor_inertia_kg_m2": 0.05,
    f"motors.{BLDC}.current_limit_A": 0.03,
}


def _truth(path, name):
    node = tomllib.loads(path.read_text())
    for part in name.split("."):
        node = node[part]
    return node["value"]


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    d = tmp_path_factory.mktemp("bench")
    return synth.synth_bench(d, seed=0, friction=False, single_arm=False)


@pytest.fixture(scope="module")
def fitted(bench):
    d = bench.out_dir
    out = fits.fit_thrust(d / "thrust.csv", arm_type=TYPE) + fits.fit_drag(d / "drag.csv", arm_type=TYPE)
    for joint, motor in GEARS.items():
        out += fits.fit_gearmotor(d / f"gearmotor_{joint}.csv", motor=motor)
        out += fits.fit_inductance(d / f"inductance_{joint}.csv", motor=motor)
        out += fits.fit_encoder(d / f"encoder_{joint}.csv", motor=motor)
    rotor = bench.truth.arms[0].rotor
    esc = fits.fit_esc(
        sorted(d.glob("esc_*.csv")),
        motor_name=BLDC,
        drag_coefficient=out[1].value,
        drag_stderr=out[1].stderr,
        propeller_inertia_kg_m2=rotor.link.inertia_about_origin_axis("z"),
    )
    return {p.name: p for p in out + esc.parameters}, esc


def test_every_fit_recovers_truth_within_its_tolerance(bench, fitted):
    params, _ = fitted
    assert set(params) == set(TOLERANCE)
    for name, p in params.items():
        true = _truth(bench.truth_path, name)
        err = abs(p.value - true) / true
        assert err <= TOLERANCE[name] + 1e-12, (name, p.value, true, err)
        # The standard error is honest: the error is within 3σ (seen ≤ 2.4σ), and σ is far below the tolerance.
        assert abs(p.value - true) <= 3 * p.stderr + 1e-9 * abs(true), (name, p.value, true, p.stderr)
        assert p.relative_stderr < max(TOLERANCE[name], 0.01), (name, p.relative_stderr)
        assert p.provenance().startswith(f"fitted from {p.source_file}: ")
    assert params[f"arm_types.{TYPE}.rotor.thrust_coefficient_N_s2"].note.count("2 outlier(s) rejected") == 1


def test_truth_differs_from_the_base_so_the_fits_are_not_trivially_the_defaults(bench, vehicle):
    assert bench.truth.arms[0].rotor.thrust_coefficient_N_s2 != vehicle.arms[0].rotor.thrust_coefficient_N_s2
    rel = [abs(_truth(bench.truth_path, n) / _truth(base_text("twist-tilt-quad")[1], n) - 1) for n in TOLERANCE]
    assert max(rel) <= synth.TRUTH_SPREAD + 1e-9 and np.count_nonzero(np.asarray(rel) > 0.002) >= 6


def test_esc_map_and_time_constants_match_the_simulator(bench, fitted):
    _, esc = fitted
    truth = bench.truth.arms[0].rotor
    # Cross-model: the fitted motor's nominal PWM→speed map (actuators.esc_duty_for_speed) against the true one.
    omega = np.linspace(100, 500, 9)
    d_fit = esc_duty_for_speed(
        omega, motor=esc.motor, drag_coefficient=truth.drag_coefficient_N_m_s2, nominal_supply_V=24.0
    )
    d_true = esc_duty_for_speed(
        omega, motor=truth.motor, drag_coefficient=truth.drag_coefficient_N_m_s2, nominal_supply_V=24.0
    )
    np.testing.assert_allclose(d_fit, d_true, rtol=0.005)
    assert esc.inertia_kg_m2 == pytest.approx(propeller_spin_inertia_kg_m2(truth), rel=0.01)
    # Fig. 4.6: the ESC spins up (active, current-limited) much faster than it coasts down, at every supply.
    tc = {(r["supply_V"], r["direction"]): r["tau_63_s"] for r in esc.time_constants}
    for vs in synth.ESC_SUPPLIES_V:
        assert tc[(vs, "down")] > 2.0 * tc[(vs, "up")], tc
    # The fitted physical model reproduces the black-box constants of the same steps (seen within 2.5 %).
    for r in esc.time_constants:
        assert r["tau_63_model_s"] == pytest.approx(r["tau_63_s"], rel=0.05), r
    assert esc.rmse_rad_s < 2.0  # the whole records are reproduced to about the 1 rad/s tachometer noise
    for row in esc.map_rows:
        assert row["omega_fitted_rad_s"] == pytest.approx(row["omega_measured_rad_s"], abs=2.0)


def test_simulated_esc_settles_on_the_closed_form_steady_speed(vehicle):
    """simulate_esc (RK4 of the simulator's ODE) against bldc_steady_speed (the closed form): two models, one answer."""
    rotor = vehicle.arms[0].rotor
    duty = np.full((400, 2), 0.5)
    t = np.arange(400) * 0.01
    w = fits.simulate_esc(
        duty,
        t,
        supply_V=np.array([24.0, 20.0]),
        motor=rotor.motor,
        drag_coefficient=rotor.drag_coefficient_N_m_s2,
        inertia_kg_m2=propeller_spin_inertia_kg_m2(rotor),
        omega0_rad_s=np.zeros(2),
    )
    ss = bldc_steady_speed(np.array([12.0, 10.0]), motor=rotor.motor, drag_coefficient=rotor.drag_coefficient_N_m_s2)
    np.testing.assert_allclose(w[-1], ss, rtol=1e-6)


def test_first_order_response_matches_eq_4_20_closed_form():
    tau, gain, dt = 2.5e-5, 0.95, 1e-6
    u = np.r_[np.zeros(10), np.full(200, 5.0)]
    y = fits.first_order_response(u, dt_s=dt, tau_s=tau, gain=gain, y0=0.0)
    t = (np.arange(u.size) - 10) * dt
    expected = np.where(t > 0, gain * 5.0 * (1 - np.exp(-t / tau)), 0.0)
    np.testing.assert_allclose(y, expected, atol=1e-12)


def _noisy_fits(truth, tmp_path, noise, seed):
    rng = np.random.default_rng(seed)
    gear = truth.arms[0].joints[0].motor
    files = {
        "thrust": synth.synth_thrust(truth, tmp_path / "thrust.csv", rng=rng, noise_scale=noise),
        "drag": synth.synth_drag(truth, tmp_path / "drag.csv", rng=rng, noise_scale=noise, motor=gear),
        "gear": synth.synth_gearmotor(tmp_path / "gearmotor.csv", rng=rng, noise_scale=noise, motor=gear),
        "ind": synth.synth_inductance(tmp_path / "inductance.csv", rng=rng, noise_scale=noise, motor=gear),
        "enc": synth.synth_encoder(tmp_path / "encoder.csv", rng=rng, noise_scale=noise, motor=gear),
    }
    calls = {
        "thrust": lambda p: fits.fit_thrust(p, arm_type=TYPE),
        "drag": lambda p: fits.fit_drag(p, arm_type=TYPE),
        "gear": lambda p: fits.fit_gearmotor(p, motor=GEAR),
        "ind": lambda p: fits.fit_inductance(p, motor=GEAR),
        "enc": lambda p: fits.fit_encoder(p, motor=GEAR),
    }
    out = {}
    for k, p in files.items():
        try:
            out[k] = calls[k](p)[0]
        except IllConditionedFit as e:
            out[k] = e
    return out


def test_fits_degrade_gracefully_as_noise_grows(bench, tmp_path):
    """At 1×, 3×, 10× noise every fit returns a value whose σ grows and still covers the error, or refuses."""
    stderr: dict[str, list[float]] = {}
    refused = []
    for noise in (1.0, 3.0, 10.0):
        d = tmp_path / f"n{noise:g}"
        d.mkdir()
        for k, p in _noisy_fits(bench.truth, d, noise, seed=7).items():
            if isinstance(p, IllConditionedFit):
                assert "not determined" in str(p) or "badly conditioned" in str(p), str(p)
                refused.append((k, noise))
                continue
            true = _truth(bench.truth_path, p.name)
            if k == "enc":
                assert p.value == true  # a whole number: right, or refused
            else:
                assert abs(p.value - true) <= 4 * p.stderr, (k, noise, p.value, true, p.stderr)
                stderr.setdefault(k, []).append(p.stderr)
    for k, s in stderr.items():
        assert all(b > a for a, b in itertools.pairwise(s)), (k, s)
    assert ("thrust", 10.0) not in refused and ("drag", 10.0) not in refused


def _rewrite(src, dst, edit):
    t = read_bench_table(src, columns={}, min_rows=0)
    del t
    text = src.read_text().splitlines()
    dst.write_text("\n".join(edit(text)) + "\n")
    return dst


def test_thrust_at_one_speed_is_ill_conditioned(tmp_path):
    w = np.full(10, 400.0)
    p = write_bench_csv(
        tmp_path / "thrust.csv",
        {"omega": ("rad/s", w), "scale": ("kg", 0.01 * np.arange(10))},
        constants={"lever_arm_propeller": ("m", 0.3), "lever_arm_scale": ("m", 0.15), "gravity": ("m/s^2", 9.81)},
    )
    with pytest.raises(IllConditionedFit, match=r"thrust.csv: the thrust fit needs omega at ≥ 3 distinct values"):
        fits.fit_thrust(p, arm_type=TYPE)
    # Nearly one speed (±0.05 %): distinct values, but the slope is not determined; refused, not returned.
    w2 = 400.0 * (1 + 5e-4 * np.linspace(-1, 1, 10))
    scale = 8.3e-5 * w2**2 * 0.3 / (9.81 * 0.15) + np.random.default_rng(0).normal(0, 0.002, 10)
    p2 = write_bench_csv(
        tmp_path / "thrust2.csv",
        {"omega": ("rad/s", w2), "scale": ("kg", scale)},
        constants={"lever_arm_propeller": ("m", 0.3), "lever_arm_scale": ("m", 0.15), "gravity": ("m/s^2", 9.81)},
    )
    with pytest.raises(IllConditionedFit, match=r"thrust2.csv: .*(not determined|badly conditioned)"):
        fits.fit_thrust(p2, arm_type=TYPE)


def test_other_ill_conditioned_bench_sets_say_so(tmp_path):
    p = write_bench_csv(
        tmp_path / "drag.csv",
        {"omega": ("rad/s", np.zeros(6)), "current": ("A", np.full(6, 0.1))},
        constants={"bias_current": ("A", 0.1), "motor_constant": ("N*m/A", 1.0)},
    )
    with pytest.raises(IllConditionedFit, match=r"drag\.csv: the drag fit needs omega"):
        fits.fit_drag(p, arm_type=TYPE)
    p = write_bench_csv(tmp_path / "encoder.csv", {"turns": ("rev", np.zeros(4)), "counts": ("count", np.zeros(4))})
    with pytest.raises(IllConditionedFit, match="every row has 0 turns"):
        fits.fit_encoder(p, motor=GEAR)
    t = np.arange(100) * 1e-6
    p = write_bench_csv(
        tmp_path / "inductance.csv",
        {"time": ("s", t), "v_in": ("V", np.full(100, 5.0)), "v_r1": ("V", np.full(100, 4.7))},
        constants={"r1": ("ohm", 47.0), "motor_resistance": ("ohm", 2.2)},
    )
    with pytest.raises(IllConditionedFit, match="v_in never changes"):
        fits.fit_inductance(p, motor=GEAR)
    # ESC steps that only go up: no coasting, so no spin inertia.
    rotor = load_vehicle("twist-tilt-quad").arms[0].rotor
    levels = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    t = np.arange(levels.size * 200) / 200.0
    duty = np.repeat(levels, 200)
    w = np.repeat(bldc_steady_speed(24.0 * levels, motor=rotor.motor, drag_coefficient=2.2e-6), 200)
    w = w + np.random.default_rng(1).normal(0, 1.0, w.size)
    p = write_bench_csv(
        tmp_path / "esc_24.0V.csv",
        {"time": ("s", t), "duty": ("1", duty), "omega": ("rad/s", w)},
        constants={"supply": ("V", 24.0)},
    )
    with pytest.raises(IllConditionedFit, match="downward duty steps"):
        fits.fit_esc([p], motor_name=BLDC, drag_coefficient=2.2e-6, drag_stderr=0.0, propeller_inertia_kg_m2=2.4e-4)


def test_writer_replaces_only_the_fitted_lines_and_checks_the_result(tmp_path, fitted):
    params, _ = fitted
    text, _ = base_text("twist-tilt-quad")
    v = write_fitted_vehicle("twist-tilt-quad", params.values(), tmp_path / "fitted.toml", name="fitted")
    new = (tmp_path / "fitted.toml").read_text()
    changed = [(a, b) for a, b in zip(text.splitlines(), new.splitlines(), strict=True) if a != b]
    assert len(changed) == len(params) + 1  # every fitted key and the name, nothing else
    for name, p in params.items():
        assert v.provenance[name] == p.provenance()
    assert v.arms[2].rotor.thrust_coefficient_N_s2 == pytest.approx(
        params[f"arm_types.{TYPE}.rotor.thrust_coefficient_N_s2"].value, rel=1e-7
    )
    assert isinstance(v.arms[0].joints[1].motor.encoder_counts_per_rev, int)
    assert SysidTargets.from_text(text) == SysidTargets(
        TYPE, BLDC, GEAR, (("alpha-gearmotor", ("alpha",)), ("beta-gearmotor", ("beta",))))
    # A key the table lacks is added; a table the file lacks is an error; a value out of range is refused
    # by the loader and leaves no file behind.
    stripped = "\n".join(ln for ln in text.splitlines() if not ln.startswith("no_load_current_A")) + "\n"
    again = replace_values(stripped, {f"motors.{BLDC}.no_load_current_A": (0.4, "fitted from x.csv")})
    assert tomllib.loads(again)["motors"][BLDC]["no_load_current_A"]["value"] == 0.4
    with pytest.raises(VehicleWriteError, match=r"no table \[motors.nope\]"):
        replace_values(text, {"motors.nope.kv_rpm_V": (1.0, "fitted from x")})
    bad = replace_values(text, {f"motors.{BLDC}.kv_rpm_V": (-3.0, "fitted from x")})
    with pytest.raises(VehicleFileError, match="kv_rpm_V"):
        write_vehicle_text(bad, tmp_path / "bad.toml")
    assert not (tmp_path / "bad.toml").exists() and not list(tmp_path.glob(".bad*"))
    assert math.isfinite(load_vehicle(tmp_path / "fitted.toml").mass_kg)


def test_esc_fit_degrades_gracefully_as_noise_grows(bench, tmp_path):
    """3× tachometer noise: every ESC parameter still returned, error inside 3σ; 10×: refused with a reason."""
    truth = synth.esc_truth(bench.truth)
    rotor = bench.truth.arms[0].rotor
    results = {}
    for noise in (3.0, 10.0):
        d = tmp_path / f"n{noise:g}"
        d.mkdir()
        files = synth.synth_esc(bench.truth, d, rng=np.random.default_rng(3), noise_scale=noise, truth=truth)
        try:
            results[noise] = fits.fit_esc(
                files,
                motor_name=BLDC,
                drag_coefficient=rotor.drag_coefficient_N_m_s2,
                drag_stderr=0.003 * rotor.drag_coefficient_N_m_s2,
                propeller_inertia_kg_m2=rotor.link.inertia_about_origin_axis("z"),
            )
        except IllConditionedFit as e:
            results[noise] = e
    assert isinstance(results[10.0], IllConditionedFit) and "not determined" in str(results[10.0])
    for p in results[3.0].parameters:
        true = _truth(bench.truth_path, p.name)
        assert abs(p.value - true) <= 3 * p.stderr, (p.name, p.value, true, p.stderr)
        assert abs(p.value - true) / true < 2.5 * TOLERANCE[p.name], (p.name, p.value, true)


def test_quantized_counts_do_not_collapse_the_outlier_threshold(tmp_path):
    """Six of ten readings exact: the MAD is 0, but one count is the resolution, so ±3 counts are no outliers."""
    turns = np.array([1, 1, 2, 3, 5, -1, -2, 10, 4, -5], dtype=float)
    counts = turns * 6400 + np.array([0, 0, -2, 0, 0, 0, -3, 1, -2, 0])
    p = write_bench_csv(tmp_path / "encoder.csv", {"turns": ("rev", turns), "counts": ("count", counts)})
    fit = fits.fit_encoder(p, motor=GEAR)[0]
    assert fit.value == 6400 and fit.n_points == 10 and "outlier" not in fit.note
    slope = (turns @ counts) / (turns @ turns)
    s = math.sqrt(((counts - slope * turns) ** 2).sum() / 9 / (turns @ turns))
    assert fit.stderr == pytest.approx(s, rel=1e-6)  # s²(XᵀX)⁻¹ of plain least squares
    counts[3] += 40  # a slipped reading is still caught
    p = write_bench_csv(tmp_path / "encoder2.csv", {"turns": ("rev", turns), "counts": ("count", counts)})
    assert "1 outlier(s) rejected" in fits.fit_encoder(p, motor=GEAR)[0].note


# ---------------------------------------------------------------------------------- one gearmotor per joint


def test_each_joint_motor_is_recovered_from_its_own_files_and_not_the_other(bench, fitted):
    """Section 4.2 identifies α's and β's motor separately: the synthetic truths differ, and each fit lands within
    3σ of its own motor's truth and many σ from the other's (the files are not mixed up)."""
    params, _ = fitted
    for key in ("torque_constant_N_m_A", "inductance_H"):
        a, b = (params[f"motors.{m}.{key}"] for m in (GEARS["alpha"], GEARS["beta"]))
        ta, tb = (_truth(bench.truth_path, f"motors.{m}.{key}") for m in (GEARS["alpha"], GEARS["beta"]))
        assert abs(ta - tb) > 10 * max(a.stderr, b.stderr), (key, ta, tb)
        assert abs(a.value - ta) <= 3 * a.stderr and abs(b.value - tb) <= 3 * b.stderr
        assert abs(a.value - tb) > 5 * a.stderr and abs(b.value - ta) > 5 * b.stderr
        assert a.source_file == ("gearmotor_alpha.csv" if key.startswith("torque") else "inductance_alpha.csv")


@pytest.fixture(scope="module")
def shared_base(tmp_path_factory):
    """The built-in vehicle written with one gearmotor entry for both joints (the layout of older files)."""
    text, _ = base_text("twist-tilt-quad")
    text = text.replace('motor = "beta-gearmotor"', 'motor = "alpha-gearmotor"')
    start = text.index("[motors.beta-gearmotor]")
    text = text[:start] + text[text.index("[motors.propeller-bldc]"):]
    path = tmp_path_factory.mktemp("shared") / "shared.toml"
    write_vehicle_text(text, path)
    return path


def test_a_vehicle_with_one_shared_gearmotor_entry_loads_synthesises_and_fits(shared_base, tmp_path):
    """One entry means both joints share it: one set of plain-named bench files, fitted into that entry, which
    then drives both joints."""
    from twisttilt.sysid.pipeline import fit_bench

    v = load_vehicle(shared_base)
    alpha, beta = v.arms[0].joints
    assert alpha.motor == beta.motor and alpha.motor.name == "alpha-gearmotor"
    targets = SysidTargets.from_text(shared_base.read_text())
    assert targets.shared and targets.joint_motors == (("alpha-gearmotor", ("alpha", "beta")),)
    res = synth.synth_bench(tmp_path / "bench", vehicle=shared_base, seed=0, friction=False, single_arm=False)
    names = {p.name for p in res.files}
    assert {"gearmotor.csv", "inductance.csv", "encoder.csv"} <= names
    assert not any(n.startswith(("gearmotor_", "inductance_", "encoder_")) for n in names)
    out = fit_bench(res.out_dir, out=tmp_path / "fitted.toml", base=shared_base, friction=False, validation=False)
    kt = next(p for p in out.parameters if p.name == "motors.alpha-gearmotor.torque_constant_N_m_A")
    true = _truth(res.truth_path, kt.name)
    assert abs(kt.value - true) <= 3 * kt.stderr and kt.source_file == "gearmotor.csv"
    fa, fb = out.vehicle.arms[0].joints
    assert fa.motor.torque_constant_N_m_A == fb.motor.torque_constant_N_m_A == pytest.approx(kt.value, rel=1e-7)
    # A bench with a motor per joint cannot be fitted into one shared entry: which file is it?
    with pytest.raises(BenchDataError, match=r"share one gearmotor.*gearmotor_alpha\.csv, gearmotor_beta\.csv"):
        _fit_per_joint_bench_into(shared_base, tmp_path)
    # A plain-named bench (one motor measured) fits both motors of a vehicle with a motor per joint.
    both = fit_bench(res.out_dir, out=tmp_path / "both.toml", base="twist-tilt-quad", friction=False,
                     validation=False)
    got = {p.name: p for p in both.parameters}
    assert got["motors.alpha-gearmotor.torque_constant_N_m_A"].value == got[
        "motors.beta-gearmotor.torque_constant_N_m_A"].value == kt.value


def _fit_per_joint_bench_into(base, tmp_path):
    from twisttilt.sysid.pipeline import fit_bench

    per_joint = synth.synth_bench(tmp_path / "per-joint", seed=0, friction=False, single_arm=False)
    return fit_bench(per_joint.out_dir, out=tmp_path / "x.toml", base=base, friction=False, validation=False)
