"""A ground station that flies a scenario's reference as MAVLink offboard set-points (pymavlink, the ``link`` extra).

It connects to a vehicle endpoint (``twisttilt run --mavlink``, or any MAVLink 2 vehicle that follows
SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET), reads its parameters, arms, takes off to ``takeoff_m``,
streams the scenario's slew-limited reference (:func:`twisttilt.scenarios.reference_trajectory`) at ``rate_hz`` as
a position set-point (with its yaw) and a full attitude set-point per sample, lands and waits for the disarm. Every
command waits for its COMMAND_ACK; the report (:func:`fly_scenario`) lists each with its result.

Frames (:mod:`twisttilt.link.frames`): the reference is in W (z up) with Z-Y-X angles; a set-point goes out as
``p_NED = P p_W``, ``yaw_NED = −yaw_W`` and the quaternion of ``R_NED_FRD = P R_WB P``. The reference's height is
held at ``takeoff_m`` or above (the endpoint's fence starts above the platform); the scenario's time 0 is the
first set-point sent.

Run it as ``python -m twisttilt.link.offboard --mavlink 127.0.0.1:14551 --scenario composite-40s --report r.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 (SET_ATTITUDE_TARGET's thrust_body)
from pymavlink import mavutil

from twisttilt.link.dialect import dialect
from twisttilt.link.frames import ned_from_w, q_ned_frd
from twisttilt.rotations import euler_zyx2mat
from twisttilt.scenarios import load_scenario, reference_trajectory

mavlink = dialect()

# SET_POSITION_TARGET_LOCAL_NED: position and yaw given; velocity, acceleration and yaw rate ignored
POSITION_YAW_MASK = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                     | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
                     | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                     | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
# SET_ATTITUDE_TARGET: the attitude given; body rates and thrust ignored (the position set-point sets the force)
ATTITUDE_MASK = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
                 | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)


def setpoint_messages(mav, time_boot_ms: int, p_W_m: np.ndarray, rpy_rad: np.ndarray, *, target_system: int = 1,
                      target_component: int = 1) -> tuple:
    """Return (SET_POSITION_TARGET_LOCAL_NED, SET_ATTITUDE_TARGET) of one reference sample: position ``p_W_m``
    ``(3,)`` m in W and Z-Y-X attitude ``rpy_rad`` ``(3,)`` rad of B in W, converted to NED and FRD."""
    p_ned = ned_from_w(p_W_m)
    q = q_ned_frd(euler_zyx2mat(np.asarray(rpy_rad, dtype=float)))
    pos = mav.set_position_target_local_ned_encode(
        time_boot_ms & 0xFFFFFFFF, target_system, target_component, mavlink.MAV_FRAME_LOCAL_NED, POSITION_YAW_MASK,
        *map(float, p_ned), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -float(rpy_rad[2]), 0.0)
    att = mav.set_attitude_target_encode(time_boot_ms & 0xFFFFFFFF, target_system, target_component, ATTITUDE_MASK,
                                         list(map(float, q)), 0.0, 0.0, 0.0, 0.0, [0.0, 0.0, 0.0])
    return pos, att


@dataclass
class GroundStation:
    """A pymavlink ground station on UDP (``udpout`` to the vehicle): heartbeats at 1 Hz, the latest message of
    each type kept, STATUSTEXTs and COMMAND_ACKs recorded."""

    address: str  # HOST:PORT of the vehicle's endpoint
    source_system: int = 255
    source_component: int = 190
    latest: dict = field(default_factory=dict)
    texts: list = field(default_factory=list)
    acks: list = field(default_factory=list)  # (command, result) in arrival order
    commands: list = field(default_factory=list)  # (command, result) per command sent (None: no ACK in time)

    def __post_init__(self) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:{self.address}", source_system=self.source_system,
                                               source_component=self.source_component)
        # encode with the mavgen dialect (its SET_ATTITUDE_TARGET has thrust_body); the connection's object packs
        self.gen = mavlink.MAVLink(None, srcSystem=self.source_system, srcComponent=self.source_component)
        self.last_hb = 0.0

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def pump(self, seconds: float = 0.0, *, heartbeat: bool = True) -> Iterator:
        """Receive for ``seconds`` (heartbeats out unless ``heartbeat`` is False); yield each message."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if heartbeat and now - self.last_hb > 1.0:
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mavlink.MAV_STATE_ACTIVE)
                self.last_hb = now
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.02, end - now)))
            if msg is not None:
                kind = msg.get_type()
                self.latest[kind] = msg
                if kind == "STATUSTEXT":
                    self.texts.append(msg.text)
                elif kind == "COMMAND_ACK":
                    self.acks.append((int(msg.command), int(msg.result)))
                yield msg
            elif time.monotonic() >= end:
                return

    def drain(self) -> None:
        """Receive what is queued now, without waiting."""
        for _ in self.pump(0.0):
            pass

    def wait(self, predicate: Callable, timeout_s: float, what: str):
        """Return the first message that satisfies ``predicate`` within ``timeout_s``; TimeoutError names ``what``."""
        for msg in self.pump(timeout_s):
            if predicate(msg):
                return msg
        raise TimeoutError(f"no {what} within {timeout_s:g} s; last texts {self.texts[-5:]}")

    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int:
        """Send COMMAND_LONG ``command`` and return its COMMAND_ACK's result (TimeoutError without one)."""
        p = [*map(float, params), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        try:
            ack = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, timeout_s,
                            f"COMMAND_ACK of command {command}")
        except TimeoutError:
            self.commands.append((int(command), None))
            raise
        self.commands.append((int(command), int(ack.result)))
        return int(ack.result)

    def parameters(self, timeout_s: float = 5.0) -> dict[str, float]:
        """Return every parameter (PARAM_REQUEST_LIST until ``param_count`` have come)."""
        self.conn.mav.param_request_list_send(1, 1)
        params: dict[str, float] = {}
        for msg in self.pump(timeout_s):
            if msg.get_type() == "PARAM_VALUE":
                params[msg.param_id] = float(msg.param_value)
                if len(params) >= msg.param_count:
                    return params
        raise TimeoutError(f"{len(params)} parameters within {timeout_s:g} s")

    def mode(self) -> int | None:
        hb = self.latest.get("HEARTBEAT")
        return None if hb is None else int(hb.custom_mode)

    def armed(self) -> bool:
        hb = self.latest.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


