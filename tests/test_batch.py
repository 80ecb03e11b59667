"""Batch ≡ loop: n design-model vehicles in one run equal n single runs."""

import dataclasses as dc

import numpy as np
import pytest

from twisttilt.scenarios import load_scenario
from twisttilt.sim.batch import fly_design_batch
from twisttilt.sim.loop import RunConfig, fly


@pytest.mark.parametrize("scheme", ["12-input", "6-input"])
def test_batch_with_per_vehicle_disturbances_equals_single_runs(vehicle, tmp_path, scheme):
    p = tmp_path / "s.toml"
    p.write_text('schema = 1\nname = "s"\nduration_s = 4.0\n[slew]\nposition_m_s = 0.2\nyaw_rad_s = 0.15\n'
                 "[[setpoints]]\nt_s = 0.5\nz_m = 0.3\nyaw_deg = 20.0\n"
                 "[[disturbances]]\nt_start_s = 1.0\nforce_N = [1.0, -0.5, 0.0]\n")
    scenario = load_scenario(p)
    scales = np.array([0.0, 0.5, 1.0, 2.0])
    batch = fly_design_batch(vehicle, scenario, RunConfig(scheme=scheme), n=4, force_scale=scales)
    assert batch.completed.all()
    for i, k in enumerate(scales):
        single = dc.replace(scenario, disturbances=tuple(
            dc.replace(d, force_W_N=tuple(k * np.array(d.force_W_N))) for d in scenario.disturbances))
        f = fly(vehicle, single, RunConfig(scheme=scheme)).log.to_frame()
        # Stacked and single matrix products may differ in the last ulp; nothing else differs.
        np.testing.assert_allclose(batch.p_WB_m[:, i], f[["x_m", "y_m", "z_m"]].to_numpy(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.rpy_rad[:, i], f[["roll_rad", "pitch_rad", "yaw_rad"]].to_numpy(),
                                   rtol=0, atol=1e-12)
    # The vehicles really differ: the disturbance pushes them apart.
    assert np.abs(batch.p_WB_m[-1, 3, 0] - batch.p_WB_m[-1, 0, 0]) > 1e-3


def test_offset_starts_converge_to_the_reference(vehicle):
    scenario = dc.replace(load_scenario("hover"), duration_s=12.0)
    offsets = np.array([[0.05, 0.0, 0.0], [0.0, -0.05, 0.0], [0.0, 0.0, 0.05]])
    batch = fly_design_batch(vehicle, scenario, RunConfig(), n=3, initial_offset_m=offsets)
    np.testing.assert_allclose(batch.p_WB_m[0], offsets, atol=1e-12)
    np.testing.assert_allclose(batch.p_WB_m[-1], [[0.0, 0.0, 0.3]] * 3, atol=5e-3)


def test_identical_vehicles_in_a_batch_equal_one_single_run(vehicle):
    scenario = dc.replace(load_scenario("composite-40s"), duration_s=8.0)
    batch = fly_design_batch(vehicle, scenario, RunConfig(), n=3)
    f = fly(vehicle, scenario, RunConfig()).log.to_frame()
    for i in range(3):
        np.testing.assert_allclose(batch.p_WB_m[:, i], f[["x_m", "y_m", "z_m"]].to_numpy(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.rpy_rad[:, i], f[["roll_rad", "pitch_rad", "yaw_rad"]].to_numpy(),
                                   rtol=0, atol=1e-12)


def test_a_diverging_vehicle_is_frozen_and_the_others_go_on(vehicle, tmp_path):
    p = tmp_path / "shove.toml"
    p.write_text('schema = 1\nname = "shove"\nduration_s = 4.0\n'
                 "[[disturbances]]\nt_start_s = 0.5\nforce_N = [1000.0, 0.0, 0.0]\n")
    batch = fly_design_batch(vehicle, load_scenario(p), RunConfig(), n=2, force_scale=np.array([0.0, 1.0]))
    assert batch.completed.tolist() == [True, False]
    assert np.isfinite(batch.p_WB_m[:, 0]).all()


def test_randomised_plants_in_a_batch_equal_single_runs_with_those_plants(vehicle):
    """Domain randomisation: per-vehicle body mass and rotor coefficients, the controller keeps its nominal model."""
    from twisttilt.vehicle.variations import scaled_vehicle

    scenario = dc.replace(load_scenario("composite-40s"), duration_s=6.0)
    plants = [scaled_vehicle(vehicle, body_mass=m, thrust_coefficient=cp, drag_coefficient=ct)
              for m, cp, ct in ((1.0, 1.0, 1.0), (1.05, 0.97, 1.1), (0.95, 1.03, 0.9))]
    batch = fly_design_batch(vehicle, scenario, RunConfig(), n=3, plant_vehicles=plants)
    for i, plant in enumerate(plants):
        f = fly(vehicle, scenario, RunConfig(), plant_vehicle=plant).log.to_frame()
        np.testing.assert_allclose(batch.p_WB_m[:, i], f[["x_m", "y_m", "z_m"]].to_numpy(), rtol=0, atol=1e-12)
    # A heavier plant than the controller believes sags below the reference until the integral catches up.
    k = np.searchsorted(batch.t_s, 5.0)
    assert batch.p_WB_m[k, 1, 2] < batch.p_WB_m[k, 0, 2] < batch.p_WB_m[k, 2, 2]


def test_batch_rejects_plants_with_another_geometry(vehicle):
    from twisttilt.vehicle.variations import scaled_vehicle

    other = dc.replace(vehicle, arms=tuple(dc.replace(a, distance_m=0.7) for a in vehicle.arms))
    with pytest.raises(ValueError, match="another arm geometry"):
        fly_design_batch(vehicle, load_scenario("hover"), RunConfig(), n=2,
                         plant_vehicles=[scaled_vehicle(vehicle), other])
