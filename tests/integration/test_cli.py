"""The command line: files written, metrics layout, and one-line errors with non-zero exits."""

import json
import subprocess
import sys

import pandas as pd
import pytest

from twisttilt.app.cli import main
from twisttilt.app.commands import OUTPUT_FILES

SHORT = 'schema = 1\nname = "short"\ndescription = "test"\nduration_s = 3.0\n[[setpoints]]\nt_s = 0.5\nz_m = 0.1\n'


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "twisttilt", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


def test_fly_writes_every_file_with_the_documented_layout(tmp_path, capsys):
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    out = tmp_path / "run"
    assert main(["fly", "--scenario", str(scen), "--controller", "6-input", "--seed", "3", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "roll" in printed and "RMS" in printed and str(out) in printed
    for name in OUTPUT_FILES:
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert {"scenario", "controller", "fidelity", "completed", "failure", "rms_error", "max_error"} <= set(metrics)
    assert {"mean_offset", "oscillation_range", "settling_time_s", "phases", "first_contact", "tracking_held",
            "tracking", "after_liftoff"} <= set(metrics)
    assert metrics["controller"] == "6-input" and metrics["fidelity"] == "multibody" and metrics["completed"]
    keys = {"x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg", "position_m", "attitude_deg", "attitude_x_deg",
            "attitude_y_deg", "attitude_z_deg"}
    assert set(metrics["rms_error"]) == keys == set(metrics["max_error"])
    assert metrics["tracking_held"] is True and metrics["allocator"] == "pinv"
    run = json.loads((out / "run.json").read_text())
    assert run["seed"] == 3 and run["vehicle"]["name"] == "twist-tilt-quad" and run["package_version"]
    log = pd.read_parquet(out / "log.parquet")
    assert len(log) == 301
    for col in ("time_s", "x_ref_m", "x_m", "roll_ref_rad", "yaw_rad", "qw_ref", "qz", "alpha_cmd_rad_1", "beta_rad_4",
                "omega_cmd_rad_s_2", "omega_rad_s_3"):
        assert col in log.columns
    assert (out / "tracking.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_scenarios_lists_builtins(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert "composite-40s" in out and "hover" in out
    # The long and disturbed ones of issue 13, with their descriptions.
    for name in ("hover-120s", "payload-step", "gust"):
        assert any(line.split()[:1] == [name] for line in out.splitlines()), name


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["fly", "--scenario", "nope"], "unknown scenario 'nope'"),
        (["fly", "--controller", "13-input"], "invalid choice: '13-input'"),
        (["fly", "--sed", "3"], "unrecognized arguments: --sed"),
        (["fly", "--seed", "-1"], "expected a non-negative integer"),
        (["fly", "--fidelity", "quantum"], "invalid choice: 'quantum'"),
        (["flyy"], "invalid choice: 'flyy'"),
    ],
)
def test_bad_invocation_gives_one_line_and_non_zero_exit(tmp_path, args, expect):
    r = _cli(*args, "--out", str(tmp_path / "o")) if args[0] == "fly" and "--sed" not in args else _cli(*args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], r.stderr
    assert not (tmp_path / "o").exists()


