"""CLI round trip: sysid synth → sysid fit → a vehicle file with provenance that loads and flies composite-40s."""

from __future__ import annotations

import contextlib
import dataclasses as dc
import io
import json

import pytest

from twisttilt import load_vehicle
from twisttilt.analysis.metrics import tracking_metrics
from twisttilt.app.cli import main
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory):
    root = tmp_path_factory.mktemp("sysid")
    bench, out, report = root / "bench", root / "fitted.toml", root / "report"
    assert main(["sysid", "synth", "--out", str(bench), "--seed", "3"]) == 0
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["sysid", "fit", str(bench), "--out", str(out), "--report", str(report)]) == 0
    return bench, out, report, printed.getvalue()


@pytest.mark.slow
def test_synth_writes_truth_and_every_bench_file(round_trip):
    bench, *_ = round_trip
    names = {p.name for p in bench.iterdir()}
    expected = {
        "truth.toml",
        "thrust.csv",
        "drag.csv",
        "gearmotor_alpha.csv",
        "gearmotor_beta.csv",
        "inductance_alpha.csv",
        "inductance_beta.csv",
        "encoder_alpha.csv",
        "encoder_beta.csv",
        "esc_24.0V.csv",
        "esc_22.2V.csv",
        "esc_20.4V.csv",
        "joint_friction_beta.csv",
    }
    assert expected <= names and any(n.startswith("single_arm") for n in names), names
    assert load_vehicle(bench / "truth.toml").name == "twist-tilt-quad-truth-seed3"


def test_fit_writes_a_vehicle_with_provenance_and_a_report(round_trip):
    _, out, report, _ = round_trip
    v = load_vehicle(out)
    fitted = {k: s for k, s in v.provenance.items() if s.startswith("fitted from ")}
    # 13 section 4.2 values of this module (k_t, L and encoder counts of the alpha and of the beta gearmotor) and
    # the 4 friction parameters of the grey box (beta's: alpha has no friction experiment)
    assert len(fitted) == 17, sorted(fitted)
    assert fitted["motors.beta-gearmotor.torque_constant_N_m_A"].startswith("fitted from gearmotor_beta.csv")
    assert fitted["motors.beta-gearmotor.coulomb_N_m"].startswith("fitted from joint_friction_beta.csv")
    assert fitted["motors.propeller-bldc.kv_rpm_V"].startswith("fitted from esc_")
    assert "(1σ)" in fitted["arm_types.twist-tilt.rotor.thrust_coefficient_N_s2"]
    # everything not fitted keeps its base source
    assert v.provenance["body.mass_kg"] == load_vehicle("twist-tilt-quad").provenance["body.mass_kg"]
    doc = json.loads((report / "sysid.json").read_text())
    assert {r["name"] for r in doc["parameters"]} == set(fitted)
    for r in doc["parameters"]:
        assert r["truth"] is not None and abs(r["relative_error"]) < 0.08, r
    assert {(t["supply_V"], t["direction"]) for t in doc["esc"]["time_constants"]} >= {(24.0, "up"), (24.0, "down")}
    assert (report / "sysid.md").read_text().startswith("# System identification")
    assert any(report.glob("*.html"))


def test_fitted_vehicle_flies_composite_40s(round_trip):
    out = round_trip[1]
    r = fly(load_vehicle(out), load_scenario("composite-40s"), RunConfig(fidelity="design"))
    assert r.completed and r.failure is None
    m = tracking_metrics(r.log.to_frame())["rms_error"]
    # the same bounds as the built-in vehicle's composite test (tests/test_sim.py)
    assert max(m["x_m"], m["y_m"], m["z_m"]) < 0.02 and m["roll_deg"] < 1.0 and m["pitch_deg"] < 1.0, m


def test_fitted_vehicle_flies_the_multibody_model(round_trip):
    """The fitted ESC, gearmotor and friction values drive the multibody plant: the first 6 s of composite-40s."""
    s = dc.replace(load_scenario("composite-40s"), duration_s=6.0)
    r = fly(load_vehicle(round_trip[1]), s, RunConfig(fidelity="multibody", scheme="6-input", seed=1))
    assert r.completed, r.failure
    m = tracking_metrics(r.log.to_frame())["rms_error"]
    assert max(m["x_m"], m["y_m"], m["z_m"]) < 0.06, m  # the bound of tests/test_multibody_flight.py


