"""Joint friction by grey box (section 4.2.2): the single-joint model against the multibody bench and closed
forms, recovery of the true friction from synthetic bench data at growing noise, and bad bench files."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from twisttilt.models import actuators as act
from twisttilt.models.multibody.builder import MultibodyOptions, build_model
from twisttilt.sysid import friction as fr
from twisttilt.sysid.csvio import write_bench_csv
from twisttilt.sysid.result import BenchDataError, IllConditionedFit

TOLERANCE = {1.0: 0.15, 3.0: 0.20, 10.0: 0.35}
"""Largest relative error of every friction parameter allowed at each noise scale (issue 5: 15 % at 1×)."""


@pytest.fixture(scope="module")
def truth(vehicle):
    return fr.Friction.of(vehicle.arms[0].joints[1].motor).vector()


@pytest.fixture(scope="module")
def base_vehicle(vehicle):
    """The vehicle with friction values far from the truth (what the fit starts from)."""
    return fr.with_friction(vehicle, {"coulomb_N_m": 0.05, "viscous_N_m_s_rad": 0.02, "stribeck_N_m": 0.01,
                                      "stribeck_velocity_rad_s": 0.1})


@pytest.fixture(scope="module")
def fits(vehicle, base_vehicle, tmp_path_factory):
    out = {}
    for scale in TOLERANCE:
        d = tmp_path_factory.mktemp(f"friction_{scale:g}")
        fr.synth_friction(vehicle, d, rng=np.random.default_rng(7), noise_scale=scale)
        out[scale] = fr.fit_friction(d, base_vehicle=base_vehicle)
    return out


# ------------------------------------------------------------------------------------------------ the model


def test_joint_plant_inertia_and_gravity_match_the_multibody_model(vehicle):
    model, ix = build_model(vehicle, MultibodyOptions(single_arm=True))
    data = mujoco.MjData(model)
    for k, joint in enumerate(("alpha", "beta")):
        plant = fr.joint_plant(vehicle, joint)
        dof = ix.joint_qvel[0, k]
        for theta in (0.0, 0.7, -2.0):
            data.qpos[:] = 0.0
            data.qpos[ix.joint_qpos[0, k]] = theta
            data.qvel[:] = 0.0
            mujoco.mj_forward(model, data)
            M = np.zeros((model.nv, model.nv))
            mujoco.mj_fullM(model, data, M)
            np.testing.assert_allclose(plant.inertia_kg_m2, M[dof, dof], rtol=1e-9)
            # qfrc_bias is the torque that holds the joint against gravity: the load is its negative.
            tau_g = plant.gravity_cos_N_m * math.cos(theta) + plant.gravity_sin_N_m * math.sin(theta)
            np.testing.assert_allclose(tau_g, -data.qfrc_bias[dof], atol=1e-12)
    assert abs(fr.joint_plant(vehicle, "alpha").gravity_cos_N_m) > 0.1  # the beta motor hangs off the α axis
    assert fr.joint_plant(vehicle, "beta").gravity_cos_N_m == 0.0


def test_single_joint_model_closed_forms(vehicle):
    plant = fr.joint_plant(vehicle, "beta")
    f = fr.Friction(0.03, 0.01, 0.0, 0.05)  # no Stribeck excess: the linear model with Coulomb friction
    K = 1500
    # Above breakaway the speed relaxes to (k V − F_c)/(B + b) with the mechanical time constant J/(B + b).
    V = np.full(K, 2.0)
    th = fr.simulate_plant(plant, V, 0.0, f)
    D = plant.back_emf_damping_N_m_s_rad + 0.01
    w_ss = (plant.torque_per_volt_N_m_V * 2.0 - 0.03) / D
    tau = plant.inertia_kg_m2 / D
    t = np.arange(K) * fr.CONTROL_DT_S
    lag = plant.lag_s  # the inductance delays the torque by L/R
    te = np.maximum(t - lag, 0.0)
    expected = w_ss * (te - tau * (1 - np.exp(-te / tau)))
    np.testing.assert_allclose(th[200:], expected[200:], atol=2e-5 * w_ss)
    # Below breakaway it does not move; with the voltage removed it stops and sticks for good.
    assert np.all(fr.simulate_plant(plant, np.full(K, 0.9 * 0.03 / plant.torque_per_volt_N_m_V), 0.3, f) == 0.3)
    V2 = np.concatenate([np.full(200, 2.0), np.zeros(300)])
    th2 = fr.simulate_plant(plant, V2, 0.0, f)
    assert np.all(np.diff(th2[:300]) >= 0) and np.all(th2[-150:] == th2[-1])
    # With F_c the joint stops earlier than the exponential alone would take it (it coasts less).
    free = fr.simulate_plant(plant, V2, 0.0, fr.Friction(0.0, 0.01, 0.0, 0.05))
    assert th2[-1] < free[-1]


def test_single_joint_model_agrees_with_the_multibody_bench(vehicle):
    """The fit's fast model and the MuJoCo bench (frictionloss + damping + Stribeck excess at 500 Hz), driven by
    the whole friction experiment in one run from rest (24 s, up to 1.9 rad).

    Bound: one encoder count (0.98 mrad) everywhere. The models share the physics but not the numerics: MuJoCo
    integrates with RK4 at 1 ms and its frictionloss is a soft constraint (it creeps ~1e-3 s × the load's
    acceleration below breakaway and gives slightly less than F_c at creeping speeds); the single-joint model
    is exact for the linear part and uses the ideal Coulomb law. Measured: 0.78 mrad max, 0.28 mrad RMS.
    """
    _, volts, theta = fr._truth(vehicle, "beta")
    plant = fr.joint_plant(vehicle, "beta")
    sim = fr.simulate_plant(plant, volts, 0.0, fr.Friction.of(vehicle.arms[0].joints[1].motor))
    err = sim - theta
    print(f"\nsingle-joint model − multibody bench: max {np.abs(err).max():.2e} rad, "
          f"RMS {np.sqrt(np.mean(err**2)):.2e} rad over {np.ptp(theta):.2f} rad of travel")
    assert np.ptp(theta) > 1.5
    assert np.abs(err).max() < plant.resolution_rad


def test_experiment_moves_slowly_and_fast_in_both_directions(vehicle):
    """The design behind the identifiability: creeping speeds (Stribeck), fast steady speeds (viscous), ± both."""
    t, _, theta = fr._truth(vehicle, "beta")
    w = np.gradient(theta, t)
    moving = np.abs(w) > 1e-3
    v_s = vehicle.arms[0].joints[1].motor.stribeck_velocity_rad_s
    assert np.mean(moving & (np.abs(w) < 2 * v_s)) > 0.05  # ≥ 5 % of the time at Stribeck speeds
    assert w.max() > 3.0 and w.min() < -3.0
    assert np.abs(theta).max() < 2.6  # well inside the ±180° joint limits


# ------------------------------------------------------------------------------------------------- the fit


@pytest.mark.slow
def test_fit_recovers_the_true_friction_at_noise_1(fits, truth, vehicle):
    res = fits[1.0]
    assert [p.name for p in res] == [f"motors.beta-gearmotor.{k}" for k in fr.FRICTION_KEYS]
    for p, true in zip(res, truth, strict=True):
        print(f"\n{p.key}: {p.value:.4g} ± {p.stderr:.2g} (truth {true:.4g}, {100 * (p.value / true - 1):+.1f} %)")
        assert abs(p.value / true - 1) < TOLERANCE[1.0], p
        assert 0 < p.stderr < fr.MAX_RELATIVE_STDERR * p.value
        assert p.r2 > 0.9999 and p.n_points > 10000
        assert p.source_file == "joint_friction_beta.csv"
        assert "fitted from joint_friction_beta.csv" in p.provenance()
    # Position residuals at the encoder's level: quantization (q/√12) and 0.5 counts of noise.
    assert res[0].rmse < fr.joint_plant(vehicle, "beta").resolution_rad


def test_fit_degrades_gracefully_as_noise_grows(fits, truth):
    errs = {s: np.array([abs(p.value / t - 1) for p, t in zip(r, truth, strict=True)]) for s, r in fits.items()}
    rel = {s: np.array([p.relative_stderr for p in r]) for s, r in fits.items()}
    for s in TOLERANCE:
        print(f"\nnoise ×{s:g}: errors {np.round(100 * errs[s], 1)} %, rel. stderr {np.round(100 * rel[s], 2)} %")
        assert np.all(errs[s] < TOLERANCE[s])
    # The fit says how much less it knows: standard errors grow with the noise, and so does the position RMSE.
    assert np.all(rel[3.0] > 1.5 * rel[1.0]) and np.all(rel[10.0] > 2.0 * rel[3.0])
    assert fits[1.0][0].rmse < fits[3.0][0].rmse < fits[10.0][0].rmse


def test_no_slow_motion_leaves_stribeck_unidentified(vehicle, tmp_path):
    """Fast voltage steps alone never creep through the Stribeck region: the fit must refuse, not guess."""
    n = round(0.4 / fr.CONTROL_DT_S)
    parts = [np.zeros(250)]
    for amp in (4.0, 2.5, 6.0):
        for sign in (1.0, -1.0):
            parts += [np.full(n, sign * amp), np.zeros(250)]
    volts = act.quantised_volts(np.concatenate(parts), supply_V=7.4)
    t, theta = fr.open_loop_bench(vehicle, volts)
    pos = act.encoder_angle(theta, counts_per_rev=6400)
    write_bench_csv(tmp_path / "joint_friction_beta.csv", {"time": ("s", t), "voltage": ("V", volts),
                                                           "position": ("rad", pos)})
    with pytest.raises(IllConditionedFit, match=r"stribeck_N_m.*stribeck_velocity_rad_s"):
        fr.fit_friction(tmp_path, base_vehicle=vehicle)


# --------------------------------------------------------------------------------------------- bad input


def _good_rows(n=400):
    t = np.arange(n) * fr.CONTROL_DT_S
    v = np.where((t > 0.4) & (t < 0.5), 1.0, 0.0)
    return t, v, np.zeros(n)


def _write(path, header, rows):
    path.write_text(header + "\n" + "\n".join(", ".join(r) for r in rows) + "\n")
    return path


@pytest.mark.parametrize("case, header, edit, match", [
    ("missing column", "time [s], voltage [V]", None, r"line 1, column 'position': missing column"),
    ("wrong unit", "time [s], voltage [V], position [deg]", None, r"line 1, column 'position': unit \[deg\], "
     r"expected \[rad\]"),
    ("NaN", "time [s], voltage [V], position [rad]", (5, 2, "nan"), r"line 6, column 'position': 'nan' is not"),
    ("time backwards", "time [s], voltage [V], position [rad]", (9, 0, "0.001"), r"line 10, column 'time': time"),
])
def test_bad_friction_files_name_file_line_and_column(tmp_path, vehicle, case, header, edit, match):
    t, v, p = _good_rows()
    cols = header.count(",") + 1
    rows = [[f"{x:.6g}" for x in r][:cols] for r in zip(t, v, p, strict=True)]
    if edit:
        rows[edit[0] - 1][edit[1]] = edit[2]
    path = _write(tmp_path / "joint_friction_beta.csv", header, rows)
    with pytest.raises(BenchDataError, match=match) as info:
        fr.fit_friction(tmp_path, base_vehicle=vehicle)
    assert str(path) in str(info.value)


def test_too_few_rows_no_rest_and_unknown_joint_are_reported(tmp_path, vehicle):
    t, v, p = _good_rows(100)
    header = "time [s], voltage [V], position [rad]"
    _write(tmp_path / "joint_friction_beta.csv", header, [[f"{x:.6g}" for x in r] for r in zip(t, v, p, strict=True)])
    with pytest.raises(BenchDataError, match="100 data rows, expected at least 200"):
        fr.fit_friction(tmp_path, base_vehicle=vehicle)
    t, v, p = _good_rows(400)
    v[:] = 1.0  # never at rest: no episode can start from a known state
    _write(tmp_path / "joint_friction_beta.csv", header, [[f"{x:.6g}" for x in r] for r in zip(t, v, p, strict=True)])
    with pytest.raises(BenchDataError, match="line 2, column 'voltage': no episode"):
        fr.fit_friction(tmp_path, base_vehicle=vehicle)
    (tmp_path / "joint_friction_beta.csv").rename(tmp_path / "joint_friction_gamma.csv")
    with pytest.raises(BenchDataError, match="names joint 'gamma'"):
        fr.fit_friction(tmp_path, base_vehicle=vehicle)
    (tmp_path / "joint_friction_gamma.csv").unlink()
    with pytest.raises(BenchDataError, match="no joint-friction bench file"):
        fr.fit_friction(tmp_path, base_vehicle=vehicle)


def test_uneven_sampling_and_an_unfinished_episode_are_reported(tmp_path, vehicle):
    header = "time [s], voltage [V], position [rad]"
    t, v, p = _good_rows(400)
    t[300:] += 0.001  # a dropped half period
    _write(tmp_path / "joint_friction_beta.csv", header, [[f"{x:.6g}" for x in r] for r in zip(t, v, p, strict=True)])
    with pytest.raises(BenchDataError, match=r"line 302, column 'time': sample period 0.003 s; expected the 0.002"):
        fr.fit_friction(tmp_path, base_vehicle=vehicle)
    t, v, p = _good_rows(400)
    v[-10:] = 0.5  # the record ends while the joint is driven
    _write(tmp_path / "joint_friction_beta.csv", header, [[f"{x:.6g}" for x in r] for r in zip(t, v, p, strict=True)])
    with pytest.raises(BenchDataError, match=r"line 401, column 'voltage': the last episode does not end"):
        fr.fit_friction(tmp_path, base_vehicle=vehicle)


def test_a_base_vehicle_without_friction_still_fits(vehicle, tmp_path):
    """Zero base friction (the effect switched off) must not break the log-parameter start.

    Data from the single-joint model itself (a short experiment, so the fit takes about a second): with the model
    exact, only the encoder's quantization is left: the fit lands within 15 % and within 3 of its standard errors
    (this short record identifies v_s to about 4 %).
    """
    n = round(0.8 / fr.CONTROL_DT_S)
    rest = np.zeros(200)
    parts = [rest]
    for peak in (0.3, -0.3):
        parts += [np.linspace(0, peak, n), rest]
    for amp in (1.0, -1.0, 4.0, -4.0, 0.15, -0.15):
        parts += [np.full(n // 2, amp), rest]
    volts = act.quantised_volts(np.concatenate(parts), supply_V=7.4)
    plant = fr.joint_plant(vehicle, "beta")
    truth = fr.Friction.of(vehicle.arms[0].joints[1].motor)
    pos = act.encoder_angle(fr.simulate_plant(plant, volts, 0.0, truth), counts_per_rev=plant.counts_per_rev)
    t = np.arange(len(volts)) * fr.CONTROL_DT_S
    write_bench_csv(tmp_path / "joint_friction_beta.csv", {"time": ("s", t), "voltage": ("V", volts),
                                                           "position": ("rad", pos)})
    zero = fr.with_friction(vehicle, {"coulomb_N_m": 0.0, "viscous_N_m_s_rad": 0.0, "stribeck_N_m": 0.0})
    res = fr.fit_friction(tmp_path, base_vehicle=zero)
    for p, true in zip(res, truth.vector(), strict=True):
        assert abs(p.value / true - 1) < TOLERANCE[1.0], p
        assert abs(p.value - true) < 3 * p.stderr, p
