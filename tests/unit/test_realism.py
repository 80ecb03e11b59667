"""The realism table's measures and the calibration's cost and hardware file (issue 17), on synthetic errors."""

import math

import numpy as np
import pytest

from twisttilt.models import hardware as hwm
from twisttilt.studies import calibrate
from twisttilt.studies.realism import ROWS, SCENARIOS, ScenarioErrors, format_table, half_p2p, table_values


def _errors(amplitude_m=0.0, amplitude_rad=0.0, shift_m=0.0):
    t = np.arange(0, 25, 0.01)
    s = np.sin(2 * np.pi * 1.0 * t)[:, None, None]  # whole cycles in the level and hold windows
    p = np.broadcast_to(amplitude_m * s, (t.size, 2, 3)).copy()
    hold = (t >= 10) & (t < 16)
    p[hold, :, :2] += shift_m
    r = np.broadcast_to(amplitude_rad * s, (t.size, 2, 3)).copy()
    return ScenarioErrors(t_s=t, p_err_m=p, rpy_err_rad=r, completed=np.ones(2, dtype=bool))


def test_half_peak_to_peak_of_a_sine_is_its_amplitude():
    t = np.linspace(0, 10, 10001)
    assert half_p2p(0.03 * np.sin(2 * np.pi * t) + 1.0) == pytest.approx(0.03, rel=1e-6)


def test_table_values_read_amplitudes_and_mean_shifts():
    e = _errors(amplitude_m=0.02, amplitude_rad=math.radians(3.0), shift_m=0.01)
    v = table_values(dict.fromkeys(SCENARIOS, e))
    assert set(v) == {k for k, _ in ROWS}
    np.testing.assert_allclose(v["xy_alone_cm"], [2.5, 2.5], rtol=0.01)  # the sine and, from 10 to 16 s, the shift
    np.testing.assert_allclose(v["yaw_alone_deg"], [3.0, 3.0], rtol=1e-3)
    np.testing.assert_allclose(v["x_shift_roll_cm"], [1.0, 1.0], atol=0.05)
    assert "| X/Y oscillation alone" in format_table({"a": (v, dict.fromkeys(SCENARIOS, 2))})
    only = table_values({"hover": e})
    assert set(only) == {"xy_alone_cm"}


def test_calibration_cost_is_zero_at_the_targets():
    assert calibrate.cost(dict(calibrate.TARGETS)) == 0.0
    twice = {k: 2 * v for k, v in calibrate.TARGETS.items()}
    assert calibrate.cost(twice) == pytest.approx(len(twice) * math.log(2) ** 2)
    assert calibrate.cost({}) == 100.0 * len(calibrate.TARGETS)


def test_fitted_hardware_file_reads_back_with_fitted_sources(tmp_path):
    params = {p.name: float(f"{p.low * 1.5:.4g}") for p in calibrate.SPACE}
    path = tmp_path / "hw.toml"
    calibrate.write_hardware(path, params, note="fitted to section 6.4 (test)")
    hw = hwm.load_hardware(path)
    assert hw.flex_stiffness_N_m_rad == pytest.approx(params["stiffness_N_m_rad"], rel=1e-5)
    assert hw.backlash_rad == pytest.approx((math.radians(params["backlash_deg"]),) * 2, rel=1e-5)
    assert hw.provenance["frame_flex.stiffness_N_m_rad"] == "fitted to section 6.4 (test)"
    assert hw.provenance["backlash.beta_deg"].startswith("fitted")
    assert hw.provenance["tether.cables"].startswith("dissertation")  # not fitted: its own source
    assert calibrate.apply_params(hwm.load_hardware(), params) == hw


def test_single_axis_fit_flies_hover_roll_pitch_yaw_and_holds_rpy_out():
    assert calibrate.scenarios_for(calibrate.SINGLE_AXIS) == ("hover", "roll", "pitch", "yaw")
    assert calibrate.scenarios_for(calibrate.HELD_OUT) == ("rpy",)
    assert set(calibrate.SINGLE_AXIS) | set(calibrate.HELD_OUT) == set(calibrate.TARGETS)
    assert not set(calibrate.SINGLE_AXIS) & set(calibrate.HELD_OUT)
    # the single-axis cost does not see the superimposed rows, however far off they are
    values = {k: 2 * v for k, v in calibrate.TARGETS.items()}
    values |= {k: 100 * calibrate.TARGETS[k] for k in calibrate.HELD_OUT}
    assert calibrate.cost(values, calibrate.SINGLE_AXIS) == pytest.approx(3 * math.log(2) ** 2)


def test_check_table_puts_fit_and_prediction_next_to_the_hardware():
    best = {"fitted": {"6-input": {"yaw_alone_deg": 4.0}, "12-input": {"yaw_alone_deg": 5.0}},
            "held_out": {"6-input": {"yaw_rpy_deg": 12.0}, "12-input": {"yaw_rpy_deg": 8.0}}}
    text = calibrate.check_table(best)
    assert "| yaw oscillation alone (yaw), ± deg | fitted | ±5 | 4.00 (0.80) | 5.00 (1.00) |" in text
    assert "| yaw oscillation superimposed (rpy), ± deg | held out | ±10 | 12.00 (1.20) | 8.00 (0.80) |" in text


def test_warm_start_values_of_a_hardware_file_are_held_in_the_space():
    hw = hwm.load_hardware()
    params = calibrate.shipped_params(hw)
    assert set(params) == {p.name for p in calibrate.SPACE}
    assert all(p.low <= params[p.name] <= p.high for p in calibrate.SPACE)
    assert calibrate.apply_params(hw, params) == hw  # the shipped values are inside every range
