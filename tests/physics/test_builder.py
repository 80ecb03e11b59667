"""The MuJoCo multibody model generated from the vehicle file: mass properties, geometry, actuators, options.

Every expected value is computed independently of the builder: from the Vehicle (``lumped_mass_properties``,
``thrust_direction``, the motor formulas of eq. 4.10–4.16) or from Table 2.1 itself.
"""

import dataclasses
import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from twisttilt.kinematics import thrust_direction  # noqa: E402
from twisttilt.models.multibody.builder import (  # noqa: E402
    ENCLOSURE_LABELS,
    ENCLOSURE_TRAVEL_XY_M,
    ENCLOSURE_TRAVEL_Z_M,
    MultibodyOptions,
    bell_inertia_tensors_B,
    build_model,
    build_spec,
    enclosure_contact,
    set_thrust_from_spin,
)
from twisttilt.rotations import quat_wxyz2mat  # noqa: E402
from twisttilt.vehicle import lumped_mass_properties  # noqa: E402

TABLE_2_1_AXIS_INERTIA = {"alpha": 9368.3e-6, "beta": 42.4e-6, "propeller": 244.9e-6}  # kg·m²
TABLE_2_1_MASS = {"alpha": 0.251, "beta": 0.227, "propeller": 0.023}  # kg


def _whole_body(model, data, bodies):
    """Return (mass, CoM in W, inertia about the CoM in W) of ``bodies``, summed from MuJoCo's body data."""
    m = model.body_mass[bodies]
    mass = m.sum()
    com = (m[:, None] * data.xipos[bodies]).sum(0) / mass
    inertia = np.zeros((3, 3))
    for b in bodies:
        R = data.ximat[b].reshape(3, 3)
        r = data.xipos[b] - com
        inertia += R @ np.diag(model.body_inertia[b]) @ R.T + model.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    return mass, com, inertia


def _inertia_about_body_axis(model, body, axis):
    """Return a body's moment of inertia about the unit ``axis`` through its frame origin (parallel axis)."""
    a = np.asarray(axis, float)
    R = quat_wxyz2mat(model.body_iquat[body])
    c = model.body_ipos[body]
    return a @ R @ np.diag(model.body_inertia[body]) @ R.T @ a + model.body_mass[body] * (c @ c - (a @ c) ** 2)


@pytest.mark.parametrize("offset_masses", [True, False])
def test_mass_properties_equal_the_vehicle_file(vehicle, offset_masses):
    model, ix = build_model(vehicle, MultibodyOptions(offset_masses=offset_masses))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    for angles in (np.zeros((vehicle.n_arms, 2)), rng.uniform(-np.pi, np.pi, (vehicle.n_arms, 2))):
        data.qpos[ix.joint_qpos] = angles
        mujoco.mj_forward(model, data)
        mass, com, inertia = _whole_body(model, data, np.arange(1, model.nbody))
        lumped = lumped_mass_properties(vehicle, joint_angles_rad=angles, offset_masses=offset_masses)
        assert mass == pytest.approx(vehicle.mass_kg, rel=1e-14)
        assert model.body_subtreemass[ix.frame_body] == pytest.approx(vehicle.mass_kg, rel=1e-14)
        # B starts at the world origin with identity attitude, so world = body frame here.
        np.testing.assert_allclose(com, lumped.com_B_m, atol=1e-12)
        np.testing.assert_allclose(data.subtree_com[ix.frame_body], lumped.com_B_m, atol=1e-12)
        # The motor bells are the only addition (inertia without mass, documented in the builder).
        expected = lumped.inertia_com_B_kg_m2 + bell_inertia_tensors_B(vehicle, angles)
        np.testing.assert_allclose(inertia, expected, rtol=0, atol=1e-9)
    # The MyRIO contributes its mass at its position (or at B) and no inertia.
    om = ix.offset_mass_bodies[0]
    assert model.body_mass[om] == vehicle.offset_masses[0].mass_kg
    np.testing.assert_array_equal(model.body_inertia[om], 0.0)
    want = vehicle.offset_masses[0].position_m if offset_masses else (0.0, 0.0, 0.0)
    np.testing.assert_allclose(data.xipos[om], want, atol=1e-15)
    # Geoms carry no mass: switching inertiafromgeom back on would change nothing we rely on.
    assert model.body_mass[ix.frame_body] == vehicle.body.mass_kg


