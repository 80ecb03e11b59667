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


# ------------------------------------------------------------------------------------------------ Crazyflie
def test_the_crazyflie_quaternion_compression_round_trips_and_matches_known_words():
    from twisttilt.link.crazyflie import quat_compress, quat_decompress

    assert int(quat_compress(np.array([0.0, 0.0, 0.0, 1.0]))) == 3 << 30  # identity: w largest, the rest 0
    h = np.sqrt(0.5)
    assert int(quat_compress(np.array([h, 0.0, 0.0, h]))) == 511  # x largest (first of a tie), w = 1/√2 low
    # −q is q: sent with the largest made positive (the zeros then carry sign bits, as the firmware's do)
    np.testing.assert_array_equal(quat_decompress(quat_compress(np.array([0.0, 0.0, 0.0, -1.0]))), [0, 0, 0, 1])
    rng = np.random.default_rng(5)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    back = quat_decompress(quat_compress(q))
    sign = np.sign(np.sum(back * q, axis=1, keepdims=True))
    assert np.abs(back - sign * q).max() < 3e-3  # 9 bits over 1/√2: 1.4e-3 per small component
    np.testing.assert_array_equal(quat_decompress(quat_compress(q[3])), back[3])  # batch = single


def _board_block(p_WB, v_WB, R_WB, w_B, mount_B):
    """One board's log block as the firmware would fill it: its own point's pose, quantised (mm, mm/s, mrad/s)."""
    from twisttilt.link.crazyflie import quat_compress
    from twisttilt.rotations import mat2quat_wxyz

    p = p_WB + R_WB @ mount_B
    v = v_WB + R_WB @ np.cross(w_B, mount_B)
    w, x, y, z = mat2quat_wxyz(R_WB)
    out = {f"stateEstimateZ.{k}": round(1000 * val) for k, val in zip(("x", "y", "z"), p, strict=True)}
    out |= {f"stateEstimateZ.{k}": round(1000 * val) for k, val in zip(("vx", "vy", "vz"), v, strict=True)}
    out["stateEstimateZ.quat"] = int(quat_compress(np.array([x, y, z, w])))
    out |= {"stateEstimateZ.rateRoll": round(1000 * w_B[0]), "stateEstimateZ.ratePitch": round(-1000 * w_B[1]),
            "stateEstimateZ.rateYaw": round(1000 * w_B[2])}
    return out


class _FakeCflib:
    """Stand-ins for cflib's objects: links that open, log blocks that record their variables and callbacks."""

    def __init__(self):
        self.blocks, self.events = [], []
        fake = self

        class crtp:
            @staticmethod
            def init_drivers():
                fake.events.append("init")

        class Crazyflie:
            def __init__(self, rw_cache=None):
                self.log = type("Log", (), {"add_config": lambda _self, block: fake.events.append("add")})()

        class SyncCrazyflie:
            def __init__(self, uri, cf=None):
                self.uri, self.cf = uri, cf

            def open_link(self):
                fake.events.append(f"open {self.uri}")

            def close_link(self):
                fake.events.append(f"close {self.uri}")

        class Caller:
            def __init__(self):
                self.callbacks = []

            def add_callback(self, cb):
                self.callbacks.append(cb)

            def call(self, *args):
                for cb in self.callbacks:
                    cb(*args)

        class LogConfig:
            def __init__(self, name, period_in_ms):
                self.name, self.period_in_ms, self.variables = name, period_in_ms, []
                self.data_received_cb = Caller()
                fake.blocks.append(self)

            def add_variable(self, name, fetch_as):
                self.variables.append((name, fetch_as))

            def start(self):
                fake.events.append(f"start {self.name}")

            def stop(self):
                fake.events.append(f"stop {self.name}")

        self.crtp, self.Crazyflie, self.SyncCrazyflie, self.LogConfig = crtp, Crazyflie, SyncCrazyflie, LogConfig


def test_the_crazyflie_bridge_fuses_two_boards_blocks_into_the_body_pose():
    from twisttilt.link.crazyflie import LOG_VARIABLES, MAX_LOG_BLOCK_BYTES, BoardFusion, connect, log_block_bytes

    assert log_block_bytes() == 22 <= MAX_LOG_BLOCK_BYTES
    fusion = BoardFusion()
    mounts = np.array(fusion.params.mount_B_m)
    assert mounts.shape == (2, 3)
    cf = _FakeCflib()
    stop = connect(["radio://0/80/2M/E7E7E7E701", "radio://0/80/2M/E7E7E7E702"], fusion, cflib=cf)
    assert [b.period_in_ms for b in cf.blocks] == [10, 10]  # 100 Hz
    assert all(b.variables == list(LOG_VARIABLES) for b in cf.blocks)
    assert fusion.measurement(0) is None  # no board has sent yet
    errors = []
    for k in range(50):  # a generated 100 Hz stream of the known motion, both boards
        t = 0.01 * k
        p, v, R, w = truth(t)
        for i, block in enumerate(cf.blocks):
            block.data_received_cb.call(int(t * 1000), _board_block(p, v, R, w, mounts[i]), block)
        meas, stale = fusion.measurement(k)
        assert stale == 0
        errors.append((np.abs(meas.p_WB_m[0] - p).max(), np.abs(meas.v_WB_m_s[0] - v).max(),
                       np.degrees(np.arccos(np.clip((np.trace(meas.R_WB[0].T @ R) - 1) / 2, -1, 1))),
                       np.abs(meas.w_WB_B_rad_s[0] - w).max()))
    worst = np.max(errors, axis=0)
    # quantisation: 0.5 mm, 0.5 mm/s, 0.5 mrad/s per value; the quaternion's 1.4e-3 (0.16°) times the 0.15 m arm
    assert worst[0] < 1.5e-3 and worst[1] < 2e-3 and worst[2] < 0.3 and worst[3] < 1e-3, worst
    # board 2 silent: board 1 alone (not stale); both silent: the measurement held, stale counting
    p, v, R, w = truth(0.5)
    cf.blocks[0].data_received_cb.call(500, _board_block(p, v, R, w, mounts[0]), cf.blocks[0])
    meas, stale = fusion.measurement(50)
    assert stale == 0 and np.abs(meas.p_WB_m[0] - p).max() < 2e-3
    held, stale = fusion.measurement(51)
    assert stale == 1 and np.array_equal(held.p_WB_m, meas.p_WB_m)
    stop()
    assert cf.events[0] == "init" and cf.events[-2:] == ["stop twisttilt1", "close radio://0/80/2M/E7E7E7E702"]
    assert fusion.received == [51, 50]
