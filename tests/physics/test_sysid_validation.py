"""Single-arm validation (section 4.3.3, Figs. 4.8/4.9): synthetic bench runs, their replay with a vehicle, the
report, and bad single-arm files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from twisttilt.scenarios import load_scenario
from twisttilt.sysid import friction as fr
from twisttilt.sysid import validation as va
from twisttilt.sysid.result import BenchDataError


@pytest.fixture(scope="module")
def bench_dir(vehicle, tmp_path_factory):
    d = tmp_path_factory.mktemp("single_arm")
    va.synth_single_arm(vehicle, d, rng=np.random.default_rng(3), noise_scale=1.0)
    return d


@pytest.fixture(scope="module")
def reports(vehicle, bench_dir, tmp_path_factory):
    m = vehicle.arms[0].joints[0].motor
    wrong = fr.with_friction(vehicle, {k: 3 * getattr(m, k) for k in ("coulomb_N_m", "viscous_N_m_s_rad",
                                                                        "stribeck_N_m")})
    out = {}
    for label, v in (("true", vehicle), ("friction x3", wrong)):
        d = tmp_path_factory.mktemp(label.replace(" ", "_"))
        html_path = va.write_validation_report(v, bench_dir, d)
        out[label] = (html_path, json.loads((d / "validation.json").read_text()))
    return out


def test_synthetic_runs_replay_the_builtin_scenarios(bench_dir):
    files = sorted(p.name for p in va.SINGLE_ARM.files(bench_dir))
    assert files == ["single_arm_75.csv", "single_arm_off.csv"]
    for label, name in va.RUNS.items():
        table = va.SINGLE_ARM.read(bench_dir / f"single_arm_{label}.csv")
        replay = va.bench_scenario(table)
        builtin = load_scenario(name)
        t = table.columns["time"]
        # The file holds 10 significant digits (csvio), the replay every step at the same sample.
        np.testing.assert_allclose(replay.bench.joint_reference(va.JOINTS, t),
                                   builtin.bench.joint_reference(va.JOINTS, t), rtol=0, atol=1e-9)
        assert replay.bench.propeller_speed_fraction == builtin.bench.propeller_speed_fraction
        assert math.isclose(replay.duration_s, builtin.duration_s)


def test_true_vehicle_error_is_at_the_encoder_level(reports, vehicle):
    """With the vehicle that made the data the simulation is the truth: what is left is the encoder.

    0.5 counts of noise before flooring to a count give an RMS of √(0.5² + 1/12 + 0.5²) ≈ 0.76 counts (the
    floor reads 0.5 counts low on average); the largest of 8000 samples stays within a few counts.
    """
    q = 2 * math.pi / vehicle.arms[0].joints[0].motor.encoder_counts_per_rev
    runs = reports["true"][1]["runs"]
    assert set(runs) == {"off", "75"}
    for label, run in runs.items():
        for joint, e in run["errors"].items():
            print(f"\ntrue vehicle, {label}, {joint}: RMS {e['rms_error_rad'] / q:.2f} counts, "
                  f"max {e['max_error_rad'] / q:.2f} counts")
            assert 0.5 * q < e["rms_error_rad"] < 1.0 * q
            assert e["max_error_rad"] < 4 * q
            assert math.isclose(e["rms_error_deg"], math.degrees(e["rms_error_rad"]))


def test_wrong_friction_gives_clearly_larger_errors(reports):
    true_runs, wrong_runs = reports["true"][1]["runs"], reports["friction x3"][1]["runs"]
    for label in true_runs:
        for joint in va.JOINTS:
            a, b = true_runs[label]["errors"][joint], wrong_runs[label]["errors"][joint]
            print(f"\n{label} {joint}: RMS ×{b['rms_error_rad'] / a['rms_error_rad']:.2f}, "
                  f"max ×{b['max_error_rad'] / a['max_error_rad']:.2f} with friction ×3")
            assert b["rms_error_rad"] > 1.5 * a["rms_error_rad"]
            assert b["max_error_rad"] > 4.0 * a["max_error_rad"]


def test_report_is_self_contained_with_the_png_beside_it(reports):
    html_path, doc = reports["true"]
    text = html_path.read_text()
    assert text.startswith("<!DOCTYPE html>")
    assert 'src="data:image/png;base64,' in text and 'href="validation.png"' in text
    assert text.count("<tr>") == 1 + 2 * len(va.JOINTS)  # header + one row per run and joint
    assert (html_path.parent / "validation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "http" not in text.replace('xmlns="http://www.w3.org/1999/xhtml"', "")
    assert doc["vehicle"] == "twist-tilt-quad" and doc["runs"]["75"]["propeller_speed_fraction"] == 0.75


# --------------------------------------------------------------------------------------------- bad input


def _lines(bench_dir):
    return (bench_dir / "single_arm_off.csv").read_text().splitlines()


def _first_data_line(lines):
    return next(i for i, ln in enumerate(lines) if not ln.startswith("#")) + 1


@pytest.mark.parametrize("case", ["missing column", "wrong unit", "NaN", "time backwards", "too few rows",
                                  "missing constant", "fraction out of range"])
def test_bad_single_arm_files_name_file_line_and_column(bench_dir, tmp_path, vehicle, case):
    lines = _lines(bench_dir)
    h = _first_data_line(lines) - 1  # index of the header line
    if case == "missing column":
        lines = [",".join(ln.split(",")[:-1]) if i >= h else ln for i, ln in enumerate(lines)]
        match = rf"line {h + 1}, column 'beta': missing column 'beta \[rad\]'"
    elif case == "wrong unit":
        lines[h] = lines[h].replace("alpha [rad]", "alpha [deg]")
        match = rf"line {h + 1}, column 'alpha': unit \[deg\], expected \[rad\]"
    elif case == "NaN":
        cells = lines[h + 5].split(",")
        cells[3] = " nan"
        lines[h + 5] = ",".join(cells)
        match = rf"line {h + 6}, column 'alpha': 'nan' is not a finite number"
    elif case == "time backwards":
        lines[h + 10], lines[h + 11] = lines[h + 11], lines[h + 10]
        match = rf"line {h + 12}, column 'time': time .* does not increase"
    elif case == "too few rows":
        lines = lines[: h + 20]
        match = "19 data rows, expected at least 50"
    elif case == "missing constant":
        lines = [ln for ln in lines if "propeller_speed_fraction" not in ln]
        match = r"missing constant line '# propeller_speed_fraction \[1\]"
    else:
        lines = [ln.replace("= 0", "= 1.5") if "propeller_speed_fraction" in ln else ln for ln in lines]
        match = r"line \d+: propeller_speed_fraction 1.5: expected a number in \[0, 1\]"
    path = tmp_path / "single_arm_off.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(BenchDataError, match=match) as info:
        va.validation_errors(vehicle, tmp_path)
    assert str(path) in str(info.value)


def test_no_single_arm_file_is_reported(tmp_path, vehicle):
    with pytest.raises(BenchDataError, match="no single-arm bench file"):
        va.write_validation_report(vehicle, tmp_path, tmp_path / "out")
