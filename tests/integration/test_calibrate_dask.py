"""``twisttilt calibrate`` on the project's Dask engine (issue 17): a trial's flights on a two-worker local cluster
give the serial answer bit for bit, and a study on two workers finishes, writes its trials and its hardware file."""

import json

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("optuna")

from twisttilt.models import hardware as hwm
from twisttilt.studies import calibrate
from twisttilt.studies.engine import dask_client, run_tasks


@pytest.mark.slow
def test_calibration_trials_on_two_workers_match_the_serial_ones(tmp_path):
    params = calibrate.shipped_params()
    tasks = [(params, scheme, 0, "implicitfast", ("xy_alone_cm",), "dissertation")
             for scheme in ("6-input", "12-input")]

    def lost(args, exc):
        return {"failure": repr(exc)}

    serial = run_tasks(calibrate.calibration_run, tasks, on_error=lost)
    with dask_client(workers=2) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        on_dask = run_tasks(calibrate.calibration_run, tasks, client=client, on_error=lost)
    assert on_dask == serial
    assert all(r["completed"] and r["xy_alone_cm"] > 0 for r in serial)


@pytest.mark.slow
def test_a_study_on_two_workers_finishes_and_writes_its_file(tmp_path, monkeypatch):
    # hover only (the cheapest flight), so the study's machinery is what is tested: ask, two-worker batches, tell,
    # the trial log, the held-out flight of the unfitted row and the written file (the patches hold in this
    # process, which picks the targets; the workers cost the rows they are sent with the real TARGETS)
    monkeypatch.setitem(calibrate.FIT_MODES, "hover-only", ("xy_alone_cm",))
    monkeypatch.setattr(calibrate, "TARGETS", {"xy_alone_cm": 5.0, "yaw_alone_deg": 5.0})
    out = calibrate.run_calibration(tmp_path / "cal", trials=2, workers=2, schemes=("12-input",), fit="hover-only")
    assert [r["number"] for r in out.trials] == [0, 1]
    logged = [json.loads(line) for line in (tmp_path / "cal" / "trials.jsonl").read_text().splitlines()]
    assert [r["number"] for r in logged] == [0, 1]
    assert out.best["held_out"]["12-input"]["yaw_alone_deg"] > 0  # predicted, not fitted
    hw = hwm.load_hardware(out.path)
    assert hw.provenance["frame_flex.stiffness_N_m_rad"].startswith("fitted to section 6.4")
