"""The multibody plant in closed loop: parity with the design model, flights with every effect on, the bench."""

import dataclasses as dc

import numpy as np
import pandas as pd
import pytest

from twisttilt.analysis.metrics import step_response, tracking_metrics
from twisttilt.control.laws import HighLevelGains
from twisttilt.models.effects import Effects
from twisttilt.scenarios import load_scenario
from twisttilt.sim.bench import fly_bench
from twisttilt.sim.loop import RunConfig, fly

# The numerical checks below were measured with Table 5.1 (their docstrings quote its ζ ≈ 0.02 yaw): they fly it.
T51 = HighLevelGains.table_5_1()

POS = ["x_m", "y_m", "z_m"]
ATT = ["roll_rad", "pitch_rad", "yaw_rad"]


def test_effects_switches_and_the_ideal_servo_bandwidth():
    assert "ideal_servo_bandwidth_rad_s" not in Effects.names()  # a parameter, not an on/off switch
    assert {"friction", "ideal_actuators", "battery"} <= set(Effects.names())
    ideal = Effects.ideal(servo_bandwidth_rad_s=1200.0)
    assert ideal.ideal_actuators and ideal.ideal_servo_bandwidth_rad_s == 1200.0
    assert not any(getattr(ideal, n) for n in Effects.names() if n != "ideal_actuators")
    for bad in (0.0, -1.0, float("nan"), float("inf"), True, "600"):
        with pytest.raises(ValueError, match="ideal_servo_bandwidth_rad_s"):
            Effects(ideal_servo_bandwidth_rad_s=bad)


@pytest.mark.slow
def test_ideal_multibody_follows_the_design_model(vehicle):
    """Ideal actuators, ideal sensors, no MyRIO offset, no platform: the first 10 s of composite-40s.

    Position agrees within 1 mm. Attitude agrees within 0.15°, not 0.05°: when a reference ramp starts, the
    mappers step the joints by ~2° in one tick, and the body counter-rotates by J_joint Δq / I_body
    (angular momentum is exchanged inside the vehicle) — physics the rigid design model does not have. The
    difference does not shrink with a stiffer servo (checked at 600 and 1200 rad/s), and it vanishes when the
    moving parts are made light (then roll and pitch agree to 0.006°).
    """
    s = dc.replace(load_scenario("composite-40s"), duration_s=10.0, platform=False)
    fd = fly(vehicle, s, RunConfig(fidelity="design", gains=T51)).log.to_frame()
    rm = fly(vehicle, s, RunConfig(fidelity="multibody", effects=Effects.ideal(), gains=T51))
    assert rm.completed, rm.failure
    fm = rm.log.to_frame()
    assert np.abs(fm[POS].to_numpy() - fd[POS].to_numpy()).max() < 1e-3
    assert np.degrees(np.abs(fm[ATT].to_numpy() - fd[ATT].to_numpy()).max()) < 0.15


def _light_moving_parts(vehicle, k):
    """Return ``vehicle`` with every joint link and propeller ``k`` times as heavy, the mass moved to the body."""

    def lighter(link):
        return dc.replace(link, mass_kg=link.mass_kg * k, inertia_kg_m2=tuple(i * k for i in link.inertia_kg_m2))

    moved = sum((1 - k) * p.mass_kg for a in vehicle.arms for p in [*(j.link for j in a.joints), a.rotor.link])
    arms = tuple(
        dc.replace(a, joints=tuple(dc.replace(j, link=lighter(j.link)) for j in a.joints),
                   rotor=dc.replace(a.rotor, link=lighter(a.rotor.link)))
        for a in vehicle.arms
    )
    return dc.replace(vehicle, arms=arms, body=dc.replace(vehicle.body, mass_kg=vehicle.body.mass_kg + moved))


