"""The MAVLink endpoint's decisions on synthetic ticks, no simulator (fault injection by the ticks' contents): the
pre-arm list refuses with its reason (stale pose, joints not homed, low battery) and accepts once it holds; a low
supply in flight lands; leaving the fence lands; a joint not following its command lands in flight and disarms on
the ground; a flight termination stops the motors from the next tick; a set-point outside offboard is refused and
counted."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

import twisttilt
from twisttilt.control.laws import HighLevelGains
from twisttilt.control.schemes import Reference
from twisttilt.link.mavlink import EndpointConfig, MavlinkEndpoint, Mode
from twisttilt.link.runtime import TickState
from twisttilt.models.signals import Command, Measurement

A = mavlink


def _tick(k: int, *, z_m: float = 0.0, joint_rad: float = 0.0, supply_V: float = 24.0, pose_age_s: float = 0.002,
          x_m: float = 0.0, joint_cmd_rad: float | None = None):
    meas = Measurement(np.array([[x_m, 0.0, z_m]]), np.zeros((1, 3)), np.eye(3)[None], np.zeros((1, 3)))
    ref = Reference(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)))
    command = None if joint_cmd_rad is None else Command(np.full((1, 4, 2), joint_cmd_rad), np.full((1, 4), 500.0),
                                                         np.zeros((1, 6)), np.zeros(1, bool), np.zeros(1, bool))
    return TickState(k, k * 0.01, meas, command, meas, np.full((1, 4, 2), joint_rad), np.zeros((1, 4)), ref, False,
                     pose_age_s, {"supply_V": np.array([supply_V])}, None)


@pytest.fixture
def endpoint():
    vehicle = twisttilt.load_vehicle("twist-tilt-quad")
    ep = MavlinkEndpoint(vehicle, scheme="12-input", dt_s=0.01, gains=HighLevelGains.table_5_1(),
                         home_W_m=np.zeros(3), home_yaw_rad=0.0, slew_m_s=0.1, slew_yaw_rad_s=0.15,
                         config=EndpointConfig(port=0))
    yield ep
    ep.close()


class Gcs:
    """A ground station socket that packs with pymavlink and collects what the endpoint sends back."""

    def __init__(self, address) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.address = address
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.address)
        time.sleep(0.002)  # into the endpoint's socket before its tick reads it

    def received(self) -> list:
        out = []
        while True:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                return out
            out += self.mav.parse_buffer(data) or []

    def arm(self, ep: MavlinkEndpoint, tick: TickState) -> tuple[int, list[str]]:
        self.send(self.mav.command_long_encode(1, 1, A.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        ep.on_tick(tick)
        got = self.received()
        acks = [m.result for m in got if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1
        return acks[0], [m.text for m in got if m.get_type() == "STATUSTEXT"]


def test_the_prearm_list_refuses_with_its_reason_then_arms(endpoint):
    gcs = Gcs(endpoint.address)
    for tick, words in ((_tick(0, pose_age_s=0.5), "pose stale"), (_tick(1, joint_rad=0.2), "joints not homed"),
                        (_tick(2, supply_V=20.0), "battery low")):
        result, texts = gcs.arm(endpoint, tick)
        assert result == A.MAV_RESULT_TEMPORARILY_REJECTED and any(words in t for t in texts), texts
        assert endpoint.mode is Mode.DISARMED and not endpoint.controller.armed
    assert endpoint.min_supply_V == pytest.approx(19.8 + 0.1 * (24.0 - 19.8))
    result, texts = gcs.arm(endpoint, _tick(3))
    assert result == A.MAV_RESULT_ACCEPTED and "armed" in texts and endpoint.controller.armed
    assert [e.kind for e in endpoint.events] == ["arming_refused"] * 3 + ["armed"]


def test_a_low_supply_in_flight_lands_after_one_second(endpoint):
    gcs = Gcs(endpoint.address)
    gcs.arm(endpoint, _tick(0))
    gcs.send(gcs.mav.command_long_encode(1, 1, A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0.3))
    endpoint.on_tick(_tick(1))
    assert endpoint.mode is Mode.TAKEOFF
    for k in range(2, 102):  # low from t = 0.02 s to 1.01 s: 0.99 s, still flying
        endpoint.on_tick(_tick(k, z_m=0.1, supply_V=20.0))
    assert endpoint.mode is Mode.TAKEOFF
    endpoint.on_tick(_tick(102, z_m=0.1, supply_V=20.0))  # 1.00 s
    assert endpoint.mode is Mode.LANDING and endpoint.events[-1].kind == "low_battery_landing"
    assert endpoint.reference.target_p[2] == 0.0


def test_a_setpoint_outside_offboard_is_refused_and_counted(endpoint):
    gcs = Gcs(endpoint.address)
    gcs.send(gcs.mav.set_position_target_local_ned_encode(0, 1, 1, A.MAV_FRAME_LOCAL_NED, 0b0000101111111000,
                                                         0.0, 0.0, -0.3, 0, 0, 0, 0, 0, 0, 0, 0))
    endpoint.on_tick(_tick(0))
    assert endpoint.stats.refused_setpoints == 1 and endpoint.events[-1].kind == "setpoint_refused"
    assert endpoint.reference.target_p.tolist() == [0.0, 0.0, 0.0]


def test_a_param_set_in_range_reaches_the_controller_at_the_next_tick_with_its_memory(endpoint):
    gcs = Gcs(endpoint.address)
    gcs.arm(endpoint, _tick(0))
    memory = endpoint.controller.initial_memory((1,))
    before = endpoint.controller.inner
    gcs.send(gcs.mav.param_set_encode(1, 1, b"POS_KP_X", 6.0, A.MAV_PARAM_TYPE_REAL32))
    endpoint.on_tick(_tick(1))
    values = [m for m in gcs.received() if m.get_type() == "PARAM_VALUE"]
    assert [(v.param_id, v.param_value) for v in values] == [("POS_KP_X", 6.0)]
    assert endpoint.controller.inner is before  # applied at the start of the next tick, not inside this one
    endpoint.on_tick(_tick(2))
    assert endpoint.controller.inner is not before
    assert endpoint.controller.inner.params.gains.position.kp[0] == 6.0
    tick = _tick(3)
    cmd, _ = endpoint.controller.step(tick.measurement, endpoint.reference.sample(3).reference, memory)
    assert cmd.omega_rad_s.shape == (1, 4) and np.isfinite(cmd.omega_rad_s).all()
    # out of range: refused with the reason, the controller unchanged
    gcs.send(gcs.mav.param_set_encode(1, 1, b"POS_KP_X", 1e6, A.MAV_PARAM_TYPE_REAL32))
    endpoint.on_tick(_tick(4))
    got = gcs.received()
    assert [m.param_value for m in got if m.get_type() == "PARAM_VALUE"] == [6.0]
    assert any("outside" in m.text for m in got if m.get_type() == "STATUSTEXT")
    endpoint.on_tick(_tick(5))
    assert endpoint.controller.inner.params.gains.position.kp[0] == 6.0


def _airborne(endpoint, gcs) -> int:
    """Arm and take off (on synthetic ticks); return the next tick number."""
    gcs.arm(endpoint, _tick(0))
    gcs.send(gcs.mav.command_long_encode(1, 1, A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0.3))
    endpoint.on_tick(_tick(1, z_m=0.1))
    assert endpoint.mode is Mode.TAKEOFF
    return 2


def test_leaving_the_fence_lands(endpoint):
    gcs = Gcs(endpoint.address)
    k = _airborne(endpoint, gcs)
    edge = endpoint.config.fence_xy_m + endpoint.config.breach_margin_m
    assert endpoint.fence_breach(np.array([edge - 1e-3, 0.0, 0.3])) is None
    assert endpoint.fence_breach(np.array([0.0, -edge - 1e-3, 0.3])) == "y-"
    assert endpoint.fence_breach(np.array([0.0, 0.0, endpoint.config.fence_z_m[1] + 0.031])) == "z+"
    endpoint.on_tick(_tick(k, z_m=0.3, x_m=edge - 1e-3))  # inside the margin: flies on (at 0.3 m: offboard)
    assert endpoint.mode is Mode.OFFBOARD
    endpoint.on_tick(_tick(k + 1, z_m=0.3, x_m=edge + 1e-3))
    assert endpoint.mode is Mode.LANDING and endpoint.events[-1].kind == "fence_breach_landing"
    assert "fence left (x+)" in [m.text for m in gcs.received() if m.get_type() == "STATUSTEXT"][-1]
    assert endpoint.reference.target_p[2] == 0.0


def test_a_joint_that_does_not_follow_its_command_lands_in_flight_and_disarms_on_the_ground(endpoint):
    gcs = Gcs(endpoint.address)
    bound, hold = endpoint.config.joint_fault_rad, endpoint.config.joint_fault_s
    assert hold == pytest.approx(0.2)
    gcs.arm(endpoint, _tick(0))
    # on the ground, armed: a joint 2 deg past the bound for 0.19 s, then back: no fault
    for k in range(1, 21):  # seen from t = 0.01 s to 0.20 s
        endpoint.on_tick(_tick(k, joint_rad=0.0, joint_cmd_rad=bound + np.radians(2)))
    endpoint.on_tick(_tick(21, joint_rad=0.0, joint_cmd_rad=0.0))
    assert endpoint.mode is Mode.ARMED
    for k in range(22, 42):  # 0.22 s to 0.41 s: 0.19 s
        endpoint.on_tick(_tick(k, joint_rad=0.0, joint_cmd_rad=bound + np.radians(2)))
    assert endpoint.mode is Mode.ARMED
    endpoint.on_tick(_tick(42, joint_rad=0.0, joint_cmd_rad=bound + np.radians(2)))  # 0.20 s: a fault, disarmed
    assert endpoint.mode is Mode.DISARMED and endpoint.events[-1].kind == "joint_fault_disarm"
    assert "arm 1 joint 1 17 deg off" in endpoint.events[-1].text
    # in flight: lands
    gcs2 = Gcs(endpoint.address)
    gcs2.arm(endpoint, _tick(43))
    gcs2.send(gcs2.mav.command_long_encode(1, 1, A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0.3))
    endpoint.on_tick(_tick(44, z_m=0.1))
    stuck = np.radians(30.0)
    for k in range(45, 66):
        endpoint.on_tick(_tick(k, z_m=0.1, joint_rad=stuck, joint_cmd_rad=0.0))
    assert endpoint.mode is Mode.LANDING and endpoint.events[-1].kind == "joint_fault_landing"


def test_a_flight_termination_stops_the_motors_at_the_next_tick(endpoint):
    gcs = Gcs(endpoint.address)
    k = _airborne(endpoint, gcs)
    gcs.received()
    gcs.send(gcs.mav.command_long_encode(1, 1, A.MAV_CMD_DO_FLIGHTTERMINATION, 0, 0, 0, 0, 0, 0, 0, 0))
    endpoint.on_tick(_tick(k, z_m=0.3))
    got = gcs.received()
    assert [m.result for m in got if m.get_type() == "COMMAND_ACK"] == [A.MAV_RESULT_DENIED]  # param1 0: nothing
    assert endpoint.mode is Mode.OFFBOARD and endpoint.controller.armed
    gcs.send(gcs.mav.command_long_encode(1, 1, A.MAV_CMD_DO_FLIGHTTERMINATION, 0, 1, 0, 0, 0, 0, 0, 0))
    endpoint.on_tick(_tick(k + 1, z_m=0.3))
    got = gcs.received()
    assert [m.result for m in got if m.get_type() == "COMMAND_ACK"] == [A.MAV_RESULT_ACCEPTED]
    assert any("motors stopped" in m.text for m in got if m.get_type() == "STATUSTEXT")
    assert endpoint.mode is Mode.DISARMED and endpoint.events[-1].kind == "flight_termination"
    tick = _tick(k + 2, z_m=0.3)  # the next tick's command: every rotor and joint at 0
    cmd, _ = endpoint.controller.step(tick.measurement, endpoint.reference.sample(k + 2).reference,
                                      endpoint.controller.initial_memory((1,)))
    assert not cmd.omega_rad_s.any() and not cmd.joint_rad.any()
