"""Sensor models and fusion: lever-arm maps both ways, latency, noise statistics, dropouts, batches."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

import oracles
from twisttilt.control.schemes import Measurement
from twisttilt.models import sensors as S
from twisttilt.models.sensors import (
    SensorParams,
    SensorParamsError,
    SensorReadings,
    fuse,
    initial_sensor_state,
    sensor_step,
    spawn_generators,
)
from twisttilt.rotations import mat2quat_wxyz as mat2quat_fast
from twisttilt.rotations import quat_wxyz2mat

vec = arrays(float, 3, elements=st.floats(-5, 5, allow_nan=False, width=64))
quat = arrays(float, 4, elements=st.floats(-1, 1, allow_nan=False)).filter(lambda q: np.linalg.norm(q) > 0.1)


def _R(q_wxyz):
    q = np.asarray(q_wxyz, dtype=float)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]] / np.linalg.norm(q, axis=-1, keepdims=True)).as_matrix()


def _truth_sensor(p, v, R, w, r):
    """Independent formulas (np.cross, einsum) for sensor i's point position and velocity."""
    p_s = p[..., None, :] + np.einsum("...ij,nj->...ni", R, r)
    v_s = v[..., None, :] + np.einsum("...ij,...nj->...ni", R, np.cross(w[..., None, :], r))
    return p_s, v_s


def _assert_meas(m: Measurement, p, v, R, w, atol=1e-12):
    np.testing.assert_allclose(m.p_WB_m, p, rtol=0, atol=atol)
    np.testing.assert_allclose(m.v_WB_m_s, v, rtol=0, atol=atol)
    np.testing.assert_allclose(m.R_WB, R, rtol=0, atol=atol)
    np.testing.assert_allclose(m.w_WB_B_rad_s, w, rtol=0, atol=atol)


# ------------------------------------------------------------------------------------- ideal sensors


