"""Batch ≡ loop on the multibody model: n vehicles on mujoco.batch equal n single fly() runs."""

import dataclasses as dc

import mujoco
import numpy as np
import pytest

from twisttilt.models.effects import Effects
from twisttilt.models.multibody.builder import MultibodyOptions, build_model, enclosure_contact, enclosure_side_touched
from twisttilt.models.multibody.plant import MultibodyBackend, MultibodyPlant
from twisttilt.models.sensors import NormalBlocks
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly
from twisttilt.sim.multibody_batch import fly_multibody_batch
from twisttilt.vehicle.variations import scaled_vehicle

MB = RunConfig(fidelity="multibody", scheme="6-input")


def _short(name="composite-40s", duration_s=1.5):
    return dc.replace(load_scenario(name), duration_s=duration_s)


def _plants(vehicle):
    """Four plants that differ in every per-vehicle parameter of issue 6: mass, CoM, C_p, C_τ, motors, supply."""
    heavy = scaled_vehicle(vehicle, body_mass=1.05, thrust_coefficient=0.97, drag_coefficient=1.1)
    com = dc.replace(vehicle, body=dc.replace(vehicle.body, com_m=(0.004, -0.003, 0.002)))
    arms = tuple(dc.replace(a, rotor=dc.replace(a.rotor, motor=dc.replace(a.rotor.motor, resistance_ohm=0.06)),
                            joints=tuple(dc.replace(j, motor=dc.replace(j.motor, resistance_ohm=2.4))
                                         for j in a.joints)) for a in vehicle.arms)
    motors = dc.replace(vehicle, arms=arms, supply=dc.replace(vehicle.supply, nominal_V=23.0))
    return [vehicle, heavy, com, motors]


def _single(vehicle, scenario, config, *, plant, force_scale, noise_scale):
    """fly() with a scaled disturbance and a scaled sensor noise (``RunConfig.sensor_noise_scale``)."""
    s = dc.replace(scenario, disturbances=tuple(
        dc.replace(d, force_W_N=tuple(force_scale * np.array(d.force_W_N))) for d in scenario.disturbances))
    config = dc.replace(config, sensor_noise_scale=float(noise_scale))
    return fly(vehicle, s, config, plant_vehicle=plant).log.to_frame()


def test_a_randomised_batch_gives_the_logs_of_single_runs(vehicle, tmp_path):
    """Every column of every vehicle's log equals its single run bit for bit, on 2 threads.

    The plant (MuJoCo batch, low level, sensors) is elementwise over the vehicle axis, and the controller's
    products over it are einsum, whose bits do not depend on the batch size (matmul's BLAS kernels do).
    """
    p = tmp_path / "s.toml"
    p.write_text('schema = 1\nname = "s"\nduration_s = 1.5\n[environment]\nplatform = true\n'
                 "[slew]\nposition_m_s = 0.2\nyaw_rad_s = 0.15\n[[setpoints]]\nt_s = 0.2\nz_m = 0.3\nyaw_deg = 5.0\n"
                 "[[disturbances]]\nt_start_s = 0.8\nforce_N = [1.0, -0.5, 0.0]\n")
    scenario = load_scenario(p)
    plants = _plants(vehicle)
    seeds, scales, noise = [3, 11, 5, 7], np.array([0.0, 0.5, 1.0, 2.0]), np.array([1.0, 0.5, 2.0, 1.0])
    batch = fly_multibody_batch(vehicle, scenario, MB, n=4, plant_vehicles=plants, seeds=seeds, force_scale=scales,
                                sensor_noise_scale=noise, threads=2, full_log=True)
    assert batch.completed.all(), batch.failure
    for i in range(4):
        f = _single(vehicle, scenario, dc.replace(MB, seed=seeds[i]), plant=plants[i], force_scale=scales[i],
                    noise_scale=noise[i])
        b = batch.log(i).to_frame()
        assert list(b.columns) == list(f.columns)
        for c in f.columns:
            np.testing.assert_array_equal(b[c].to_numpy(), f[c].to_numpy(), err_msg=f"vehicle {i}, column {c}")
    # The vehicles really differ (plants, noise and pushes are not ignored).
    end = batch.p_WB_m[-1]
    assert np.ptp(end[:, 2]) > 1e-4 and np.ptp(end[:, 0]) > 1e-4


