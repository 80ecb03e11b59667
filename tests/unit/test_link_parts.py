"""The link's small parts without a network: endpoint parsing, the gain parameters and their ranges, the live
offboard reference's slew, the scenario reference past its end, and the frame change to NED."""

import numpy as np
import pytest

from twisttilt.app.realtime import parse_endpoint, truncated
from twisttilt.control.laws import HighLevelGains
from twisttilt.errors import InputError
from twisttilt.link.mavlink import PARAMETERS, RX_PI, GainParameters, OffboardReference
from twisttilt.link.runtime import ScenarioReference
from twisttilt.rotations import euler_zyx2mat, mat2euler_zyx, quat_wxyz2mat
from twisttilt.scenarios import load_scenario, reference_trajectory


@pytest.mark.parametrize(("text", "expected"), [("127.0.0.1:14600", ("127.0.0.1", 14600)),
                                                 ("udp://127.0.0.1:5", ("127.0.0.1", 5)),
                                                 ("udp:localhost:65535", ("localhost", 65535))])
def test_parse_endpoint(text, expected):
    assert parse_endpoint(text, option="--link") == expected


@pytest.mark.parametrize("text", ["127.0.0.1", "127.0.0.1:0", ":14600", "127.0.0.1:x", "127.0.0.1:65536"])
def test_parse_endpoint_refuses_with_the_option_named(text):
    with pytest.raises(InputError, match="--link"):
        parse_endpoint(text, option="--link")


def test_a_bind_address_may_ask_for_any_port():
    assert parse_endpoint("127.0.0.1:0", option="--mavlink", bind=True) == ("127.0.0.1", 0)


def test_gain_parameters_read_check_and_rebuild_the_gains():
    table = HighLevelGains.table_5_1()
    params = GainParameters(table, factor=4.0)
    assert len(PARAMETERS) == 18 and set(params.values) == set(PARAMETERS)
    assert params.values["POS_KP_Z"] == table.position.kp[2] and params.values["ATT_KD_Y"] == table.attitude.kd[2]
    assert params.check("POS_KP_Z", 4.0 * table.position.kp[2]) is None
    assert "outside" in params.check("POS_KP_Z", 4.0 * table.position.kp[2] * 1.001)
    assert "outside" in params.check("POS_KP_Z", -0.1)
    assert "finite" in params.check("POS_KP_Z", float("nan"))
    assert "unknown" in params.check("POS_KP_W", 1.0)
    assert params.limits["ATT_KI_R"] == (0.0, 1.0)  # Table 5.1 has no attitude integral: [0, 1]
    params.values["POS_KD_Y"] = 2.5
    g = params.gains()
    assert g.position.kd[1] == 2.5 and g.position.kd[0] == table.position.kd[0]
    np.testing.assert_array_equal(g.attitude.integral_limit, table.attitude.integral_limit)


def test_the_offboard_reference_slews_to_its_target_and_stops_there():
    ref = OffboardReference(np.zeros(3), 0.0, slew_m_s=0.1, slew_yaw_rad_s=0.15, dt_s=0.01)
    ref.set_target(np.array([0.05, 0.0, 0.3]), yaw_rad=0.3)
    samples = [ref.sample(k) for k in range(400)]
    z = np.array([s.reference.p_W_m[0, 2] for s in samples])
    np.testing.assert_allclose(z[:299], 0.001 * np.arange(1, 300), atol=1e-12)  # 0.1 m/s at 100 Hz
    assert z[-1] == 0.3 and samples[-1].reference.v_W_m_s[0, 2] == 0.0
    assert samples[10].reference.v_W_m_s[0, 2] == pytest.approx(0.1)
    assert samples[-1].reference.rpy_rad[0, 2] == pytest.approx(0.3)
    np.testing.assert_allclose(samples[-1].reference.R_WB[0], euler_zyx2mat(np.array([0.0, 0.0, 0.3])), atol=1e-12)