@pytest.mark.slow
def test_ideal_multibody_converges_to_the_design_model_under_its_assumptions(vehicle):
    """Parity within 1 mm and 0.05°, once the multibody model makes the design model's two idealisations.

    The design model (a) has joints that carry no angular momentum of their own and (b) moves them with no lag.
    With the moving parts at 1 % of their mass (the mass moved into the frame) the pitch gap of the test above
    falls from 0.13° to 0.008° — that gap was (a). What is left shrinks in proportion to the ideal servo's lag
    2/ω_s: doubling the servo bandwidth (and the physics rate, which the explicit servo needs) halves the
    position gap and the 12-input yaw gap (its ζ ≈ 0.02 yaw loop amplifies any lag in the α joints that yaw it).
    At ω_s = 2400 rad/s and 4 kHz both gaps are inside the issue's bound.
    """
    light = _light_moving_parts(vehicle, 0.01)
    s = dc.replace(load_scenario("composite-40s"), duration_s=10.0, platform=False)
    fd = fly(light, s, RunConfig(fidelity="design", gains=T51)).log.to_frame()
    gaps = {}
    for bandwidth_rad_s, physics_hz in ((1200.0, 2000), (2400.0, 4000)):
        effects = Effects.ideal(servo_bandwidth_rad_s=bandwidth_rad_s)
        r = fly(light, s, RunConfig(fidelity="multibody", physics_hz=physics_hz, effects=effects, gains=T51))
        assert r.completed, r.failure
        fm = r.log.to_frame()
        gaps[bandwidth_rad_s] = (
            np.abs(fm[POS].to_numpy() - fd[POS].to_numpy()).max(),
            np.degrees(np.abs(fm[ATT].to_numpy() - fd[ATT].to_numpy()).max()),
        )
    (p1, a1), (p2, a2) = gaps[1200.0], gaps[2400.0]
    assert p2 < 1e-3 and a2 < 0.05, gaps
    # First order in the servo lag: halving the lag halves both gaps (measured ratios 0.51 and 0.54).
    assert 0.4 < p2 / p1 < 0.65 and 0.4 < a2 / a1 < 0.65, gaps


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["hover", "composite-40s"])
def test_six_input_flies_with_every_effect_on(vehicle, scenario):
    r = fly(vehicle, load_scenario(scenario), RunConfig(fidelity="multibody", scheme="6-input", seed=1,
                                                        gains=T51))
    # failure is None also means: no MuJoCo warning, no enclosure contact, sensors never silent for long.
    assert r.completed, r.failure
    f = r.log.to_frame()
    numeric = f.drop(columns=["saturated", "singular"]).to_numpy()
    assert np.isfinite(numeric).all()
    m = tracking_metrics(f)["rms_error"]
    assert max(m["x_m"], m["y_m"], m["z_m"]) < 0.06
    if scenario == "hover":
        # The MyRIO biases roll (+) and pitch (−) as in section 6.4.1: Table 5.1 has no attitude integral to
        # remove it (the default gains' does: tests/physics/test_rejection.py).
        hold = f["time_s"] > 10
        assert f.loc[hold, "roll_rad"].mean() > 0 and f.loc[hold, "pitch_rad"].mean() < 0
    # Sensors are noisy: the controller's view differs from the truth by about the sensor noise.
    assert 1e-4 < np.abs(f["x_meas_m"] - f["x_m"]).mean() < 5e-3


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["hover", "composite-40s"])
def test_twelve_input_flies_with_every_effect_on(vehicle, scenario):
    """The 12-input scheme yaws through α: it flies only because the α loop (Table 5.2 read per degree, see
    vehicle.loader.PER_DEGREE_TO_PER_RAD) lags Table 5.1's lightly damped yaw loop by ~2°, not ~18° (per radian)."""
    r = fly(vehicle, load_scenario(scenario), RunConfig(fidelity="multibody", scheme="12-input", seed=1,
                                                        gains=T51))
    assert r.completed, r.failure
    m = tracking_metrics(r.log.to_frame())["rms_error"]
    assert max(m["x_m"], m["y_m"], m["z_m"]) < 0.06
    assert m["yaw_deg"] < 8.0


def test_enclosure_contact_fails_the_run_with_time_and_side(vehicle, tmp_path):
    p = tmp_path / "push.toml"
    p.write_text('schema = 1\nname = "push"\nduration_s = 6.0\n[environment]\nplatform = true\nenclosure = true\n'
                 "[[setpoints]]\nt_s = 0.5\nz_m = 0.3\n[[disturbances]]\nt_start_s = 2.0\nforce_N = [15.0, 0.0, 0.0]\n")
    r = fly(vehicle, load_scenario(p), RunConfig(fidelity="multibody", scheme="6-input"))
    assert not r.completed
    assert "touched the enclosure (x+)" in r.failure.message and "failed at t = " in r.failure.message
    assert len(r.log) > 200