@settings(max_examples=80, deadline=None, derandomize=True)
@given(vec, vec, quat, vec, st.sampled_from([None, 1, 3]), st.integers(0, 2**32 - 1))
def test_ideal_sensors_fuse_back_to_the_truth(p, v, q, w, n_mounts, seed):
    """Truth → sensor points → back to B is the identity: the lever-arm maps are inverse to each other."""
    if n_mounts is None:
        params = SensorParams.ideal()
    else:
        mounts = np.random.default_rng(seed).uniform(-0.5, 0.5, (n_mounts, 3))
        params = SensorParams.ideal(mount_B_m=tuple(map(tuple, mounts)))
    R = _R(q)
    state = initial_sensor_state(np.zeros(3), np.eye(3), params=params)
    rd, state = sensor_step(p, v, R, w, state, params=params, rng=None)
    assert rd.valid.all() and rd.valid.shape == (params.n_sensors,)
    # the readings themselves, against independent formulas
    p_s, v_s = _truth_sensor(p, v, R, w, np.array(params.mount_B_m))
    np.testing.assert_allclose(rd.p_WS_m, p_s, atol=1e-12)
    np.testing.assert_allclose(rd.v_WS_m_s, v_s, atol=1e-12)
    np.testing.assert_allclose(_R(rd.q_WS_wxyz), np.broadcast_to(R, (params.n_sensors, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(rd.w_WS_S_rad_s, np.broadcast_to(w, (params.n_sensors, 3)), atol=0)
    m, info = fuse(rd, params=params, previous=None)
    _assert_meas(m, p, v, R, w)
    assert info.n_valid == params.n_sensors and info.stale_ticks == 0


def test_sensor_velocity_is_the_derivative_of_the_sensor_position():
    """Finite differences of the reported sensor positions along a rigid motion give the reported velocity."""
    params = SensorParams.ideal()
    p0, v = np.array([0.3, -0.2, 1.0]), np.array([0.4, -0.7, 0.2])
    R0, w = _R([0.9, 0.1, -0.3, 0.2]), np.array([0.8, -1.1, 2.0])
    state = initial_sensor_state(p0, R0, params=params)

    def at(t):
        R = R0 @ Rotation.from_rotvec(w * t).as_matrix()  # constant body rate: Ṙ = R [w]×
        return sensor_step(p0 + v * t, v, R, w, state, params=params, rng=None)[0]

    h = 1e-5
    fd = (at(h).p_WS_m - at(-h).p_WS_m) / (2 * h)
    np.testing.assert_allclose(at(0.0).v_WS_m_s, fd, atol=1e-8)


def test_fast_rotation_to_quaternion_matches_scipy_including_half_turns():
    Rs = Rotation.random(2000, random_state=3)
    half = Rotation.from_rotvec(np.pi * Rotation.random(200, random_state=4).apply([1.0, 0, 0]))
    for rot in (Rs, half, Rotation.identity(1)):
        q = mat2quat_fast(rot.as_matrix())
        q_ref = rot.as_quat()[..., [3, 0, 1, 2]]
        np.testing.assert_allclose(np.abs(np.sum(q * q_ref, -1)), 1.0, atol=1e-12)
        np.testing.assert_allclose(quat_wxyz2mat(q), rot.as_matrix(), atol=1e-14)


# ------------------------------------------------------------------------------------------ latency


def _trajectory(T, seed=0):
    rng = np.random.default_rng(seed)
    p = np.cumsum(rng.normal(0, 0.01, (T, 3)), 0)
    v = rng.normal(0, 0.5, (T, 3))
    R = Rotation.random(T, random_state=seed).as_matrix()
    w = rng.normal(0, 1.0, (T, 3))
    return p, v, R, w


@pytest.mark.parametrize("L", [0, 1, 2, 3])
def test_latency_delays_by_exactly_L_ticks(L):
    params = SensorParams.ideal(latency=True, latency_ticks=L)
    assert params.delay_s == pytest.approx(L / 100)
    p, v, R, w = _trajectory(20)
    p_init, R_init = np.array([0.0, 0.0, 0.1]), np.eye(3)
    state = initial_sensor_state(p_init, R_init, params=params)
    meas = None
    for k in range(20):
        rd, state = sensor_step(p[k], v[k], R[k], w[k], state, params=params, rng=None)
        meas, _ = fuse(rd, params=params, previous=meas)
        if k >= L:
            _assert_meas(meas, p[k - L], v[k - L], R[k - L], w[k - L])
        else:  # still the samples that were in flight at the start: the initial rest state
            _assert_meas(meas, p_init, np.zeros(3), R_init, np.zeros(3))


def test_latency_switch_overrides_latency_ticks():
    params = SensorParams(latency=False, latency_ticks=3)
    assert params.delay_ticks == 0
    assert initial_sensor_state(np.zeros(3), np.eye(3), params=params).pending.shape == (0, 2, 14)


# ------------------------------------------------------------------------------------- noise statistics


def test_noise_statistics_of_sensors_and_fusion():
    """Fixed pose, 40 000 independent samples (a batch): stds as configured, /√2 after averaging two."""
    N = 40_000
    params = SensorParams(
        dropouts=False, latency=False, position_noise_std_m=2e-3, attitude_noise_std_rad=math.radians(0.3),
        velocity_noise_std_m_s=0.02, gyro_noise_std_rad_s=0.01,
    )
    sp, sa, sv, sg = 2e-3, math.radians(0.3), 0.02, 0.01
    p, R = np.array([0.05, -0.02, 0.4]), _R([0.95, 0.1, -0.2, 0.15])
    zero = np.zeros(3)
    P, V, Rb, W = (np.broadcast_to(a, (N, *a.shape)) for a in (p, zero, R, zero))
    state = initial_sensor_state(P, Rb, params=params)
    rd, _ = sensor_step(P, V, Rb, W, state, params=params, rng=np.random.default_rng(42))
    m, _ = fuse(rd, params=params)
    r = np.array(params.mount_B_m)
    p_s, v_s = _truth_sensor(p, zero, R, zero, r)

    def check(err, std, what, tol=0.05):
        std = np.broadcast_to(std, err.shape[-1:])
        np.testing.assert_allclose(err.std(0), std, rtol=tol, err_msg=what)
        assert np.all(np.abs(err.mean(0)) < 4 * std / np.sqrt(N)), (what, err.mean(0))

    # each sensor on its own
    for i in range(2):
        check(rd.p_WS_m[:, i] - p_s[i], sp, f"sensor {i} position")
        check(rd.v_WS_m_s[:, i] - v_s[i], sv, f"sensor {i} velocity")
        check(rd.w_WS_S_rad_s[:, i], sg, f"sensor {i} gyro")
        rot_err = Rotation.from_matrix(R.T @ _R(rd.q_WS_wxyz[:, i])).as_rotvec()  # small random rotation
        check(rot_err, sa, f"sensor {i} attitude")
    # the fused measurement: two independent sensors averaged. Body-frame errors; the mean lever arm
    # r̄ = (0, 0, h) lets attitude (gyro) noise leak into x and y of position (velocity) by h·σ/√2.
    h = r[:, 2].mean()
    s2 = np.sqrt(0.5)
    check((m.p_WB_m - p) @ R, s2 * np.hypot(sp, np.array([sa * h, sa * h, 0.0])), "fused position")
    check((m.v_WB_m_s - zero) @ R, s2 * np.hypot(sv, np.array([sg * h, sg * h, 0.0])), "fused velocity")
    check(m.w_WB_B_rad_s, s2 * sg, "fused gyro")
    check(Rotation.from_matrix(np.swapaxes(m.R_WB, -1, -2) @ R).inv().as_rotvec(), s2 * sa, "fused attitude")
    np.testing.assert_allclose(m.R_WB @ np.swapaxes(m.R_WB, -1, -2), np.broadcast_to(np.eye(3), (N, 3, 3)),
                               atol=1e-12)


def test_position_noise_alone_averages_to_std_over_sqrt2():
    N = 40_000
    params = SensorParams(dropouts=False, latency=False, attitude_noise_std_rad=0.0)
    P, R = np.zeros((N, 3)), np.broadcast_to(_R([0.8, 0.3, 0.2, -0.1]), (N, 3, 3))
    state = initial_sensor_state(P, R, params=params)
    rd, _ = sensor_step(P, P, R, P, state, params=params, rng=np.random.default_rng(1))
    m, _ = fuse(rd, params=params)
    np.testing.assert_allclose(m.p_WB_m.std(0), params.position_noise_std_m / np.sqrt(2), rtol=0.05)
    np.testing.assert_allclose(m.R_WB, R, atol=1e-15)


# ------------------------------------------------------------------------------------------- dropouts


def _run_valid(params, V, T, seed):
    """Return the (T, V, n) valid masks and the last readings of V resting vehicles over T ticks."""
    P, R = np.zeros((V, 3)), np.broadcast_to(np.eye(3), (V, 3, 3))
    state = initial_sensor_state(P, R, params=params)
    rng = np.random.default_rng(seed)
    out = np.empty((T, V, params.n_sensors), dtype=bool)
    for k in range(T):
        rd, state = sensor_step(P, P, R, P, state, params=params, rng=rng)
        out[k] = rd.valid
    return out


def _run_lengths(missing):
    """Return the lengths of the runs of True along axis 0 of a (T, ...) mask (runs cut at the ends dropped)."""
    m = missing.reshape(missing.shape[0], -1).T.astype(np.int8)  # (series, T)
    d = np.diff(m, axis=1)
    lengths = []
    for row in d:
        starts, ends = np.flatnonzero(row == 1), np.flatnonzero(row == -1)
        ends = ends[ends > starts[0]] if len(starts) else ends[:0]
        k = min(len(starts), len(ends))
        lengths.append(ends[:k] - starts[:k])
    return np.concatenate(lengths)


def test_random_dropout_rate():
    params = SensorParams(noise=False, latency=False, dropout_probability=0.05, burst_enter_probability=0.0)
    valid = _run_valid(params, V=500, T=200, seed=3)
    assert params.missing_fraction == pytest.approx(0.05)
    assert (~valid).mean() == pytest.approx(0.05, rel=0.05)
    # independent samples: the runs of losses are geometric with mean 1 / (1 − p)
    assert _run_lengths(~valid).mean() == pytest.approx(1 / 0.95, rel=0.03)


def test_burst_dropouts_have_the_configured_mean_length_and_fraction():
    params = SensorParams(
        noise=False, latency=False, dropout_probability=0.0, burst_enter_probability=0.02,
        burst_leave_probability=0.25,
    )
    valid = _run_valid(params, V=100, T=3000, seed=5)
    lengths = _run_lengths(~valid)
    assert len(lengths) > 5000
    assert lengths.mean() == pytest.approx(1 / 0.25, rel=0.05)  # mean burst length 1 / p_leave
    assert (~valid).mean() == pytest.approx(params.burst_fraction, rel=0.05)  # p_e / (p_e + p_l)
    assert params.burst_fraction == pytest.approx(0.02 / 0.27)
    # bursts are per vehicle and per sensor: the two sensors of a vehicle are lost independently
    both = (~valid).all(-1).mean()
    assert both == pytest.approx(params.burst_fraction**2, rel=0.15)


def test_combined_dropout_fraction_and_ablation_keeps_the_random_stream():
    params = SensorParams(latency=False, dropout_probability=0.03, burst_enter_probability=0.01,
                          burst_leave_probability=0.2)
    valid = _run_valid(params, V=200, T=1000, seed=11)
    assert (~valid).mean() == pytest.approx(params.missing_fraction, rel=0.06)
    # switching the noise off (ablation) leaves the dropout pattern unchanged: common random numbers
    quiet = _run_valid(dataclasses.replace(params, noise=False), V=200, T=1000, seed=11)
    np.testing.assert_array_equal(valid, quiet)


def test_missing_sample_repeats_the_last_valid_reading_and_counts_its_age():
    ok = SensorParams(latency=False, dropouts=False)
    lost = dataclasses.replace(ok, dropouts=True, dropout_probability=1.0)
    rng = np.random.default_rng(0)
    p, v, R, w = _trajectory(10)
    state = initial_sensor_state(p[0], R[0], params=ok)
    rd0, state = sensor_step(p[0], v[0], R[0], w[0], state, params=ok, rng=rng)
    for k in range(1, 4):
        rd, state = sensor_step(p[k], v[k], R[k], w[k], state, params=lost, rng=rng)
        assert not rd.valid.any()
        np.testing.assert_array_equal(rd.packed, rd0.packed)
        np.testing.assert_array_equal(rd.age_ticks, [k, k])


def test_one_sensor_missing_fuses_the_other_alone():
    params = SensorParams(latency=False, dropouts=False, attitude_noise_std_rad=0.05)  # large, to be visible
    p, v, R, w = _trajectory(1, seed=9)
    state = initial_sensor_state(p[0], R[0], params=params)
    rd, _ = sensor_step(p[0], v[0], R[0], w[0], state, params=params, rng=np.random.default_rng(2))
    r = np.array(params.mount_B_m)
    both, _ = fuse(rd, params=params)
    for i in range(2):
        one = dataclasses.replace(rd, valid=np.arange(2) == i, age_ticks=np.where(np.arange(2) == i, 0, 1))
        m, info = fuse(one, params=params, previous=both)
        Ri = _R(rd.q_WS_wxyz[i])
        _assert_meas(
            m, rd.p_WS_m[i] - Ri @ r[i], rd.v_WS_m_s[i] - Ri @ np.cross(rd.w_WS_S_rad_s[i], r[i]), Ri,
            rd.w_WS_S_rad_s[i],
        )
        assert info.n_valid == 1 and info.stale_ticks == 0
    # and the average of both is neither of them
    assert not np.allclose(both.R_WB, _R(rd.q_WS_wxyz[0]), atol=1e-6)


def test_quaternion_signs_are_aligned_before_averaging():
    params = SensorParams.ideal()
    q = np.array([0.9, 0.3, -0.2, 0.1])
    q /= np.linalg.norm(q)
    r = np.array(params.mount_B_m)
    R = _R(q)
    p_s = R @ r.T
    rd = SensorReadings.from_signals(p_s.T, [q, -q], np.zeros((2, 3)), np.zeros((2, 3)), [True, True])
    m, _ = fuse(rd, params=params)
    _assert_meas(m, np.zeros(3), np.zeros(3), R, np.zeros(3))


@pytest.mark.parametrize("latency_ticks", [0, 2])
def test_both_missing_holds_the_previous_measurement_and_counts_stale_ticks(latency_ticks):
    ok = SensorParams(latency_ticks=latency_ticks, dropouts=False)
    lost = dataclasses.replace(ok, dropouts=True, dropout_probability=1.0)
    rng = np.random.default_rng(4)
    p, v, R, w = _trajectory(30, seed=4)
    state = initial_sensor_state(p[0], R[0], params=ok)
    meas = None
    for k in range(10):
        rd, state = sensor_step(p[k], v[k], R[k], w[k], state, params=ok, rng=rng)
        meas, info = fuse(rd, params=ok, previous=meas)
    last = meas
    for j in range(1, 15):
        k = 9 + j
        rd, state = sensor_step(p[k], v[k], R[k], w[k], state, params=lost, rng=rng)
        meas, info = fuse(rd, params=ok, previous=meas)
        if j <= latency_ticks:  # samples taken before the loss are still in flight
            assert info.n_valid == 2 and info.stale_ticks == 0
            last = meas
            continue
        assert info.n_valid == 0 and info.stale_ticks == j - latency_ticks
        for a, b in zip(dataclasses.astuple(meas), dataclasses.astuple(last), strict=True):
            np.testing.assert_array_equal(a, b)
        # without a previous measurement the held (last valid) readings are fused: the same value here
        alone, _ = fuse(rd, params=ok, previous=None)
        _assert_meas(alone, last.p_WB_m, last.v_WB_m_s, last.R_WB, last.w_WB_B_rad_s, atol=1e-15)


def test_hold_is_per_vehicle_in_a_batch():
    params = SensorParams.ideal()
    p, v, R, w = _trajectory(3, seed=1)
    prev = Measurement(np.full((3, 3), 7.0), np.full((3, 3), 8.0), np.broadcast_to(np.eye(3), (3, 3, 3)),
                       np.full((3, 3), 9.0))
    state = initial_sensor_state(p, R, params=params)
    rd, _ = sensor_step(p, v, R, w, state, params=params, rng=None)
    valid = np.array([[True, True], [False, False], [False, True]])
    m, info = fuse(dataclasses.replace(rd, valid=valid, age_ticks=np.where(valid, 0, 5)), params=params,
                   previous=prev)
    np.testing.assert_array_equal(info.n_valid, [2, 0, 1])
    np.testing.assert_array_equal(info.stale_ticks, [0, 5, 0])
    for i in (0, 2):
        _assert_meas(Measurement(m.p_WB_m[i], m.v_WB_m_s[i], m.R_WB[i], m.w_WB_B_rad_s[i]), p[i], v[i], R[i],
                     w[i])
    _assert_meas(Measurement(m.p_WB_m[1], m.v_WB_m_s[1], m.R_WB[1], m.w_WB_B_rad_s[1]), prev.p_WB_m[1],
                 prev.v_WB_m_s[1], prev.R_WB[1], prev.w_WB_B_rad_s[1], atol=0)


def test_controller_mount_model_error_shows_up_as_position_bias():
    """fuse uses the controller's copy of the mounts: a 1 cm error on both gives a 1 cm bias."""
    plant = SensorParams.ideal()
    belief = SensorParams.ideal(mount_B_m=tuple((x, y, z + 0.01) for x, y, z in plant.mount_B_m))
    state = initial_sensor_state(np.zeros(3), np.eye(3), params=plant)
    rd, _ = sensor_step(np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3), state, params=plant, rng=None)
    m, _ = fuse(rd, params=belief)
    np.testing.assert_allclose(m.p_WB_m, [0, 0, -0.01], atol=1e-15)


# ----------------------------------------------------------------------------- reproducibility, batch


def _run(params, p, v, R, w, rng):
    state = initial_sensor_state(p[0], R[0], params=params)
    out, meas = [], None
    for k in range(len(p)):
        rd, state = sensor_step(p[k], v[k], R[k], w[k], state, params=params, rng=rng)
        meas, info = fuse(rd, params=params, previous=meas)
        out.append((rd.packed.copy(), rd.valid.copy(), meas.p_WB_m, meas.R_WB, info.stale_ticks))
    return out


BUSY = SensorParams(dropout_probability=0.1, burst_enter_probability=0.05, burst_leave_probability=0.3)


def test_same_seed_same_readings():
    p, v, R, w = _trajectory(60, seed=2)
    a = _run(BUSY, p, v, R, w, np.random.default_rng(123))
    b = _run(BUSY, p, v, R, w, np.random.default_rng(123))
    c = _run(BUSY, p, v, R, w, np.random.default_rng(124))
    for x, y in zip(a, b, strict=True):
        for u, t in zip(x, y, strict=True):
            np.testing.assert_array_equal(u, t)
    assert any(not np.array_equal(x[0], y[0]) for x, y in zip(a, c, strict=True))


def test_batch_with_per_vehicle_generators_equals_single_runs():
    """One spawned generator per vehicle: vehicle j of the batch draws what its single run draws."""
    N, T = 4, 40
    trajs = [_trajectory(T, seed=s) for s in range(N)]
    p, v, R, w = (np.stack([t[i] for t in trajs], 1) for i in range(4))  # (T, N, ...)
    batch = _run(BUSY, p, v, R, w, spawn_generators(7, N))
    for j in range(N):
        single = _run(BUSY, p[:, j], v[:, j], R[:, j], w[:, j], spawn_generators(7, N)[j])
        for k in range(T):
            for u, t in zip(batch[k], single[k], strict=True):
                u = np.asarray(u)[j]
                if u.dtype.kind == "f":  # batched and single matmuls may round differently (1 ulp)
                    np.testing.assert_allclose(u, t, rtol=1e-14, atol=1e-15)
                else:  # valid masks and stale counts: the same random numbers, exactly
                    np.testing.assert_array_equal(u, t)
    assert not all(b[1].all() for b in batch)  # there were dropouts to reproduce


def test_multi_axis_batch_shapes_and_rng_checks():
    params = SensorParams()
    shape = (2, 3)
    p = np.zeros((*shape, 3))
    R = np.broadcast_to(np.eye(3), (*shape, 3, 3))
    state = initial_sensor_state(p, R, params=params)
    rd, state = sensor_step(p, p, R, p, state, params=params, rng=np.random.default_rng(0))
    assert rd.valid.shape == (*shape, 2) and rd.q_WS_wxyz.shape == (*shape, 2, 4)
    m, info = fuse(rd, params=params)
    assert m.R_WB.shape == (*shape, 3, 3) and info.stale_ticks.shape == shape
    rd2, _ = sensor_step(p, p, R, p, state, params=params, rng=spawn_generators(0, 6))
    assert rd2.valid.shape == (*shape, 2)
    with pytest.raises(ValueError, match="6 vehicles"):
        sensor_step(p, p, R, p, state, params=params, rng=spawn_generators(0, 5))
    with pytest.raises(ValueError, match="pass rng"):
        sensor_step(p, p, R, p, state, params=params, rng=None)
    with pytest.raises(ValueError, match="pending ticks"):
        sensor_step(p, p, R, p, state, params=dataclasses.replace(params, latency_ticks=3), rng=None)
    with pytest.raises(ValueError, match="params describe 3"):
        fuse(rd, params=SensorParams(mount_B_m=((0, 0, 0),) * 3))


# ----------------------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("position_noise_std_m", -1e-3), ("attitude_noise_std_rad", float("nan")),
        ("velocity_noise_std_m_s", float("inf")), ("gyro_noise_std_rad_s", -0.1),
        ("latency_ticks", -1), ("latency_ticks", 2.5), ("latency_ticks", True), ("latency_ticks", "2"),
        ("dropout_probability", 1.5), ("burst_enter_probability", -0.01),
        ("burst_leave_probability", float("nan")), ("dropout_probability", True),
        ("rate_hz", 0), ("rate_hz", 100.0), ("noise", "yes"),
        ("mount_B_m", ((0.1, 0.2),)), ("mount_B_m", ()), ("mount_B_m", ((0.1, 0.2, float("nan")),)),
        ("mount_B_m", "front"),
    ],
)
def test_bad_parameters_raise_clear_errors(field, value):
    with pytest.raises(SensorParamsError, match=field):
        SensorParams(**{field: value})