def test_a_batch_of_one_is_the_single_run_bit_for_bit(vehicle):
    s = _short(duration_s=1.0)
    plant = _plants(vehicle)[3]
    batch = fly_multibody_batch(vehicle, s, MB, n=1, plant_vehicles=[plant], seeds=[4], sensor_noise_scale=[0.5],
                                full_log=True)
    f = _single(vehicle, s, dc.replace(MB, seed=4), plant=plant, force_scale=1.0, noise_scale=0.5)
    b = batch.log(0).to_frame()
    for c in f.columns:
        np.testing.assert_array_equal(b[c].to_numpy(), f[c].to_numpy(), err_msg=c)


@pytest.mark.parametrize("effects", [
    Effects(), Effects(battery=True, esc_asymmetry=False), Effects(gyroscopic=False, friction=False), Effects.ideal(),
], ids=["every-effect", "battery-braking-esc", "welded-props-no-friction", "ideal"])
def test_the_plant_of_n_vehicles_is_n_single_plants_bit_for_bit(vehicle, effects):
    """Open loop (no controller), 2 threads: MultibodyPlant(n) ≡ n MultibodyBackends, whatever effects are on."""
    cfg = RunConfig(fidelity="multibody", effects=effects)
    plants, seeds, noise = _plants(vehicle), [1, 2, 3, 4], (1.0, 2.0, 0.5, 1.0)
    pose = np.zeros(6)
    batch = MultibodyPlant(plants, rates=cfg.rates, initial_poses=np.tile(pose, (4, 1)), effects=cfg.effects,
                           seeds=seeds, platform=True, sensor_noise_scale=np.array(noise), threads=2)
    singles = [MultibodyBackend(p, rates=cfg.rates, initial_pose=pose, effects=cfg.effects, seed=s, platform=True,
                                sensor_noise_scale=k) for p, s, k in zip(plants, seeds, noise, strict=True)]
    rng = np.random.default_rng(0)
    for k in range(60):  # 0.6 s: lift off the platform on ramped speeds, joints stepping about
        joint = np.radians(10.0) * rng.standard_normal((4, 4, 2)) * (k > 20)
        omega = np.full((4, 4), min(k, 40) * 11.0)
        meas = batch.observe()
        batch.set_references(joint, omega)
        batch.advance(10, np.array([0.5, 0.0, 0.0]))
        for i, b in enumerate(singles):
            m = b.observe()
            np.testing.assert_array_equal(m.R_WB, meas.R_WB[i])
            np.testing.assert_array_equal(m.p_WB_m, meas.p_WB_m[i])
            b.set_references(joint[i], omega[i])
            b.advance(10, np.array([0.5, 0.0, 0.0]))
    logs = batch.log_arrays()
    for i, b in enumerate(singles):
        np.testing.assert_array_equal(b.true_state().p_WB_m, batch.true_state().p_WB_m[i])
        np.testing.assert_array_equal(b.applied_wrench_B(), batch.applied_wrench_B()[i])
        single = b.plant.log_arrays()
        assert list(single) == list(logs)
        for name, value in logs.items():
            np.testing.assert_array_equal(single[name][0], value[i], err_msg=name)
    assert np.linalg.norm(batch.true_state().p_WB_m, axis=1).min() > 5e-4  # they moved off the platform


def test_vehicle_i_depends_only_on_its_own_seed(vehicle):
    s = _short(duration_s=0.6)
    a = fly_multibody_batch(vehicle, s, MB, n=2, seeds=[1, 2], threads=1)
    b = fly_multibody_batch(vehicle, s, MB, n=2, seeds=[9, 2], threads=2)
    np.testing.assert_array_equal(a.p_WB_m[:, 1], b.p_WB_m[:, 1])
    assert not np.array_equal(a.p_WB_m[:, 0], b.p_WB_m[:, 0])  # another seed, other noise