def test_bench_joint_loops_rise_with_slight_overshoot(vehicle):
    f = fly_bench(vehicle, load_scenario("single-arm-off"), RunConfig(fidelity="multibody")).log.to_frame()
    t = f["time_s"].to_numpy()
    a = step_response(t, f["alpha_rad_1"].to_numpy(), t_step_s=1.0, y0=0.0, y1=np.radians(30), t_end_s=4.0)
    b = step_response(t, f["beta_rad_1"].to_numpy(), t_step_s=7.0, y0=0.0, y1=np.radians(30), t_end_s=10.0)
    for r in (a, b):
        assert 0.02 < r["rise_time_s"] < 0.6, r
        assert r["overshoot_pct"] < 25.0, r  # slight
        assert abs(r["final_error"]) < np.radians(1.0), r
    assert a["overshoot_pct"] > 1.0, a  # α overshoots visibly (Fig. 4.8)
    # With the propeller off nothing couples the joints.
    alpha_step = (t > 1.0) & (t < 4.0)
    assert np.degrees(np.abs(f.loc[alpha_step, "beta_rad_1"]).max()) < 0.2


def _deflections(frame):
    """Return (β's largest move during the α step, α's largest move during the β step) in degrees."""
    t = frame["time_s"].to_numpy()
    beta = np.degrees(np.abs(frame.loc[(t > 1.0) & (t < 4.0), "beta_rad_1"]).max())
    before = frame.loc[(t > 6.5) & (t < 7.0), "alpha_rad_1"].mean()
    alpha = np.degrees(np.abs(frame.loc[(t > 7.0) & (t < 10.0), "alpha_rad_1"] - before).max())
    return beta, alpha


@pytest.fixture(scope="module")
def bench_deflections(vehicle):
    """Return {"75": (β, α), "off": (β, α)} deflections in degrees of the two bench scenarios (product loop)."""
    out = {}
    for key, name in (("75", "single-arm-75"), ("off", "single-arm-off")):
        frame = fly_bench(vehicle, load_scenario(name), RunConfig(fidelity="multibody")).log.to_frame()
        if key == "75":
            assert frame["omega_rad_s_1"].iloc[-1] == pytest.approx(0.75 * 550.0, rel=0.02)
        out[key] = _deflections(frame)
    print(f"\nbench, 30° steps: propeller at 75 % → β moves {out['75'][0]:.3f}° during the α step, "
          f"α moves {out['75'][1]:.3f}° during the β step; propeller off → {out['off'][0]:.3f}°, {out['off'][1]:.3f}°")
    return out


def test_bench_precession_couples_the_joints_when_the_propeller_spins(bench_deflections):
    (b75, a75), (b0, a0) = bench_deflections["75"], bench_deflections["off"]
    # The stiff loops keep the coupling small (tenths of a degree), but it is precession: a β step moves α
    # tens of times more with the propeller spinning, and an α step moves β more than without spin.
    assert a75 > 0.1 and a75 > 10 * a0, (a75, a0)
    assert b75 > b0, (b75, b0)


@pytest.mark.slow
def test_the_precession_feed_forward_cancels_most_of_the_coupling(vehicle, bench_deflections):
    """Eq. 4.24–4.25 as a feed-forward in the joint loops (the dissertation's bench attempt, section 4.3.3, which
    its hardware defeated): with the propeller at 75 % the β step moves α ≥ 5× less, and the α step moves β no
    more than it does with the propeller off (the encoder's hunting, ~2 counts, is the floor). With the propeller
    off the term is zero: the run is the same to the bit."""
    ff = RunConfig(fidelity="multibody", precession_feedforward=True)
    beta_ff, alpha_ff = _deflections(fly_bench(vehicle, load_scenario("single-arm-75"), ff).log.to_frame())
    (b75, a75), (b0, _) = bench_deflections["75"], bench_deflections["off"]
    print(f"\nfeed-forward: α moves {a75:.3f}° → {alpha_ff:.3f}°, β moves {b75:.3f}° → {beta_ff:.3f}° "
          f"(propeller off: {b0:.3f}°)")
    assert alpha_ff < a75 / 5, (alpha_ff, a75)
    assert beta_ff < b75 and beta_ff <= b0 * 1.05, (beta_ff, b75, b0)
    off = fly_bench(vehicle, load_scenario("single-arm-off"), ff).log.to_frame()
    plain = fly_bench(vehicle, load_scenario("single-arm-off"), RunConfig(fidelity="multibody")).log.to_frame()
    pd.testing.assert_frame_equal(off, plain, check_exact=True)