def test_part_inertias_about_their_joint_axes_equal_table_2_1(vehicle):
    model, ix = build_model(vehicle)
    for i, arm in enumerate(vehicle.arms):
        for k, joint in enumerate(arm.joints):
            body = ix.joint_bodies[i, k]
            axis = model.jnt_axis[ix.joint_ids[i, k]]
            assert model.body_mass[body] == TABLE_2_1_MASS[joint.name]
            assert _inertia_about_body_axis(model, body, axis) == pytest.approx(
                TABLE_2_1_AXIS_INERTIA[joint.name], rel=1e-12
            )
        # Propeller: Table 2.1's 244.9 kg·mm² plus the motor bell spinning with it (J_bell about z).
        prop = ix.prop_body[i]
        bell = arm.rotor.motor.rotor_inertia_kg_m2
        assert bell == 1.0e-4
        assert model.body_mass[prop] == TABLE_2_1_MASS["propeller"]
        assert _inertia_about_body_axis(model, prop, (0, 0, 1)) == pytest.approx(
            TABLE_2_1_AXIS_INERTIA["propeller"] + bell, rel=1e-12
        )


def test_rotor_site_z_is_the_thrust_direction_and_sites_sit_where_stated(vehicle):
    rng = np.random.default_rng(2)
    for spinning in (True, False):
        model, ix = build_model(vehicle, MultibodyOptions(spinning_propellers=spinning))
        data = mujoco.MjData(model)
        for _ in range(5):
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            p = rng.normal(size=3)
            angles = rng.uniform(-np.pi, np.pi, (vehicle.n_arms, 2))
            data.qpos[ix.free_qpos] = np.r_[p, q]
            data.qpos[ix.joint_qpos] = angles
            if spinning:
                data.qpos[ix.prop_qpos] = rng.uniform(-10, 10, vehicle.n_arms)  # spinning must not matter
            mujoco.mj_forward(model, data)
            R_WB = quat_wxyz2mat(q)
            for i, arm in enumerate(vehicle.arms):
                t_W = R_WB @ arm.R_BA @ thrust_direction(angles[i])
                site = ix.thrust_site[i]
                np.testing.assert_allclose(data.site_xmat[site].reshape(3, 3)[:, 2], t_W, atol=1e-12)
                np.testing.assert_allclose(data.site_xpos[site], p + R_WB @ arm.p_BA_m, atol=1e-12)
            np.testing.assert_allclose(data.site_xpos[ix.origin_site], p, atol=1e-12)
            for k, s in enumerate(ix.sensor_sites):
                mount = np.array(vehicle.pose_sensors.mount_B_m[k])
                np.testing.assert_allclose(data.site_xpos[s], p + R_WB @ mount, atol=1e-12)


def test_collision_geometry_and_lab_are_data(vehicle):
    """The collision shapes are the vehicle file's [collision] table; platform and enclosure the laboratory file's."""
    from twisttilt.models.multibody.builder import LAB, collision_geometry

    geo = vehicle.collision
    assert geo.frame_half_size_m == (0.15, 0.15, 0.04) and geo.arm_tube_radius_m == 0.02
    assert all(vehicle.provenance[f"collision.{k}"].startswith("assumed: ") for k in (
        "frame_half_size_m", "arm_tube_radius_m", "arm_tube_clearance_m", "propeller_disc_half_height_m"))
    model, _ = build_model(vehicle, MultibodyOptions(platform=True))
    np.testing.assert_array_equal(model.geom("frame_box").size, geo.frame_half_size_m)
    np.testing.assert_array_equal(model.geom("arm1_tube").size[0], geo.arm_tube_radius_m)
    np.testing.assert_array_equal(model.geom("arm1_disc").size[1], geo.propeller_disc_half_height_m)
    np.testing.assert_array_equal(model.geom("platform").size, LAB.platform_half_size_m)
    assert (ENCLOSURE_TRAVEL_XY_M, ENCLOSURE_TRAVEL_Z_M) == (0.12, 1.0)
    assert LAB.provenance["enclosure.travel_xy_m"].startswith("dissertation section 6.2")
    with pytest.raises(ValueError, match=r"no \[collision\] table"):
        collision_geometry(dataclasses.replace(vehicle, collision=None))


