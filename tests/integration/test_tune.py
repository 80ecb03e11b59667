"""Gain tuning: the search space contains Table 5.1, trial 0 is Table 5.1, the study is reproducible and the
same on Dask as serially, and tune → fly --gains → compare --tuned works end to end."""

import json
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from twisttilt.app.cli import main
from twisttilt.control.gains import load_gains
from twisttilt.control.laws import HighLevelGains
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig
from twisttilt.studies.engine import FAILURE_COST, flight_row, tracking_cost
from twisttilt.studies.tune import SEARCH_SPACE, gains_from_params, run_tune, table_5_1_params, tune_seeds

SHORT = ('schema = 1\nname = "short"\ndescription = "test"\nduration_s = 3.0\n[slew]\nposition_m_s = 0.2\n'
         'yaw_rad_s = 0.15\n[[setpoints]]\nt_s = 0.2\nx_m = 0.1\nz_m = 0.2\nyaw_deg = 10.0\n')


def _default_sigint() -> None:
    """In the child, before exec: SIGINT back to its default (Python then installs KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def scen(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text(SHORT)
    return p


def test_table_5_1_is_inside_the_search_space_and_its_parameters_give_it_back():
    t = HighLevelGains.table_5_1()
    g = gains_from_params(table_5_1_params())
    for law in ("position", "attitude"):
        for term in ("kp", "ki", "kd", "integral_limit"):
            np.testing.assert_array_equal(getattr(getattr(g, law), term), getattr(getattr(t, law), term))
    for r in SEARCH_SPACE:
        assert r.low < r.nominal < r.high
    yaw_kd = next(r for r in SEARCH_SPACE if r.name == "att_kd_yaw")
    # Critical yaw damping with Table 5.1's K_R = 5 and I_zz ≈ 1.1 kg·m² needs K_Ω ≈ 2√(5·1.1) ≈ 4.7: inside.
    assert yaw_kd.low < 2 * np.sqrt(5 * 1.1) < yaw_kd.high


@pytest.mark.parametrize("scheme", ["12-input", "6-input"])
def test_a_base_preset_is_inside_its_search_space_and_its_parameters_give_it_back(scheme):
    """tune --gains default: the search is centred on the default preset, whose untuned terms (attitude integral,
    integral limits, the 6-input yaw rate filter) the trials keep."""
    from twisttilt.studies.tune import base_params, search_space

    base = HighLevelGains.default(scheme)
    g = gains_from_params(base_params(base), base)
    for law in ("position", "attitude"):
        for term in ("kp", "ki", "kd", "integral_limit", "rate_filter_s"):
            np.testing.assert_array_equal(getattr(getattr(g, law), term), getattr(getattr(base, law), term))
    for r in search_space(base):
        assert r.low < r.nominal < r.high


def test_tuning_seeds_are_reproducible_and_not_the_compare_seeds():
    assert tune_seeds(0, 3) == tune_seeds(0, 3) and tune_seeds(0, 2) == tune_seeds(0, 3)[:2]
    assert not set(tune_seeds(0, 3)) & {0, 1, 2} and tune_seeds(1, 3) != tune_seeds(0, 3)


def test_the_cost_is_rms_position_cm_plus_rms_attitude_deg_and_failure_is_penalised(vehicle, scen):
    row = flight_row(vehicle, load_scenario(scen), RunConfig())
    assert tracking_cost(row) == row["rms_position_cm"] + row["rms_attitude_deg"]
    assert tracking_cost(row | {"completed": False}) == FAILURE_COST


@pytest.mark.slow
def test_a_study_starts_at_table_5_1_is_reproducible_and_does_not_depend_on_the_workers(vehicle, scen, tmp_path):
    kw = dict(controller="6-input", trials=5, scenario=scen, duration_s=None, seeds=2, fidelity="design",
              vehicle=vehicle, batch=2, root_seed=4)
    a = run_tune(out=tmp_path / "a", workers=0, **kw)
    b = run_tune(out=tmp_path / "b", workers=2, **kw)
    pd.testing.assert_frame_equal(a.trials, b.trials, check_exact=True)
    assert len(a.trials) == 5 and list(a.trials["number"]) == [0, 1, 2, 3, 4]
    # Trial 0 is Table 5.1: its value is the cost of flying Table 5.1 directly.
    direct = tracking_cost(flight_row(vehicle, load_scenario(scen),
                                      RunConfig(scheme="6-input", gains=HighLevelGains.table_5_1())))
    assert a.baseline_value == direct == a.trials["value"].iloc[0]
    assert a.best_value == a.trials["value"].min() <= a.baseline_value
    # The gain file holds the best trial's gains and says where they came from.
    g = load_gains(a.gains_path)
    best = a.trials.loc[a.trials["value"].idxmin()]
    assert g.controller == "6-input" and g.provenance["best_trial"] == int(best["number"])
    assert g.gains.attitude.kd[2] == best["param_att_kd_yaw"] and g.gains.position.kp[0] == best["param_pos_kp_xy"]
    assert g.provenance["objective"] == a.best_value and g.provenance["seeds"] == tune_seeds(4, 2)
    for f in a.files:
        assert f.stat().st_size > 0
    doc = json.loads((tmp_path / "a" / "6-input-tune.json").read_text())
    assert doc["trials"] == 5 and doc["batch"] == 2 and len(doc["search_space"]) == len(SEARCH_SPACE)


def test_tune_then_fly_gains_then_compare_tuned_on_the_command_line(scen, tmp_path, capsys):
    d = tmp_path / "tuned"
    for c in ("12-input", "6-input"):
        assert main(["tune", "--controller", c, "--scenario", str(scen), "--trials", "2", "--seeds", "1",
                     "--duration", "2", "--fidelity", "design", "--workers", "0", "--out", str(d)]) == 0
    printed = capsys.readouterr().out
    assert "Table 5.1:" in printed and f"compare --tuned {d}" in printed
    assert main(["fly", "--scenario", str(scen), "--fidelity", "design", "--controller", "6-input",
                 "--gains", str(d / "6-input.toml"), "--out", str(tmp_path / "fly")]) == 0
    assert main(["compare", "--scenario", str(scen), "--fidelity", "design", "--tuned", str(d),
                 "--out", str(tmp_path / "cmp")]) == 0
    assert "each at its own tuned gains" in (tmp_path / "cmp" / "report.md").read_text()
    assert main(["tune", "--controller", "6-input", "--scenario", str(scen), "--duration", "5", "--out",
                 str(tmp_path / "x")]) == 2
    assert "--duration 5.0 s: expected a value in (0, 3] s" in capsys.readouterr().err


def test_an_interrupted_tune_keeps_its_trials_and_resumes_to_the_full_study(scen, tmp_path):
    """SIGINT while a 12-trial study runs: exit 130 with one line, every told trial stored; --resume keeps them as
    they were, flies the rest, and writes the gain file of the best of all; a used folder is refused."""
    out = tmp_path / "tune"
    cmd = [sys.executable, "-m", "twisttilt", "tune", "--controller", "6-input", "--scenario", str(scen),
           "--fidelity", "design", "--trials", "12", "--batch", "2", "--seeds", "1", "--duration", "3",
           "--workers", "0", "--out", str(out)]
    # The child gets SIGINT's default disposition, as a terminal's command does: some earlier test of the suite
    # leaves SIGINT ignored in this process, and an ignored SIGINT is inherited (the sweep then ran to its end).
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)
    store = out / "6-input-trials.sqlite"

    def stored() -> list:
        if not store.exists():
            return []
        try:
            # A short busy timeout (as the sweep test's): a poll waiting seconds on the writer's lock let the study
            # finish before the SIGINT; busy reads as "not yet" and the loop polls again.
            with sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=0.05) as db:
                return db.execute("SELECT idx, row FROM runs ORDER BY idx").fetchall()
        except sqlite3.OperationalError:
            return []

    deadline = time.monotonic() + 300
    while len(stored()) < 4 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith("twisttilt: interrupted after ") and "Traceback" not in err
    kept = stored()
    assert 4 <= len(kept) < 12
    # The folder is this scheme's now: a new tune of it is refused; the other scheme may share the folder.
    assert main([*cmd[3:-1], str(out)]) == 2
    resumed = subprocess.run([sys.executable, "-m", "twisttilt", "tune", "--controller", "6-input", "--resume",
                              str(out), "--workers", "0"], capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    after = stored()
    assert len(after) == 12 and set(kept) <= set(after)  # each kept trial's row unchanged
    table = pd.read_parquet(out / "6-input-study.parquet")
    assert len(table) == 12 and table["value"].min() == load_gains(out / "6-input.toml").provenance["objective"]
    assert (table["value"] > 0).all()
