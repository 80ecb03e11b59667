"""Software in the loop over loopback with off-the-shelf ground stations: ``twisttilt sim-vehicle`` (the multibody
plant behind UDP) and ``twisttilt run --link ... --mavlink ...`` (the runtime and its MAVLink endpoint). MAVProxy
(headless, driven on its console) reads the parameters and arms; the pymavlink client of
:mod:`twisttilt.link.offboard` reads them too, takes off, flies composite-40s as offboard set-points, lands and sees
the disarm; MAVSDK-Python reads the telemetry meanwhile. Every COMMAND_LONG the endpoint received got exactly one
COMMAND_ACK, each client's ACCEPTED.

Tracking bound. The same scenario flown offline (``twisttilt fly --scenario composite-40s --fidelity multibody
--gains default``, run by the test after the real-time flight so the two do not share the CPU) is the yardstick:
both logs are cut at the moment the reference first climbs above the take-off height (the client holds the
reference there or above; offline it passes it at 1.75 s) and compared over the same 38.25 s. The network path
adds the pose's latency over UDP (p50 1.4 ms, p99 1.5 ms measured under SCHED_FIFO) and the set-points' own lag
(one 50 Hz sample at most, ≤ 4 mm of reference at 0.2 m/s): asserted, RMS position and attitude errors within 25 %
of the offline fly's plus 2 mm and 0.05°. Measured in four flights: position 22.7-23.0 mm online against 21.7 mm
offline, attitude 0.771-0.785° against 0.762°; the reference the endpoint flew matched the offline one within 4 mm
and 0.2° (asserted 1 cm and 0.5°) once the ground station ran under SCHED_FIFO too and sent each sample at its own
time (at normal priority on a host loaded 16 deep, the client fell 0.1 s behind: a 2 cm gap). Without SCHED_FIFO
on this shared 2-core machine the plant falls behind real time and the pose failsafe lands the vehicle, so the test
runs its processes under SCHED_FIFO where it may (as a lab would).
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pandas as pd
import pytest
from test_realtime import fifo_allowed

from twisttilt.analysis.metrics import tracking_metrics
from twisttilt.link.mavlink import PARAMETERS
from twisttilt.link.offboard import fly_scenario, mavlink

pytestmark = pytest.mark.slow

A = mavlink
TAKEOFF_M = 0.15
MAVPROXY = importlib.util.find_spec("MAVProxy") is not None
MAVSDK = importlib.util.find_spec("mavsdk") is not None


def _popen(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "twisttilt", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _port(proc: subprocess.Popen, prefix: str) -> int:
    line = proc.stdout.readline()
    assert line.startswith(prefix), (line, proc.stderr.read() if proc.poll() is not None else "")
    return int(line.rsplit(":", 1)[1])


class MavProxy:
    """MAVProxy on a pipe: its console commands in, its output lines out (a reader thread)."""

    def __init__(self, port: int, cwd) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpout:127.0.0.1:{port}",
                                      "--source-system=250"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, cwd=cwd)
        self.lines: queue.Queue[str] = queue.Queue()
        self.all: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float) -> re.Match:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.all.append(line)
            m = re.search(pattern, line)
            if m:
                return m
        raise AssertionError(f"MAVProxy printed no {pattern!r} within {timeout_s} s: {self.all[-10:]}")

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(timeout=15)
            except (BrokenPipeError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


def _mavsdk_telemetry(port: int, stop: threading.Event, out: dict) -> None:
    """Read MAVSDK-Python telemetry (position, attitude, armed state, battery) until ``stop``; samples into ``out``."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def collect(gen, key, conv):
        async for item in gen:
            out[key].append(conv(item))

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpout://127.0.0.1:{port}")
            system = await m.first_autopilot(timeout_s=30.0)
            out["connected"] = system is not None
            if system is None:
                return
            t = TelemetryAsync(system)
            tasks = [asyncio.create_task(c) for c in (
                collect(t.subscribe_position_velocity_ned(), "position",
                        lambda p: (p.position.north_m, p.position.east_m, p.position.down_m)),
                collect(t.subscribe_attitude_quaternion(), "attitude", lambda q: (q.w, q.x, q.y, q.z)),
                collect(t.subscribe_armed(), "armed", bool),
                collect(t.subscribe_battery(), "battery", lambda b: b.voltage_v))]
            while not stop.is_set():
                await asyncio.sleep(0.1)
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    try:
        asyncio.run(main())
    except Exception as e:  # reported by the test, not lost in the thread
        out["error"] = repr(e)