def test_defaults_and_ideal():
    d = SensorParams()
    assert d.n_sensors == 2 and d.delay_ticks == 2 and d.noise and d.latency and d.dropouts
    assert 1e-3 <= d.position_noise_std_m <= 2e-3
    assert math.radians(0.1) <= d.attitude_noise_std_rad <= math.radians(0.3)
    assert 0 < d.missing_fraction < 0.02
    i = SensorParams.ideal()
    assert not (i.noise or i.latency or i.dropouts) and i.delay_ticks == 0 and i.missing_fraction == 0
    assert i.mount_B_m == d.mount_B_m
    assert SensorParams(latency_ticks=np.int64(3)).latency_ticks == 3
    hash(d)  # frozen and hashable
    assert dataclasses.replace(d, latency_ticks=3).delay_ticks == 3


# ------------------------------------------------------------------------------------ compiled sensor tick


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)], ids=["single", "batch", "two axes"])
@pytest.mark.parametrize("params", [
    BUSY, SensorParams(latency=False, dropout_probability=0.2), SensorParams(noise=False, latency_ticks=1,
                                                                            dropout_probability=0.3),
    SensorParams(dropouts=False), SensorParams.ideal(),
], ids=["busy", "no latency", "no noise", "no dropouts", "ideal"])
def test_the_compiled_sensor_tick_is_the_numpy_formulation_bit_for_bit(batch, params):
    """sensor_step (two kernels around the attitude product) equals the plain NumPy tick it replaced."""
    T = 30
    traj = _trajectory(T * max(1, math.prod(batch)), seed=5)
    p, v, R, w = (x.reshape(T, *batch, *x.shape[1:]) for x in traj)
    scale = None if not batch else np.linspace(0.5, 2.0, math.prod(batch)).reshape(batch)
    states = [initial_sensor_state(p[0], R[0], params=params, v_WB_m_s=v[0], w_WB_B_rad_s=w[0])] * 2
    rngs = [np.random.default_rng(9), np.random.default_rng(9)]
    for k in range(T):
        got, states[0] = sensor_step(p[k], v[k], R[k], w[k], states[0], params=params, rng=rngs[0], noise_scale=scale)
        want, states[1] = oracles.sensor_step(p[k], v[k], R[k], w[k], states[1], params=params, rng=rngs[1],
                                             noise_scale=scale)
        for name in ("packed", "valid", "age_ticks"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=f"tick {k}: {name}")
        for name in ("pending", "head", "held", "age_ticks", "burst"):
            np.testing.assert_array_equal(getattr(states[0], name), getattr(states[1], name),
                                          err_msg=f"tick {k}: state {name}")