def test_sensor_sites_are_the_mounts_the_sensor_model_uses(vehicle):
    """One mount value per sensor: the vehicle's suite places the sites, and is the sensor model's default suite."""
    from twisttilt.models.multibody.builder import pose_sensor_suite
    from twisttilt.models.sensors import SensorParams
    from twisttilt.vehicle import load_pose_sensors

    model, ix = build_model(vehicle)
    np.testing.assert_array_equal(model.site_pos[ix.sensor_sites], vehicle.pose_sensors.mount_B_m)
    assert vehicle.pose_sensors.mount_B_m == SensorParams().mount_B_m == load_pose_sensors().mount_B_m
    with pytest.raises(ValueError, match="names no pose_sensors suite"):
        pose_sensor_suite(dataclasses.replace(vehicle, pose_sensors=None))


def test_propeller_joint_spins_the_right_way(vehicle):
    model, ix = build_model(vehicle)
    data = mujoco.MjData(model)
    data.qvel[ix.prop_qvel] = 100.0
    mujoco.mj_forward(model, data)
    vel = np.zeros(6)
    for i, arm in enumerate(vehicle.arms):
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, ix.prop_body[i], vel, 0)
        np.testing.assert_allclose(vel[:3], arm.rotor.spin * 100.0 * np.array([0, 0, 1.0]), atol=1e-12)


def test_actuator_and_joint_parameters_equal_the_motor_formulas(vehicle):
    model, ix = build_model(vehicle)
    supply = vehicle.supply
    for i, arm in enumerate(vehicle.arms):
        for k, joint in enumerate(arm.joints):
            mo = joint.motor
            a, j = ix.joint_actuator[i, k], ix.joint_ids[i, k]
            assert model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and model.actuator_trnid[a, 0] == j
            n, kt, r = mo.gear_ratio, mo.torque_constant_N_m_A, mo.resistance_ohm
            assert model.actuator_gainprm[a, 0] == pytest.approx(n * kt / r, rel=1e-15)  # eq. 4.15 numerator
            np.testing.assert_allclose(model.actuator_biasprm[a, :3], [0, 0, -(n**2) * kt * kt / r], rtol=1e-15)
            np.testing.assert_array_equal(model.actuator_ctrlrange[a], [-mo.supply_V, mo.supply_V])
            assert model.actuator_ctrllimited[a]
            assert model.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_FILTER  # RK4 default, see inductance_dyntype
            assert model.actuator_dynprm[a, 0] == pytest.approx(mo.inductance_H / r, rel=1e-15)
            dof = model.jnt_dofadr[j]
            assert model.dof_armature[dof] == pytest.approx(n**2 * mo.rotor_inertia_kg_m2, rel=1e-15)
            assert model.dof_damping[dof] == mo.viscous_N_m_s_rad
            assert model.dof_frictionloss[dof] == mo.coulomb_N_m
            np.testing.assert_array_equal(model.jnt_range[j], [joint.lower_rad, joint.upper_rad])
            assert model.jnt_limited[j]
        rot, pm = arm.rotor, arm.rotor.motor
        kt = 60.0 / (2 * math.pi * pm.kv_rpm_V)
        a = ix.prop_actuator[i]
        assert model.actuator_gainprm[a, 0] == pytest.approx(kt / pm.resistance_ohm, rel=1e-14)
        assert model.actuator_biasprm[a, 2] == pytest.approx(-kt * kt / pm.resistance_ohm, rel=1e-14)
        np.testing.assert_allclose(model.actuator_forcerange[a], [0.0, kt * pm.current_limit_A], rtol=1e-14)
        np.testing.assert_allclose(model.actuator_ctrlrange[a], [0.0, 1.1 * supply.nominal_V], rtol=1e-15)
        dof = ix.prop_qvel[i]
        assert model.dof_armature[dof] == 0.0
        assert model.dof_frictionloss[dof] == pytest.approx(kt * pm.no_load_current_A, rel=1e-14)
        t = ix.thrust_actuator[i]
        assert model.actuator_trntype[t] == mujoco.mjtTrn.mjTRN_SITE and model.actuator_trnid[t, 0] == ix.thrust_site[i]
        np.testing.assert_allclose(
            model.actuator_gear[t],
            [0, 0, 1, 0, 0, -rot.spin * rot.drag_coefficient_N_m_s2 / rot.thrust_coefficient_N_s2],
            rtol=1e-15,
        )
        assert model.actuator_gainprm[t, 0] == 1.0 and model.actuator_biastype[t] == mujoco.mjtBias.mjBIAS_NONE


