"""The hardware effects of section 6.7 (twisttilt.models.hardware, issue 17), each against the physics it must obey.

* tether: the cables' static tension is the weight of their hanging length, λ g h each, plus the pull; their
  winding is a yaw couple of the twist stiffness times the yaw from the start;
* backlash: a slow bench sweep of β shows a dead band of the set width between the motor side and the output;
* frame flexibility: a known load at the rotor bends the arm root by torque / stiffness;
* pose transport: the delivered samples' latency, jitter, loss rate and burst length match the parameters, and the
  receiver always holds the newest sample that has arrived;
* ground effect: the thrust gain at known heights is Cheeseman–Bennett's 1 / (1 − (R/4z)²);
* zero offsets: each joint settles at its drawn offset from the commanded angle;
* joint wires: the wire range limits the compiled joints (not with slip rings); snags start at their rate;
* rotor spread: the thrust coefficients and ESC duties carry the drawn factors;
* rotor drag: in the rotor plane, dissipative, of size κ T/(ω R) per m/s, and on the vehicle a yaw damping of
  Σ κ (C_p ω / R) r² and a translational one of Σ κ C_p ω / R;
* sensor mount: the sensors report the body turned by the drawn misalignment and the same world angular velocity.
"""

from dataclasses import replace

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from twisttilt.clock import Rates  # noqa: E402
from twisttilt.models import hardware as hwm  # noqa: E402
from twisttilt.models.effects import HARDWARE_EFFECTS, Effects  # noqa: E402
from twisttilt.models.multibody.builder import MultibodyOptions, build_model  # noqa: E402
from twisttilt.models.multibody.plant import MultibodyPlant  # noqa: E402

HW = hwm.load_hardware()
RATES = Rates(physics_hz=1000, control_hz=100)


def _plant(vehicle, effects: Effects, *, single_arm=False, pose=(0.0, 0.0, 0.0), seed=0, n=1, **kw):
    return MultibodyPlant([vehicle] * n, rates=RATES, initial_poses=np.tile([*pose, 0.0, 0.0, 0.0], (n, 1)),
                          effects=effects, seeds=[seed + i for i in range(n)], single_arm=single_arm, **kw)


def test_shipped_file_and_switches():
    assert set(HARDWARE_EFFECTS) <= set(Effects.names())
    on, off = Effects.for_hardware("dissertation-2022"), Effects.for_hardware("ideal")
    assert all(getattr(on, n) for n in HARDWARE_EFFECTS) and not any(getattr(off, n) for n in HARDWARE_EFFECTS)
    assert off == Effects()  # "ideal" is the default effects set
    assert on.hardware and not off.hardware
    assert all(HW.provenance[k].startswith(("assumed", "dissertation")) for k in HW.provenance)
    assert HW.tether_cables == 4  # section 6.7
    with pytest.raises(ValueError, match="unknown hardware"):
        Effects.for_hardware("perfect")


def test_bad_hardware_file_names_file_and_key(tmp_path):
    text = hwm.hardware_path("dissertation-2022").read_text()
    bad = tmp_path / "hw.toml"
    bad.write_text(text.replace('stiffness_N_m_rad = { value = 200.0', 'stiffness_N_m_rad = { value = -3.0'))
    with pytest.raises(hwm.HardwareFileError, match=r"hw\.toml: key 'frame_flex\.stiffness_N_m_rad'"):
        hwm.load_hardware(bad)


def test_vehicle_hardware_key(tmp_path):
    from twisttilt.vehicle import load_vehicle
    from twisttilt.vehicle.loader import VehicleFileError, vehicle_path

    text = vehicle_path("twist-tilt-quad").read_text()
    assert load_vehicle().hardware == "ideal"
    on = tmp_path / "on.toml"
    on.write_text(text.replace('hardware = "ideal"', 'hardware = "dissertation-2022"'))
    assert load_vehicle(on).hardware == "dissertation-2022"
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('hardware = "ideal"', 'hardware = "shiny"'))
    with pytest.raises(VehicleFileError, match=r"bad\.toml: key 'hardware': expected one of"):
        load_vehicle(bad)