@pytest.mark.parametrize("mounts", [2, 3], ids=["two sensors", "three sensors"])
def test_the_compiled_fusion_is_the_numpy_formulation_bit_for_bit(mounts):
    """fuse (kernels between its matrix products) equals the plain NumPy fusion it replaced, in every case of
    valid sensors, with and without a previous measurement, and for readings without the valid column."""
    rng = np.random.default_rng(13)
    params = SensorParams(mount_B_m=tuple(map(tuple, rng.uniform(-0.3, 0.3, (mounts, 3)))))
    B = 64
    q = rng.normal(size=(B, mounts, 4))
    q[::2, -1] *= -1.0  # opposite signs to align
    valid = rng.random((B, mounts)) < 0.6
    valid[:4] = False  # none valid
    valid[4:8] = True
    age = np.where(valid, 0, rng.integers(1, 9, (B, mounts)))
    readings = S.SensorReadings.from_signals(rng.normal(size=(B, mounts, 3)), q, rng.normal(size=(B, mounts, 3)),
                                             rng.normal(size=(B, mounts, 3)), valid, age)
    previous = Measurement(rng.normal(size=(B, 3)), rng.normal(size=(B, 3)), quat_wxyz2mat(rng.normal(size=(B, 4))
                           / 2.0), rng.normal(size=(B, 3)))
    for prev in (None, previous):
        for rd in (readings, S.SensorReadings(packed=readings.packed[7], valid=valid[7], age_ticks=age[7]),
                   S.SensorReadings(packed=readings.packed.reshape(8, 8, mounts, -1), valid=valid.reshape(8, 8, -1),
                                    age_ticks=age.reshape(8, 8, -1))):
            batch = rd.valid.shape[:-1]
            pv = None if prev is None else Measurement(*(
                np.reshape(x, (*batch, *x.shape[1:])) if batch else x[7] for x in dataclasses.astuple(prev)))
            (m1, i1), (m2, i2) = fuse(rd, params=params, previous=pv), oracles.fuse(rd, params=params, previous=pv)
            for a, b in zip(dataclasses.astuple(m1) + dataclasses.astuple(i1),
                            dataclasses.astuple(m2) + dataclasses.astuple(i2), strict=True):
                np.testing.assert_array_equal(a, b)
                assert np.asarray(a).dtype == np.asarray(b).dtype
