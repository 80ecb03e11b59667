"""Many design-model vehicles in one run: the same controller and plant functions on ``(n, ...)`` arrays.

Batch = single: :func:`fly_design_batch` flies n vehicles through the one loop,
:func:`twisttilt.sim.loop.fly_plant`, of which :func:`twisttilt.sim.loop.fly` is the n = 1 case. Vehicles
differ by their initial pose, by a scale on the scenario's disturbance force and, for domain randomisation, by
their plant (mass properties and rotor coefficients, see :func:`twisttilt.vehicle.variations.scaled_vehicle`);
the controller always models the nominal vehicle.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from twisttilt.scenarios import Scenario
from twisttilt.sim.loop import RunConfig, fly_plant, plant_for, scheme_controller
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
    if plant_vehicles is not None and len(plant_vehicles) != n:
        raise ValueError(f"expected {n} plant vehicles, got {len(plant_vehicles)}")
    poses = np.tile(np.array(scenario.initial, dtype=float), (n, 1))
    if initial_offset_m is not None:
        poses[:, :3] += np.asarray(initial_offset_m, float).reshape(n, 3)
    # One vehicle's constants shared by all, or n stacked (design_plant_batch): a shared plant keeps the
    # single run's products, so vehicle i of an unrandomised batch is its fly() run to the last bits of BLAS.
    plant = plant_for(config, scenario, vehicle if plant_vehicles is None else plant_vehicles, n=n,
                      initial_poses=poses, nominal=vehicle)
    flight = fly_plant(plant, scheme_controller(vehicle, config), scenario, config, arms=vehicle.arms,
                       force_scale=force_scale)
    return BatchResult(t_s=flight.t_s, p_WB_m=flight.p_WB_m, rpy_rad=flight.rpy_rad, completed=flight.completed)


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