OFFBOARD_MODE, DISARMED_MODE = 3, 0  # twisttilt.link.mavlink.Mode (kept numeric: the client needs no endpoint)


def fly_scenario(address: str, scenario: str = "composite-40s", *, takeoff_m: float = 0.15, rate_hz: float = 50.0,
                 arm: bool = True, connect_timeout_s: float = 60.0, on_setpoint: Callable | None = None) -> dict:
    """Fly ``scenario``'s reference as offboard set-points on the endpoint at ``address`` (``HOST:PORT``).

    Steps: wait for a HEARTBEAT, read the parameters, arm (``arm``; False: another ground station arms, this one
    waits for the armed HEARTBEAT), take off to ``takeoff_m`` and wait for OFFBOARD, stream the reference for the
    scenario's duration at ``rate_hz`` (one SET_POSITION_TARGET_LOCAL_NED and one SET_ATTITUDE_TARGET per sample),
    land and wait for the disarmed HEARTBEAT. Each sample goes out at its time on this host's monotonic clock; one
    whose time has passed is skipped (the next sent is the one of the time it goes out). Returns the report:
    ``parameters``, ``commands`` ([command, result] per command sent), ``acks`` (every COMMAND_ACK received),
    ``samples`` (the reference's), ``setpoints`` (samples sent), ``skipped_samples``, ``stream_s`` (the stream's
    wall time), ``rate_hz``, ``texts`` (STATUSTEXTs).
    ``on_setpoint(k, t_s)`` is called after each sample is sent. A missing ACK or state raises TimeoutError.
    """
    A = mavlink
    scen = load_scenario(scenario)
    dt = 1.0 / rate_hz
    traj = reference_trajectory(scen, dt_s=dt)
    gs = GroundStation(address)
    gs.wait(lambda m: m.get_type() == "HEARTBEAT", connect_timeout_s, "HEARTBEAT")
    params = gs.parameters()
    if arm:
        if gs.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1) != A.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"arming refused: {gs.texts[-1:]}")
    gs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED, 5.0,
            "an armed HEARTBEAT")
    if gs.command(A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, takeoff_m) != A.MAV_RESULT_ACCEPTED:
        raise RuntimeError(f"take-off refused: {gs.texts[-1:]}")
    gs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == OFFBOARD_MODE, 30.0, "OFFBOARD")
    p_ref = traj.p_W_m.copy()
    p_ref[:, 2] = np.maximum(p_ref[:, 2], takeoff_m)
    n = len(traj.t_s)
    late = sent = 0
    t0 = time.monotonic()
    k = 0
    while k < n:
        due = t0 + k * dt
        for _ in gs.pump(max(0.0, due - time.monotonic())):
            pass
        # the sample of the time it goes out: a ground station held up (a loaded host) skips samples instead of
        # falling behind the scenario's clock
        now_k = min(n - 1, int((time.monotonic() - t0) / dt))
        if now_k > k:
            late += now_k - k
            k = now_k
        ms = int(traj.t_s[k] * 1000)
        for msg in setpoint_messages(gs.gen, ms, p_ref[k], traj.rpy_rad[k]):
            gs.send(msg)
        sent += 1
        if on_setpoint is not None:
            on_setpoint(k, float(traj.t_s[k]))
        k += 1
    stream_s = time.monotonic() - t0
    if gs.command(A.MAV_CMD_NAV_LAND) != A.MAV_RESULT_ACCEPTED:
        raise RuntimeError(f"landing refused: {gs.texts[-1:]}")
    gs.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED, 30.0,
            "a disarmed HEARTBEAT after landing")
    gs.drain()
    return {"address": address, "scenario": scen.name, "takeoff_m": takeoff_m, "parameters": params,
            "commands": [list(c) for c in gs.commands], "acks": [list(a) for a in gs.acks], "samples": n,
            "setpoints": sent, "stream_s": stream_s, "rate_hz": rate_hz, "skipped_samples": late,
            "texts": list(gs.texts)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m twisttilt.link.offboard", description=__doc__.split("\n")[0])
    parser.add_argument("--mavlink", default="127.0.0.1:14551", metavar="HOST:PORT", help="the vehicle's endpoint")
    parser.add_argument("--scenario", default="composite-40s", help="built-in name or a .toml file")
    parser.add_argument("--takeoff", type=float, default=0.15, metavar="M", help="take-off height above home (m)")
    parser.add_argument("--rate", type=float, default=50.0, metavar="HZ", help="set-points per second")
    parser.add_argument("--no-arm", action="store_true", help="another ground station arms; wait for it")
    parser.add_argument("--report", type=Path, default=None, metavar="FILE", help="write the report (JSON) here")
    args = parser.parse_args(argv)
    report = fly_scenario(args.mavlink, args.scenario, takeoff_m=args.takeoff, rate_hz=args.rate,
                          arm=not args.no_arm)
    text = json.dumps(report, indent=2) + "\n"
    if args.report is not None:
        args.report.write_text(text)
    bad = [c for c in report["commands"] if c[1] != mavlink.MAV_RESULT_ACCEPTED]
    print(f"flew {report['scenario']}: {report['setpoints']} set-points ({report['skipped_samples']} samples skipped) "
          f"in {report['stream_s']:.1f} s, "
          f"{len(report['commands'])} commands, {len(bad)} not accepted", flush=True)
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main())
