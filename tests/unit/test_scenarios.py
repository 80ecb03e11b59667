"""Scenario files and the slew-limited reference generator."""

import math
import re

import numpy as np
import pytest

from twisttilt.scenarios import ScenarioError, builtin_scenarios, load_scenario, reference_trajectory


def test_builtin_scenarios_load():
    names = builtin_scenarios()
    assert {"hover", "composite-40s"} <= set(names)
    for n in names:
        s = load_scenario(n)
        assert s.name == n and s.duration_s > 0 and s.description


def test_composite_reference_respects_slew_limits_and_reaches_targets():
    s = load_scenario("composite-40s")
    dt = 0.01
    ref = reference_trajectory(s, dt_s=dt)
    assert len(ref.t_s) == 4001
    rates = np.abs(np.diff(np.concatenate([ref.p_W_m, ref.rpy_rad], 1), axis=0)) / dt
    limits = np.array(s.slew_rate)
    assert np.all(rates <= limits + 1e-9)
    # The limits are used, not just respected: each attitude channel moves at its chapter 6 rate.
    assert rates[:, 5].max() == pytest.approx(0.15)
    assert rates[:, 3].max() == pytest.approx(0.1)
    # Velocity feed-forward is the limiter's own rate.
    np.testing.assert_allclose(ref.v_W_m_s[:-1], np.diff(ref.p_W_m, axis=0) / dt, atol=1e-12)

    def at(t):
        return round(t / dt)

    np.testing.assert_allclose(ref.p_W_m[at(6.9)], [0.5, 0.5, 1.0], atol=1e-12)
    assert ref.rpy_rad[at(12.9), 2] == pytest.approx(math.radians(45))
    assert ref.rpy_rad[at(18.9), 1] == pytest.approx(math.radians(25))
    assert ref.rpy_rad[at(24.9), 0] == pytest.approx(math.radians(25))
    np.testing.assert_allclose(ref.rpy_rad[-1], 0, atol=1e-12)
    np.testing.assert_allclose(ref.p_W_m[-1], [0, 0, 0.5], atol=1e-12)
    # Attitude moves in succession: yaw is done before pitch starts.
    assert np.all(ref.rpy_rad[: at(13.0) + 1, 1] == 0)


def _write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


GOOD = 'schema = 1\nname = "t"\nduration_s = 5.0\n[[setpoints]]\nt_s = 1.0\nz_m = 0.2\n'


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        (GOOD.replace("z_m = 0.2", "zz_m = 0.2"), r"setpoints\[0\]\.zz_m.*unknown key"),
        (GOOD.replace("t_s = 1.0", "t_s = 9.0"), r"setpoints\[0\]\.t_s.*outside \[0, 5\.0\]"),
        (GOOD.replace("duration_s = 5.0", 'duration_s = "long"'), r"duration_s.*finite number"),
        (GOOD.replace("z_m = 0.2", "z_m = nan"), r"setpoints\[0\]\.z_m.*finite number"),
        (GOOD + "[slew]\nyaw_rad_s = -1\n", r"slew\.yaw_rad_s.*outside"),
        (GOOD + "[[setpoints]]\nt_s = 0.5\nz_m = 0.1\n", r"setpoints\[1\]\.t_s.*before the previous"),
        (GOOD.replace("schema = 1", "schema = 2"), r"schema.*expected 1"),
        (GOOD.replace('name = "t"\n', ""), r"'name': missing"),
        ("this is not toml", r"not a valid TOML"),
    ],
)
def test_bad_scenario_file_names_file_and_key(tmp_path, text, expect):
    p = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert str(p) in msg and re.search(expect, msg), msg


def test_unknown_scenario_lists_builtins():
    with pytest.raises(ScenarioError, match=r"unknown scenario 'hoverr'.*composite-40s"):
        load_scenario("hoverr")


def test_disturbance_window(tmp_path):
    p = _write(tmp_path, GOOD + "[[disturbances]]\nt_start_s = 2.0\nt_end_s = 3.0\nforce_N = [1.0, 2.0, 0.0]\n")
    ref = reference_trajectory(load_scenario(p), dt_s=0.01)
    on = (ref.t_s >= 2.0) & (ref.t_s < 3.0)
    np.testing.assert_allclose(ref.force_W_N[on], [[1, 2, 0]] * on.sum())
    np.testing.assert_allclose(ref.force_W_N[~on], 0)


def test_disturbance_ramp(tmp_path):
    p = _write(tmp_path, GOOD + "[[disturbances]]\nt_start_s = 1.0\nramp_s = 2.0\nforce_N = [4.0, 0.0, 0.0]\n")
    ref = reference_trajectory(load_scenario(p), dt_s=0.01)
    at = {t: ref.force_W_N[round(t / 0.01), 0] for t in (0.99, 1.0, 2.0, 3.0, 4.5)}
    assert at == pytest.approx({0.99: 0.0, 1.0: 0.0, 2.0: 2.0, 3.0: 4.0, 4.5: 4.0})