def test_bad_vehicle_file_gives_one_line(tmp_path):
    bad = tmp_path / "veh.toml"
    bad.write_text('schema = 1\nname = "x"\n')
    r = _cli("fly", "--vehicle", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    line = r.stderr.strip()
    assert "\n" not in line and str(bad) in line and "environment" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_diverging_run_exits_1_and_still_writes(tmp_path):
    scen = tmp_path / "shove.toml"
    # Tracking bounds wider than the distance bound: the divergence path (lost tracking: test_tracking.py)
    scen.write_text(SHORT.replace("duration_s = 3.0", "duration_s = 5.0")
                    + "[tracking]\nposition_m = 1000.0\nattitude_deg = 180.0\n"
                    + "[[disturbances]]\nt_start_s = 0.2\nforce_N = [1000.0, 0.0, 0.0]\n")
    r = _cli("fly", "--scenario", str(scen), "--out", str(tmp_path / "o"))
    assert r.returncode == 1, r.stderr
    assert "FAILED: diverged at t = " in r.stdout
    metrics = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert metrics["completed"] is False and metrics["failure"].startswith("diverged at t = ")
    assert len(pd.read_parquet(tmp_path / "o" / "log.parquet")) > 10


def test_bench_run_writes_its_files(tmp_path):
    from twisttilt.app.commands import BENCH_OUTPUT_FILES

    scen = tmp_path / "bench.toml"
    scen.write_text('schema = 1\nname = "b"\nkind = "single-arm"\nduration_s = 1.0\n[bench]\n'
                    "propeller_speed_fraction = 0.5\n[[bench.setpoints]]\nt_s = 0.2\nalpha_deg = 10.0\n")
    out = tmp_path / "o"
    assert main(["fly", "--fidelity", "multibody", "--scenario", str(scen), "--out", str(out)]) == 0
    for name in BENCH_OUTPUT_FILES:
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["rms_error"]) == {"alpha_deg", "beta_deg"}
    log = pd.read_parquet(out / "log.parquet")
    assert {"alpha_ref_rad_1", "alpha_rad_1", "omega_rad_s_1", "alpha_current_A_1", "supply_V"} <= set(log.columns)


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["--fidelity", "multibody", "--off", "noise"], "unknown effect 'noise' in --off"),
        (["--fidelity", "multibody", "--on", "battery", "--off", "battery"], "both in --on and --off"),
        (["--scenario", "single-arm-off", "--fidelity", "design"], "needs --fidelity multibody"),
    ],
)
def test_bad_effect_options_give_one_line(tmp_path, args, expect):
    r = _cli("fly", *args, "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], r.stderr
    assert not (tmp_path / "o").exists()


def test_compare_writes_a_report_and_experiments_an_index(tmp_path, capsys):
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    out = tmp_path / "cmp"
    assert main(["compare", "--scenario", str(scen), "--out", str(out), "--seeds", "1"]) == 0
    assert (out / "report.html").stat().st_size > 0 and (out / "report.md").stat().st_size > 0
    assert "2 runs, all completed" in capsys.readouterr().out


def test_compare_flies_three_seeds_by_default_for_its_spread_verdict():
    from twisttilt.app.cli import build_parser
    from twisttilt.app.experiments import DEFAULT_COMPARE_SEEDS

    assert build_parser().parse_args(["compare"]).seeds == DEFAULT_COMPARE_SEEDS == 3
    assert build_parser().parse_args(["compare", "--seeds", "1"]).seeds == 1


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["compare", "--scenario", "nope"], "unknown scenario 'nope'"),
        (["compare", "--seeds", "0"], "expected an integer from 1 to"),
        (["experiments", "--fidelity", "quantum"], "invalid choice: 'quantum'"),
    ],
)
def test_bad_compare_options_give_one_line(tmp_path, args, expect):
    r = _cli(*args, "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_fly_takes_the_integrator_and_records_it(tmp_path):
    out = tmp_path / "run"
    assert main(["fly", "--scenario", "hover", "--integrator", "implicitfast", "--out", str(out)]) == 0
    doc = json.loads((out / "run.json").read_text())
    assert doc["integrator"] == "implicitfast" and doc["fidelity"] == "multibody"


def test_every_reader_error_is_an_input_error_and_still_a_value_error():
    from twisttilt.control.gains import GainFileError
    from twisttilt.errors import InputError
    from twisttilt.models.sensors import SensorParamsError
    from twisttilt.scenarios import ScenarioError
    from twisttilt.sysid.result import BenchDataError, IllConditionedFit
    from twisttilt.sysid.writer import VehicleWriteError
    from twisttilt.vehicle import VehicleError, VehicleFileError
    from twisttilt.vehicle.variations import VariationError

    for cls in (GainFileError, SensorParamsError, ScenarioError, BenchDataError, IllConditionedFit,
                VehicleWriteError, VehicleError, VehicleFileError, VariationError):
        assert issubclass(cls, InputError) and issubclass(cls, ValueError), cls


def test_an_internal_error_exits_3_with_one_line_and_the_traceback_in_a_log(tmp_path, monkeypatch, capsys):
    import tempfile

    import twisttilt.app.commands as commands

    def broken(**_):
        raise ValueError("operands could not be broadcast together with shapes (3,) (4,)")

    monkeypatch.setattr(commands, "run_fly", broken)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert main(["fly", "--scenario", "hover", "--out", str(tmp_path / "o")]) == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "internal error (ValueError: operands" in err and "report" in err, err
    logs = list(tmp_path.glob("twisttilt-error-*.log"))
    assert len(logs) == 1 and str(logs[0]) in err
    text = logs[0].read_text()
    assert text.startswith("twisttilt fly --scenario hover") and "Traceback" in text and "in broken" in text


def test_help_lists_the_exit_codes_and_loads_no_engine_plotting_or_study_library():
    probe = ("import sys\nfrom twisttilt.app.cli import main\n"
             "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
             "print(sorted(m for m in ('mujoco', 'matplotlib', 'numba', 'dask', 'optuna', 'pandas') "
             "if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=60)
    assert r.stdout.strip().splitlines()[-1] == "[]"
    assert "exit codes:" in r.stdout and all(f"  {c}  " in r.stdout for c in (0, 1, 2, 3))


def test_the_cli_choices_are_the_names_the_library_accepts():
    from twisttilt.app.cli import SCHEMES
    from twisttilt.control.schemes import Scheme
    from twisttilt.models import INTEGRATORS
    from twisttilt.models.multibody import builder

    assert SCHEMES == tuple(s.value for s in Scheme)
    assert builder.INTEGRATORS == INTEGRATORS and "RK4" in INTEGRATORS and "implicitfast" in INTEGRATORS


def test_a_run_folder_is_complete_or_absent_and_never_mixed(tmp_path, monkeypatch, capsys):
    """fly writes into a temporary folder that becomes --out only when every file is written: a used folder is
    refused before the flight (another run's plot stays alone), --overwrite replaces it whole, and a crash
    while writing (injected) exits 3 leaving no --out and no partial folder behind."""
    import twisttilt.app.commands as commands

    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    used = tmp_path / "used"
    used.mkdir()
    (used / "tracking.png").write_bytes(b"another run's plot")
    base = ["fly", "--scenario", str(scen), "--fidelity", "design"]
    assert main([*base, "--out", str(used)]) == 2
    assert "already holds files" in capsys.readouterr().err
    assert sorted(p.name for p in used.iterdir()) == ["tracking.png"]
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for bad in ("", str(a_file), str(a_file / "below")):
        assert main([*base, "--out", bad]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main([*base, "--out", str(used), "--overwrite"]) == 0
    assert sorted(p.name for p in used.iterdir()) == sorted(OUTPUT_FILES)
    assert json.loads((used / "metrics.json").read_text())["scenario"] == "short"

    def broken(*_, **__):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(commands, "save_actuators", broken)
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "logs"))
    (tmp_path / "logs").mkdir()
    crashed = tmp_path / "crashed"
    assert main([*base, "--out", str(crashed)]) == 3
    assert not crashed.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".crashed")]
