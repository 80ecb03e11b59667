"""Physics of the multibody model that the dissertation cares about, checked against first principles.

* Conservation: a free vehicle without gravity or actuation keeps its angular momentum about its CoM.
* Precession on the single-arm bench (eq. 4.24–4.25), derived here from angular momentum:

  The bench's α axis x is fixed; β turns about y' = Rx(α) y; the propeller (axisymmetric, spinning inertia
  I_z, transverse I_t, centre of mass at the rotor centre) spins at the joint rate γ̇ about
  t = Rx(α) Ry(β) z, its angular velocity along ``spin · t``. Its angular momentum is
  H_p = I_p ω_β + spin · I_z γ̇ t, with ω_β = α̇ x + β̇ y'.

  - β held (β̇ = β̈ = 0), α̇ constant, γ̇ constant: dH/dt = ω_β × H. The torque the β joint must supply is
    Q_β = y' · dH/dt = −spin · I_z γ̇ α̇ cos β + α̇² (I_xx − I_zz) sin β cos β, the second term summed over the
    β arm and the propeller (centrifugal, second order in α̇ and ~1e-3 of the first here). Magnitude
    I_z γ̇ α̇ cos β: eq. 4.25.
  - α held, β̇ constant: ω_β = β̇ y' about a principal axis of both parts, so Q_α = x · dH/dt
    = spin · I_z γ̇ β̇ (x · (y' × t)) = spin · I_z γ̇ β̇ cos β exactly: eq. 4.24 (printed there as I_Z β γ̇ cos β,
    a missing dot on β).

* Integrator and step: RK4 at 1 ms against RK4 at 0.1 ms on the bench with the gearmotors in closed loop, and
  step halving of the free vehicle.

Set ``-s`` to see the measured numbers.
"""

import dataclasses

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from twisttilt.models.multibody.builder import (  # noqa: E402
    MultibodyOptions,
    build_model,
    build_spec,
    model_index,
    set_thrust_from_spin,
)

# The test-side bench servo: Table 5.2's numbers (P, I, D) for alpha and beta read per radian (volts per rad),
# 57x softer than the product's loop (vehicle.loader.PER_DEGREE_TO_PER_RAD reads them per degree). These tests check
# physics (precession torques, conservation, integrators), and the soft servo makes the couplings degrees
# large; the product's loop on the bench is tested in test_multibody_flight.py.
SOFT_PID_V_PER_RAD = np.array([[6.5, 6.5, 0.09], [18.0, 4.0, 0.3]])
CONTROL_PERIOD_S = 0.002  # the 500 Hz low-level loop
SPEED_75_PERCENT = 0.75 * 550.0


def _spinning_inertia(arm):
    return arm.rotor.link.inertia_kg_m2[2] + arm.rotor.motor.rotor_inertia_kg_m2


def _esc_volts(arm, w_ref, w):
    """Return the ESC voltage that holds ``w_ref`` against drag and no-load loss, plus a little feedback."""
    pm, rot = arm.rotor.motor, arm.rotor
    kt = pm.torque_constant_N_m_A
    load = rot.drag_coefficient_N_m_s2 * w_ref**2 + kt * pm.no_load_current_A
    return kt * w_ref + pm.resistance_ohm / kt * load + 0.05 * (w_ref - w)


def _run_bench(vehicle, options, duration_s, reference, *, w_ref=400.0, gains=SOFT_PID_V_PER_RAD, hook=None):
    """Fly the single-arm bench: joint PID (volts) and ESC at 500 Hz, thrust from ω every step.

    Returns samples at 500 Hz: (t, α, β, ω).
    """
    model, ix = build_model(vehicle, options)
    if hook is not None:
        hook(model)
    data = mujoco.MjData(model)
    arm = vehicle.arms[0]
    jq, jv, ja, ip = ix.joint_qpos[0], ix.joint_qvel[0], ix.joint_actuator[0], ix.prop_qvel[0]
    data.qvel[ip] = w_ref
    every = round(CONTROL_PERIOD_S / options.timestep_s)
    n = round(duration_s / options.timestep_s)
    integral = np.zeros(len(jq))
    out = []
    for k in range(n):
        if k % every == 0:
            t = k * options.timestep_s
            e = reference(t) - data.qpos[jq]
            integral += e * CONTROL_PERIOD_S
            u = gains[:, 0] * e + gains[:, 1] * integral - gains[:, 2] * data.qvel[jv]
            data.ctrl[ja] = u  # MuJoCo clamps to the ±7.4 V rail (ctrlrange)
            data.ctrl[ix.prop_actuator[0]] = _esc_volts(arm, w_ref, data.qvel[ip])
            out.append(np.r_[t, data.qpos[jq], data.qvel[ip]])
        set_thrust_from_spin(data, ix)
        mujoco.mj_step(model, data)
    return np.array(out)


