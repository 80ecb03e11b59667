"""What chapter 6 shows, checked on the logs of the built-in scenarios."""

import numpy as np
import pytest

from twisttilt.control.laws import HighLevelGains
from twisttilt.scenarios import builtin_scenarios, load_scenario
from twisttilt.sim.loop import RunConfig, fly

ARMS = range(1, 5)
T51 = HighLevelGains.table_5_1()  # chapter 6 flew Table 5.1 (the preset "dissertation")


def _window(frame, t0, t1):
    return frame[(frame["time_s"] > t0) & (frame["time_s"] < t1)]


@pytest.mark.parametrize("fidelity", ["design", "multibody"])
def test_pure_yaw_twelve_input_yaws_with_alpha_at_equal_speeds(vehicle, fidelity):
    """Fig. 6.4, left: tangential thrust from the α arms; the four propeller speeds stay together."""
    run = fly(vehicle, load_scenario("pure-yaw"), RunConfig(scheme="12-input", fidelity=fidelity, gains=T51))
    f = _window(run.log.to_frame(), 2.5, 8.0)
    alpha = np.degrees(f[[f"alpha_rad_{i}" for i in ARMS]].to_numpy())
    omega = f[[f"omega_rad_s_{i}" for i in ARMS]].to_numpy()
    assert np.abs(alpha).max() > 0.3  # α does the yawing
    assert (np.ptp(omega, axis=1) / omega.mean(axis=1)).max() < 0.03  # speeds within a few percent
    # All α arms tilt the same way about their own radial axes: the tangential thrusts add up to yaw. (On the
    # multibody model the α arms also hold the MyRIO bias, so the yawing part is the common one.)
    common = alpha.mean(axis=1)
    assert np.abs(common).max() > 0.3
    if fidelity == "design":
        tilted = alpha[np.abs(alpha).max(axis=1) > 0.1]
        assert len(tilted) > 0 and np.all(np.sign(tilted) == np.sign(tilted[:, :1]))


@pytest.mark.parametrize("fidelity", ["design", "multibody"])
def test_pure_yaw_six_input_yaws_with_a_speed_difference(vehicle, fidelity):
    """Fig. 6.4, right: thrusts stay (nearly) vertical; +yaw speeds up the clockwise pair 2, 4."""
    f = _window(fly(vehicle, load_scenario("pure-yaw"), RunConfig(scheme="6-input", fidelity=fidelity,
                                                                   gains=T51)).log.to_frame(),
                2.5, 8.0)
    joints = np.degrees(f[[f"{j}_rad_{i}" for j in ("alpha", "beta") for i in ARMS]].to_numpy())
    omega = f[[f"omega_rad_s_{i}" for i in ARMS]].to_numpy()
    cw_minus_ccw = omega[:, [1, 3]].mean(axis=1) - omega[:, [0, 2]].mean(axis=1)
    # Near zero: only the small tilt that holds the MyRIO bias on the multibody model (< 5°).
    assert np.abs(joints).max() < (0.01 if fidelity == "design" else 5.0)
    assert cw_minus_ccw.max() > 20.0  # rad/s: the yaw torque comes from the drag difference
    yaw_rate = np.gradient(f["yaw_rad"].to_numpy(), f["time_s"].to_numpy())
    accelerating = np.gradient(yaw_rate, f["time_s"].to_numpy()) > 0.05
    assert np.mean(cw_minus_ccw[accelerating] > 0) > 0.9


@pytest.mark.parametrize("name", [n for n in builtin_scenarios() if load_scenario(n).kind == "flight"])
def test_every_flight_scenario_flies_the_design_model_with_both_schemes(vehicle, name):
    s = load_scenario(name)
    for scheme in ("12-input", "6-input"):
        r = fly(vehicle, s, RunConfig(scheme=scheme))
        assert r.completed, (name, scheme, r.failure)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["yaw", "roll", "pitch", "rpy", "xy-disturbance", "pure-yaw"])
@pytest.mark.parametrize("scheme", ["12-input", "6-input"])
def test_chapter6_scenarios_fly_the_multibody_model_with_every_effect_on(vehicle, name, scheme):
    """(hover and composite-40s are flown in test_multibody_flight.py.)"""
    r = fly(vehicle, load_scenario(name), RunConfig(fidelity="multibody", scheme=scheme))
    assert r.completed, (name, scheme, r.failure)


@pytest.mark.slow
def test_table_6_1_the_12_input_scheme_draws_less_supply_charge_with_closer_arms(vehicle):
    """Table 6.1 (composite-40s, the 40 s run, on the multibody model with Table 5.1): 12-input draws less charge
    and its arms are closer together. The table's charge is the ESCs' supply side: both schemes hold the same
    thrust, so the motor-side totals (affine in Σω²) agree to 0.05 %, and what separates them is the supply
    current duty · I_motor, convex in the speeds, which the 6-input scheme's differential yaw pays for."""
    from twisttilt.analysis.charge import charge_table

    tabs = {s: charge_table(fly(vehicle, load_scenario("composite-40s"),
                                RunConfig(fidelity="multibody", scheme=s, gains=T51)).log.to_frame())
            for s in ("12-input", "6-input")}
    t12, t6 = tabs["12-input"], tabs["6-input"]
    print({s: (t.total_As, t.spread_As, t.motor_total_As, t.motor_spread_As) for s, t in tabs.items()})
    for t in tabs.values():
        assert t.supply_charge_As == pytest.approx(t.total_As, rel=1e-9)  # the arms' ESCs make up the supply
    assert t6.motor_total_As == pytest.approx(t12.motor_total_As, rel=5e-4)
    assert t6.total_As > t12.total_As  # seen +0.17 % (the hardware: +2.1 %)
    assert t6.spread_As > 1.5 * t12.spread_As  # seen 18.4 against 8.8 A·s (the hardware: 48.6 against 8.5)
