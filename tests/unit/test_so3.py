"""Attitude on SO(3): rotation maps, setpoints as quaternion / axis–angle / turn, the geodesic reference generator,
geodesic metrics and the tracking bounds (issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from twisttilt.analysis.metrics import attitude_errors, geodesic_metrics, tracking_errors, tracking_held
from twisttilt.rotations import (
    axis_rotation,
    continuous_quaternions,
    euler_zyx2mat,
    geodesic_angle,
    mat2euler_zyx,
    mat2quat_wxyz,
    so3_exp,
    so3_log,
)
from twisttilt.scenarios import (
    ScenarioError,
    TrackingBounds,
    default_tracking_bounds,
    load_scenario,
    profile_duration,
    reference_trajectory,
    rest_to_rest_profile,
)
from twisttilt.sim.logschema import quaternion_columns
from twisttilt.sim.loop import TrackingWatch

DT = 0.01


def write(tmp_path, body: str, name: str = "s") -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'schema = 1\nname = "{name}"\nduration_s = 30.0\n' + body)
    return str(path)


# --- rotation maps ----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, 2.0, math.pi - 1e-7, math.pi])
def test_so3_log_inverts_exp_at_small_angles_and_at_pi(angle):
    axis = np.array([0.3, -0.5, 0.81])
    axis /= np.linalg.norm(axis)
    R = so3_exp(axis * angle)
    assert R @ R.T == pytest.approx(np.eye(3), abs=1e-15)
    v = so3_log(R)
    assert np.linalg.norm(v) == pytest.approx(angle, abs=1e-12)
    assert so3_exp(v) == pytest.approx(R, abs=1e-12)  # at π either axis sign is a logarithm of the same R


def test_so3_exp_is_the_axis_rotation():
    for k, axis in enumerate("xyz"):
        v = np.zeros(3)
        v[k] = 0.7
        assert so3_exp(v) == pytest.approx(axis_rotation(axis, 0.7), abs=1e-15)


def test_continuous_quaternions_remove_the_sign_jumps_of_a_full_turn():
    s = np.linspace(0.0, 2 * math.pi, 400)
    q = mat2quat_wxyz(so3_exp(s[:, None] * np.array([0.0, 1.0, 0.0])))  # w ≥ 0: jumps at 180°
    assert np.abs(np.diff(q, axis=0)).max() > 1.0
    qc = continuous_quaternions(q)
    assert np.abs(np.diff(qc, axis=0)).max() < 0.01
    assert qc[-1] == pytest.approx([-1.0, 0.0, 0.0, 0.0], abs=1e-12)  # one turn: −q, the same rotation


# --- geodesic metrics on synthetic rotations ---------------------------------------------------------------------

def frame_of(R_ref: np.ndarray, R: np.ndarray, *, dp: np.ndarray | None = None, quaternions: bool = True):
    K = len(R)
    cols = {"time_s": np.arange(K) * DT}
    d = np.zeros((K, 3)) if dp is None else dp
    for i, c in enumerate("xyz"):
        cols[f"{c}_ref_m"], cols[f"{c}_m"] = np.zeros(K), d[:, i]
    for name, rot in (("_ref_rad", R_ref), ("_rad", R)):
        rpy = mat2euler_zyx(rot)
        for i, a in enumerate(("roll", "pitch", "yaw")):
            cols[f"{a}{name}"] = rpy[:, i]
    if quaternions:
        for ref, rot in ((True, R_ref), (False, R)):
            q = mat2quat_wxyz(rot)
            for i, c in enumerate(quaternion_columns(ref=ref)):
                cols[c] = q[:, i]
    return pd.DataFrame(cols)


@pytest.mark.parametrize("quaternions", [True, False])
def test_geodesic_error_is_the_angle_and_axis_of_the_offset_past_90_degrees_of_pitch(quaternions):
    """Reference pitched 100° (past the Euler singularity), vehicle off by exactly 2° about its body x axis."""
    pitch = np.radians(np.linspace(95.0, 175.0, 50))
    R_ref = axis_rotation("y", pitch)
    off = np.radians(2.0) * np.array([1.0, 0.0, 0.0])
    R = R_ref @ so3_exp(off)
    err = attitude_errors(frame_of(R_ref, R, quaternions=quaternions))
    assert err["attitude_deg"].to_numpy() == pytest.approx(2.0, abs=1e-9)
    assert err["attitude_x_deg"].to_numpy() == pytest.approx(2.0, abs=1e-9)
    assert np.abs(err[["attitude_y_deg", "attitude_z_deg"]].to_numpy()).max() < 1e-9


def test_euler_differences_fold_where_the_geodesic_error_does_not():
    """Reference at 91° of pitch, vehicle 2° behind it at 89°: Z-Y-X reads the reference as roll = yaw = 180°."""
    R_ref = axis_rotation("y", np.radians(np.full(10, 91.0)))
    R = R_ref @ so3_exp(np.radians(-2.0) * np.array([0.0, 1.0, 0.0]))
    fr = frame_of(R_ref, R)
    assert attitude_errors(fr)["attitude_deg"].to_numpy() == pytest.approx(2.0, abs=1e-9)
    assert attitude_errors(fr)["attitude_y_deg"].to_numpy() == pytest.approx(-2.0, abs=1e-9)
    euler = tracking_errors(fr)
    assert np.abs(euler["roll_deg"]).min() == pytest.approx(180.0, abs=1e-6)
    assert np.abs(euler["yaw_deg"]).min() == pytest.approx(180.0, abs=1e-6)


def test_geodesic_metrics_rms_and_max_of_a_known_error_history():
    """|e| = 3° for half the samples and 4° for the other half about body z: RMS √((9 + 16)/2), max 4°."""
    K = 100
    R_ref = euler_zyx2mat(np.tile([0.4, 1.2, -2.0], (K, 1)))
    ang = np.radians(np.where(np.arange(K) < K // 2, 3.0, -4.0))
    R = R_ref @ so3_exp(ang[:, None] * np.array([0.0, 0.0, 1.0]))
    dp = np.zeros((K, 3))
    dp[:, 0], dp[:, 1] = 0.03, 0.04  # |Δp| = 5 cm
    m = geodesic_metrics(frame_of(R_ref, R, dp=dp))
    assert m["rms_error"]["attitude_deg"] == pytest.approx(math.sqrt(12.5), rel=1e-9)
    assert m["max_error"]["attitude_deg"] == pytest.approx(4.0, rel=1e-9)
    assert m["rms_error"]["attitude_z_deg"] == pytest.approx(math.sqrt(12.5), rel=1e-9)
    assert m["max_error"]["attitude_z_deg"] == pytest.approx(4.0, rel=1e-9)
    assert m["max_error"]["attitude_x_deg"] == pytest.approx(0.0, abs=1e-9)
    assert m["rms_error"]["position_m"] == pytest.approx(0.05, rel=1e-12)


def test_geodesic_angle_of_a_half_turn():
    assert geodesic_angle(np.eye(3), axis_rotation("x", math.pi)) == pytest.approx(math.pi, abs=1e-12)


# --- setpoints -------------------------------------------------------------------------------------------------------

SLEW = "[slew]\nattitude_rad_s = 0.5\nattitude_rad_s2 = 0.8\n"


def test_quaternion_axis_angle_and_euler_setpoints_of_one_attitude_give_the_same_reference(tmp_path):
    rpy = np.radians([20.0, 60.0, 30.0])
    R = euler_zyx2mat(rpy)
    q = mat2quat_wxyz(R)
    v = so3_log(R)
    angle = float(np.linalg.norm(v))
    bodies = {
        "euler": f"roll_deg = {math.degrees(rpy[0])!r}\npitch_deg = {math.degrees(rpy[1])!r}\n"
                 f"yaw_deg = {math.degrees(rpy[2])!r}\n",
        "quat": f"q_wxyz = {q.tolist()!r}\n",
        "axis": f"axis_W = {(v / angle).tolist()!r}\nangle_deg = {math.degrees(angle)!r}\n",
    }
    refs = {k: reference_trajectory(load_scenario(write(tmp_path, SLEW + f"[[setpoints]]\nt_s = 2.0\n{b}", k)),
                                    dt_s=DT) for k, b in bodies.items()}
    for k in ("quat", "axis"):
        assert refs[k].R_WB == pytest.approx(refs["euler"].R_WB, abs=1e-12), k
        assert refs[k].w_B_rad_s == pytest.approx(refs["euler"].w_B_rad_s, abs=1e-12), k
        assert refs[k].dw_B_rad_s2 == pytest.approx(refs["euler"].dw_B_rad_s2, abs=1e-12), k
    assert refs["euler"].R_WB[-1] == pytest.approx(R, abs=1e-12)


def test_flip_reference_respects_its_limits_and_its_feed_forward_is_its_own_derivative():
    sc = load_scenario("flip-pitch-360")
    ref = reference_trajectory(sc, dt_s=DT)
    w_max, a_max = sc.attitude_rate_rad_s, sc.attitude_accel_rad_s2
    w, dw = ref.w_B_rad_s, ref.dw_B_rad_s2
    assert np.linalg.norm(w, axis=1).max() == pytest.approx(w_max, rel=1e-12)  # the limit is used
    assert np.linalg.norm(w, axis=1).max() <= w_max * (1 + 1e-12)
    assert np.linalg.norm(dw, axis=1).max() <= a_max * (1 + 1e-12)
    # Finite differences of the attitude: the body-frame increment log(R_kᵀR_{k+1})/dt is the trapezoid of ω_k and
    # ω_{k+1} (exact inside each quadratic piece of s(t); a piece change inside a step costs at most α·dt/2).
    inc = so3_log(np.swapaxes(ref.R_WB[:-1], -1, -2) @ ref.R_WB[1:]) / DT
    assert inc == pytest.approx(0.5 * (w[:-1] + w[1:]), abs=0.5 * a_max * DT + 1e-9)
    # ... and of the rate: (ω_{k+1} − ω_k)/dt is the mean of ω̇ over the step, within the same piece-change bound.
    fd = np.diff(w, axis=0) / DT
    assert fd == pytest.approx(0.5 * (dw[:-1] + dw[1:]), abs=a_max + 1e-9)
    inside = np.all(np.abs(fd - dw[:-1]) < 1e-9, axis=1)
    assert inside.mean() > 0.97  # away from the 4 piece changes the difference is the feed-forward exactly
    # A full turn about y_B: the increments add up to 2π, through 180° at mid-turn, and it ends where it started.
    assert inc[:, 1].sum() * DT == pytest.approx(2 * math.pi, abs=1e-9)
    assert np.abs(inc[:, [0, 2]]).max() < 1e-9
    mid = sc.setpoints[-1].t_s + 0.5 * profile_duration(2 * math.pi, w_max, a_max)
    k = round(mid / DT)
    assert geodesic_angle(ref.R_WB[k], axis_rotation("y", math.pi)) < w_max * DT
    assert ref.R_WB[-1] == pytest.approx(np.eye(3), abs=1e-9)


@pytest.mark.parametrize(("angle", "rate", "accel"), [(math.pi, 0.5, 0.5), (0.1, 0.5, 0.5), (1.0, 0.2, math.inf)])
def test_rest_to_rest_profile_ends_at_the_angle_at_rest(angle, rate, accel):
    T = profile_duration(angle, rate, accel)
    tau = np.linspace(-1.0, T + 1.0, 20001)
    s, ds, dds = rest_to_rest_profile(tau, angle, rate, accel)
    assert s[0] == 0.0 and s[-1] == angle
    assert ds.max() <= rate * (1 + 1e-12) and np.abs(dds).max() <= accel
    assert np.abs(np.diff(s)).max() <= rate * (tau[1] - tau[0]) * (1 + 1e-9)  # s continuous
    assert np.trapezoid(ds, tau) == pytest.approx(angle, rel=1e-4)


def test_turns_queue_and_a_hold_keeps_the_attitude(tmp_path):
    """Two 180° roll turns set 1 s apart: the second waits for the first, then the vehicle is upright again; a
    turn of −90° about a body axis after that is relative to the level target."""
    body = SLEW + ("[[setpoints]]\nt_s = 1.0\nrotate_axis_B = [1.0, 0.0, 0.0]\nrotate_deg = 180.0\n"
                   "[[setpoints]]\nt_s = 2.0\nrotate_axis_B = [1.0, 0.0, 0.0]\nrotate_deg = 180.0\n"
                   "[[setpoints]]\nt_s = 3.0\nrotate_axis_B = [0.0, 0.0, 1.0]\nrotate_deg = -90.0\n")
    sc = load_scenario(write(tmp_path, body))
    assert sc.attitude_on_so3
    ref = reference_trajectory(sc, dt_s=DT)
    T = profile_duration(math.pi, 0.5, 0.8)
    k = math.ceil((1.0 + T) / DT)  # the first sample after the first turn's end, where the second has begun
    tau = k * DT - (1.0 + T)
    assert geodesic_angle(ref.R_WB[k], axis_rotation("x", math.pi)) == pytest.approx(0.5 * 0.8 * tau**2, abs=1e-12)
    assert geodesic_angle(ref.R_WB[k - 1], axis_rotation("x", math.pi)) < 0.5 * 0.8 * DT**2  # still finishing
    assert ref.R_WB[-1] == pytest.approx(axis_rotation("z", -math.pi / 2), abs=1e-9)
    assert np.abs(ref.w_B_rad_s[-100:]).max() == 0.0  # a hold: at rest


def test_euler_only_scenarios_keep_their_euler_reference():
    ref = reference_trajectory(load_scenario("composite-40s"), dt_s=DT)
    assert np.array_equal(ref.R_WB, euler_zyx2mat(ref.rpy_rad))


@pytest.mark.parametrize(("body", "words"), [
    ("q_wxyz = [0.9, 0.0, 0.0, 0.0]\n", ["setpoints[0].q_wxyz", "unit quaternion"]),
    ("axis_W = [0.0, 1.0, 0.0]\n", ["setpoints[0].angle_deg", "missing"]),
    ("rotate_deg = 90.0\n", ["setpoints[0].rotate_axis_B", "missing"]),
    ("axis_W = [0.0, 0.0, 0.0]\nangle_deg = 10.0\n", ["setpoints[0].axis_W", "nonzero"]),
    ("q_wxyz = [1.0, 0.0, 0.0, 0.0]\npitch_deg = 3.0\n", ["setpoints[0]", "more than once"]),
])
def test_bad_so3_setpoints_name_the_key(tmp_path, body, words):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(write(tmp_path, f"[[setpoints]]\nt_s = 1.0\n{body}"))
    for w in words:
        assert w in str(exc.value)


# --- tracking bounds -------------------------------------------------------------------------------------------------

def test_tracking_bounds_have_sources_and_a_scenario_overrides_them(tmp_path):
    base = default_tracking_bounds()
    assert base.attitude_rad == pytest.approx(math.radians(30.0)) and base.hold_s == 1.0
    assert all(src.startswith("assumed") for _, src in base.sources)
    sc = load_scenario(write(tmp_path, "[tracking]\nattitude_deg = 10.0\nhold_s = 0.5\n", "own"))
    b = sc.tracking_bounds
    assert b.attitude_rad == pytest.approx(math.radians(10.0)) and b.hold_s == 0.5
    assert b.position_m == base.position_m
    assert dict(b.sources)["attitude_deg"] == "scenario own.toml"
    with pytest.raises(ScenarioError, match=r"tracking\.hold_s"):
        load_scenario(write(tmp_path, "[tracking]\nhold_s = -1.0\n", "bad"))


def test_tracking_watch_needs_the_whole_hold_time_beyond_the_bound():
    b = TrackingBounds(attitude_rad=math.radians(30.0), position_m=0.5, hold_s=0.05, distance_m=100.0)
    watch = TrackingWatch(b, n=2, dt_s=DT)
    p_ref, R_ref = np.zeros(3), np.eye(3)
    off = np.stack([so3_exp([0.0, math.radians(31.0), 0.0]), np.eye(3)])  # vehicle 0 beyond, 1 inside
    p = np.zeros((2, 3))
    alive = np.ones(2, dtype=bool)
    for k in range(4):  # 4 ticks beyond: not yet the 5 of 0.05 s
        assert watch.update(p, off, p_ref, R_ref, k * DT, alive) == []
    assert watch.update(p, np.stack([np.eye(3)] * 2), p_ref, R_ref, 0.04, alive) == []  # back inside: reset
    for k in range(4):
        assert watch.update(p, off, p_ref, R_ref, 0.05 + k * DT, alive) == []
    ((i, failure),) = watch.update(p, off, p_ref, R_ref, 0.09, alive)
    assert i == 0 and failure.kind == "tracking_lost" and failure.detail == "attitude"
    assert failure.value == pytest.approx(math.radians(31.0)) and failure.since_s == pytest.approx(0.05)
    p_far = np.array([[0.0, 0.0, 0.0], [0.0, 0.6, 0.0]])
    lost = [watch.update(p_far, np.stack([np.eye(3)] * 2), p_ref, R_ref, 1.0 + k * DT, alive) for k in range(5)]
    assert lost[:4] == [[]] * 4 and lost[4][0][0] == 1 and lost[4][0][1].detail == "position"


def test_tracking_held_reads_the_bounds_back_from_a_log():
    K = 300
    R_ref = np.broadcast_to(np.eye(3), (K, 3, 3))
    ang = np.where((np.arange(K) >= 100) & (np.arange(K) < 199), math.radians(40.0), 0.0)  # 0.99 s beyond
    R = so3_exp(ang[:, None] * np.array([0.0, 1.0, 0.0]))
    b = TrackingBounds(attitude_rad=math.radians(30.0), position_m=0.5, hold_s=1.0, distance_m=100.0)
    held = tracking_held(frame_of(R_ref, R), b)
    assert held["held"] and held["longest_beyond_s"] == pytest.approx(0.99)
    ang[199] = math.radians(40.0)
    held = tracking_held(frame_of(R_ref, so3_exp(ang[:, None] * np.array([0.0, 1.0, 0.0]))), b)
    assert not held["held"] and held["longest_beyond_s"] == pytest.approx(1.0)


def test_inside_tracking_kernel_is_the_numpy_expression_and_nan_is_outside():
    from twisttilt.kernels import inside_tracking

    rng = np.random.default_rng(4)
    R_ref = so3_exp(rng.normal(size=3))
    p_ref = rng.normal(size=3)
    cos_b, pos2 = math.cos(math.radians(30.0)), 0.25
    for _ in range(200):
        n = int(rng.integers(1, 4))
        R = R_ref @ so3_exp(rng.normal(scale=0.4, size=(n, 3)))
        p = p_ref + rng.normal(scale=0.3, size=(n, 3))
        cos_err = 0.5 * (np.einsum("ij,nij->n", R_ref, R) - 1.0)
        expected = bool(np.all((cos_err >= cos_b) & (((p - p_ref) ** 2).sum(-1) <= pos2)))
        assert inside_tracking(p, R, p_ref, R_ref, cos_b, pos2) == expected
    p = np.full((1, 3), np.nan)
    assert not inside_tracking(p, R_ref[None], p_ref, R_ref, cos_b, pos2)


def test_phases_of_so3_setpoints_are_named_by_their_rotation():
    from twisttilt.analysis.metrics import scenario_phases

    names = [p.name for p in scenario_phases(load_scenario("flip-roll-180"))]
    assert names == ["0: start", "1: z → (1.0)", "2: turn 180.0° about (1.0, 0.0, 0.0)_B",
                     "3: turn 180.0° about (-1.0, 0.0, 0.0)_B"]
    sweep = [p.name for p in scenario_phases(load_scenario("orientation-sweep"))]
    assert sweep[3] == "3: attitude → q(1.0, 0.0, 0.0, 0.0)"


class _Spy:
    """A controller that records the angular acceleration each reference carries and commands hover."""

    def __init__(self, inner):
        self.inner, self.dw = inner, []

    def initial_memory(self, batch_shape=()):
        return self.inner.initial_memory(batch_shape)

    def step(self, measurement, reference, memory):
        self.dw.append(None if reference.dw_B_rad_s2 is None else reference.dw_B_rad_s2.copy())
        return self.inner.step(measurement, reference, memory)


@pytest.mark.parametrize("so3", [True, False])
def test_the_loop_feeds_the_so3_reference_acceleration_forward_and_not_slewed_euler_rates(tmp_path, vehicle, so3):
    from twisttilt.sim.loop import RunConfig, fly, scheme_controller

    turn = ("rotate_axis_B = [1.0, 0.0, 0.0]\nrotate_deg = 20.0\n" if so3 else "roll_deg = 20.0\n")
    slew = SLEW if so3 else "[slew]\nroll_rad_s = 0.5\n"
    path = tmp_path / "turn.toml"
    path.write_text(f'schema = 1\nname = "turn"\nduration_s = 2.0\n{slew}[[setpoints]]\nt_s = 0.5\n{turn}')
    sc = load_scenario(str(path))
    assert sc.attitude_on_so3 is so3
    spy = _Spy(scheme_controller(vehicle, RunConfig()))
    fly(vehicle, sc, RunConfig(), controller=spy)
    ref = reference_trajectory(sc, dt_s=DT)
    if not so3:
        assert all(dw is None for dw in spy.dw)  # eq. 5.2 as the dissertation flies it
        return
    dw = np.concatenate(spy.dw)
    np.testing.assert_array_equal(dw, ref.dw_B_rad_s2[: len(dw)])  # the generator's own s̈ â, tick for tick
    assert np.abs(dw[:, 0]).max() == pytest.approx(0.8) and np.abs(dw[:, 1:]).max() == 0.0