def test_esc_cannot_brake_and_limits_current(vehicle):
    model, ix = build_model(vehicle)
    data = mujoco.MjData(model)
    pm = vehicle.arms[0].rotor.motor
    kt = pm.torque_constant_N_m_A
    # Two speeds whose back-EMF leaves 80 % and 30 % of the current limit at 24 V, from the motor values.
    w_hi, w_lo = ((24.0 - frac * pm.current_limit_A * pm.resistance_ohm) / kt for frac in (0.8, 0.3))
    data.qvel[ix.prop_qvel] = [400.0, 0.0, w_hi, w_lo]
    data.ctrl[ix.prop_actuator] = [0.0, 26.4, 24.0, 24.0]
    mujoco.mj_forward(model, data)
    f = data.actuator_force[ix.prop_actuator]
    assert f[0] == 0.0  # back-EMF 12 V above a 0 V command: no braking
    assert f[1] == pytest.approx(kt * pm.current_limit_A)  # a stall at 26.4 V would draw hundreds of A: clamped
    for k, w in ((2, w_hi), (3, w_lo)):  # i = (V − k_e ω) / R below the limit
        assert 0 < (24.0 - kt * w) / pm.resistance_ohm < pm.current_limit_A
        assert f[k] == pytest.approx(kt * (24.0 - kt * w) / pm.resistance_ohm, rel=1e-12)


def test_thrust_actuator_applies_thrust_along_t_and_drag_torque_on_the_propeller(vehicle):
    model, ix = build_model(vehicle, MultibodyOptions(gravity=False))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    data.qpos[ix.joint_qpos] = rng.uniform(-1.5, 1.5, (vehicle.n_arms, 2))
    for i, arm in enumerate(vehicle.arms):
        data.ctrl[:] = 0.0
        data.ctrl[ix.thrust_actuator[i]] = 10.0  # N
        mujoco.mj_forward(model, data)
        site = ix.thrust_site[i]
        t_W = data.site_xmat[site].reshape(3, 3)[:, 2]
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        rot = arm.rotor
        torque = -rot.spin * rot.drag_coefficient_N_m_s2 / rot.thrust_coefficient_N_s2 * 10.0 * t_W
        expected = jacp.T @ (10.0 * t_W) + jacr.T @ torque
        np.testing.assert_allclose(data.qfrc_actuator, expected, atol=1e-12)
        # The drag torque acts on the propeller's own spin joint against its spin sense.
        drag = rot.drag_coefficient_N_m_s2 / rot.thrust_coefficient_N_s2 * 10.0
        assert data.qfrc_actuator[ix.prop_qvel[i]] == pytest.approx(-drag, rel=1e-12)
    data.qvel[ix.prop_qvel] = [300.0, 350.0, 400.0, 450.0]
    set_thrust_from_spin(data, ix)
    np.testing.assert_allclose(data.ctrl[ix.thrust_actuator], 8.3e-5 * np.array([300.0, 350.0, 400.0, 450.0]) ** 2)