# ------------------------------------------------------------------------------------------------ tether


def test_tether_static_tension_is_the_hanging_weight():
    hw = replace(HW, tether_pull_N=0.0)
    attach = np.array([[0.1, 0.0, 1.2], [0.0, 0.1, 1.2]])
    F = hwm.tether_force_W(attach, attach, 0.2, hw=hw, gravity_m_s2=9.81)
    np.testing.assert_allclose(F[:, 2], -hw.tether_linear_density_kg_m * 9.81 * 1.0)  # λ g h, h = 1 m
    np.testing.assert_allclose(F[:, :2], 0.0)
    moved = attach + np.array([0.05, -0.02, 0.0])
    F = hwm.tether_force_W(moved, attach, 0.2, hw=hw, gravity_m_s2=9.81)
    np.testing.assert_allclose(F[:, :2], -hw.tether_linear_density_kg_m * 9.81 * np.array([[0.05, -0.02]] * 2))


def test_tether_adds_its_weight_to_the_vehicle(vehicle):
    plant = _plant(vehicle, Effects(tether=True))
    F, M = plant.hardware_forces_W()
    weight = HW.tether_cables * HW.tether_linear_density_kg_m * vehicle.gravity_m_s2 * HW.floor_below_start_m
    np.testing.assert_allclose(F[0, 2], -weight, rtol=1e-12)
    pull = HW.tether_cables * HW.tether_pull_N
    np.testing.assert_allclose(F[0, :2], pull * np.array([np.cos(HW.tether_pull_azimuth_rad),
                                                          np.sin(HW.tether_pull_azimuth_rad)]), atol=1e-12)
    # four cables at the arm roots, symmetric: their weights' moments about B cancel
    assert np.abs(M[0, :2]).max() < 1e-12


# ------------------------------------------------------------------------------------------------ backlash


def _bench_sweep(vehicle, effects, *, amplitude_rad=0.15, period_s=4.0, cycles=2):
    """Sweep β in a triangle on the bench (α held), propeller off; return (t, motor-side angle, output angle)."""
    plant = _plant(vehicle, effects, single_arm=True)
    ticks = plant.physics_per_low
    dt = ticks * RATES.physics_dt_s
    t = np.arange(int(cycles * period_s / dt)) * dt
    phase = (t / period_s) % 1.0
    ref = amplitude_rad * np.where(phase < 0.5, 4 * phase - 1, 3 - 4 * phase)
    motor, out = np.empty_like(t), np.empty_like(t)
    for k, r in enumerate(ref):
        plant.set_references(np.array([[[0.0, r]]]), np.zeros((1, 1)))
        plant.advance(ticks, np.zeros(3))
        motor[k] = plant.qpos[0, plant.index.joint_qpos[0, 1]]
        out[k] = plant.actuator_state()[0][0, 0, 1]
    return t, ref, motor, out


def test_backlash_dead_band_width_on_a_bench_sweep(vehicle):
    t, ref, motor, out = _bench_sweep(vehicle, Effects(backlash=True))
    b = HW.backlash_rad[1]
    slope = np.gradient(ref, t)
    steady = t > 1.0
    up = steady & (slope > 0) & (np.abs(ref) < 0.1)
    down = steady & (slope < 0) & (np.abs(ref) < 0.1)
    lag_up, lag_down = np.mean((motor - out)[up]), np.mean((motor - out)[down])
    # rising, the motor side pushes the output at one stop (output behind by b/2), falling at the other
    assert lag_up == pytest.approx(b / 2, rel=0.05)
    assert lag_down == pytest.approx(-b / 2, rel=0.05)
    # output hysteresis: at the same motor angle the output differs by the band's width between the two sweeps
    assert lag_up - lag_down == pytest.approx(b, rel=0.05)
    # without backlash output and motor side are one
    _, _, m0, o0 = _bench_sweep(vehicle, Effects(), cycles=1)
    np.testing.assert_array_equal(m0, o0)


