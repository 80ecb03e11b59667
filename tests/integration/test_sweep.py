"""Monte Carlo sweeps: seeds that depend only on (root, i), serial ≡ two-worker Dask to the bit, failures kept."""

import json
import operator
import signal
import sqlite3
import subprocess
import sys
import time
import urllib.parse

import numpy as np
import pandas as pd
import psutil
import pytest

from twisttilt.app.cli import main
from twisttilt.errors import InputError
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly
from twisttilt.studies.engine import NONDETERMINISTIC_COLUMNS, dask_client, run_tasks
from twisttilt.studies.sweep import SWEEP_FILES, SweepTask, run_seeds, run_sweep, sweep_run, sweep_table
from twisttilt.vehicle.variations import draw_variations, parse_variations, varied_vehicle

SHORT = ('schema = 1\nname = "short"\ndescription = "test"\nduration_s = {d}\n[slew]\nposition_m_s = 0.2\n'
         '[[setpoints]]\nt_s = 0.2\nx_m = 0.1\nz_m = 0.2\n')
SHOVE = ('schema = 1\nname = "shove"\ndescription = "diverges"\nduration_s = 3.0\n'
         '[[disturbances]]\nt_start_s = 0.5\nforce_N = [1000.0, 0.0, 0.0]\n')