def test_option_switches(vehicle):
    base, _ = build_model(vehicle)
    assert base.opt.timestep == 0.001 and base.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    np.testing.assert_array_equal(base.opt.gravity, [0, 0, -vehicle.gravity_m_s2])
    assert base.nq == 7 + vehicle.n_arms * 3 and base.nv == 6 + vehicle.n_arms * 3
    assert base.nbody == 1 + 1 + len(vehicle.offset_masses) + vehicle.n_arms * 3  # world, frame, MyRIO, 12 parts

    m, _ = build_model(vehicle, MultibodyOptions(friction=False))
    np.testing.assert_array_equal(m.dof_damping, 0.0)
    np.testing.assert_array_equal(m.dof_frictionloss, 0.0)
    np.testing.assert_array_equal(m.dof_armature, base.dof_armature)

    m, ix_l = build_model(vehicle, MultibodyOptions(inductance=False))
    assert m.na == 0
    assert np.all(m.actuator_dyntype[ix_l.joint_actuator.ravel()] == mujoco.mjtDyn.mjDYN_NONE)
    for integ in ("Euler", "implicitfast", "implicit"):
        m, ix_e = build_model(vehicle, MultibodyOptions(integrator=integ))
        assert np.all(m.actuator_dyntype[ix_e.joint_actuator.ravel()] == mujoco.mjtDyn.mjDYN_FILTEREXACT)
    m, ix_c = build_model(vehicle, MultibodyOptions(timestep_s=0.002))  # h > 2.5 τ: RK4 filter would be unstable
    assert np.all(m.actuator_dyntype[ix_c.joint_actuator.ravel()] == mujoco.mjtDyn.mjDYN_FILTEREXACT)

    m, ix_s = build_model(vehicle, MultibodyOptions(spinning_propellers=False))
    assert m.nq == 7 + vehicle.n_arms * 2
    np.testing.assert_array_equal(ix_s.prop_qpos, -1)
    np.testing.assert_array_equal(ix_s.prop_actuator, -1)
    assert np.all(m.site_bodyid[ix_s.thrust_site] == ix_s.joint_bodies[:, -1])  # thrust site on the beta arm
    assert m.body_mass.sum() == pytest.approx(vehicle.mass_kg, rel=1e-14)  # propellers still there, welded

    m, ix_b = build_model(vehicle, MultibodyOptions(single_arm=True))
    assert (m.nq, m.nv, m.nu) == (3, 3, 4)
    assert ix_b.free_qpos is None and ix_b.free_qvel is None and ix_b.n_arms == 1
    assert m.body_parentid[ix_b.frame_body] == 0 and m.body_jntnum[ix_b.frame_body] == 0  # housing welded

    m, _ = build_model(vehicle, MultibodyOptions(gravity=False, timestep_s=5e-4, integrator="Euler"))
    np.testing.assert_array_equal(m.opt.gravity, 0.0)
    assert m.opt.timestep == 5e-4 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    with pytest.raises(ValueError, match="integrator"):
        MultibodyOptions(integrator="rk4")


def test_nothing_assumes_four_arms_or_two_joints(vehicle):
    """A three-arm tilt-only vehicle (Table 1.1's simpler designs) builds with the same code."""
    arms = tuple(
        dataclasses.replace(a, joints=a.joints[:1], azimuth_rad=k * 2 * math.pi / 3)
        for k, a in enumerate(vehicle.arms[:3])
    )
    v3 = dataclasses.replace(vehicle, arms=arms)
    model, ix = build_model(v3)
    assert ix.joint_qpos.shape == (3, 1) and model.nq == 7 + 3 * 2
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert model.body_mass.sum() == pytest.approx(v3.mass_kg, rel=1e-14)
    for i, arm in enumerate(v3.arms):
        np.testing.assert_allclose(data.site_xmat[ix.thrust_site[i]].reshape(3, 3)[:, 2], [0, 0, 1], atol=1e-15)
        np.testing.assert_allclose(data.site_xpos[ix.thrust_site[i]], arm.p_BA_m, atol=1e-15)
    # Fixed arms (no joints at all): the rotor sits on a massless mount at the rotor centre.
    fixed = dataclasses.replace(vehicle, arms=tuple(dataclasses.replace(a, joints=()) for a in vehicle.arms))
    model, ix = build_model(fixed)
    assert ix.joint_qpos.shape == (fixed.n_arms, 0) and model.nq == 7 + fixed.n_arms
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert model.body_mass.sum() == pytest.approx(fixed.mass_kg, rel=1e-14)
    np.testing.assert_allclose(data.site_xpos[ix.thrust_site], fixed.arrays().p_BA_m, atol=1e-15)


