"""High-level laws (eq. 5.1–5.6) against hand-derived values."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from twisttilt.control.laws import (
    HighLevelGains,
    attitude_error,
    attitude_law,
    controller_model,
    position_law,
)
from twisttilt.rotations import euler_zyx2mat


@pytest.fixture(scope="module")
def model(vehicle):
    return controller_model(vehicle)


G = HighLevelGains.table_5_1()


def test_model_does_not_know_the_myrio_offset(vehicle, model):
    assert model.mass_kg == pytest.approx(vehicle.mass_kg)
    np.testing.assert_allclose(model.com_B_m, 0, atol=1e-12)
    knows = controller_model(vehicle, offset_masses=True)
    assert np.linalg.norm(knows.com_B_m) > 1e-3


def test_position_law_at_reference_is_gravity_feed_forward_in_body_frame(model):
    R = euler_zyx2mat(np.array([0.2, -0.3, 1.0]))
    u, integ = position_law(np.zeros(3), np.zeros(3), R, np.zeros(3), np.zeros(3), np.zeros(3),
                            gains=G.position, model=model, dt_s=0.01)
    np.testing.assert_allclose(R @ u, [0, 0, model.mass_kg * 9.81], atol=1e-12)
    np.testing.assert_array_equal(integ, 0)


def test_position_gains_are_accelerations(model):
    e = np.array([0.1, -0.2, 0.05])
    v = np.array([0.3, 0.0, -0.1])
    u, integ = position_law(e, v, np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3),
                            gains=G.position, model=model, dt_s=0.01)
    expected = model.mass_kg * (np.array([0, 0, 9.81]) - G.position.kp * e - G.position.ki * e * 0.01
                                - G.position.kd * v)
    np.testing.assert_allclose(u, expected, rtol=1e-12)
    np.testing.assert_allclose(integ, e * 0.01)


def test_integral_anti_windup_clamps_the_integral_term(model):
    integ = np.zeros(3)
    for _ in range(10_000):
        _, integ = position_law(np.array([1.0, 1.0, 1.0]), np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3),
                                integ, gains=G.position, model=model, dt_s=0.01)
    np.testing.assert_allclose(G.position.ki * integ, G.position.integral_limit)


@pytest.mark.parametrize("rotvec", [[0.01, 0, 0], [0, -0.02, 0.0], [0.003, 0.004, -0.005], [0.5, 0.2, -0.3]])
def test_attitude_error_is_half_vee_and_small_angle_rotation_vector(rotvec):
    R_d = euler_zyx2mat(np.array([0.1, 0.2, 0.3]))
    R = R_d @ Rotation.from_rotvec(rotvec).as_matrix()
    e = attitude_error(R, R_d)
    angle = np.linalg.norm(rotvec)
    # ½ vee(R_dᵀR − RᵀR_d) = sin(angle) · axis exactly, ≈ rotvec for small angles.
    np.testing.assert_allclose(e, np.sin(angle) * np.asarray(rotvec) / angle, rtol=1e-10, atol=1e-15)


def test_attitude_law_terms(model):
    R = np.eye(3)
    w = np.array([0.5, -0.2, 0.3])
    u, _, _ = attitude_law(R, w, R, np.zeros(3), np.zeros(3), gains=G.attitude, model=model, dt_s=0.01)
    I = model.inertia_B_kg_m2
    np.testing.assert_allclose(u, np.cross(w, I @ w) - G.attitude.kd * w, rtol=1e-12)
    # Feed-forward of the desired body rate: no damping when the body moves as desired.
    u, _, _ = attitude_law(R, w, R, w, np.zeros(3), gains=G.attitude, model=model, dt_s=0.01)
    np.testing.assert_allclose(u, np.cross(w, I @ w), rtol=1e-12)


def test_attitude_law_gravity_term_with_known_offset(vehicle):
    knows = controller_model(vehicle, offset_masses=True)
    R = np.eye(3)
    u, _, _ = attitude_law(R, np.zeros(3), R, np.zeros(3), np.zeros(3), gains=G.attitude, model=knows, dt_s=0.01)
    tau_g = np.cross(knows.com_B_m, [0, 0, -knows.mass_kg * 9.81])
    np.testing.assert_allclose(u, -tau_g, atol=1e-12)


def test_laws_batch_equal_loop(model):
    rng = np.random.default_rng(1)
    p, v, pr, vr, integ = rng.normal(size=(5, 4, 3))
    R = Rotation.random(4, random_state=2).as_matrix()
    ub, ib = position_law(p, v, R, pr, vr, integ, gains=G.position, model=model, dt_s=0.01)
    for i in range(4):
        ui, ii = position_law(p[i], v[i], R[i], pr[i], vr[i], integ[i], gains=G.position, model=model, dt_s=0.01)
        np.testing.assert_allclose(ub[i], ui, rtol=0, atol=1e-13)
        np.testing.assert_array_equal(ib[i], ii)
    Rd = Rotation.random(4, random_state=3).as_matrix()
    tb, _, _ = attitude_law(R, v, Rd, vr, integ, gains=G.attitude, model=model, dt_s=0.01)
    for i in range(4):
        ti, _, _ = attitude_law(R[i], v[i], Rd[i], vr[i], integ[i], gains=G.attitude, model=model, dt_s=0.01)
        np.testing.assert_allclose(tb[i], ti, rtol=0, atol=1e-13)


@pytest.mark.parametrize("shape", [(), (1,), (7,), (2, 3)])
@pytest.mark.parametrize("filtered", ["none", "first", "previous"])
def test_the_compiled_laws_are_their_numpy_formulation_bit_for_bit(shape, filtered):
    """position_law and attitude_law (one compiled call each) against the NumPy formulation in tests/oracles.py:
    random poses, integrals on their clamps, a centre-of-mass offset, each rate-filter case, batch shapes."""
    from scipy.spatial.transform import Rotation

    import oracles
    from twisttilt.control.laws import PID3, ControllerModel, attitude_law, position_law

    rng = np.random.default_rng(7)
    m = int(np.prod(shape))
    R = Rotation.random(m, random_state=1).as_matrix().reshape(*shape, 3, 3)
    Rd = Rotation.random(m, random_state=2).as_matrix().reshape(*shape, 3, 3)
    v = [rng.normal(size=(*shape, 3)) * 10.0 ** rng.integers(-3, 2, size=(*shape, 3)) for _ in range(6)]
    gains = PID3(kp=rng.uniform(0, 10, 3), ki=np.array([0.5, 0.0, 2.0]), kd=rng.uniform(0, 5, 3),
                 integral_limit=np.array([0.01, np.inf, 1.0]),
                 rate_filter_s=np.zeros(3) if filtered == "none" else np.array([0.0, 0.01, 0.025]))
    model = ControllerModel(mass_kg=2.7, inertia_B_kg_m2=np.diag([0.03, 0.031, 0.05]) + 0.001,
                            com_B_m=np.array([0.01, -0.02, 0.005]), gravity_m_s2=9.81)
    got = position_law(v[0], v[1], R, v[2], v[3], v[4], gains=gains, model=model, dt_s=0.01)
    want = oracles.position_law(v[0], v[1], R, v[2], v[3], v[4], gains=gains, model=model, dt_s=0.01)
    for g, w in zip(got, want, strict=True):
        assert g.shape == (*shape, 3)
        np.testing.assert_array_equal(g, w)
    prev = None if filtered != "previous" else v[5]
    got = attitude_law(R, v[0], Rd, v[1], v[4], gains=gains, model=model, dt_s=0.01, rate_filtered_rad_s=prev)
    want = oracles.attitude_law(R, v[0], Rd, v[1], v[4], gains=gains, model=model, dt_s=0.01, rate_filtered=prev)
    for g, w in zip(got, want, strict=True):
        assert g.shape == (*shape, 3)
        np.testing.assert_array_equal(g, w)
    # One reference for a batch broadcasts as its repeated rows do.
    if m > 1:
        one = attitude_law(R, v[0], Rd.reshape(-1, 3, 3)[0], v[1].reshape(-1, 3)[0], v[4], gains=gains, model=model,
                           dt_s=0.01)
        rep = attitude_law(R, v[0], np.broadcast_to(Rd.reshape(-1, 3, 3)[0], R.shape).copy(),
                           np.broadcast_to(v[1].reshape(-1, 3)[0], v[0].shape).copy(), v[4], gains=gains,
                           model=model, dt_s=0.01)
        for a, b in zip(one, rep, strict=True):
            np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------------- presets and the rate filter (issue 13)


def test_presets_are_shipped_gain_files_with_provenance():
    from twisttilt.control.gains import GainFile, load_gains
    from twisttilt.control.laws import PRESETS

    for name, files in PRESETS.items():
        for scheme, path in files.items():
            shipped = load_gains(path)  # the full check, naming a bad key
            assert shipped.provenance.get("source"), (name, scheme)
            g = HighLevelGains.preset(name, scheme)
            for law in ("position", "attitude"):
                for term in ("kp", "ki", "kd", "integral_limit", "rate_filter_s"):
                    np.testing.assert_array_equal(getattr(getattr(g, law), term),
                                                  getattr(getattr(shipped.gains, law), term))
            assert GainFile.preset(name, scheme).provenance["preset"] == name
    np.testing.assert_array_equal(HighLevelGains.preset("dissertation", "6-input").attitude.kd, G.attitude.kd)
    assert np.all(HighLevelGains.default("12-input").attitude.ki > 0)  # the default integrates attitude


def test_unknown_preset_is_an_input_error_naming_the_choices(tmp_path):
    from twisttilt.control.gains import GainFile, resolve_gains
    from twisttilt.errors import InputError

    with pytest.raises(InputError, match="dissertation, default"):
        GainFile.preset("stabel", "12-input")
    with pytest.raises(InputError, match="no such file"):
        resolve_gains(str(tmp_path / "missing.toml"), "12-input")
    with pytest.raises(KeyError):
        HighLevelGains.preset("stabel", "12-input")


def test_rate_filter_round_trips_through_a_gain_file_and_is_optional(tmp_path):
    from twisttilt.control.gains import GainFile, load_gains, write_gains

    g = HighLevelGains.default("6-input")
    assert g.attitude.rate_filter_s[2] > 0
    back = load_gains(write_gains(tmp_path / "g.toml", GainFile("6-input", g, {"source": "test"}))).gains
    np.testing.assert_array_equal(back.attitude.rate_filter_s, g.attitude.rate_filter_s)
    t51 = load_gains(write_gains(tmp_path / "t.toml", GainFile.table_5_1("12-input")))
    assert "rate_filter_s" not in (tmp_path / "t.toml").read_text()  # absent when 0: older readers still read it
    np.testing.assert_array_equal(t51.gains.attitude.rate_filter_s, 0.0)
    from twisttilt.control.gains import GainFileError, parse_gains

    terms = ("kp", "ki", "kd", "integral_limit")
    doc = {"schema": 1, "controller": "12-input",
           **{law: {t: [1.0, 1.0, 1.0] for t in terms} for law in ("position", "attitude")}}
    doc["position"]["rate_filter_s"] = [0.0, 0.0, 0.01]
    with pytest.raises(GainFileError, match=r"position\.rate_filter_s"):
        parse_gains(doc, path="x.toml")


def test_rate_filter_is_a_first_order_low_pass_and_absent_without_one(model):
    """A constant rate error e through ē_k = a ē_{k−1} + (1 − a) e_k from ē = 0 gives (1 − a^{k+1}) e, a = τ/(τ + dt);
    with rate_filter_s = 0 the law's rate term is e_Ω itself, bit for bit."""
    import dataclasses

    dt, tau = 0.01, 0.025
    g = dataclasses.replace(G.attitude, rate_filter_s=np.array([0.0, tau, tau]))
    a = tau / (tau + dt)
    R, w = np.eye(3), np.array([0.3, -0.2, 0.1])
    filtered = np.zeros(3)
    for k in range(6):
        _, _, filtered = attitude_law(R, w, R, np.zeros(3), np.zeros(3), gains=g, model=model, dt_s=dt,
                                      rate_filtered_rad_s=filtered)
        np.testing.assert_allclose(filtered[1:], (1 - a ** (k + 1)) * w[1:], rtol=1e-12)
        assert filtered[0] == w[0]  # roll has no filter
    u0, _, e0 = attitude_law(R, w, R, np.zeros(3), np.zeros(3), gains=G.attitude, model=model, dt_s=dt,
                             rate_filtered_rad_s=np.full(3, 7.0))
    np.testing.assert_array_equal(e0, w)
    np.testing.assert_allclose(u0, np.cross(w, model.inertia_B_kg_m2 @ w) - G.attitude.kd * w, rtol=1e-14, atol=1e-15)


