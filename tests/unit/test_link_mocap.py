"""The mocap pose sources against generated streams: MAVLink ODOMETRY and ATT_POS_MOCAP over UDP decoded into the
runtime's measurement (frames as twisttilt.link.frames, velocity and rate from the message or by differences), the
plant wrapper that makes it the runtime's pose source; and the Crazyflie bridge's decoding and fusion without
hardware (cflib mocked)."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from twisttilt.link.frames import ned_from_w, q_ned_frd
from twisttilt.link.mocap import MavlinkPoseSource, MocapPlant, decode_pose, mavlink
from twisttilt.models.signals import Measurement
from twisttilt.rotations import euler_rates2body_rates, euler_zyx2mat


def truth(t: float):
    """A known motion of B in W: position, velocity, attitude and body rate at time t (s)."""
    p = np.array([0.1 * np.sin(t), 0.2 * t, 0.5 + 0.05 * t])
    v = np.array([0.1 * np.cos(t), 0.2, 0.05])
    rpy = np.array([0.1 * t, -0.05 * t, 0.3 * t])
    rpy_rate = np.array([0.1, -0.05, 0.3])
    return p, v, euler_zyx2mat(rpy), euler_rates2body_rates(rpy, rpy_rate)


def _send(sock, address, msgs) -> None:
    mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=197)
    for m in msgs:
        sock.sendto(m.pack(mav), address)
    time.sleep(0.01)


def _odometry(mav, t, child=mavlink.MAV_FRAME_BODY_FRD):
    p, v, R, w = truth(t)
    v_msg = ned_from_w(R.T @ v) if child == mavlink.MAV_FRAME_BODY_FRD else ned_from_w(v)  # B → FRD, or NED
    return mav.odometry_encode(int(t * 1e6), mavlink.MAV_FRAME_LOCAL_NED, child, *ned_from_w(p),
                               list(q_ned_frd(R)), *v_msg, *ned_from_w(w), [float("nan")] * 21,
                               [float("nan")] * 21)


def test_odometry_in_ned_and_frd_becomes_the_measurement_in_w_and_b():
    src = MavlinkPoseSource()
    mav = mavlink.MAVLink(None)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for child in (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_LOCAL_NED):
            t = 1.3 if child == mavlink.MAV_FRAME_BODY_FRD else 2.1
            _send(s, src.address, [_odometry(mav, t, child)])
            m = src.poll()
            p, v, R, w = truth(t)
            np.testing.assert_allclose(m.p_WB_m[0], p, atol=1e-6)
            np.testing.assert_allclose(m.v_WB_m_s[0], v, atol=1e-6)
            np.testing.assert_allclose(m.R_WB[0], R, atol=1e-6)
            np.testing.assert_allclose(m.w_WB_B_rad_s[0], w, atol=1e-6)
        # refused and counted: another frame, a quaternion that is not unit, an older stamp; the last pose stays
        bad_frame = mav.odometry_encode(3_000_000, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_BODY_FRD, 0, 0, 0,
                                        [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21)
        bad_q = mav.att_pos_mocap_encode(3_000_000, [1, 1, 0, 0], 0, 0, 0)
        older = _odometry(mav, 1.0)
        _send(s, src.address, [bad_frame, bad_q, older])
        assert src.poll() is m
    assert src.stats.used == 2 and sum(src.stats.refused.values()) == 3, src.stats
    src.close()


def test_att_pos_mocap_gives_velocity_and_rate_by_differences():
    src = MavlinkPoseSource()
    mav = mavlink.MAVLink(None)
    dt = 0.01
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        msgs = []
        for t in (0.5, 0.5 + dt):
            p, _, R, _ = truth(t)
            msgs.append(mav.att_pos_mocap_encode(round(t * 1e6), list(q_ned_frd(R)), *ned_from_w(p)))
        _send(s, src.address, msgs)
    m = src.poll()
    p, _, R, w = truth(0.5 + dt)
    np.testing.assert_allclose(m.p_WB_m[0], p, atol=1e-6)
    np.testing.assert_allclose(m.R_WB[0], R, atol=1e-6)
    # a finite difference over 10 ms: the velocity's change over it is ~1e-4 m/s here, float32 positions 1e-5
    np.testing.assert_allclose(m.v_WB_m_s[0], truth(0.5 + dt / 2)[1], atol=3e-3)
    np.testing.assert_allclose(m.w_WB_B_rad_s[0], w, atol=3e-3)
    src.close()


class _StubPlant:
    n = 1
    remote_clock = True

    def observe(self) -> Measurement:
        return Measurement(np.full((1, 3), 9.0), np.zeros((1, 3)), np.eye(3)[None], np.zeros((1, 3)))

    def true_state(self) -> Measurement:
        return self.observe()


def test_the_mocap_plant_is_the_runtimes_pose_source():
    src = MavlinkPoseSource()
    plant = MocapPlant(_StubPlant(), src)
    assert plant.observe().p_WB_m[0].tolist() == [9.0, 9.0, 9.0] and plant.pose_age_s() == float("inf")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        _send(s, src.address, [_odometry(mavlink.MAVLink(None), 0.7)])
    m = plant.observe()
    np.testing.assert_allclose(m.p_WB_m[0], truth(0.7)[0], atol=1e-6)
    assert 0 <= plant.pose_age_s() < 0.5 and plant.remote_clock and plant.true_state().p_WB_m[0, 0] == 9.0
    src.close()


def test_decode_pose_refuses_other_messages():
    from twisttilt.link.mocap import PoseRefused

    with pytest.raises(PoseRefused, match="not a pose message"):
        decode_pose(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