# ------------------------------------------------------------------------------------------ frame flexibility


def test_frame_flex_deflects_by_torque_over_stiffness(vehicle):
    k, c = HW.flex_stiffness_N_m_rad, HW.flex_damping_N_m_s_rad
    opts = MultibodyOptions(single_arm=True, gravity=False, spinning_propellers=False,
                            frame_flex=(HW.flex_root_radius_m, k, c))
    model, index = build_model(vehicle, opts)
    data = mujoco.MjData(model)
    F = 8.5  # N up at the rotor centre (about hover thrust), on both joint axes: no torque on alpha or beta
    data.xfrc_applied[index.prop_body[0], :3] = [0.0, 0.0, F]
    for _ in range(4000):
        mujoco.mj_step(model, data)
    lever = vehicle.arms[0].distance_m - HW.flex_root_radius_m
    expected = -F * lever / k  # about the arm's tangential axis: lifting the rotor is a negative rotation
    assert data.qpos[index.flex_qpos[0]] == pytest.approx(expected, rel=1e-3)
    # the rotor centre rose by lever · sin(deflection): what a sensor on the arm would see and the frame does not
    assert data.site_xpos[index.thrust_site[0], 2] == pytest.approx(lever * np.sin(-expected), rel=1e-3)


# --------------------------------------------------------------------------------------------- pose transport


def _transport(**kw):
    p = dict(rate_hz=100.0, latency_s=HW.wifi_latency_s, jitter_s=HW.wifi_jitter_s,
             loss_enter_probability=HW.loss_enter_probability, loss_leave_probability=HW.loss_leave_probability,
             max_delay_ticks=HW.max_delay_ticks) | kw
    return hwm.PoseTransport([np.random.default_rng(s) for s in range(4)], 1, **p)


def test_pose_transport_statistics():
    tr = _transport()
    K = 20000
    held = np.array([tr.step(np.full((4, 1), float(k)))[:, 0] for k in range(K)])
    d, lost, age = np.array(tr.delay_ticks), np.array(tr.lost), np.array(tr.age_ticks)
    # delays: Gaussian jitter about the mean latency, rounded to ticks (std² + 1/12 for the rounding)
    mean_t, std_t = HW.wifi_latency_s * 100, HW.wifi_jitter_s * 100
    z = np.random.default_rng(0).standard_normal(400_000)
    ref = np.clip(np.rint(mean_t + std_t * z), 0, HW.max_delay_ticks)
    assert d.mean() == pytest.approx(ref.mean(), abs=0.03)
    assert d.std() == pytest.approx(ref.std(), abs=0.03)
    # losses: the Gilbert-Elliott chain's stationary fraction and mean burst length 1 / p_leave
    pe, pl = HW.loss_enter_probability, HW.loss_leave_probability
    assert lost.mean() == pytest.approx(pe / (pe + pl), rel=0.15)
    x = lost[:, 0].astype(int)
    starts, ends = np.flatnonzero(np.diff(x) == 1), np.flatnonzero(np.diff(x) == -1)
    n = min(len(starts), len(ends[ends > starts[0]]))
    bursts = ends[ends > starts[0]][:n] - starts[:n]
    assert bursts.mean() == pytest.approx(1 / pl, rel=0.15)
    # the receiver holds sample (k - age), and it is the newest made that has arrived by tick k
    np.testing.assert_array_equal(held[20:], (np.arange(K)[:, None] - age)[20:])  # after the start-up hold
    k = 5000
    arrived = [m for m in range(k - HW.max_delay_ticks - 1, k + 1) if not lost[m, 0] and m + d[m, 0] <= k]
    assert held[k, 0] == max(arrived)
    assert age.mean() > mean_t  # delivered samples are at least the mean latency old, more with losses


def test_pose_transport_without_jitter_or_loss_is_a_pure_delay():
    tr = _transport(latency_s=0.03, jitter_s=0.0, loss_enter_probability=0.0)
    held = np.array([tr.step(np.full((4, 1), float(k)))[:, 0] for k in range(100)])
    np.testing.assert_array_equal(held[3:], np.arange(97)[:, None] * np.ones(4))