def _rigid_body_accel(model, R_WB, w_B, u_tau):
    """Ω̇ of the controller's rigid body under u_τ and gravity (Euler's equation about B, I Ω̇ = u + τ_g − Ω × IΩ)."""
    g_B = R_WB.T @ np.array([0.0, 0.0, -model.gravity_m_s2])
    tau_g = model.mass_kg * np.cross(model.com_B_m, g_B)
    I = model.inertia_B_kg_m2
    return np.linalg.solve(I, u_tau + tau_g - np.cross(w_B, I @ w_B))


@pytest.mark.parametrize("offset_masses", [False, True])
def test_acceleration_feed_forward_turns_a_body_on_its_reference_with_the_reference(vehicle, offset_masses):
    # On the reference (R = R_d, Ω = Ω_d) every error is zero, so the body's angular acceleration under the law's
    # torque must be the reference's own Ω̇_d (Lee et al. 2010): by Euler's equation, no law term hand-copied.
    model = controller_model(vehicle, offset_masses=offset_masses)
    rng = np.random.default_rng(7)
    for _ in range(5):
        R = Rotation.random(random_state=rng).as_matrix()
        w, dw = rng.normal(size=3), rng.normal(size=3) * 2.0
        u, _, _ = attitude_law(R, w, R, w, np.zeros(3), gains=G.attitude, model=model, dt_s=0.01,
                               dw_ref_B_rad_s2=dw)
        np.testing.assert_allclose(_rigid_body_accel(model, R, w, u), dw, atol=1e-12)
        u0, _, _ = attitude_law(R, w, R, w, np.zeros(3), gains=G.attitude, model=model, dt_s=0.01)
        np.testing.assert_allclose(_rigid_body_accel(model, R, w, u0), 0.0, atol=1e-12)  # eq. 5.2: no term


