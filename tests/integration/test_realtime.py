"""The real-time runtime (``twisttilt run``) and software in the loop over UDP (``twisttilt sim-vehicle``).

Every test here flies in real time, so all are in the slow tier and short (≤ 5 s of flight each).

The bounds, from measurement (2-core machine at a load of 7-9, ``tests`` run beside four other sessions):

- In process, the paced simulator is the offline loop with sleeps between ticks: its flight columns equal
  ``fly``'s bit for bit (the order of calls is the same; the joint-loop-rate split of the physics is exact).
- Over the link, with every command on time the vehicle applies tick k's command over the whole tick, as ``fly``
  does; the only arithmetic difference is the sensors' attitude quaternion, computed from R_WB (mat2quat) instead
  of read from MuJoCo's state: measured ≤ 1.2e-14 m / rad on roll (4 s) and hover (5 s). The bound asserted is 1e-9
  (five orders above the measurement, far below any physical effect). ``esc_duty`` is the one column that
  differs: the vehicle reports it in STATE, before tick k's command arrives, so it is the previous tick's (the
  test checks exactly that shift). A command that comes late (``link_late_commands``) or a STATE that does not
  (``link_state_timeouts``) makes the flights part ways from that tick on; the 1e-9 bound holds on every row
  before it. After it, the late command was applied one 500 Hz sub-tick (2 ms) late, so the vehicle flew the
  previous reference for 2 ms of a 10 ms tick; the closed loop absorbs that: measured 0.15 mm (y) and 0.005°
  (yaw) apart over the rest of a 4 s roll after one late command. The bound asserted over the whole flight is
  1 mm and 0.1° while at most 1 % of the commands are late.
- Without SCHED_FIFO at that load, 70 of 401 commands came late (the first at tick 1) and the flights were 5.3 mm
  (z) and 0.27° (roll) apart at most; asserted in that regime (more than 1 % late): 2 cm and 1°.
- Lateness: under SCHED_FIFO (``--priority``) 1 late command in 3 runs of 401 ticks before the vehicle's wait was
  measured from a late tick's STATE, 0 in 2 after (command latency p50 0.15 ms, p99 0.20-0.24 ms, max 0.31-0.54
  ms); the test allows 1 % where SCHED_FIFO is available and reports the count.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

import twisttilt
from twisttilt.link.runtime import RealtimeConfig, ScenarioReference, run_realtime
from twisttilt.scenarios import load_scenario, reference_trajectory
from twisttilt.sim.logschema import TIMING_COLUMNS, LogSchema
from twisttilt.sim.loop import RunConfig, fly, plant_for, scheme_controller

pytestmark = pytest.mark.slow

POSE_COLUMNS = ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad", "vx_m_s", "wz_rad_s", "x_meas_m",
                "yaw_meas_rad", "alpha_cmd_rad_1", "beta_cmd_rad_3", "omega_cmd_rad_s_2", "alpha_rad_4",
                "omega_rad_s_1", "uF_z_N", "utau_x_N_m", "applied_uF_z_N", "supply_V", "alpha_current_A_1")


def fifo_allowed() -> bool:
    """True when this process may use SCHED_FIFO (then the link tests run under it, as a lab would)."""
    try:
        before = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, before[0], before[1])
        return True
    except (PermissionError, OSError, AttributeError):
        return False


def _cli(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "twisttilt", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


@pytest.mark.parametrize("fidelity", ["design", "multibody"])
def test_the_paced_simulator_flies_the_offline_run_bit_for_bit(fidelity):
    vehicle = twisttilt.load_vehicle("twist-tilt-quad")
    scenario = load_scenario("roll")
    config = RunConfig(fidelity=fidelity)
    offline = fly(vehicle, scenario, config).log.to_frame()
    plant, scratch = (plant_for(config, scenario, vehicle, n=1, initial_poses=np.array(scenario.initial)[None],
                                nominal=vehicle) for _ in range(2))
    ref = ScenarioReference(reference_trajectory(scenario, dt_s=config.rates.control_dt_s))
    ticks = 150
    flight = run_realtime(plant, scheme_controller(vehicle, config), ref, config, arms=vehicle.arms, scratch=scratch,
                          realtime=RealtimeConfig(max_ticks=ticks))
    frame = flight.log.to_frame()
    assert flight.completed and len(frame) == ticks
    assert tuple(frame.columns) == flight.schema.realtime_columns()
    assert tuple(frame.columns[-len(TIMING_COLUMNS):]) == TIMING_COLUMNS
    for column in offline.columns:
        assert np.array_equal(frame[column].to_numpy(), offline[column].to_numpy()[:ticks], equal_nan=True), column
    # The schedule: tick k started jitter_s after t0 + k/100 s, never before; late_tick is jitter > 1 ms.
    jitter, wall = frame["jitter_s"].to_numpy(), frame["wall_s"].to_numpy()
    assert (jitter >= 0).all()
    np.testing.assert_allclose(wall - jitter, np.arange(ticks) * 0.01, atol=1e-9)
    assert np.array_equal(frame["late_tick"].to_numpy(), jitter > 0.001)
    assert flight.timing.ticks == ticks and flight.timing.late_ticks == int((jitter > 0.001).sum())
    period = frame["loop_period_s"].to_numpy()
    assert np.isnan(period[0]) and np.allclose(period[1:], np.diff(wall), atol=1e-12)
    if fidelity == "multibody":  # 500 Hz sub-ticks paced inside each tick but the last
        assert flight.inner_timing.ticks == 5 * (ticks - 1)
        assert np.isfinite(frame["inner_jitter_max_s"].to_numpy()[:-1]).all()
    # a reader of the log finds the same arms, joints and extras (the timing columns are not plant signals)
    schema = LogSchema.from_columns(frame.columns)
    assert schema.arm_joints == flight.schema.arm_joints and set(schema.extras) == set(flight.schema.extras)


def test_sigterm_stops_the_run_and_its_log_is_written(tmp_path):
    out = tmp_path / "run"
    proc = _cli("run", "--scenario", "hover", "--fidelity", "design", "--out", str(out))
    log = out / "log.parquet"
    time.sleep(6.0)  # start-up (imports, warm-up) and a few seconds of the 20 s flight
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "stopped by a signal" in stdout
    run = json.loads((out / "run.json").read_text())
    assert run["stopped"] and not run["completed"]
    frame = pd.read_parquet(log)
    assert 0 < len(frame) == run["ticks"] < 2001
    assert np.allclose(frame["time_s"], np.arange(len(frame)) * 0.01)
    assert not list(out.glob(".*.tmp"))  # atomic: no torso left
    timing = json.loads((out / "timing.json").read_text())
    assert timing["high_level"]["ticks"] == len(frame)


def _start_sim_vehicle(tmp_path, *args: str) -> tuple[subprocess.Popen, int]:
    proc = _cli("sim-vehicle", "--port", "0", "--stats", str(tmp_path / "sim.json"), *args)
    line = proc.stdout.readline()
    assert line.startswith("listening on 127.0.0.1:"), (line, proc.stderr.read() if proc.poll() else "")
    return proc, int(line.rsplit(":", 1)[1])


def test_a_flight_over_the_udp_link_matches_the_offline_flight(tmp_path):
    """sim-vehicle (multibody, its sensors) + run --link, roll for 4 s, against ``fly``: see the module doc."""
    priority = ("--priority", "10") if fifo_allowed() else ()
    sim, port = _start_sim_vehicle(tmp_path, "--scenario", "roll", *priority)
    try:
        out = tmp_path / "link"
        run = _cli("run", "--scenario", "roll", "--duration", "4", "--link", f"127.0.0.1:{port}", "--out", str(out),
                   *priority)
        _, stderr = run.communicate(timeout=120)
        assert run.returncode == 0, stderr
        sim.communicate(timeout=30)
    finally:
        sim.kill()
    assert sim.returncode == 0
    frame = pd.read_parquet(out / "log.parquet")
    offline = fly(twisttilt.load_vehicle("twist-tilt-quad"), load_scenario("roll"),
                  RunConfig(fidelity="multibody")).log.to_frame()
    assert len(frame) == 401
    offline = offline.iloc[:401]
    stats = json.loads((tmp_path / "sim.json").read_text())
    timing = json.loads((out / "timing.json").read_text())
    assert stats["malformed"] == 0 and timing["link"]["malformed"] == 0 and stats["commands"] == 401
    disturbed = (frame["link_late_commands"] > 0) | (frame["link_state_timeouts"] > 0)
    good = int(np.argmax(disturbed.to_numpy())) if disturbed.any() else len(frame)
    if priority:
        assert stats["late_commands"] <= 4, f"{stats['late_commands']} of 401 commands late under SCHED_FIFO"
    assert good > 0
    for column in POSE_COLUMNS:
        np.testing.assert_allclose(frame[column][:good], offline[column][:good], rtol=0, atol=1e-9, err_msg=column)
    few = stats["late_commands"] <= 4 and timing["link"]["state_timeouts"] == 0
    # few late commands: 1 mm and 0.1°; many (no SCHED_FIFO on a loaded machine): 2 cm and 1° (see the module doc)
    atol_m, atol_deg = (1e-3, 0.1) if few else (0.02, 1.0)
    for column in ("x_m", "y_m", "z_m"):
        np.testing.assert_allclose(frame[column], offline[column], rtol=0, atol=atol_m, err_msg=column)
    for column in ("roll_rad", "pitch_rad", "yaw_rad"):
        np.testing.assert_allclose(frame[column], offline[column], rtol=0, atol=np.radians(atol_deg), err_msg=column)
    duty = frame["esc_duty_1"].to_numpy()  # reported before tick k's command: the previous tick's duty
    np.testing.assert_allclose(duty[1:good], offline["esc_duty_1"].to_numpy()[:good - 1], rtol=0, atol=1e-12)
    # the network: one-way latency runtime → vehicle, measured on one monotonic clock
    lat = stats["command_latency_s"]
    assert 0 < lat["p50"] <= lat["p99"] <= lat["max"] < 0.01
    print(f"command latency p50/p99/max {lat['p50'] * 1e3:.3f}/{lat['p99'] * 1e3:.3f}/{lat['max'] * 1e3:.3f} ms; "
          f"pose age p50 {timing['pose_age_s']['p50'] * 1e3:.3f} ms; late commands {stats['late_commands']}; "
          f"rows equal to 1e-9: {good} of {len(frame)}")


def test_run_flies_on_a_mocap_pose_stream(tmp_path):
    """``run --mocap``: the controller's measurement is the MAVLink ODOMETRY stream (a generated pose, not the
    simulator's sensors): the log's measured columns are the streamed pose, converted from NED/FRD."""
    import socket
    import threading

    pytest.importorskip("pymavlink")
    from twisttilt.link.frames import ned_from_w, q_ned_frd
    from twisttilt.link.mocap import mavlink
    from twisttilt.rotations import euler_zyx2mat

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "twisttilt", "run", "--scenario", "hover", "--mocap",
                             "127.0.0.1:0", "--duration", "1.5", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.startswith("mocap pose source on 127.0.0.1:"), (line, proc.stderr.read() if proc.poll() else "")
    port = int(line.rsplit(":", 1)[1])
    p_W, rpy = np.array([0.01, 0.02, 0.0]), np.array([0.0, 0.0, 0.05])  # on the platform, yawed 0.05 rad
    stop = threading.Event()

    def stream() -> None:
        mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=197)
        q = list(q_ned_frd(euler_zyx2mat(rpy)))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            k = 0
            while not stop.is_set():
                msg = mav.odometry_encode(k * 10_000, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                          *ned_from_w(p_W), q, 0, 0, 0, 0, 0, 0, [float("nan")] * 21,
                                          [float("nan")] * 21)
                s.sendto(msg.pack(mav), ("127.0.0.1", port))
                k += 1
                time.sleep(0.01)

    thread = threading.Thread(target=stream, daemon=True)
    thread.start()
    try:
        proc.communicate(timeout=120)
    finally:
        stop.set()
        thread.join()
    doc = json.loads((out / "run.json").read_text())
    assert doc["mocap"]["used"] > 50 and not doc["mocap"]["refused"]
    frame = pd.read_parquet(out / "log.parquet")
    fed = frame[frame["pose_age_s"] < 0.05]  # ticks after the first sample arrived
    assert len(fed) > 0.8 * len(frame)
    np.testing.assert_allclose(fed[["x_meas_m", "y_meas_m", "z_meas_m"]].to_numpy(), np.tile(p_W, (len(fed), 1)),
                               atol=1e-7)
    np.testing.assert_allclose(fed["yaw_meas_rad"].to_numpy(), 0.05, atol=1e-6)