# ----------------------------------------------------------------------------------------------- ground effect


def test_ground_effect_gain_at_known_heights():
    R = 0.2286
    np.testing.assert_allclose(hwm.ground_effect_gain([R / 2, R, 2 * R, 100.0], R, min_height_rotor_radii=0.5),
                               [4 / 3, 16 / 15, 64 / 63, 1.0], rtol=1e-6)
    assert hwm.ground_effect_gain(0.0, R, min_height_rotor_radii=0.5) == pytest.approx(4 / 3)


def test_ground_effect_scales_the_thrust_control(vehicle):
    plant = _plant(vehicle, Effects(ground_effect=True), pose=(0.0, 0.0, 0.0))
    plant.set_references(np.zeros((1, 4, 2)), np.full((1, 4), 300.0))
    plant.advance(plant.physics_per_low, np.zeros(3))
    R = 0.5 * vehicle.arms[0].rotor.diameter_m
    z = plant.batch.state[0, plant._free[2]] - plant.floor_z_m[0]  # the rotor centres are at B's height here
    gain = 1 / (1 - (R / (4 * max(z, 0.5 * R))) ** 2)
    np.testing.assert_allclose(plant._arm_par[0, :, 4], plant.C_p[0] * gain, rtol=1e-3)


# ------------------------------------------------------------------------------------------------ zero offsets


def test_joints_settle_at_the_drawn_zero_offsets(vehicle):
    plant = _plant(vehicle, Effects(zero_offsets=True), single_arm=True, seed=3)
    drawn = plant.zero_offset_rad[0, 0]
    assert np.all(drawn != 0)
    np.testing.assert_allclose(drawn, hwm.draw_zero_offsets(hwm.hardware_rng(3), HW.zero_offset_std_rad, 1)[0])
    for _ in range(300):  # 3 s at 100 Hz
        plant.set_references(np.zeros((1, 1, 2)), np.zeros((1, 1)))
        plant.advance(10, np.zeros(3))
    angle = plant.actuator_state()[0][0, 0]
    count = 2 * np.pi / vehicle.arms[0].joints[0].motor.encoder_counts_per_rev
    np.testing.assert_allclose(angle, drawn, atol=2 * count)


# ------------------------------------------------------------------------------------------------ joint wires


def test_wire_range_limits_the_joints_unless_slip_rings(vehicle, monkeypatch):
    model, index = build_model(vehicle, MultibodyOptions(wire_range_rad=HW.wire_range_rad))
    np.testing.assert_allclose(model.jnt_range[index.joint_ids.ravel()], [[-HW.wire_range_rad, HW.wire_range_rad]] * 8)
    on = _plant(vehicle, Effects(joint_wires=True))
    r = on.model.jnt_range[on.index.joint_ids.ravel()]
    np.testing.assert_allclose(r, [[-HW.wire_range_rad, HW.wire_range_rad]] * 8)
    assert on._snags is not None
    # a snag now: its torque reaches the snagged joint's dof (on top of the friction excess the low level writes)
    on._snags.next_start_s[:] = 0.0
    on.set_references(np.zeros((1, 4, 2)), np.zeros((1, 4)))
    on.advance(on.physics_per_low, np.zeros(3))
    j = on._snags.joint[0]
    tau = on.qfrc_applied[0, on.index.joint_qvel.ravel()]
    assert abs(tau[j]) > HW.snag_torque_N_m - 0.05 > np.abs(np.delete(tau, j)).max()
    monkeypatch.setattr(hwm, "load_hardware", lambda name: replace(HW, slip_rings=True))
    slip = _plant(vehicle, Effects(joint_wires=True))
    np.testing.assert_allclose(slip.model.jnt_range[slip.index.joint_ids.ravel()],
                               [[j.lower_rad, j.upper_rad] for a in vehicle.arms for j in a.joints])
    assert slip._snags is None