def test_enclosure_contact_names_the_side_touched(vehicle):
    p0 = np.array([0.3, -0.2, 0.8])
    model, ix = build_model(vehicle, MultibodyOptions(enclosure=True, initial_position_m=tuple(p0)))
    assert len(ix.enclosure_geoms) == len(ENCLOSURE_LABELS)
    data = mujoco.MjData(model)
    eps = 0.005
    moves = {
        "x+": (ENCLOSURE_TRAVEL_XY_M + eps, 0, 0), "x-": (-ENCLOSURE_TRAVEL_XY_M - eps, 0, 0),
        "y+": (0, ENCLOSURE_TRAVEL_XY_M + eps, 0), "y-": (0, -ENCLOSURE_TRAVEL_XY_M - eps, 0),
        "z": (0, 0, ENCLOSURE_TRAVEL_Z_M + eps),
    }
    for side, move in moves.items():
        data.qpos[ix.free_qpos[:3]] = p0 + move
        mujoco.mj_forward(model, data)
        assert enclosure_contact(model, data, ix) == side
    # Inside the travel limits (a corner of the allowed box, 5 mm short) nothing touches.
    for move in ((ENCLOSURE_TRAVEL_XY_M - eps, ENCLOSURE_TRAVEL_XY_M - eps, ENCLOSURE_TRAVEL_Z_M - eps),
                 (-ENCLOSURE_TRAVEL_XY_M + eps, -ENCLOSURE_TRAVEL_XY_M + eps, 0.0)):
        data.qpos[ix.free_qpos[:3]] = p0 + np.array(move)
        mujoco.mj_forward(model, data)
        assert enclosure_contact(model, data, ix) is None
    # Without an enclosure there is nothing to touch.
    m2, ix2 = build_model(vehicle)
    d2 = mujoco.MjData(m2)
    d2.qpos[ix2.free_qpos[:3]] = (5.0, 5.0, 5.0)
    mujoco.mj_forward(m2, d2)
    assert enclosure_contact(m2, d2, ix2) is None and d2.ncon == 0


def test_vehicle_rests_on_the_platform(vehicle):
    p0 = (0.1, 0.2, 0.5)
    model, ix = build_model(vehicle, MultibodyOptions(platform=True, initial_position_m=p0))
    data = mujoco.MjData(model)
    frame_geoms = set(np.flatnonzero(model.geom_bodyid == ix.frame_body))
    for _ in range(1000):  # 1 s, no thrust, motors unpowered
        mujoco.mj_step(model, data)
        for g1, g2 in data.contact.geom[: data.ncon]:
            assert ix.platform_geom in (g1, g2) and ({g1, g2} - {ix.platform_geom}) <= frame_geoms
    assert data.ncon > 0
    z = data.qpos[ix.free_qpos[2]]
    assert p0[2] - 2e-3 < z <= p0[2] + 1e-6  # sinks less than 2 mm into the (soft) contact
    assert np.linalg.norm(data.qvel[ix.free_qvel]) < 1e-3
    # Without the platform the same vehicle falls ~4.9 m in 1 s.
    m2, ix2 = build_model(vehicle, MultibodyOptions(initial_position_m=p0))
    d2 = mujoco.MjData(m2)
    for _ in range(1000):
        mujoco.mj_step(m2, d2)
    assert d2.qpos[ix2.free_qpos[2]] == pytest.approx(p0[2] - 0.5 * vehicle.gravity_m_s2, abs=0.05)


def test_spec_is_editable_and_names_are_stable(vehicle):
    spec = build_spec(vehicle, MultibodyOptions(single_arm=True))
    spec.add_actuator(name="hold", target="arm1_beta", trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_position(kp=10.0)
    model = spec.compile()
    names = {model.actuator(a).name for a in range(model.nu)}
    assert names == {"arm1_alpha_motor", "arm1_beta_motor", "arm1_esc", "arm1_thrust", "hold"}
    assert {model.joint(j).name for j in range(model.njnt)} == {"arm1_alpha", "arm1_beta", "arm1_spin"}