def _sine_reference(t):
    return np.array([0.3 * np.sin(2 * np.pi * 0.7 * t), 0.4 * np.sin(2 * np.pi * 1.1 * t)])


# ---------------------------------------------------------------------------------------------- conservation


def _angular_momentum_self(model, data, root):
    """Angular momentum about the subtree CoM in W, summed over bodies from their own velocities."""
    c = data.subtree_com[root]
    h = np.zeros(3)
    vel = np.zeros(6)
    for b in range(1, model.nbody):
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, b, vel, 0)
        R = data.ximat[b].reshape(3, 3)
        h += R @ np.diag(model.body_inertia[b]) @ R.T @ vel[:3]
        h += model.body_mass[b] * np.cross(data.xipos[b] - c, vel[3:])
    return h


def test_angular_momentum_of_the_free_vehicle_is_conserved(vehicle):
    opts = MultibodyOptions(gravity=False, friction=False)
    model, ix = build_model(vehicle, opts)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    data.qpos[ix.joint_qpos] = rng.uniform(-1, 1, ix.joint_qpos.shape)
    data.qvel[ix.joint_qvel] = rng.uniform(-2, 2, ix.joint_qvel.shape)  # different joint rates
    data.qvel[ix.prop_qvel] = 400.0 + rng.uniform(-20, 20, vehicle.n_arms)
    data.qvel[ix.free_qvel] = np.r_[rng.normal(0, 0.3, 3), rng.normal(0, 1.0, 3)]  # random twist
    mujoco.mj_forward(model, data)
    mujoco.mj_subtreeVel(model, data)
    root = ix.frame_body
    h0 = data.subtree_angmom[root].copy()
    p0 = data.subtree_linvel[root].copy()
    np.testing.assert_allclose(_angular_momentum_self(model, data, root), h0, rtol=1e-12, atol=1e-14)
    worst = 0.0
    for k in range(10_000):  # 10 s; ctrl = 0: only back-EMF, limits and internal forces act
        mujoco.mj_step(model, data)
        if k % 100 == 99:
            mujoco.mj_forward(model, data)
            mujoco.mj_subtreeVel(model, data)
            worst = max(worst, np.linalg.norm(data.subtree_angmom[root] - h0) / np.linalg.norm(h0))
    mujoco.mj_forward(model, data)
    mujoco.mj_subtreeVel(model, data)
    np.testing.assert_allclose(_angular_momentum_self(model, data, root), data.subtree_angmom[root], atol=1e-12)
    print(f"\nangular momentum |H0| = {np.linalg.norm(h0):.4f} N·m·s, worst relative drift over 10 s: {worst:.2e}")
    assert worst < 1e-6
    np.testing.assert_allclose(data.subtree_linvel[root], p0, atol=1e-9)  # linear momentum too
    # The motion was not trivial: joints moved and the propellers kept spinning.
    assert np.all(data.qvel[ix.prop_qvel] > 300)


# ---------------------------------------------------------------------------------------------- precession


def _vehicle_with_spin(vehicle, spin):
    arm = vehicle.arms[0]
    rotor = dataclasses.replace(arm.rotor, spin=spin)
    return dataclasses.replace(vehicle, arms=(dataclasses.replace(arm, rotor=rotor),))


