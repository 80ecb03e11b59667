"""A motion-capture pose source over MAVLink: ODOMETRY or ATT_POS_MOCAP datagrams (a mocap bridge, e.g. a
Vicon/OptiTrack/Qualisys relay or a ROS node) become the runtime's measurement (pymavlink, the ``link`` extra).

:class:`MavlinkPoseSource` listens on UDP (``127.0.0.1`` by default) and keeps the newest sample;
:class:`MocapPlant` wraps a plant (the vehicle link, or a simulator for a check) so that its ``observe`` returns the
mocap measurement instead of the plant's own, with the sample's age as the tick's pose age. Everything else (the
actuators, the truth, the failures) stays the plant's.

Decoding (:func:`decode_pose`), frames as :mod:`twisttilt.link.frames`:

- ODOMETRY with ``frame_id`` MAV_FRAME_LOCAL_NED (or LOCAL_FRD, taken as NED: the mocap's own level frame) and
  ``child_frame_id`` MAV_FRAME_BODY_FRD: position NED → W, ``q`` (R_NED_FRD) → R_WB, the velocity in FRD → v_W =
  R_WB (P v_FRD), the rates FRD → B; with ``child_frame_id`` LOCAL_NED the velocity is in NED. NaN velocity or
  rates (MAVLink's "unknown") are estimated as below.
- ATT_POS_MOCAP (pose only): position and attitude as above; the velocity is the finite difference of the
  position and the body rate that of the attitude (``so3_log(R_prevᵀ R) / Δt``) between consecutive samples, by
  their ``time_usec``.

Anything else (another frame, a non-unit quaternion, a non-finite position) is refused and counted.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass, field

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from twisttilt.link.dialect import receive_datagrams
from twisttilt.link.frames import R_wb_from_q, w_from_ned
from twisttilt.link.pacing import NS, now_ns
from twisttilt.models.signals import Measurement
from twisttilt.rotations import so3_log

mavlink = mavutil.mavlink
POSE_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD)
VELOCITY_FRAMES = (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_LOCAL_NED)


class PoseRefused(ValueError):
    """A pose message that cannot be used: says why."""


@dataclass(frozen=True, slots=True)
class PoseSample:
    """One decoded pose of B in W: its stamp (``time_usec``, µs, the sender's clock), ``p_W_m`` ``(3,)`` m,
    ``R_WB`` ``(3, 3)``, ``v_W_m_s`` ``(3,)`` m/s and ``w_B_rad_s`` ``(3,)`` rad/s (None where not sent)."""

    t_us: int
    p_W_m: np.ndarray
    R_WB: np.ndarray
    v_W_m_s: np.ndarray | None
    w_B_rad_s: np.ndarray | None


def _unit_quaternion(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if not (np.all(np.isfinite(q)) and abs(n - 1.0) < 1e-3):
        raise PoseRefused(f"q is not a unit quaternion (|q| = {n:g})")
    return q


def decode_pose(msg) -> PoseSample:
    """Return the :class:`PoseSample` of an ODOMETRY or ATT_POS_MOCAP message (see the module doc); raise
    :class:`PoseRefused` saying why when it cannot be used."""
    kind = msg.get_type()
    if kind == "ATT_POS_MOCAP":
        q, frame, child = msg.q, mavlink.MAV_FRAME_LOCAL_NED, None
    elif kind == "ODOMETRY":
        q, frame, child = msg.q, int(msg.frame_id), int(msg.child_frame_id)
        if frame not in POSE_FRAMES:
            raise PoseRefused(f"ODOMETRY frame_id {frame}: expected MAV_FRAME_LOCAL_NED or LOCAL_FRD")
        if child not in VELOCITY_FRAMES:
            raise PoseRefused(f"ODOMETRY child_frame_id {child}: expected MAV_FRAME_BODY_FRD or LOCAL_NED")
    else:
        raise PoseRefused(f"{kind} is not a pose message")
    p = np.array([msg.x, msg.y, msg.z], dtype=float)
    if not np.all(np.isfinite(p)):
        raise PoseRefused("position not finite")
    R = R_wb_from_q(_unit_quaternion(q))
    v = w = None
    if child is not None:
        v_raw = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        if np.all(np.isfinite(v_raw)):
            v = R @ w_from_ned(v_raw) if child == mavlink.MAV_FRAME_BODY_FRD else w_from_ned(v_raw)
        w_raw = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float)
        if np.all(np.isfinite(w_raw)):
            w = w_from_ned(w_raw)  # FRD → B: the same half turn
    return PoseSample(int(msg.time_usec), w_from_ned(p), R, v, w)


@dataclass
class SourceStats:
    """What the pose source counted: samples used, refused (by reason), datagrams that were not MAVLink."""

    used: int = 0
    refused: dict = field(default_factory=dict)
    bad: int = 0
    ignored: int = 0  # valid MAVLink of other types


class MavlinkPoseSource:
    """Receives ODOMETRY / ATT_POS_MOCAP on UDP ``host:port`` (port 0: any free one; :attr:`address`)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.stats = SourceStats()
        self.latest: PoseSample | None = None
        self.latest_arrival_ns: int | None = None
        self._previous: PoseSample | None = None
        self.measurement: Measurement | None = None

    def poll(self) -> Measurement | None:
        """Read every datagram waiting; return the measurement of the newest usable sample (None before one)
        ``(1, …)``: velocity and rate as sent, else finite differences against the sample before."""
        for messages, _ in receive_datagrams(self.sock, self.mav, self.stats):
            for msg in messages:
                if msg.get_type() not in ("ODOMETRY", "ATT_POS_MOCAP"):
                    self.stats.bad += msg.get_type() == "BAD_DATA"
                    self.stats.ignored += msg.get_type() != "BAD_DATA"
                    continue
                try:
                    sample = decode_pose(msg)
                except PoseRefused as e:
                    reason = str(e).split(":")[0]
                    self.stats.refused[reason] = self.stats.refused.get(reason, 0) + 1
                    continue
                if self.latest is not None and sample.t_us <= self.latest.t_us:
                    self.stats.refused["not newer"] = self.stats.refused.get("not newer", 0) + 1
                    continue
                self._previous, self.latest = self.latest, sample
                self.latest_arrival_ns = now_ns()
                self.stats.used += 1
                self.measurement = self._measure(sample, self._previous)
        return self.measurement

    @staticmethod
    def _measure(s: PoseSample, prev: PoseSample | None) -> Measurement:
        dt = (s.t_us - prev.t_us) * 1e-6 if prev is not None else 0.0
        v, w = s.v_W_m_s, s.w_B_rad_s
        if v is None:
            v = (s.p_W_m - prev.p_W_m) / dt if dt > 0 else np.zeros(3)
        if w is None:
            w = so3_log(prev.R_WB.T @ s.R_WB) / dt if dt > 0 else np.zeros(3)
        return Measurement(s.p_W_m[None], np.asarray(v, dtype=float)[None], s.R_WB[None],
                           np.asarray(w, dtype=float)[None])

    def age_s(self) -> float:
        """Return how long ago the newest usable sample arrived, s (inf before any)."""
        return float("inf") if self.latest_arrival_ns is None else (now_ns() - self.latest_arrival_ns) / NS

    def close(self) -> None:
        self.sock.close()


class MocapPlant:
    """A plant whose measurement is the mocap's (:class:`MavlinkPoseSource`): every Plant call goes to ``plant``
    but ``observe`` (the mocap measurement; the plant's own until the first sample arrives) and ``pose_age_s``
    (the sample's age at the tick)."""

    def __init__(self, plant, source: MavlinkPoseSource) -> None:
        self.plant, self.source = plant, source
        self._age_s = float("inf")

    def __getattr__(self, name):
        return getattr(self.plant, name)

    def observe(self) -> Measurement:
        own = self.plant.observe()
        meas = self.source.poll()
        self._age_s = self.source.age_s()
        return own if meas is None else meas

    def pose_age_s(self) -> float:
        return self._age_s