def test_a_failing_vehicle_is_frozen_with_its_reason_and_the_others_go_on(vehicle, tmp_path):
    p = tmp_path / "push.toml"
    p.write_text('schema = 1\nname = "push"\nduration_s = 3.0\n[environment]\nplatform = true\nenclosure = true\n'
                 "[[setpoints]]\nt_s = 0.5\nz_m = 0.3\n[[disturbances]]\nt_start_s = 1.0\nforce_N = [15.0, 0.0, 0.0]\n")
    scenario = load_scenario(p)
    batch = fly_multibody_batch(vehicle, scenario, MB, n=2, force_scale=np.array([0.0, 1.0]))
    assert batch.completed.tolist() == [True, False]
    assert "touched the enclosure (x+)" in batch.failure[1].message
    assert batch.failure[1].kind == "enclosure_contact" and batch.failure[1].detail == "x+"
    assert batch.failure_messages == (None, batch.failure[1].message)
    single = fly(vehicle, scenario, dc.replace(MB, seed=1))
    assert single.failure == batch.failure[1] and len(single.log) == batch.rows[1]
    assert np.isnan(batch.p_WB_m[batch.rows[1]:, 1]).all() and np.isfinite(batch.p_WB_m[:, 0]).all()


def test_offset_starts_fly_from_their_own_platform_to_the_reference(vehicle):
    scenario = _short("hover", duration_s=4.0)
    offsets = np.array([[0.0, 0.0, 0.0], [0.04, -0.03, 0.0]])
    batch = fly_multibody_batch(vehicle, scenario, MB, n=2, initial_offset_m=offsets)
    assert batch.completed.all(), batch.failure
    np.testing.assert_allclose(batch.p_WB_m[0], offsets, atol=2e-3)  # at rest on its platform
    np.testing.assert_allclose(batch.p_WB_m[-1, 1], batch.p_WB_m[-1, 0], atol=0.02)  # both reach the reference


def test_the_enclosure_sensors_see_the_contacts_enclosure_contact_sees(vehicle):
    opts = MultibodyOptions(enclosure=True)
    model, ix = build_model(vehicle, opts)
    data = mujoco.MjData(model)
    for qpos_x, side in ((0.0, None), (0.2, "x+"), (-0.2, "x-")):
        mujoco.mj_resetData(model, data)
        data.qpos[ix.free_qpos[0]] = qpos_x
        mujoco.mj_forward(model, data)
        assert enclosure_contact(model, data, ix) == side
        k = int(enclosure_side_touched(data.sensordata, ix))
        assert (k == -1) if side is None else (k >= 0 and ("x+", "x-", "y+", "y-", "z")[k] == side)


def test_batch_rejects_bad_arguments(vehicle):
    s = _short(duration_s=0.1)
    with pytest.raises(ValueError, match="multibody"):
        fly_multibody_batch(vehicle, s, RunConfig(), n=2)
    with pytest.raises(ValueError, match="expected 2 seeds"):
        fly_multibody_batch(vehicle, s, MB, n=2, seeds=[1])
    with pytest.raises(ValueError, match="another multibody structure"):
        bench = dc.replace(vehicle, arms=vehicle.arms[:3])
        fly_multibody_batch(vehicle, s, MB, n=2, plant_vehicles=[vehicle, bench])


def test_block_drawn_noise_streams_are_the_per_tick_draws():
    gens = [np.random.default_rng(s) for s in (1, 2, 3)]
    blocks = NormalBlocks([np.random.default_rng(s) for s in (1, 2, 3)], block_ticks=4)
    for _ in range(10):  # across block boundaries
        np.testing.assert_array_equal(blocks.next(2), np.stack([g.standard_normal((2, 14)) for g in gens]))
    with pytest.raises(ValueError, match="drawn for 2 sensors"):
        blocks.next(3)


def test_an_implicitfast_batch_equals_its_single_runs(vehicle):
    """The integrator travels with the run configuration: batch ≡ loop holds for implicitfast as for RK4."""
    s = dc.replace(load_scenario("composite-40s"), duration_s=1.0)
    config = dc.replace(MB, integrator="implicitfast")
    batch = fly_multibody_batch(vehicle, s, config, n=2, seeds=[1, 2], threads=2, full_log=True)
    for i, seed in enumerate([1, 2]):
        f = fly(vehicle, s, dc.replace(config, seed=seed)).log.to_frame()
        b = batch.log(i).to_frame()
        for c in f.columns:
            np.testing.assert_array_equal(b[c].to_numpy(), f[c].to_numpy(), err_msg=f"vehicle {i}, column {c}")
    rk4 = fly(vehicle, s, dc.replace(MB, seed=1)).log.to_frame()
    assert not np.array_equal(rk4["z_m"].to_numpy(), batch.log(0).to_frame()["z_m"].to_numpy())