@pytest.mark.parametrize("spin", [1, -1])
def test_gyroscopic_bias_equals_the_angular_momentum_derivation(vehicle, spin):
    """Inverse dynamics at zero acceleration: the joint torques to hold the motion (docstring)."""
    v = _vehicle_with_spin(vehicle, spin)
    arm = v.arms[0]
    model, ix = build_model(v, MultibodyOptions(single_arm=True, gravity=False, friction=False))
    data = mujoco.MjData(model)
    (qa, qb), (va, vb), vp = ix.joint_qpos[0], ix.joint_qvel[0], ix.prop_qvel[0]
    iz = _spinning_inertia(arm)
    bell = arm.rotor.motor.rotor_inertia_kg_m2
    it = arm.rotor.link.inertia_kg_m2[0] + 0.5 * bell
    beta_link = arm.joints[1].link.inertia_kg_m2
    centrifugal = beta_link[0] - beta_link[2] + it - iz
    g, rate = SPEED_75_PERCENT, 1.3
    for beta in np.radians([0.0, 30.0, 60.0, -45.0]):
        for alpha in (0.0, 0.7):
            data.qpos[:] = 0.0
            data.qpos[[qa, qb]] = alpha, beta
            data.qacc[:] = 0.0
            # β held, α turning: eq. 4.25.
            data.qvel[:] = 0.0
            data.qvel[[va, vp]] = rate, g
            mujoco.mj_inverse(model, data)
            want = -spin * iz * g * rate * np.cos(beta) + rate**2 * centrifugal * np.sin(beta) * np.cos(beta)
            assert data.qfrc_inverse[vb] == pytest.approx(want, rel=1e-9, abs=1e-12)
            assert abs(data.qfrc_inverse[vp]) < 1e-12  # no torque about the spin axis is needed
            # α held, β turning: eq. 4.24.
            data.qvel[:] = 0.0
            data.qvel[[vb, vp]] = rate, g
            mujoco.mj_inverse(model, data)
            assert data.qfrc_inverse[va] == pytest.approx(spin * iz * g * rate * np.cos(beta), rel=1e-9, abs=1e-12)
            assert abs(data.qfrc_inverse[vb]) < 1e-12


def _bench_with_servos(vehicle, hold, drive):
    """Bench model plus a stiff position servo on ``hold`` and a velocity servo on ``drive`` (test rigs)."""
    opts = MultibodyOptions(single_arm=True, gravity=False, friction=False)
    spec = build_spec(vehicle, opts)
    joint = mujoco.mjtTrn.mjTRN_JOINT
    kp, kv = (100.0, 0.5) if hold == "beta" else (1000.0, 5.0)
    spec.add_actuator(name="hold", target=f"arm1_{hold}", trntype=joint).set_to_position(kp=kp, kv=kv)
    spec.add_actuator(name="drive", target=f"arm1_{drive}", trntype=joint).set_to_velocity(kv=2.0)
    model = spec.compile()
    return model, model_index(model, vehicle, opts)


def test_holding_beta_while_alpha_turns_needs_eq_4_25(vehicle):
    arm = vehicle.arms[0]
    iz, spin = _spinning_inertia(arm), arm.rotor.spin
    ratios = []
    for beta in np.radians([0.0, 30.0, 60.0]):
        model, ix = _bench_with_servos(vehicle, "beta", "alpha")
        data = mujoco.MjData(model)
        hold, drive = model.actuator("hold").id, model.actuator("drive").id
        (_, qb), (va, _), vp = ix.joint_qpos[0], ix.joint_qvel[0], ix.prop_qvel[0]
        data.qpos[qb], data.ctrl[hold] = beta, beta
        data.qvel[va], data.ctrl[drive] = 1.0, 1.0  # α̇ ≈ 1 rad/s (the servo fights back-EMF: measured below)
        data.qvel[vp] = SPEED_75_PERCENT  # coasts: no torque about the spin axis while β is held
        torque, formula = [], []
        for k in range(500):
            mujoco.mj_step(model, data)
            if k >= 200:  # after the servos settle
                torque.append(data.actuator_force[hold])
                formula.append(iz * data.qvel[vp] * data.qvel[va] * np.cos(data.qpos[qb]))
        ratio = -spin * np.mean(torque) / np.mean(formula)
        ratios.append(ratio)
        assert abs(data.qpos[qb] - beta) < 2e-3  # β really was held
        assert data.qvel[vp] == pytest.approx(SPEED_75_PERCENT, rel=1e-3)
    print("\nβ-holding torque / (I_z γ̇ α̇ cos β) at β = 0, 30, 60°:", np.round(ratios, 5))
    np.testing.assert_allclose(ratios, 1.0, rtol=0.1)
    np.testing.assert_allclose(ratios, 1.0, rtol=2e-3)  # what is actually achieved