def test_snags_start_at_their_rate_and_last_their_duration():
    rate, dur = 0.5, 0.2
    sp = hwm.SnagProcess([np.random.default_rng(s) for s in range(8)], 8, rate_per_s=rate, torque_N_m=0.3,
                         duration_s=dur)
    dt, T = 0.01, 400.0
    on = np.array([np.abs(sp.torques(k * dt)).max(1) > 0 for k in range(int(T / dt))])
    # renewal process: snag (dur), then an exponential gap (1/rate): on a fraction dur / (dur + 1/rate)
    assert on.mean() == pytest.approx(dur / (dur + 1 / rate), rel=0.1)
    assert np.abs(sp.torques(T)).max() in (0.0, 0.3)


# ------------------------------------------------------------------------------------------------ rotor spread


def test_rotor_and_esc_spread_carry_the_drawn_factors(vehicle):
    base = _plant(vehicle, Effects())
    spread = _plant(vehicle, Effects(rotor_spread=True))
    for p in (base, spread):
        p.set_references(np.zeros((1, 4, 2)), np.full((1, 4), 400.0))
    np.testing.assert_allclose(spread.duty, base.duty * spread.esc_gain)
    np.testing.assert_allclose(spread._arm_par[..., 4], base.C_p * spread.thrust_spread)
    assert 0 < np.abs(spread.thrust_spread - 1).max() < 5 * HW.thrust_coefficient_std


# ------------------------------------------------------------------------------------------------ flights


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["6-input", "12-input"])
@pytest.mark.parametrize("scenario", ["hover", "composite-40s"])
def test_flies_on_the_dissertation_2022_hardware(vehicle, scenario, scheme):
    """Every hardware effect on (with every other effect), the default gains: the flight completes (no MuJoCo
    warning, no enclosure contact, sensors never silent for long) within the bounds the ideal hardware's flights
    are held to (tests/physics/test_multibody_flight.py)."""
    from twisttilt.analysis.metrics import tracking_metrics
    from twisttilt.scenarios import load_scenario
    from twisttilt.sim.loop import RunConfig, fly

    r = fly(vehicle, load_scenario(scenario), RunConfig(fidelity="multibody", scheme=scheme, seed=1,
                                                        effects=Effects.for_hardware("dissertation-2022")))
    assert r.completed, r.failure
    m = tracking_metrics(r.log.to_frame())["rms_error"]
    assert max(m["x_m"], m["y_m"], m["z_m"]) < 0.06
    assert m["yaw_deg"] < 8.0


def test_the_shipped_calibration_reads_with_fitted_sources():
    from importlib import resources

    path = resources.files("twisttilt.models") / "data" / "hardware-dissertation-2022-fitted.toml"
    fitted = hwm.load_hardware(str(path))
    from twisttilt.studies.calibrate import SPACE

    keys = [f"{p.section}.{k}" for p in SPACE for k in (p.key, *p.also)]
    assert "rotor_drag.drag_ratio" in keys and "tether.twist_stiffness_N_m_rad" in keys
    for key in keys:
        assert fitted.provenance[key].startswith("fitted to section 6.4"), key
    assert fitted.provenance["tether.cables"].startswith("dissertation")
    # every value not in the search space is the assumed set's, with its source
    shipped = hwm.load_hardware()
    assert all(fitted.provenance[k] == shipped.provenance[k] for k in shipped.provenance if k not in keys)


# ------------------------------------------------------------------------------------------------ rotor drag