def test_acceleration_feed_forward_off_the_reference_is_the_reference_acceleration_seen_in_the_body(model):
    # Off the reference the added torque is I (RᵀR_d Ω̇_d − Ω × RᵀR_d Ω_d), the body-frame acceleration of the
    # reference; checked against a finite difference of the reference rate seen in the body, Rᵀ R_d(t) Ω_d(t),
    # for a body turning at Ω, to second order.
    rng = np.random.default_rng(8)
    R_d0 = Rotation.random(random_state=rng).as_matrix()
    R0 = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix() @ R_d0
    w, w_d, dw_d = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    h = 1e-5

    def seen(t):
        R = R0 @ Rotation.from_rotvec(w * t).as_matrix()
        R_d = R_d0 @ Rotation.from_rotvec(w_d * t + 0.5 * dw_d * t * t).as_matrix()
        return R.T @ R_d @ (w_d + dw_d * t)

    a_B = (seen(h) - seen(-h)) / (2 * h)
    with_ff, _, _ = attitude_law(R0, w, R_d0, w_d, np.zeros(3), gains=G.attitude, model=model, dt_s=0.01,
                                 dw_ref_B_rad_s2=dw_d)
    without, _, _ = attitude_law(R0, w, R_d0, w_d, np.zeros(3), gains=G.attitude, model=model, dt_s=0.01)
    np.testing.assert_allclose(with_ff - without, model.inertia_B_kg_m2 @ a_B, rtol=1e-6, atol=1e-9)


def test_acceleration_feed_forward_batch_equals_loop(model):
    rng = np.random.default_rng(9)
    R = Rotation.random(6, random_state=rng).as_matrix()
    R_d = Rotation.random(6, random_state=rng).as_matrix()
    w, w_d, dw_d = (rng.normal(size=(6, 3)) for _ in range(3))
    batch, _, _ = attitude_law(R, w, R_d, w_d, np.zeros((6, 3)), gains=G.attitude, model=model, dt_s=0.01,
                               dw_ref_B_rad_s2=dw_d)
    for k in range(6):
        one, _, _ = attitude_law(R[k], w[k], R_d[k], w_d[k], np.zeros(3), gains=G.attitude, model=model, dt_s=0.01,
                                 dw_ref_B_rad_s2=dw_d[k])
        np.testing.assert_array_equal(batch[k], one)