def test_holding_alpha_while_beta_turns_needs_eq_4_24(vehicle):
    arm = vehicle.arms[0]
    iz, spin = _spinning_inertia(arm), arm.rotor.spin
    model, ix = _bench_with_servos(vehicle, "alpha", "beta")
    data = mujoco.MjData(model)
    hold, drive = model.actuator("hold").id, model.actuator("drive").id
    (_, qb), (_, vb), vp = ix.joint_qpos[0], ix.joint_qvel[0], ix.prop_qvel[0]
    data.qpos[qb] = -0.3
    data.qvel[vb], data.ctrl[drive] = 1.0, 1.0
    data.qvel[vp] = SPEED_75_PERCENT
    betas, torque, formula = [], [], []
    for _ in range(1500):  # β sweeps from −17° to ~65°
        mujoco.mj_step(model, data)
        betas.append(data.qpos[qb])
        torque.append(data.actuator_force[hold])
        formula.append(iz * data.qvel[vp] * data.qvel[vb] * np.cos(data.qpos[qb]))
    ratios = [
        spin * np.interp(b, betas, torque) / np.interp(b, betas, formula) for b in np.radians([0.0, 30.0, 60.0])
    ]
    print("\nα-holding torque / (I_z γ̇ β̇ cos β) at β = 0, 30, 60°:", np.round(ratios, 5))
    np.testing.assert_allclose(ratios, 1.0, rtol=0.1)
    np.testing.assert_allclose(ratios, 1.0, rtol=2e-3)


STEP_RAD = np.radians(20.0)


def _step_deflections(vehicle, w_ref, amplitude=STEP_RAD):
    """Bench with the soft servo's P and D (no I, so that each joint's equilibrium stays put), gravity and friction.

    Returns (largest β deflection after an α step, largest α deflection after a β step), in rad.
    """
    gains = SOFT_PID_V_PER_RAD.copy()
    gains[:, 1] = 0.0
    out = []
    for which in (0, 1):

        def ref(t, which=which):
            r = np.zeros(2)
            r[which] = amplitude if t >= 1.0 else 0.0
            return r

        run = _run_bench(vehicle, MultibodyOptions(single_arm=True), 2.5, ref, w_ref=w_ref, gains=gains)
        other = 2 - which  # column of the joint commanded to stay
        before, after = run[run[:, 0] < 1.0], run[run[:, 0] >= 1.0]
        out.append(np.abs(after[:, other] - before[-1, other]).max())
    return tuple(out)


@pytest.fixture(scope="module")
def step_deflections(vehicle):
    return {w: _step_deflections(vehicle, w) for w in (SPEED_75_PERCENT, 0.0)}


def test_joint_steps_deflect_the_other_joint_by_precession(step_deflections):
    (db, da), (db0, da0) = step_deflections[SPEED_75_PERCENT], step_deflections[0.0]
    for label, (b, a) in (("prop at 75 %", (db, da)), ("prop off    ", (db0, da0))):
        print(f"\n{label}: α step 20° → β deflects {np.degrees(b):.3f}°; β step 20° → α deflects {np.degrees(a):.3f}°")
    assert db > np.radians(1.0) and da > np.radians(1.0)  # visible coupling (Fig. 4.9)
    assert db > 20 * db0 and da > 20 * da0  # and it is precession: without spin it (almost) vanishes


# ---------------------------------------------------------------------------------------------- integrators


@pytest.fixture(scope="module")
def bench_reference(vehicle):
    return _run_bench(vehicle, MultibodyOptions(single_arm=True, timestep_s=1e-4), 2.0, _sine_reference)


BENCH_TOLERANCE = {"joint_rad": 1e-4, "omega_rad_s": 1e-2}
"""RK4 at 1 ms must match RK4 at 0.1 ms over 2 s within 1e-4 rad (0.05 encoder counts) and 0.01 rad/s."""