def test_rotor_drag_is_perpendicular_to_the_axis_and_dissipates():
    rng = np.random.default_rng(3)
    v = rng.normal(size=(5, 4, 3))
    axis = rng.normal(size=(5, 4, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    w = rng.uniform(300, 500, size=(5, 4))
    F = hwm.rotor_drag_W(v, axis, w, 8.3e-5, 0.2286, drag_ratio=1.5)
    np.testing.assert_allclose(np.sum(F * axis, -1), 0.0, atol=1e-12)  # in the rotor plane
    assert np.all(np.sum(F * v, -1) <= 1e-15)  # it only ever takes power out of the motion
    v_perp = v - np.sum(v * axis, -1, keepdims=True) * axis
    # magnitude κ T / (ω R) |v⊥| with T = C_p ω²
    np.testing.assert_allclose(np.linalg.norm(F, axis=-1),
                               1.5 * 8.3e-5 * w**2 / (w * 0.2286) * np.linalg.norm(v_perp, axis=-1), rtol=1e-12)
    np.testing.assert_allclose(hwm.rotor_drag_W(axis * 2.0, axis, w, 8.3e-5, 0.2286, drag_ratio=1.5), 0.0,
                               atol=1e-12)  # climbing along the axis: no in-plane drag


def _spinning_plant(vehicle, effects, *, v_W, yaw_rate_rad_s, omega_rad_s=410.0):
    plant = _plant(vehicle, effects, pose=(0.0, 0.0, 1.0))
    ix = plant.index
    plant.qvel[:, ix.prop_qvel] = omega_rad_s * np.sign(plant.qvel[:, ix.prop_qvel] + 1.0)
    plant.qvel[:, ix.free_qvel[:3]] = v_W
    plant.qvel[:, ix.free_qvel[3:]] = [0.0, 0.0, yaw_rate_rad_s]
    plant.batch.forward()
    plant._truth_now = None
    return plant


def test_rotor_drag_damps_yaw_by_the_rotors_squared_radius(vehicle):
    """A yawing vehicle: each hub moves ψ̇ r edgewise, so the drag's moment about B is −Σ κ (C_p ω / R) r² ψ̇
    (r: the hub's horizontal distance from B), and a translating one feels −Σ κ C_p ω / R per m/s."""
    kappa = HW.rotor_drag_ratio
    assert kappa > 0
    plant = _spinning_plant(vehicle, Effects(rotor_drag=True), v_W=[0.0, 0.0, 0.0], yaw_rate_rad_s=0.5)
    F = plant.rotor_drag_forces_W()[0]
    hubs = plant._site_xpos[0, plant.index.thrust_site] - plant.qpos[0, plant.index.free_qpos[:3]]
    w = np.abs(plant.rotor_speeds()[0])
    C_p = np.array([a.rotor.thrust_coefficient_N_s2 for a in vehicle.arms])
    R = np.array([0.5 * a.rotor.diameter_m for a in vehicle.arms])
    c = kappa * C_p * w / R  # N·s/m per rotor
    r2 = np.sum(hubs[:, :2] ** 2, -1)
    M_z = np.cross(hubs, F)[:, 2].sum()
    assert M_z == pytest.approx(-np.sum(c * r2) * 0.5, rel=1e-9)
    assert np.abs(F.sum(0)).max() < 1e-9 * np.abs(F).max()  # a pure yaw: the four forces cancel
    # the vehicle's rotors 0.66 m out at hover speed: a yaw damping of the order of Table 5.1's yaw rate gain
    assert 0.1 < np.sum(c * r2) < 1.0
    moving = _spinning_plant(vehicle, Effects(rotor_drag=True), v_W=[0.3, -0.2, 0.5], yaw_rate_rad_s=0.0)
    np.testing.assert_allclose(moving.rotor_drag_forces_W()[0].sum(0), -np.sum(c) * np.array([0.3, -0.2, 0.0]),
                               rtol=1e-9, atol=1e-12)  # rotors level: the climb rate is axial
    off = _spinning_plant(vehicle, Effects(), v_W=[0.3, 0.0, 0.0], yaw_rate_rad_s=0.5)
    np.testing.assert_array_equal(off.rotor_drag_forces_W(), 0.0)


def test_rotor_drag_section_is_optional(tmp_path):
    text = hwm.hardware_path("dissertation-2022").read_text()
    old = tmp_path / "old.toml"
    old.write_text(text[:text.index("[rotor_drag]")])  # a file written before the effect existed
    assert hwm.load_hardware(old).rotor_drag_ratio == 0.0
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("drag_ratio = { value = 1.0", "drag_ratio = { value = -1.0"))
    with pytest.raises(hwm.HardwareFileError, match=r"bad\.toml: key 'rotor_drag\.drag_ratio'"):
        hwm.load_hardware(bad)


# ------------------------------------------------------------------------------------------------ sensor mount


def test_sensor_mount_reports_the_body_turned_by_the_drawn_misalignment(vehicle):
    """The sensors turn with the frame: they report R_WB R_m (R_m the seed's draw), and the same angular velocity
    in the world (R_meas w_meas = R_WB w_B), in their own axes."""
    from twisttilt.rotations import mat2euler_zyx

    quiet = Effects(sensor_noise=False, latency=False, dropouts=False)
    on = replace(quiet, sensor_mount=True)
    plants = [_plant(vehicle, e, pose=(0.0, 0.0, 1.0), seed=4, n=2) for e in (quiet, on)]
    for p in plants:
        p.qvel[:, p.index.free_qvel[3:]] = [0.2, -0.1, 0.3]
        p._truth_now = None
    ref, mis = (p.observe() for p in plants)
    Rm = np.stack([hwm.draw_mount_misalignment(hwm.mount_rng(s), HW.mount_std_rad) for s in (4, 5)])
    np.testing.assert_allclose(mis.R_WB, ref.R_WB @ Rm, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", mis.R_WB, mis.w_WB_B_rad_s),
                               np.einsum("nij,nj->ni", ref.R_WB, ref.w_WB_B_rad_s), atol=1e-12)
    np.testing.assert_array_equal(mis.p_WB_m, ref.p_WB_m)
    # a level body: the sensors read the drawn tilt, of the file's size (σ 0.5°: |angle| < 4σ for these seeds)
    angles = mat2euler_zyx(mis.R_WB)
    assert np.all(np.abs(angles) < 4 * np.array(HW.mount_std_rad)) and np.abs(angles).max() > 0
    assert not np.allclose(Rm[0], Rm[1])  # a draw per vehicle
    # its own stream: the other hardware draws of the seed are those of a plant without the effect
    full = Effects.for_hardware("dissertation-2022")
    a, b = (_plant(vehicle, e, pose=(0.0, 0.0, 1.0), seed=4) for e in (full, replace(full, sensor_mount=False)))
    np.testing.assert_array_equal(a.zero_offset_rad, b.zero_offset_rad)
    np.testing.assert_array_equal(a.thrust_spread, b.thrust_spread)


def test_tether_twist_is_a_yaw_couple_of_its_stiffness_times_the_winding(vehicle):
    """Yawing the vehicle winds the cables: the couple is −k_ψ (ψ − ψ_start) about the vertical, on top of the
    hanging cables' own forces, and no force."""
    from twisttilt.rotations import euler_zyx2mat, mat2quat_wxyz

    k = HW.tether_twist_N_m_rad
    assert k > 0
    yaw = np.radians([30.0, -170.0])
    out = []
    for hw in (HW, replace(HW, tether_twist_N_m_rad=0.0)):
        plant = _plant(vehicle, Effects(tether=True), pose=(0.0, 0.0, 1.0), n=2, hardware=hw)
        ix = plant.index
        plant.qpos[:, ix.free_qpos[3:]] = mat2quat_wxyz(euler_zyx2mat(np.stack([0 * yaw, 0 * yaw, yaw], -1)))
        plant._truth_now = None
        out.append(plant.hardware_forces_W())
    (F, M), (F0, M0) = out
    np.testing.assert_allclose(F, F0, atol=1e-12)
    np.testing.assert_allclose(M - M0, np.stack([0 * yaw, 0 * yaw, -k * yaw], -1), atol=1e-12)
    # the winding angle wraps: a turn and a bit is the bit
    R = euler_zyx2mat(np.array([0.0, 0.0, np.radians(200.0)]))
    assert hwm.tether_twist_moment_W(R, 0.0, hw=HW)[2] == pytest.approx(-k * np.radians(-160.0))
