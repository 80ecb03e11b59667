"""Many design-model vehicles in one run: the same controller and plant functions on ``(n, ...)`` arrays.

Batch = single: :func:`fly_design_batch` calls exactly the functions that :func:`twisttilt.sim.loop.fly`
calls for one vehicle, with a leading vehicle axis. Vehicles differ by their initial pose, by a scale on the
scenario's disturbance force and, for domain randomisation, by their plant (mass properties and rotor
coefficients, see :func:`twisttilt.vehicle.variations.scaled_vehicle`); the controller always models the
nominal vehicle.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from twisttilt.control.schemes import (
    Measurement,
    Reference,
    controller_params,
    controller_step,
    initial_memory,
    reference_attitude,
)
from twisttilt.models.design.dynamics import (
    body_origin_kinematics,
    design_plant,
    design_plant_batch,
    rk4_step,
    rotor_wrench_B,
)
from twisttilt.rotations import euler_zyx2mat, mat2euler_zyx, mat2quat_wxyz
from twisttilt.scenarios import Scenario, reference_trajectory
from twisttilt.sim.loop import MAX_DISTANCE_M, MAX_TILT_RAD, RunConfig
from twisttilt.vehicle.params import Vehicle


@dataclass(frozen=True, slots=True)
class BatchResult:
    """Pose histories of n vehicles sampled at the control rate, and which ones completed."""

    t_s: np.ndarray  # (K,)
    p_WB_m: np.ndarray  # (K, n, 3)
    rpy_rad: np.ndarray  # (K, n, 3)
    completed: np.ndarray  # (n,) bool: False once a vehicle left the bounds (its rows are then NaN)


def fly_design_batch(
    vehicle: Vehicle, scenario: Scenario, config: RunConfig | None = None, *, n: int,
    initial_offset_m: np.ndarray | None = None, force_scale: np.ndarray | None = None,
    plant_vehicles: Sequence[Vehicle] | None = None, workers: int = 1,
) -> BatchResult:
    """Return the :class:`BatchResult` of ``n`` design-model vehicles flying ``scenario`` at once.

    ``initial_offset_m`` ``(n, 3)`` shifts each vehicle's start (its reference is the scenario's); ``force_scale``
    ``(n,)`` scales the scenario's disturbance force per vehicle. A vehicle that diverges is frozen and
    reported in ``completed``; the others go on. ``plant_vehicles`` (n of them, one arm geometry) are the
    plants; the controller models ``vehicle``.

    ``workers`` > 1 splits the vehicles into that many contiguous groups, each flown by this same function in its
    own process (numpy holds the GIL between its calls, so threads would not run in parallel); the groups'
    results are joined in vehicle order. Every vehicle is independent of the others, so this changes nothing
    but the wall time (tested against ``workers=1``).
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer ≥ 1, got {workers!r}")
    if workers > 1 and n > 1:
        return _fly_in_processes(vehicle, scenario, config, n=n, initial_offset_m=initial_offset_m,
                                 force_scale=force_scale, plant_vehicles=plant_vehicles, workers=workers)
    config = config or RunConfig()
    if str(config.fidelity) != "design":
        raise ValueError(f"fly_design_batch flies the design model, got fidelity {config.fidelity}")
    if n < 1:
        raise ValueError(f"n must be ≥ 1, got {n}")
    rates = config.rates
    if plant_vehicles is None:
        plant = design_plant(vehicle, offset_masses=config.offset_masses)
    else:
        if len(plant_vehicles) != n:
            raise ValueError(f"expected {n} plant vehicles, got {len(plant_vehicles)}")
        plant = design_plant_batch(plant_vehicles, offset_masses=config.offset_masses)
    params = controller_params(vehicle, scheme=config.scheme, dt_s=rates.control_dt_s, gains=config.gains)
    ref = reference_trajectory(scenario, dt_s=rates.control_dt_s)
    R_ref, w_ref = reference_attitude(ref.rpy_rad, ref.rpy_rate_rad_s)
    offset = np.zeros((n, 3)) if initial_offset_m is None else np.asarray(initial_offset_m, float).reshape(n, 3)
    scale = np.ones(n) if force_scale is None else np.asarray(force_scale, float).reshape(n)

    pose = np.array(scenario.initial, dtype=float)
    x = np.zeros((n, 13))
    x[:, 0:3] = pose[:3] + offset + plant.com_B_m
    x[:, 6:10] = mat2quat_wxyz(euler_zyx2mat(pose[3:]))
    memory = initial_memory(params, (n,))

    K = len(ref.t_s)
    p_log = np.full((K, n, 3), np.nan)
    rpy_log = np.full((K, n, 3), np.nan)  # Euler angles per tick: a third of the memory of R (K, n, 3, 3)
    alive = np.ones(n, dtype=bool)
    all_alive = True
    cos_max_tilt = np.cos(MAX_TILT_RAD)
    for k in range(K):
        p, v, R = body_origin_kinematics(x, plant=plant)
        if all_alive:  # the common case: plain row copies instead of masked scatters
            p_log[k], rpy_log[k] = p, mat2euler_zyx(R)
        else:
            p_log[k, alive], rpy_log[k, alive] = p[alive], mat2euler_zyx(R[alive])
        alive &= (np.abs(p).max(axis=-1) < MAX_DISTANCE_M) & (R[:, 2, 2] > cos_max_tilt)
        all_alive = bool(alive.all())
        if k == K - 1 or not alive.any():
            break
        meas = Measurement(p, v, R, x[:, 10:13])
        # One reference row for all vehicles: the laws broadcast it, so R_ref and Ω_ref are computed once.
        reference = Reference(ref.p_W_m[k], ref.v_W_m_s[k], ref.rpy_rad[k], ref.rpy_rate_rad_s[k], R_ref[k], w_ref[k])
        cmd, memory = controller_step(meas, reference, memory, params=params)
        U = rotor_wrench_B(cmd.joint_rad, cmd.omega_rad_s, plant=plant)
        force = scale[:, None] * ref.force_W_N[k]
        for _ in range(rates.physics_per_control):
            x_next = rk4_step(x, U, force, rates.physics_dt_s, plant=plant)
            x = x_next if all_alive else np.where(alive[:, None], x_next, x)
    return BatchResult(t_s=ref.t_s, p_WB_m=p_log, rpy_rad=rpy_log, completed=alive)