@pytest.mark.xfail(
    strict=True,
    reason="Section 4.3.3.1 / Fig. 4.9: alpha is deflected less than beta, 'because the alpha arm has a much "
    "larger moment of inertia'. Not reproduced: Table 5.2's beta P gain is 2.8x alpha's, so the held beta is the "
    "stiffer joint, and the same motor on both joints moves them at the same rail-limited speed. The bench with "
    "quantization off (precession only; quantized, beta hunts by 2 counts) gives beta 0.09 deg vs alpha 0.29 deg; "
    "separate gearheads (alpha 150-600:1, beta 50-70:1) keep the order (600/50: 0.04 vs 0.06 deg, alpha rising "
    "in 0.35 s). Only a rotor inertia <= 5e-7 kg*m^2 flips it, and there the 500 Hz beta loop is unstable "
    "(test_the_beta_loop_needs_the_reflected_rotor_inertia_at_500_hz). Needs identified motors or the Fig. 4.9 "
    "traces.",
)
def test_alpha_step_deflects_beta_more_than_beta_step_deflects_alpha(bench_deflections):
    beta_moved, alpha_moved = bench_deflections["75"]
    assert beta_moved > alpha_moved


@pytest.mark.parametrize(
    ("scheme", "effects"),
    [("6-input", Effects()), ("12-input", dc.replace(Effects(), encoder_quantization=False))],
    ids=["6-input-every-effect", "12-input-no-quantization"],
)
@pytest.mark.slow
def test_halving_the_physics_step_changes_composite_by_less_than_1mm_and_0p1deg(vehicle, scheme, effects):
    """Same seed, 1 ms vs 0.5 ms. The 6-input run has every effect on (0.25 mm, 0.017°).

    The 12-input run with every effect on differs by 0.29 mm and 0.17°, and 1 vs 4 kHz by 0.11°, so it is
    not a step-size error that halves: with encoder quantization off the same pair agrees to 0.04 mm and
    0.012° (friction off instead: 0.05°; inductance off instead: 0.12°). A count boundary crossed a fraction
    of a step earlier kicks the stiff Table 5.2 D term one step earlier, and the ζ ≈ 0.02 yaw loop that the
    12-input scheme closes through α rings on the difference — the quantized loop is not a smooth ODE, and
    no step size makes it converge in that sense.
    """
    s = load_scenario("composite-40s")
    f1 = fly(vehicle, s, RunConfig(fidelity="multibody", scheme=scheme, physics_hz=1000, effects=effects, gains=T51))
    f2 = fly(vehicle, s, RunConfig(fidelity="multibody", scheme=scheme, physics_hz=2000, effects=effects, gains=T51))
    f1, f2 = f1.log.to_frame(), f2.log.to_frame()
    assert np.abs(f1[POS].to_numpy() - f2[POS].to_numpy()).max() < 1e-3
    assert np.degrees(np.abs(f1[ATT].to_numpy() - f2[ATT].to_numpy()).max()) < 0.1


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["6-input", "12-input"])
def test_implicitfast_at_1ms_flies_composite_like_rk4_at_half_the_step(vehicle, scheme):
    """``RunConfig(integrator="implicitfast")`` (3.4× the batch throughput) against RK4 at 0.5 ms, the reference.

    Measured: 0.20 mm and 0.007° (6-input), 0.20 mm and 0.021° (12-input); RK4 at 1 ms gives 0.09 mm and
    0.006° / 0.04 mm and 0.012°. With armature N²J_in = 0.02 kg·m² on every joint, the gyroscopic nutation that
    makes the implicit integrators wrong on light gimbals (docs/conventions.md) is slow enough for 1 ms. Encoder
    quantization is off so that count flips (see the step-halving test) do not hide the integrator's error.
    """
    s = load_scenario("composite-40s")
    effects = dc.replace(Effects(), encoder_quantization=False)
    ref = fly(vehicle, s, RunConfig(fidelity="multibody", scheme=scheme, physics_hz=2000, effects=effects, gains=T51))
    fast = fly(vehicle, s, RunConfig(fidelity="multibody", scheme=scheme, effects=effects, integrator="implicitfast",
                                     gains=T51))
    assert ref.completed and fast.completed, (ref.failure, fast.failure)
    fr, ff = ref.log.to_frame(), fast.log.to_frame()
    assert np.abs(ff[POS].to_numpy() - fr[POS].to_numpy()).max() < 1e-3
    assert np.degrees(np.abs(ff[ATT].to_numpy() - fr[ATT].to_numpy()).max()) < 0.05


def test_run_configuration_rejects_an_unknown_integrator():
    with pytest.raises(ValueError, match="integrator must be one of"):
        RunConfig(fidelity="multibody", integrator="rk4")