def test_rk4_at_1ms_agrees_with_0p1ms_on_the_bench(vehicle, bench_reference):
    errors = {}
    for integ in ("RK4", "implicitfast", "Euler"):
        run = _run_bench(vehicle, MultibodyOptions(single_arm=True, integrator=integ), 2.0, _sine_reference)
        errors[integ] = np.abs(run[:, 1:] - bench_reference[:, 1:]).max(0)

    def exact_filter(model):
        model.actuator_dyntype[model.actuator_dyntype == mujoco.mjtDyn.mjDYN_FILTER] = mujoco.mjtDyn.mjDYN_FILTEREXACT

    run = _run_bench(vehicle, MultibodyOptions(single_arm=True), 2.0, _sine_reference, hook=exact_filter)
    errors["RK4+filterexact"] = np.abs(run[:, 1:] - bench_reference[:, 1:]).max(0)
    print("\nmax |error| over 2 s vs RK4 0.1 ms (α rad, β rad, ω rad/s), 1 ms step:")
    for k, e in errors.items():
        print(f"  {k:16s} {e[0]:.2e} {e[1]:.2e} {e[2]:.2e}")
    rk4 = errors["RK4"]
    assert rk4[0] < BENCH_TOLERANCE["joint_rad"] and rk4[1] < BENCH_TOLERANCE["joint_rad"]
    assert rk4[2] < BENCH_TOLERANCE["omega_rad_s"]
    for other in ("implicitfast", "Euler", "RK4+filterexact"):
        assert errors[other][:2].max() > 10 * rk4[:2].max()  # why RK4, and why filter under RK4
    # The reference really moved: the joints tracked the sines and the propeller kept ~400 rad/s.
    assert np.abs(bench_reference[:, 2]).max() > 0.3 and np.abs(bench_reference[:, 3] - 400).max() < 1.0


def _free_flight(vehicle, options, duration_s=2.0):
    """Hover thrust (constant ctrl m g / n), ESC holding hover speed, joints held at 0 by the soft servo."""
    model, ix = build_model(vehicle, options)
    data = mujoco.MjData(model)
    arm = vehicle.arms[0]
    f = vehicle.mass_kg * vehicle.gravity_m_s2 / vehicle.n_arms
    w_hover = np.sqrt(f / arm.rotor.thrust_coefficient_N_s2)
    data.qvel[ix.prop_qvel] = w_hover
    data.ctrl[ix.thrust_actuator] = f
    data.ctrl[ix.prop_actuator] = _esc_volts(arm, w_hover, w_hover)
    jq, jv, ja = (a.ravel() for a in (ix.joint_qpos, ix.joint_qvel, ix.joint_actuator))
    gains = np.tile(SOFT_PID_V_PER_RAD, (vehicle.n_arms, 1))
    integral = np.zeros(len(jq))
    every = round(CONTROL_PERIOD_S / options.timestep_s)
    out = []
    for k in range(round(duration_s / options.timestep_s)):
        if k % every == 0:
            e = -data.qpos[jq]
            integral += e * CONTROL_PERIOD_S
            data.ctrl[ja] = gains[:, 0] * e + gains[:, 1] * integral - gains[:, 2] * data.qvel[jv]
            out.append(data.qpos[np.r_[ix.free_qpos, jq]].copy())
        mujoco.mj_step(model, data)
    return np.array(out)


def test_step_halving_of_free_flight(vehicle):
    a = _free_flight(vehicle, MultibodyOptions(timestep_s=1e-3))
    b = _free_flight(vehicle, MultibodyOptions(timestep_s=5e-4))
    dp = np.abs(a[:, :3] - b[:, :3]).max()
    dq = np.abs(a[:, 3:7] - b[:, 3:7]).max()
    dj = np.abs(a[:, 7:] - b[:, 7:]).max()
    print(f"\nfree flight 2 s, RK4 1 ms vs 0.5 ms: position {dp:.1e} m, quaternion {dq:.1e}, joints {dj:.1e} rad")
    assert np.abs(a[-1, :3] - a[0, :3]).max() > 0.1  # it did go somewhere (the MyRIO tips it over)
    assert dp < 1e-5 and dq < 1e-6 and dj < 1e-5


def test_hover_thrust_gives_no_vertical_acceleration(vehicle):
    opts = MultibodyOptions(offset_masses=False)
    model, ix = build_model(vehicle, opts)
    data = mujoco.MjData(model)
    f = vehicle.mass_kg * vehicle.gravity_m_s2 / vehicle.n_arms
    data.qvel[ix.prop_qvel] = np.sqrt(f / vehicle.arms[0].rotor.thrust_coefficient_N_s2)
    data.ctrl[ix.thrust_actuator] = f
    for _ in range(50):
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)
    mujoco.mj_subtreeVel(model, data)
    v_com = data.subtree_linvel[ix.frame_body]
    # Free fall would reach 0.49 m/s in 50 ms; hover thrust keeps the centre of mass still.
    assert np.abs(v_com).max() < 1e-4
