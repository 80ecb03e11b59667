"""Honest run status and the allocator option end to end (issue 12): a manoeuvre nobody can fly ends with a
structured "tracking lost" failure, exit 1 and its partial log; ``--allocator qp`` logs the solver per tick."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

import twisttilt
from twisttilt.analysis.metrics import geodesic_metrics
from twisttilt.app.cli import main
from twisttilt.app.experiments import run_compare
from twisttilt.models.signals import FailureKind
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly

IMPOSSIBLE = """schema = 1
name = "impossible"
description = "Jump 20 m sideways at once: no vehicle follows that within 0.5 m"
duration_s = 8.0

[[setpoints]]
t_s = 1.0
z_m = 0.5

[[setpoints]]
t_s = 2.0
x_m = 20.0
"""


def test_an_impossible_manoeuvre_loses_tracking_exits_1_and_keeps_its_partial_log(tmp_path, capsys):
    path = tmp_path / "impossible.toml"
    path.write_text(IMPOSSIBLE)
    out = tmp_path / "run"
    code = main(["fly", "--scenario", str(path), "--fidelity", "design", "--out", str(out)])
    assert code == 1
    assert "lost tracking at t = 3.0" in capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is False and m["tracking_held"] is False
    assert m["failure_kind"] == FailureKind.TRACKING_LOST
    assert m["failure"].startswith("lost tracking at t = 3.0") and "position error" in m["failure"]
    assert m["tracking"]["bounds"]["position_m"] == 0.5 and m["tracking"]["bounds"]["hold_s"] == 1.0
    log = pd.read_parquet(out / "log.parquet")
    # The partial log: 1 s after the jump (the hold time) of the 8 s, every row finite.
    assert log["time_s"].iloc[-1] == pytest.approx(3.0, abs=0.011)
    assert len(log) < 0.5 * 801 and np.isfinite(log[["x_m", "qw", "qw_ref"]].to_numpy()).all()
    err = np.hypot(log["x_m"] - log["x_ref_m"], log["z_m"] - log["z_ref_m"])
    assert (err.to_numpy()[-100:] > 0.5).all()  # beyond the bound for the whole last second
    assert (out / "tracking.png").exists()


def test_a_run_past_90_and_180_degrees_is_no_longer_stopped_by_a_tilt_bound():
    """The design model (ideal actuators) flies the 360° pitch with the pseudo-inverse: before issue 12 a tilt
    guard stopped it at 120°."""
    vehicle = twisttilt.load_vehicle("twist-tilt-quad")
    r = fly(vehicle, load_scenario("flip-pitch-360"), RunConfig())
    assert r.completed, r.failure
    f = r.log.to_frame()
    upside_down = np.degrees(2 * np.arccos(np.clip(np.abs(f["qw"].to_numpy()), 0, 1))).max()  # angle from level
    assert upside_down > 179.0
    assert f["qw_ref"].iloc[-1] == pytest.approx(-1.0)  # one whole turn: continuous signs end at −q
    assert geodesic_metrics(f)["max_error"]["attitude_deg"] < 5.0


def test_allocator_option_logs_the_solver_per_tick_and_rejects_the_6_input_scheme():
    vehicle = twisttilt.load_vehicle("twist-tilt-quad")
    scen = load_scenario("hover")
    short = dataclasses.replace(scen, duration_s=2.0)
    r = fly(vehicle, short, RunConfig(allocator="qp"))
    f = r.log.to_frame()
    cols = ["alloc_solve_time_s", "alloc_iterations", "alloc_residual_Fx_N", "alloc_residual_tz_N_m",
            "alloc_active_limits", "alloc_degraded", "alloc_gave_up_Fx", "alloc_gave_up_tz"]
    assert set(cols) <= set(f.columns)
    assert (f["alloc_solve_time_s"] > 0).all() and (f["alloc_iterations"] >= 0).all()
    # Hover is feasible: the commanded actuators reproduce the wrench, nothing given up.
    res = f[[c for c in f.columns if c.startswith("alloc_residual_")]].to_numpy()
    assert np.abs(res).max() < 1e-6 and not f["alloc_degraded"].any()
    assert "alloc_solve_time_s" not in fly(vehicle, short, RunConfig()).log.to_frame().columns
    with pytest.raises(ValueError, match="allocator must be one of"):
        RunConfig(allocator="lsq")


def test_the_cli_names_the_allocators_of_the_control_package():
    from twisttilt.app.cli import ALLOCATORS
    from twisttilt.control.schemes import ALLOCATORS as CONTROL_ALLOCATORS

    assert ALLOCATORS == CONTROL_ALLOCATORS


def test_compare_flies_both_allocators_side_by_side(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text('schema = 1\nname = "short"\ndescription = "2 s"\nduration_s = 2.0\n'
                    "[[setpoints]]\nt_s = 0.5\nz_m = 0.2\n")
    c = run_compare(scenario=path, out=tmp_path / "cmp", schemes=("12-input",), allocators=("pinv", "qp"))
    assert set(c.metrics) == {"12-input pinv", "12-input qp"}
    assert [m["allocator"] for m in c.metrics["12-input qp"]] == ["qp"]
    assert "12-input qp" in (tmp_path / "cmp" / "report.md").read_text()


def test_bad_allocator_names_are_bad_input(tmp_path, capsys):
    assert main(["compare", "--scenario", "hover", "--allocators", "pinv,lsq", "--fidelity", "design",
                 "--out", str(tmp_path / "c")]) == 2
    assert "unknown allocator 'lsq'" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()
    with pytest.raises(SystemExit) as exc:
        main(["fly", "--allocator", "lsq"])
    assert exc.value.code == 2