def _default_sigint() -> None:
    """In the child, before exec: SIGINT back to its default (Python then installs KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    def make(duration_s: float):
        p = tmp_path_factory.mktemp("scen") / f"short-{duration_s}.toml"
        p.write_text(SHORT.format(d=duration_s))
        return load_scenario(p)
    return make


def _task(vehicle, scenario, fidelity="design", specs=("mass=±5%", "cp=±3%", "com_x=±5mm"), root=11):
    return SweepTask(vehicle=vehicle, scenario=scenario, config=RunConfig(fidelity=fidelity),
                     variations=parse_variations(specs), root_seed=root)


def _same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a.drop(columns=list(NONDETERMINISTIC_COLUMNS)),
                                  b.drop(columns=list(NONDETERMINISTIC_COLUMNS)), check_exact=True)


def test_run_seeds_are_the_spawned_children_of_the_root_sequence():
    children = np.random.SeedSequence(5).spawn(6)
    for i, child in enumerate(children):
        draw, noise = run_seeds(5, i)
        d_ref, n_ref = child.spawn(2)
        np.testing.assert_array_equal(draw.generate_state(4), d_ref.generate_state(4))
        assert noise == int(n_ref.generate_state(1, np.uint32)[0])
    assert len({run_seeds(5, i)[1] for i in range(50)}) == 50


def test_a_run_is_the_fly_of_its_drawn_plant_with_its_noise_seed(vehicle, short):
    """Cross-check of the row against a direct fly(): the sweep changes nothing but the plant and the seed."""
    task = _task(vehicle, short(2.0))
    row = sweep_run(task, 3)
    draw, noise = run_seeds(11, 3)
    drawn = draw_variations(task.variations, np.random.default_rng(draw))
    assert {k: row[k] for k in drawn} == drawn and row["noise_seed"] == noise
    f = fly(vehicle, task.scenario, RunConfig(seed=noise),
            plant_vehicle=varied_vehicle(vehicle, task.variations, drawn)).log.to_frame()
    e = f["x_m"] - f["x_ref_m"]
    assert row["rms_x_m"] == float(np.sqrt(np.mean(e.to_numpy() ** 2)))
    assert row["completed"] and row["failure"] is None and row["sim_s"] == 2.0


def test_the_first_runs_of_a_larger_sweep_are_the_smaller_sweep(vehicle, short):
    task = _task(vehicle, short(1.0))
    _same(sweep_table(task, 3), sweep_table(task, 5).iloc[:3])


@pytest.mark.slow
def test_two_worker_dask_cluster_gives_the_serial_table_bit_for_bit(vehicle, short):
    design = _task(vehicle, short(2.0))
    multibody = _task(vehicle, short(0.5), fidelity="multibody",
                      specs=("mass=±5%", "supply_V=±5%", "sensor_noise=±50%", "joint_friction=±20%"))
    serial = {"design": sweep_table(design, 6), "multibody": sweep_table(multibody, 2)}
    with dask_client(workers=2) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        # The dashboard listens on loopback only: read from this process's own sockets, no traffic sent.
        port = urllib.parse.urlsplit(client.dashboard_link).port
        listening = [c.laddr for c in psutil.Process().net_connections(kind="inet")
                     if c.status == psutil.CONN_LISTEN and c.laddr.port == port]
        assert listening and all(a.ip == "127.0.0.1" for a in listening), listening
        on_dask = {"design": sweep_table(design, 6, client=client),
                   "multibody": sweep_table(multibody, 2, client=client)}
        # A task whose future fails (here a ZeroDivisionError on the worker) becomes a row, not a gap.
        lost = run_tasks(operator.truediv, [(1, 2), (1, 0)], client=client,
                         on_error=lambda a, e: {"failed": f"{type(e).__name__}"})
    for k in serial:
        _same(serial[k], on_dask[k])
        assert serial[k]["completed"].all()
    assert lost == [0.5, {"failed": "ZeroDivisionError"}]
    # The multibody runs really differ in noise and plant, and report their charge.
    mb = serial["multibody"]
    assert mb["noise_seed"].nunique() == 2 and mb["rms_x_m"].nunique() == 2 and (mb["charge_total_As"] > 0).all()


def test_failed_runs_are_rows_with_their_reason(vehicle, short, tmp_path):
    p = tmp_path / "shove.toml"
    p.write_text(SHOVE)
    diverged = sweep_table(_task(vehicle, load_scenario(p), specs=("mass=±1%",)), 2)
    assert (~diverged["completed"]).all()
    assert diverged["failure"].str.contains("lost tracking at t = ").all()  # the position, 1 s after the shove
    assert (diverged["sim_s"] < 3.0).all() and diverged["rms_x_m"].notna().all()  # metrics of what was flown
    # A draw that makes an impossible vehicle (a negative supply voltage) fails that run, with why, and no other.
    table = sweep_table(_task(vehicle, short(0.5), specs=("supply_V=±40V",)), 6)
    bad = table["supply_V_offset_V"] <= -24.0
    assert bad.any() and (~bad).any()
    assert table.loc[bad, "failure"].str.startswith("error: VariationError: supply_V drew").all()
    assert table.loc[~bad, "completed"].all() and table.loc[bad, "rms_x_m"].isna().all()


def test_run_sweep_writes_the_table_the_record_and_the_plots(vehicle, short, tmp_path):
    out = tmp_path / "sweep"
    o = run_sweep(scenario=short(1.0), runs=4, vary=["mass=±5%", "com_y=±3mm"], out=out, fidelity="design",
                  vehicle=vehicle, root_seed=2, workers=0, command="twisttilt sweep …")
    for name in SWEEP_FILES:
        assert (out / name).stat().st_size > 0, name
    back = pd.read_parquet(out / "runs.parquet")
    _same(back, o.table)
    assert list(back["index"]) == [0, 1, 2, 3]
    assert {"mass_factor", "com_y_offset_m", "completed", "failure", "rms_yaw_deg", "max_z_m",
            "rms_position_cm", "charge_total_As", "noise_seed", "wall_s"} <= set(back.columns)
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["root_seed"] == 2 and doc["runs"] == 4 and doc["completed"] == 4 and doc["failures"] == {}
    assert [v["spec"] for v in doc["variations"]] == ["mass=±5%", "com_y=±3mm"]
    assert doc["variations"][1]["half_width"] == pytest.approx(0.003) and doc["gains"] == {"preset": "default"}
    assert doc["scheduler"].startswith("serial") and doc["package_version"] and doc["command"]


def test_sweep_cli_runs_and_rejects_bad_specs_with_exit_2(tmp_path, capsys):
    scen = tmp_path / "s.toml"
    scen.write_text(SHORT.format(d=0.5))
    out = tmp_path / "o"
    assert main(["sweep", "--scenario", str(scen), "--runs", "2", "--vary", "mass=±5%", "--fidelity", "design",
                 "--workers", "0", "--out", str(out)]) == 0
    assert "2 runs, 2 completed, 0 failed" in capsys.readouterr().out
    assert json.loads((out / "sweep.json").read_text())["command"].startswith("twisttilt sweep --scenario")
    assert main(["sweep", "--scenario", str(scen), "--runs", "2", "--vary", "com_x=±5%", "--out",
                 str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "'com_x=±5%'" in err and "±Xmm" in err and not (tmp_path / "x").exists()
    assert main(["sweep", "--scenario", str(scen), "--runs", "2", "--duration", "9", "--out", str(tmp_path / "x")]) == 2
    assert "--duration 9.0 s: expected a value in (0, 0.5] s" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- durable sweeps


def _rows_stored(path) -> int:
    if not path.exists():
        return 0
    try:
        # A short busy timeout: a poll that waits on the writer's lock for seconds let a fast sweep finish all its
        # runs before the SIGINT (exit 0, not 130); busy now reads as "not yet", and the loop polls again.
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=0.05) as db:
            return db.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
    except sqlite3.OperationalError:  # the store is being created, or the writer holds it this instant
        return 0


def _interrupt_and_resume(tmp_path, workers: int, stop_after: int, runs: int = 40):
    """Run the CLI sweep in a subprocess, SIGINT it once ``stop_after`` rows are stored, then resume it; return
    (exit code, stderr, rows stored at the stop, the resumed table, the exit code of the resume)."""
    scen = tmp_path / "s.toml"
    # 4 s runs (~0.2 s each on the design model): with 0.5 s ones a quiet machine finished all 40 before the SIGINT
    # landed, and the test read exit 0 instead of 130.
    scen.write_text(SHORT.format(d=4.0))
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "twisttilt", "sweep", "--scenario", str(scen), "--runs", str(runs),
           "--vary", "mass=±5%", "--vary", "com_x=±5mm", "--fidelity", "design", "--seed", "4",
           "--workers", str(workers), "--out", str(out)]
    # The child gets SIGINT's default disposition, as a terminal's command does: some earlier test of the suite
    # leaves SIGINT ignored in this process, and an ignored SIGINT is inherited (the sweep then ran to its end).
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)
    deadline = time.monotonic() + 300
    while _rows_stored(out / "runs.sqlite") < stop_after and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    stored = _rows_stored(out / "runs.sqlite")
    resume = subprocess.run([sys.executable, "-m", "twisttilt", "sweep", "--resume", str(out), "--workers",
                             str(workers)], capture_output=True, text=True, timeout=600)
    return proc.returncode, err, stored, out, resume


@pytest.mark.parametrize("stop_after", [int(np.random.default_rng(14).integers(3, 30))])
def test_an_interrupted_serial_sweep_keeps_its_runs_and_resumes_to_the_same_table(vehicle, tmp_path, stop_after):
    """SIGINT at a random point of a 40-run sweep: exit 130 with one line, every finished run on disk, nothing
    else written; --resume flies the rest and gives the uninterrupted table bit for bit."""
    code, err, stored, out, resume = _interrupt_and_resume(tmp_path, 0, stop_after)
    assert code == 130, err
    lines = err.strip().splitlines()
    assert lines[-1].startswith("twisttilt: interrupted after ") and "--resume" in lines[-1] and "Traceback" not in err
    assert stop_after <= stored < 40
    assert resume.returncode == 0, resume.stderr
    task = SweepTask(vehicle=vehicle, scenario=load_scenario(tmp_path / "s.toml"), config=RunConfig(),
                     variations=parse_variations(["mass=±5%", "com_x=±5mm"]), root_seed=4)
    _same(pd.read_parquet(out / "runs.parquet"), sweep_table(task, 40))
    assert json.loads((out / "sweep.json").read_text())["flown_now"] == 40 - stored


@pytest.mark.slow
def test_an_interrupted_dask_sweep_keeps_its_runs_and_resumes_to_the_same_table(vehicle, tmp_path):
    code, err, stored, out, resume = _interrupt_and_resume(tmp_path, 2, 12)
    assert code == 130, err
    assert 12 <= stored < 40 and "Traceback" not in err
    assert resume.returncode == 0, resume.stderr
    task = SweepTask(vehicle=vehicle, scenario=load_scenario(tmp_path / "s.toml"), config=RunConfig(),
                     variations=parse_variations(["mass=±5%", "com_x=±5mm"]), root_seed=4)
    _same(pd.read_parquet(out / "runs.parquet"), sweep_table(task, 40))


def test_a_bad_out_is_refused_before_any_run_and_nothing_is_mixed(vehicle, short, tmp_path, capsys):
    used = tmp_path / "used"
    used.mkdir()
    (used / "tracking.png").write_bytes(b"another run's plot")
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out, expected in ((used, "the folder is not empty"), (a_file, "it is a file"),
                          (a_file / "below", "cannot write there")):
        with pytest.raises(InputError, match=expected):
            run_sweep(scenario=short(0.5), runs=3, out=out, fidelity="design", vehicle=vehicle, workers=0)
    assert sorted(p.name for p in used.iterdir()) == ["tracking.png"]
    # A finished sweep's folder is not overwritten either; the message says how to finish an interrupted one.
    done = tmp_path / "done"
    run_sweep(scenario=short(0.5), runs=2, out=done, fidelity="design", vehicle=vehicle, workers=0)
    assert main(["sweep", "--scenario", str(tmp_path / "none.toml"), "--runs", "2", "--out", str(done)]) == 2
    assert main(["sweep", "--runs", "2", "--fidelity", "design", "--workers", "0", "--out", str(done)]) == 2
    assert f"--resume {done}" in capsys.readouterr().err
    # Resuming a finished sweep flies nothing and writes the same table.
    before = pd.read_parquet(done / "runs.parquet")
    assert main(["sweep", "--resume", str(done), "--workers", "0"]) == 0
    _same(pd.read_parquet(done / "runs.parquet"), before)
    assert json.loads((done / "sweep.json").read_text())["flown_now"] == 0
    assert main(["sweep", "--resume", str(used)]) == 2
    assert "no runs.sqlite there" in capsys.readouterr().err


def test_draws_the_vehicle_file_could_not_hold_are_refused_before_any_run(vehicle, short, tmp_path):
    """--vary bounds agree with the vehicle loader's: a centre of mass beyond ±2 m (issue 14: com_x=±1e9m flew
    870 km off centre, "completed") or a supply at or below 0 V is bad input, before anything runs or is written."""
    for spec, expected in (("com_x=±1e9m", r"centre of mass of 1e\+09 m along x"), ("com_z=±2.5m", "allows ±2 m"),
                           ("supply_V=±40V", "supply of -16 V")):
        with pytest.raises(InputError, match=expected):
            run_sweep(scenario=short(0.5), runs=2, vary=[spec], out=tmp_path / "o", fidelity="design",
                      vehicle=vehicle, workers=0)
        assert not (tmp_path / "o").exists()


def test_interrupts_are_held_through_bookkeeping_and_raised_after_it():
    """A SIGINT inside :func:`interrupts_deferred` waits for the block's end (the block finishes its work), then
    raises KeyboardInterrupt; the handlers in force before are back."""
    import os

    from twisttilt.studies.sweep import interrupts_deferred

    before = signal.getsignal(signal.SIGINT)
    done = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
            done.append(True)  # not cut short
    assert done == [True] and signal.getsignal(signal.SIGINT) is before
    with interrupts_deferred():
        pass  # nothing caught: nothing raised
