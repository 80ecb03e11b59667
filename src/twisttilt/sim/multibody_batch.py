"""Many multibody vehicles in one run, on ``mujoco.batch`` with its thread pool (issue 6, domain randomisation).

Batch = single: :func:`fly_multibody_batch` flies a :class:`~twisttilt.models.multibody.plant.MultibodyPlant` of
``n`` vehicles through the one loop, :func:`twisttilt.sim.loop.fly_plant`, of which :func:`twisttilt.sim.loop.fly`
is the ``n = 1`` case: observe (sensors and fusion on ``(n, …)`` arrays), one controller call on ``(n, …)``
arrays, actuate, log, check, advance (the 500 Hz low level on ``(n, …)`` arrays and one ``Batch.step`` per
low-level tick). Vehicles differ by
their plant (``plant_vehicles``: mass, centre of mass, motors, rotor coefficients, supply), start offset,
disturbance scale, noise seed and sensor-noise scale; the controller always models the nominal ``vehicle``.
A vehicle that fails (divergence, enclosure, silent sensors, MuJoCo warning) is frozen with its reason; the
others go on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from twisttilt.models.signals import Failure, failure_message
from twisttilt.scenarios import ReferenceTrajectory, Scenario
from twisttilt.sim.log import Log
from twisttilt.sim.logschema import LogSchema
from twisttilt.sim.loop import Flight, RunConfig, fly_plant, plant_for, scheme_controller
from twisttilt.vehicle.params import Vehicle


@dataclass(frozen=True, slots=True)
class MultibodyBatchResult:
    """Histories of n multibody vehicles at the control rate (vehicle axis second), and how each run ended.

    A vehicle's rows after the tick it failed on are NaN; ``rows[i]`` counts its logged rows, as
    ``len(fly(...).log)`` would. With ``full_log`` every signal of a single run's log is kept and
    :meth:`log` rebuilds vehicle i's :class:`~twisttilt.sim.log.Log` with the same columns.
    """

    flight: Flight
    seeds: tuple[int, ...]

    @property
    def n(self) -> int:
        return self.flight.p_WB_m.shape[1]

    @property
    def t_s(self) -> np.ndarray:  # (K,)
        return self.flight.t_s

    @property
    def p_WB_m(self) -> np.ndarray:  # (K, n, 3)
        return self.flight.p_WB_m

    @property
    def rpy_rad(self) -> np.ndarray:  # (K, n, 3)
        return self.flight.rpy_rad

    @property
    def completed(self) -> np.ndarray:  # (n,) bool
        return self.flight.completed

    @property
    def failure(self) -> tuple[Failure | None, ...]:  # (n,)
        return self.flight.failure

    @property
    def failure_messages(self) -> tuple[str | None, ...]:
        """Return each vehicle's failure as its one-line reason (None: completed)."""
        return tuple(failure_message(f) for f in self.failure)

    @property
    def rows(self) -> np.ndarray:  # (n,) int
        return self.flight.rows

    @property
    def signals(self) -> dict[str, np.ndarray] | None:  # full_log: the other signals, (K, n, …)
        return self.flight.signals

    @property
    def extras(self) -> dict[str, np.ndarray] | None:  # full_log: MultibodyPlant.log_arrays histories, (K, n, …)
        return self.flight.extras

    @property
    def reference(self) -> ReferenceTrajectory:  # the reference flown
        return self.flight.reference

    @property
    def schema(self) -> LogSchema:  # the log's column names
        return self.flight.schema

    def log(self, i: int) -> Log:
        """Return vehicle i's log with the columns of :func:`twisttilt.sim.loop.fly` (needs ``full_log=True``)."""
        return self.flight.log(i)


def fly_multibody_batch(
    vehicle: Vehicle, scenario: Scenario, config: RunConfig | None = None, *, n: int,
    initial_offset_m: np.ndarray | None = None, force_scale: np.ndarray | None = None,
    plant_vehicles: Sequence[Vehicle] | None = None, seeds: Sequence[int] | None = None,
    sensor_noise_scale: np.ndarray | float = 1.0, threads: int = 0, full_log: bool = False,
) -> MultibodyBatchResult:
    """Return the :class:`MultibodyBatchResult` of ``n`` multibody vehicles flying ``scenario`` at once.

    Mirrors :func:`twisttilt.sim.batch.fly_design_batch`: ``initial_offset_m`` ``(n, 3)`` shifts each start (the
    reference stays the scenario's), ``force_scale`` ``(n,)`` scales the disturbance per vehicle,
    ``plant_vehicles`` (n, one structure) are the plants. ``seeds`` ``(n,)`` seed each vehicle's sensor noise
    (default ``config.seed + i``, so vehicle i equals ``fly`` with ``RunConfig(seed=seeds[i])``);
    ``sensor_noise_scale`` ``(n,)`` scales its noise (times ``config.sensor_noise_scale``); the controller flies
    ``config.gains``, and the ESCs keep ``vehicle``'s nominal PWM→speed map whatever the plant.
    ``threads`` is MuJoCo's pool (0: every CPU).
    """
    config = config or RunConfig()
    if str(config.fidelity) != "multibody":
        raise ValueError(f"fly_multibody_batch flies the multibody model, got fidelity {config.fidelity}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be an integer ≥ 1, got {n!r}")
    if plant_vehicles is None:
        plant_vehicles = [vehicle] * n
    elif len(plant_vehicles) != n:
        raise ValueError(f"expected {n} plant vehicles, got {len(plant_vehicles)}")
    seeds = tuple(config.seed + i for i in range(n)) if seeds is None else tuple(int(s) for s in seeds)
    if len(seeds) != n:
        raise ValueError(f"expected {n} seeds, got {len(seeds)}")
    poses = np.tile(np.array(scenario.initial, dtype=float), (n, 1))
    if initial_offset_m is not None:
        poses[:, :3] += np.asarray(initial_offset_m, float).reshape(n, 3)
    plant = plant_for(config, scenario, plant_vehicles, n=n, initial_poses=poses, nominal=vehicle, seeds=seeds,
                      sensor_noise_scale=sensor_noise_scale, threads=threads)
    flight = fly_plant(plant, scheme_controller(vehicle, config), scenario, config, arms=vehicle.arms,
                       force_scale=force_scale, full_log=full_log)
    return MultibodyBatchResult(flight=flight, seeds=seeds)