@contextlib.contextmanager
def _fifo_if_allowed(priority: int = 5):
    """Run this thread under SCHED_FIFO (below the runtime's 10) where allowed; restore the policy after."""
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError):
        before = None
    try:
        yield
    finally:
        if before is not None:
            os.sched_setscheduler(0, *before)


def _window(frame: pd.DataFrame, length_s: float) -> pd.DataFrame:
    """Return the rows from the first whose reference climbs above the take-off height, ``length_s`` long."""
    k0 = int(np.argmax(frame["z_ref_m"].to_numpy() > TAKEOFF_M + 1e-3))
    t0 = float(frame["time_s"].iloc[k0])
    return frame[(frame["time_s"] >= t0) & (frame["time_s"] < t0 + length_s - 1e-9)].reset_index(drop=True)


@pytest.mark.skipif(not MAVPROXY, reason="MAVProxy is not installed (pip install 'twisttilt[clients]')")
@pytest.mark.skipif(not MAVSDK, reason="MAVSDK-Python is not installed (pip install 'twisttilt[clients]')")
def test_mavproxy_pymavlink_and_mavsdk_fly_composite_40s_over_loopback(tmp_path):
    priority = ("--priority", "10") if fifo_allowed() else ()
    sim = _popen("sim-vehicle", "--scenario", "composite-40s", "--port", "0", "--duration", "120",
                 "--stats", str(tmp_path / "sim.json"), *priority)
    out = tmp_path / "run"
    run = proxy = None
    stop = threading.Event()
    telemetry: dict = {"position": [], "attitude": [], "armed": [], "battery": []}
    sdk = None
    try:
        sim_port = _port(sim, "listening on 127.0.0.1:")
        run = _popen("run", "--scenario", "composite-40s", "--link", f"127.0.0.1:{sim_port}", "--mavlink",
                     "127.0.0.1:0", "--failsafes", "open-sim", "--gains", "default", "--duration", "110",
                     "--out", str(out), *priority)
        port = _port(run, "mavlink endpoint on 127.0.0.1:")

        # MAVProxy: the parameters, then arm
        proxy = MavProxy(port, tmp_path)
        proxy.expect(r"Detected vehicle 1:1", 60)
        assert int(proxy.expect(r"Received (\d+) parameters", 30).group(1)) == len(PARAMETERS)
        proxy.send("param show *")
        shown = {}
        while len(shown) < len(PARAMETERS):
            m = proxy.expect(r"([A-Z]{3}_K[PID]_[A-Z])\s+(-?[0-9.eE+-]+)\s*$", 15)
            shown[m.group(1)] = float(m.group(2))
        proxy.send("arm throttle")
        proxy.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", 10)
        proxy.close()

        # MAVSDK reads the telemetry while pymavlink flies
        sdk = threading.Thread(target=_mavsdk_telemetry, args=(port, stop, telemetry), daemon=True)
        sdk.start()
        with _fifo_if_allowed():  # the ground station too: its set-points' timing is part of the flight
            report = fly_scenario(f"127.0.0.1:{port}", "composite-40s", takeoff_m=TAKEOFF_M, rate_hz=50.0,
                                  arm=False)
        stop.set()
        sdk.join(timeout=20)
    finally:
        stop.set()
        if proxy is not None:
            proxy.close()
        if run is not None:
            run.send_signal(signal.SIGINT)
            _, run_err = run.communicate(timeout=60)
        sim.communicate(timeout=30)
    assert run.returncode == 0, run_err
    doc = json.loads((out / "run.json").read_text())
    assert doc["failure"] is None and doc["mavlink"]["failsafes"]["name"] == "open-sim"

    # parameters: MAVProxy and pymavlink read the same 18 gains
    assert set(shown) == set(PARAMETERS) == set(report["parameters"])
    for name in PARAMETERS:
        assert shown[name] == pytest.approx(report["parameters"][name], rel=1e-6)

    # every command answered: pymavlink's each ACCEPTED (take-off, land), MAVProxy's arm ACCEPTED (above), and the
    # endpoint sent exactly one COMMAND_ACK per COMMAND_LONG it received (MAVSDK's own requests included)
    assert [c[0] for c in report["commands"]] == [A.MAV_CMD_NAV_TAKEOFF, A.MAV_CMD_NAV_LAND]
    assert all(c[1] == A.MAV_RESULT_ACCEPTED for c in report["commands"]), report["commands"]
    acks = [tuple(a) for a in doc["mavlink"]["acks"]]
    assert len(acks) == doc["mavlink"]["received"]["COMMAND_LONG"]
    assert (A.MAV_CMD_COMPONENT_ARM_DISARM, A.MAV_RESULT_ACCEPTED) in acks
    kinds = [e["kind"] for e in doc["mavlink"]["events"]]
    assert kinds[:2] == ["armed", "takeoff_complete"] and kinds[-2:] == ["landing", "landed"], kinds
    assert report["samples"] == 2001 and report["setpoints"] + report["skipped_samples"] == 2001
    assert report["skipped_samples"] < 200 and doc["mavlink"]["refused_setpoints"] == 0

    # MAVSDK saw the flight: connected, armed then disarmed, the climb to 1 m (NED: down −1), the battery
    assert "error" not in telemetry, telemetry.get("error")
    assert telemetry.get("connected") and len(telemetry["position"]) > 100 and len(telemetry["attitude"]) > 100
    assert True in telemetry["armed"] and telemetry["armed"][-1] is False
    ned = np.array([p for p in telemetry["position"] if np.all(np.isfinite(p))])
    log = pd.read_parquet(out / "log.parquet")
    # the extremes of the measured path, in NED (x, −y, −z): the 10 Hz stream may miss a peak by ≤ 2 cm at 0.2 m/s
    for axis, sign, col in ((0, 1, "x_meas_m"), (1, -1, "y_meas_m"), (2, -1, "z_meas_m")):
        w = sign * log[col].to_numpy()
        assert ned[:, axis].max() == pytest.approx(w.max(), abs=0.03), (axis, ned[:, axis].max(), w.max())
        assert ned[:, axis].min() == pytest.approx(w.min(), abs=0.03), (axis, ned[:, axis].min(), w.min())
    assert ned[:, 2].min() < -0.95 and ned[:, 1].min() < -0.45  # 1 m up, and W's +y (left) is NED's −y (west)
    assert all(v > 10.0 for v in telemetry["battery"] if np.isfinite(v)) and telemetry["battery"]

    # tracking: the real-time flight over the network against the same scenario flown offline
    offline = tmp_path / "offline"
    fly = subprocess.run([sys.executable, "-m", "twisttilt", "fly", "--scenario", "composite-40s", "--fidelity",
                          "multibody", "--gains", "default", "--out", str(offline)], capture_output=True, text=True,
                         timeout=600)
    assert fly.returncode == 0, fly.stderr
    length = 40.0 - (1.0 + TAKEOFF_M / 0.2)  # composite-40s climbs from t = 1 s at 0.2 m/s
    on = _window(pd.read_parquet(out / "log.parquet"), length)
    off = _window(pd.read_parquet(offline / "log.parquet"), length)
    assert len(on) == len(off) == round(length * 100)
    rms_on, rms_off = tracking_metrics(on)["rms_error"], tracking_metrics(off)["rms_error"]
    print(f"RMS position {rms_on['position_m'] * 1e3:.1f} mm online, {rms_off['position_m'] * 1e3:.1f} mm offline; "
          f"attitude {rms_on['attitude_deg']:.3f} deg online, {rms_off['attitude_deg']:.3f} deg offline; "
          f"{report['skipped_samples']} set-point samples skipped")
    assert rms_on["position_m"] <= 1.25 * rms_off["position_m"] + 0.002
    assert rms_on["attitude_deg"] <= 1.25 * rms_off["attitude_deg"] + 0.05
    for c, bound in (("x_ref_m", 0.01), ("y_ref_m", 0.01), ("z_ref_m", 0.01), ("roll_ref_rad", np.radians(0.5)),
                     ("pitch_ref_rad", np.radians(0.5)), ("yaw_ref_rad", np.radians(0.5))):
        gap = np.abs(on[c].to_numpy() - off[c].to_numpy()).max()
        assert gap < bound, (c, gap)
