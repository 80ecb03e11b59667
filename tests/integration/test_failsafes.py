"""Fault injection on the runtime's MAVLink endpoint: the pose stream stopped for 0.2 s (rides through) and for 1 s
(holds, then lands), the ground station gone silent (lands), and 10,000 malformed datagrams at the vehicle link and
at the MAVLink port (counted, dropped, the flight goes on). Each failsafe is a structured event in run.json and a
STATUSTEXT.

Timing bound of the link-loss landing, from its parts: ``link_lost_s`` (2 s) after the last datagram the endpoint
lands; the reference descends 0.15 m at 0.1 m/s (1.5 s), the vehicle follows with the position loop's lag and the
landing counts once it has been within 2 cm and 5 cm/s of home for 1 s: 2 + 1.5 + 1 = 4.5 s plus the settling
(measured 4.85 and 5.00 s from the last datagram; 4.0 s once when timed from a moment after the last heartbeat,
which the test now sends itself). Asserted: disarmed more than 4.5 s and less than 8 s after the last datagram.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from test_mavlink import A, Client
from test_realtime import fifo_allowed

pytestmark = pytest.mark.slow


def _popen(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "twisttilt", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _port(proc: subprocess.Popen, prefix: str) -> int:
    line = proc.stdout.readline()
    assert line.startswith(prefix), (line, proc.stderr.read() if proc.poll() is not None else "")
    return int(line.rsplit(":", 1)[1])


def _flood(port: int, count: int = 10_000, seed: int = 0) -> None:
    """Send ``count`` malformed datagrams to 127.0.0.1:``port``: random bytes, some with a valid-looking start."""
    rng = np.random.default_rng(seed)
    heads = (b"", b"TT\x01\x05", b"TT\x01\x04", b"\xfd", b"\xfe", b"\xfd\x09\x00\x00")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(count):
            body = rng.integers(0, 256, size=int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
            s.sendto(heads[i % len(heads)] + body, ("127.0.0.1", port))
            if i % 500 == 499:
                time.sleep(0.002)  # 10,000 in about 0.1 s: a flood the loop must ride through, not a buffer test


def in_order(items, expected) -> bool:
    """True when ``expected`` appears in ``items`` in this order (others may come between)."""
    it = iter(items)
    return all(any(x == e for x in it) for e in expected)


def _takeoff(c: Client, height_m: float) -> None:
    c.wait(lambda m: m.get_type() == "HEARTBEAT", 60, "HEARTBEAT")
    assert c.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A.MAV_RESULT_ACCEPTED
    assert c.command(A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height_m) == A.MAV_RESULT_ACCEPTED
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 3, 15, "OFFBOARD after take-off")


def _finish(proc: subprocess.Popen, out) -> dict:
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    return json.loads((out / "run.json").read_text())


def test_pose_outages_ride_through_or_land_and_a_flood_at_the_link_is_dropped(tmp_path):
    priority = ("--priority", "10") if fifo_allowed() else ()
    sim = _popen("sim-vehicle", "--scenario", "hover", "--port", "0", "--duration", "40", "--pose-outage",
                 "12+0.2,17+1.0", "--stats", str(tmp_path / "sim.json"), *priority)
    out = tmp_path / "run"
    run = None
    try:
        sim_port = _port(sim, "listening on 127.0.0.1:")
        run = _popen("run", "--scenario", "hover", "--link", f"127.0.0.1:{sim_port}", "--mavlink", "127.0.0.1:0",
                     "--duration", "40", "--gains", "default", "--out", str(out), *priority)
        c = Client(_port(run, "mavlink endpoint on 127.0.0.1:"))
        _takeoff(c, 0.2)
        flood = threading.Thread(target=_flood, args=(sim_port,))  # the ground station keeps its heartbeats
        flood.start()
        # the 0.2 s outage at 12 s: holds, the pose comes back, still offboard
        c.wait_text("pose stale", timeout_s=15)
        flood.join()
        c.wait_text("pose fresh again", timeout_s=3)
        c.wait(lambda m: m.get_type() == "HEARTBEAT", 2, "HEARTBEAT")
        assert c.latest["HEARTBEAT"].custom_mode == 3 and not any("landing" in t for t in c.texts)
        assert abs(c.position_ned()[2] + 0.2) < 0.02
        # the 1 s outage at 17 s: holds, lands after 0.3 s more, disarms once landed
        c.wait_text("pose lost", timeout_s=10)
        c.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED, 15,
               "a disarmed HEARTBEAT after the pose-loss landing")
        assert abs(c.position_ned()[2]) < 0.03
    finally:
        doc = _finish(run, out) if run is not None else None
        sim.communicate(timeout=30)
        sim.kill()
    kinds = [e["kind"] for e in doc["mavlink"]["events"]]
    assert in_order(kinds, ("armed", "takeoff_complete", "pose_stale", "pose_fresh", "pose_stale",
                            "pose_lost_landing", "landed")), kinds
    assert "link_lost_landing" not in kinds
    assert doc["failure"] is None
    stats = json.loads((tmp_path / "sim.json").read_text())
    assert stats["malformed"] + stats["foreign"] > 9000  # loopback may drop a few of the flood
    assert stats["served"]


def test_a_silent_ground_station_lands_the_vehicle_and_a_flood_at_the_mavlink_port_is_dropped(tmp_path):
    out = tmp_path / "run"
    run = _popen("run", "--scenario", "hover", "--mavlink", "127.0.0.1:0", "--duration", "60", "--gains",
                 "default", "--out", str(out))
    try:
        port = _port(run, "mavlink endpoint on 127.0.0.1:")
        c = Client(port)
        _takeoff(c, 0.15)
        flood = threading.Thread(target=_flood, args=(port,))
        flood.start()
        for _ in c.pump(1.0):
            pass
        flood.join()
        c.wait(lambda m: m.get_type() == "HEARTBEAT", 2, "HEARTBEAT")
        assert c.latest["HEARTBEAT"].system_status == A.MAV_STATE_ACTIVE
        for _ in c.pump(1.0):
            pass
        assert abs(c.position_ned()[2] + 0.15) < 0.02
        # silence: one last heartbeat, then nothing more from the ground station, only listening
        c.m.mav.heartbeat_send(A.MAV_TYPE_GCS, A.MAV_AUTOPILOT_INVALID, 0, 0, A.MAV_STATE_ACTIVE)
        silent_since = time.monotonic()
        disarmed = None
        for msg in c.pump(12.0, heartbeat=False):
            if msg.get_type() == "HEARTBEAT" and not msg.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED:
                disarmed = time.monotonic() - silent_since
                break
        assert any("no ground station" in t for t in c.texts)
        assert disarmed is not None and 4.5 < disarmed < 8.0, disarmed
        print(f"link lost: disarmed {disarmed:.2f} s after the last datagram")
    finally:
        doc = _finish(run, out)
    kinds = [e["kind"] for e in doc["mavlink"]["events"]]
    assert in_order(kinds, ("armed", "takeoff_complete", "link_lost_landing", "landed")), kinds
    assert doc["mavlink"]["bad"] > 1000 and doc["failure"] is None
    assert os.path.exists(out / "log.parquet")


def test_a_flight_termination_stops_the_motors_within_two_ticks(tmp_path):
    import pandas as pd

    from twisttilt.link.mavlink import TERMINATION_TICKS

    out = tmp_path / "run"
    run = _popen("run", "--scenario", "hover", "--mavlink", "127.0.0.1:0", "--duration", "40", "--gains",
                 "default", "--out", str(out))
    try:
        c = Client(_port(run, "mavlink endpoint on 127.0.0.1:"))
        _takeoff(c, 0.15)
        for _ in c.pump(1.0):
            pass
        assert c.command(A.MAV_CMD_DO_FLIGHTTERMINATION, 1) == A.MAV_RESULT_ACCEPTED
        c.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED, 3,
               "a disarmed HEARTBEAT after the termination")
        c.wait_text("motors stopped")
        for _ in c.pump(1.0):
            pass
    finally:
        doc = _finish(run, out)
    event = next(e for e in doc["mavlink"]["events"] if e["kind"] == "flight_termination")
    frame = pd.read_parquet(out / "log.parquet")
    omega_cmd = frame[[f"omega_cmd_rad_s_{i}" for i in range(1, 5)]].to_numpy()
    t = frame["time_s"].to_numpy()
    read = int(np.argmin(np.abs(t - event["t_s"])))  # the tick whose end read the command
    assert (omega_cmd[read] > 100).all()  # still flying on that tick
    # from the next tick on every rotor is commanded to 0: within TERMINATION_TICKS of the command's arrival
    assert not omega_cmd[read + 1:].any() and TERMINATION_TICKS == 2
    omega = frame[[f"omega_rad_s_{i}" for i in range(1, 5)]].to_numpy()
    spun_down = t[read + 1:][np.all(omega[read + 1:] < 0.1 * omega[read], axis=1)]
    print(f"rotors below 10 % {spun_down[0] - t[read]:.3f} s after the tick that read the termination")
    assert frame["z_m"].iloc[-1] < 0.03  # fell onto the platform