def test_the_scenario_reference_holds_its_last_pose_past_its_end():
    scen = load_scenario("hover")
    traj = reference_trajectory(scen, dt_s=0.01)
    ticks = truncated(scen, 25.0, 100)
    assert ticks == 2501
    ref = ScenarioReference(traj, length=ticks)
    inside, past = ref.sample(len(traj.t_s) - 1), ref.sample(ticks - 1)
    np.testing.assert_array_equal(past.reference.p_W_m, inside.reference.p_W_m)
    assert not past.reference.v_W_m_s.any() and not past.force_W_N.any()
    assert past.t_s == pytest.approx(25.0)


def test_the_ned_frame_is_a_half_turn_about_x():
    p_W = np.array([1.0, 2.0, 3.0])
    assert (RX_PI @ p_W).tolist() == [1.0, -2.0, -3.0]
    R_WB = euler_zyx2mat(np.array([0.1, -0.2, 0.7]))
    rpy_ned = mat2euler_zyx(RX_PI @ R_WB @ RX_PI)
    np.testing.assert_allclose(rpy_ned, [0.1, 0.2, -0.7], atol=1e-12)  # roll kept, pitch and yaw change sign


def test_the_link_loses_the_position_after_as_many_silent_ticks_as_the_multibody_plant():
    from twisttilt.link.vehicle_link import STALE_LIMIT_TICKS
    from twisttilt.models.multibody.plant import MAX_STALE_TICKS

    assert STALE_LIMIT_TICKS == MAX_STALE_TICKS  # duplicated so that the link's module needs no MuJoCo