def _fly_group(vehicle, scenario, config, n, offset, scale, plants) -> BatchResult:
    return fly_design_batch(vehicle, scenario, config, n=n, initial_offset_m=offset, force_scale=scale,
                            plant_vehicles=plants)


def _fly_in_processes(
    vehicle: Vehicle, scenario: Scenario, config: RunConfig | None, *, n: int, initial_offset_m, force_scale,
    plant_vehicles, workers: int,
) -> BatchResult:
    """Return :func:`fly_design_batch`'s result with the vehicles split over ``workers`` processes."""
    if plant_vehicles is not None and len(plant_vehicles) != n:
        raise ValueError(f"expected {n} plant vehicles, got {len(plant_vehicles)}")
    offset = None if initial_offset_m is None else np.asarray(initial_offset_m, float).reshape(n, 3)
    scale = None if force_scale is None else np.asarray(force_scale, float).reshape(n)
    groups = [g for g in np.array_split(np.arange(n), min(workers, n)) if g.size]
    jobs = [(vehicle, scenario, config, int(g.size), None if offset is None else offset[g],
             None if scale is None else scale[g], None if plant_vehicles is None else [plant_vehicles[i] for i in g])
            for g in groups]
    # fork where the platform has it: the children start with everything imported, in milliseconds.
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    with multiprocessing.get_context(method).Pool(len(jobs)) as pool:
        parts = pool.starmap(_fly_group, jobs)
    return BatchResult(
        t_s=parts[0].t_s, p_WB_m=np.concatenate([r.p_WB_m for r in parts], axis=1),
        rpy_rad=np.concatenate([r.rpy_rad for r in parts], axis=1),
        completed=np.concatenate([r.completed for r in parts]),
    )