def test_fit_prints_the_table_with_truth_errors(round_trip):
    _, out, report, printed = round_trip
    lines = printed.splitlines()
    assert "truth" in lines[0] and "error" in lines[0]
    row = next(ln for ln in lines if ln.startswith("motors.propeller-bldc.current_limit_A"))
    assert row.rstrip().endswith(tuple("0123456789")) and "%" in row
    assert f"wrote {out}" in lines and f"wrote {report / 'sysid.json'}" in lines


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["sysid", "fit", "NOWHERE", "--out", "x.toml"], "NOWHERE: no such bench data folder"),
        (["sysid", "synth", "--out", "d", "--noise", "-1"], "expected a finite number ≥ 0"),
        (
            ["sysid", "fit", "BENCH", "--out", "x.toml", "--base", "no-such-vehicle"],
            "unknown vehicle 'no-such-vehicle'",
        ),
    ],
)
def test_bad_sysid_invocations_give_one_line(tmp_path, capsys, args, expect, round_trip):
    args = [str(round_trip[0]) if a == "BENCH" else str(tmp_path / a) if a in ("d", "x.toml") else a for a in args]
    code = main(args) if "--noise" not in args else None
    if code is None:
        with pytest.raises(SystemExit) as e:
            main(args)
        code = e.value.code
    err = capsys.readouterr().err
    assert code == 2 and expect in err and len(err.strip().splitlines()) == 1, err


def test_bad_bench_file_is_reported_with_file_line_column(tmp_path, capsys, round_trip):
    bench = tmp_path / "bench"
    bench.mkdir()
    src = (round_trip[0] / "thrust.csv").read_text().splitlines()
    src[7] = src[7].split(",")[0] + ", NaN"
    (bench / "thrust.csv").write_text("\n".join(src) + "\n")
    assert main(["sysid", "fit", str(bench), "--out", str(tmp_path / "v.toml")]) == 2
    err = capsys.readouterr().err
    assert f"{bench / 'thrust.csv'}, line 8, column 'scale'" in err, err
    assert not (tmp_path / "v.toml").exists()


def test_fit_writes_a_figure_of_every_fit_beside_the_vehicle(round_trip):
    import matplotlib.image as mpimg
    import numpy as np

    from twisttilt.sysid import fit_plots
    from twisttilt.sysid.formats import THRUST

    bench, out, _, printed = round_trip
    names = ("thrust", "drag", *(f"{kind}-{joint}" for kind in ("gearmotor", "inductance", "encoder")
                                 for joint in ("alpha", "beta")), "esc-steps", "esc-map")  # a figure per joint motor
    for name in names:
        path = out.parent / f"{out.stem}-fit-{name}.png"
        assert mpimg.imread(path).shape[0] > 200, path
        assert f"wrote {path}" in printed
    # thrust vs ω²: the data points and the fit line, whose slope is the fitted C_p
    from twisttilt.sysid.pipeline import fit_bench

    outcome = fit_bench(bench, out=out.parent / "again.toml", friction=False, validation=False, plots=False)
    c_p = next(p for p in outcome.parameters if p.name.endswith("thrust_coefficient_N_s2"))
    fig = fit_plots.thrust_figure(THRUST.files(bench)[0], c_p)
    ax = fig.axes[0]
    x, y = ax.lines[0].get_xdata(), ax.lines[0].get_ydata()
    assert np.allclose(np.diff(y) / np.diff(x), c_p.value)
    assert len(ax.collections[0].get_offsets()) == len(THRUST.read(THRUST.files(bench)[0]).columns["omega"])
    # the ESC steps: the model is simulated over each file's duty and follows the measured speed
    recs = fit_plots.esc_records_simulated(sorted(bench.glob("esc_*.csv")), outcome.vehicle, outcome.esc)
    assert len(recs) == 3
    for rec, model in recs:
        assert np.median(np.abs(model - rec.omega_rad_s)) < 10.0  # rad/s, on speeds up to ~500