def test_frames_against_known_answers():
    from twisttilt.link.frames import R_wb_from_q, ned_from_w, q_ned_frd, w_from_ned

    np.testing.assert_array_equal(ned_from_w([[1.0, 2.0, 3.0], [0.0, -1.0, 0.5]]), [[1, -2, -3], [0, 1, -0.5]])
    np.testing.assert_array_equal(w_from_ned(ned_from_w([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0])
    c, s = np.cos(np.radians(12.5)), np.sin(np.radians(12.5))
    h = np.sqrt(0.5)
    known = {  # (roll, pitch, yaw) of B in W, z up → MAVLink's quaternion of R_NED_FRD (w, x, y, z)
        # yaw +90° about W's up: the nose points to W's +y (left of north), west in NED: yaw −90°
        (0.0, 0.0, 90.0): [h, 0.0, 0.0, -h],
        # roll +25°: the left side rises, so the right side (FRD's +y) dips, down in NED: roll +25° in FRD too
        (25.0, 0.0, 0.0): [c, s, 0.0, 0.0],
        # pitch +25° about B's left axis puts the nose down; nose down is a negative pitch in FRD
        (0.0, 25.0, 0.0): [c, 0.0, -s, 0.0],
    }
    for rpy_deg, q in known.items():
        np.testing.assert_allclose(q_ned_frd(euler_zyx2mat(np.radians(rpy_deg))), q, atol=1e-12)
    # the body axes, physically: the nose after pitching 25° (W: z up) points down in NED
    R = euler_zyx2mat(np.radians([0.0, 25.0, 0.0]))
    nose_ned = quat_wxyz2mat(q_ned_frd(R)) @ np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(nose_ned, [np.cos(np.radians(25)), 0.0, np.sin(np.radians(25))], atol=1e-12)
    # batch = single, and the round trip (a MAVLink float quaternion is normalised on the way in)
    rng = np.random.default_rng(3)
    Rs = euler_zyx2mat(rng.uniform(-1.5, 1.5, size=(20, 3)))
    qs = q_ned_frd(Rs)
    np.testing.assert_allclose(qs[7], q_ned_frd(Rs[7]), atol=0)
    np.testing.assert_allclose(R_wb_from_q(qs.astype(np.float32)), Rs, atol=1e-6)


def test_the_offboard_client_sends_the_reference_in_ned_and_frd():
    pytest.importorskip("pymavlink")
    from twisttilt.link.offboard import ATTITUDE_MASK, POSITION_YAW_MASK, mavlink, setpoint_messages

    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    pos, att = setpoint_messages(mav, 1234, np.array([0.5, 0.5, 1.0]), np.radians([0.0, 0.0, 45.0]))
    assert (pos.x, pos.y, pos.z) == (0.5, -0.5, -1.0) and pos.yaw == pytest.approx(-np.pi / 4)
    assert pos.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert pos.type_mask == POSITION_YAW_MASK == 0b100111111000  # position and yaw; no FORCE_SET (bit 9)
    np.testing.assert_allclose(att.q, [np.cos(np.pi / 8), 0.0, 0.0, -np.sin(np.pi / 8)], atol=1e-7)
    assert att.type_mask == ATTITUDE_MASK and att.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    # through the wire and back as the endpoint reads it: the same W position and angles
    back = mavlink.MAVLink(None)
    got = [back.decode(bytearray(m.pack(mav))) for m in (pos, att)]
    from twisttilt.link.frames import R_wb_from_q, w_from_ned
    from twisttilt.rotations import mat2euler_zyx

    np.testing.assert_allclose(w_from_ned([got[0].x, got[0].y, got[0].z]), [0.5, 0.5, 1.0], atol=1e-7)
    np.testing.assert_allclose(mat2euler_zyx(R_wb_from_q(np.array(got[1].q))), np.radians([0, 0, 45]), atol=1e-6)


def test_the_failsafe_files_read_with_their_sources_and_lab_is_the_default_config():
    from twisttilt.link.failsafes import failsafe_names, read_failsafes
    from twisttilt.link.mavlink import EndpointConfig

    assert failsafe_names() == ["lab", "open-sim"]
    lab = read_failsafes("lab")
    assert EndpointConfig() == EndpointConfig(**lab.limits)  # the dataclass defaults are the lab file's
    assert lab.provenance["fence.xy_m"].startswith("assumed") and len(lab.provenance) == len(lab.limits) == 16
    open_sim = EndpointConfig.from_file("open-sim", port=0)
    assert open_sim.fence_xy_m == 0.7 and open_sim.fence_tilt_rad == pytest.approx(np.radians(30)) and not open_sim.port
    assert open_sim.fence_xy_m > 0.5 and open_sim.fence_z_m[1] > 1.0  # composite-40s reaches 0.5 m and 1 m


def test_a_bad_failsafe_file_names_the_file_and_the_key(tmp_path):
    from twisttilt.errors import InputError
    from twisttilt.link.failsafes import read_failsafes

    text = read_failsafes("lab").path.read_text()
    for old, new, words in (
        ("xy_m = { value = 0.08,", "xy_m = { value = -0.08,", ("fence.xy_m", "outside")),
        ("z_m = { value = [0.05, 0.8]", "z_m = { value = [0.8, 0.05]", ("fence.z_m", "low < high")),
        ("[joints]", "[joints]\nstuck_deg = { value = 1, source = \"assumed\" }", ("joints.stuck_deg", "unknown")),
        ("lost_s = { value = 2.0, source = \"assumed", "lost_s = { value = 2.0, source = \"guessed", ("link.lost_s",)),
    ):
        bad = tmp_path / "bad.toml"
        assert old in text, old
        bad.write_text(text.replace(old, new, 1))
        with pytest.raises(InputError) as e:
            read_failsafes(bad)
        assert str(bad) in str(e.value) and all(w in str(e.value) for w in words), str(e.value)
    with pytest.raises(InputError, match="unknown failsafe 'moon'"):
        read_failsafes("moon")


def test_binding_beyond_loopback_is_told():
    from twisttilt.app.realtime import beyond_loopback_warning, is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("127.3.4.5")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.20") and not is_loopback("no such host.invalid")
    assert "--signing-key" in beyond_loopback_warning("--mavlink", "0.0.0.0", signed=False)
    assert "--signing-key" not in beyond_loopback_warning("--mavlink", "0.0.0.0", signed=True)


def test_run_refuses_a_bind_address_it_cannot_use(tmp_path):
    from twisttilt.app.realtime import run_command

    warned = []
    with pytest.raises(InputError, match=r"--bind 192\.0\.2\.1: cannot bind the vehicle link there"):
        run_command(scenario="hover", link="127.0.0.1:9", bind="192.0.2.1", out=tmp_path / "r", warn=warned.append)
    assert warned and "not a loopback address" in warned[0]
    with pytest.raises(InputError, match="--bind is the vehicle link's address"):
        run_command(scenario="hover", bind="0.0.0.0", out=tmp_path / "r")
