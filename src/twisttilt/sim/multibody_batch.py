"""Many multibody vehicles in one run, on ``mujoco.batch`` with its thread pool (issue 6, domain randomisation).

Batch = single: :func:`fly_multibody_batch` drives a :class:`~twisttilt.models.multibody.plant.MultibodyPlant` of ``n``
vehicles exactly as :func:`twisttilt.sim.loop.fly` drives the ``n = 1`` plant of its backend: observe (sensors
and fusion on ``(n, …)`` arrays), one controller call on ``(n, …)`` arrays, actuate, log, check, advance
(the 500 Hz low level on ``(n, …)`` arrays and one ``Batch.step`` per low-level tick). Vehicles differ by
their plant (``plant_vehicles``: mass, centre of mass, motors, rotor coefficients, supply), start offset,
disturbance scale, noise seed and sensor-noise scale; the controller always models the nominal ``vehicle``.
A vehicle that fails (divergence, enclosure, silent sensors, MuJoCo warning) is frozen with its reason; the
others go on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from twisttilt.control.schemes import (
    Reference,
    controller_params,
    controller_step,
    initial_memory,
    reference_attitude,
)
from twisttilt.models.multibody.plant import MultibodyPlant, log_columns
from twisttilt.models.signals import Failure, Measurement, failure_message
from twisttilt.rotations import mat2euler_zyx
from twisttilt.scenarios import ReferenceTrajectory, Scenario, reference_trajectory
from twisttilt.sim.log import Log
from twisttilt.sim.loop import MAX_DISTANCE_M, MAX_TILT_RAD, RunConfig, divergence
from twisttilt.vehicle.params import Vehicle

_FULL = ("v", "w", "p_meas", "R_meas", "wrench_cmd", "wrench_applied", "joint_cmd", "joint_act", "omega_cmd",
         "omega_act", "saturated", "singular")


@dataclass(frozen=True, slots=True)
class MultibodyBatchResult:
    """Histories of n multibody vehicles at the control rate (vehicle axis second), and how each run ended.

    A vehicle's rows after the tick it failed on are NaN; ``rows[i]`` counts its logged rows, as
    ``len(fly(...).log)`` would. With ``full_log`` every signal of a single run's log is kept and
    :meth:`log` rebuilds vehicle i's :class:`~twisttilt.sim.log.Log` with the same columns.
    """

    t_s: np.ndarray  # (K,)
    p_WB_m: np.ndarray  # (K, n, 3)
    rpy_rad: np.ndarray  # (K, n, 3)
    completed: np.ndarray  # (n,) bool
    failure: tuple[Failure | None, ...]  # (n,)
    rows: np.ndarray  # (n,) int
    seeds: tuple[int, ...]
    signals: dict[str, np.ndarray] | None = None  # full_log: the other signals, (K, n, …)
    extras: dict[str, np.ndarray] | None = None  # full_log: MultibodyPlant.log_arrays histories, (K, n, …)
    reference: ReferenceTrajectory | None = None  # the reference flown (full_log columns)
    vehicle: Vehicle | None = None  # the controller's model (column names)

    @property
    def n(self) -> int:
        return self.p_WB_m.shape[1]

    @property
    def failure_messages(self) -> tuple[str | None, ...]:
        """Return each vehicle's failure as its one-line reason (None: completed)."""
        return tuple(failure_message(f) for f in self.failure)

    def log(self, i: int) -> Log:
        """Return vehicle i's log with the columns of :func:`twisttilt.sim.loop.fly` (needs ``full_log=True``)."""
        if self.signals is None:
            raise ValueError("this batch kept only the poses: fly it with full_log=True to get whole logs")
        sig, ref, k = self.signals, self.reference, int(self.rows[i])
        s = slice(0, k)

        def at(name):
            return sig[name][s, i]

        cols: dict[str, np.ndarray] = {"time_s": ref.t_s[s]}
        for j, c in enumerate("xyz"):
            cols[f"{c}_ref_m"] = ref.p_W_m[s, j]
        for j, a in enumerate(("roll", "pitch", "yaw")):
            cols[f"{a}_ref_rad"] = ref.rpy_rad[s, j]
        for j, c in enumerate("xyz"):
            cols[f"{c}_m"] = self.p_WB_m[s, i, j]
        for j, a in enumerate(("roll", "pitch", "yaw")):
            cols[f"{a}_rad"] = self.rpy_rad[s, i, j]
        for name, key in (("v", "v"), ("w", "w")):
            for j, c in enumerate("xyz"):
                cols[f"{name}{c}_{'m_s' if name == 'v' else 'rad_s'}"] = at(key)[:, j]
        for prefix, key in (("", "wrench_cmd"), ("applied_", "wrench_applied")):
            arr = at(key)
            for j, c in enumerate("xyz"):
                cols[f"{prefix}uF_{c}_N"] = arr[:, j]
            for j, c in enumerate("xyz"):
                cols[f"{prefix}utau_{c}_N_m"] = arr[:, 3 + j]
        force = sig["force_W_N"][s, i]
        for j, c in enumerate("xyz"):
            cols[f"disturbance_{c}_N"] = force[:, j]
        jc, ja, oc, oa = at("joint_cmd"), at("joint_act"), at("omega_cmd"), at("omega_act")
        for a, arm in enumerate(self.vehicle.arms):
            for j, joint in enumerate(arm.joints):
                cols[f"{joint.name}_cmd_rad_{a + 1}"] = jc[:, a, j]
                cols[f"{joint.name}_rad_{a + 1}"] = ja[:, a, j]
            cols[f"omega_cmd_rad_s_{a + 1}"] = oc[:, a]
            cols[f"omega_rad_s_{a + 1}"] = oa[:, a]
        p_meas, rpy_meas = at("p_meas"), mat2euler_zyx(at("R_meas"))
        for j, c in enumerate("xyz"):
            cols[f"{c}_meas_m"] = p_meas[:, j]
        for j, a in enumerate(("roll", "pitch", "yaw")):
            cols[f"{a}_meas_rad"] = rpy_meas[:, j]
        history = {name: np.moveaxis(arr[s], 1, 0) for name, arr in self.extras.items()}  # (n, K, …)
        cols.update(log_columns(history, self.vehicle.arms, i))
        cols["saturated"] = at("saturated")
        cols["singular"] = at("singular")
        return Log(cols)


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
    rates = config.rates
    if plant_vehicles is None:
        plant_vehicles = [vehicle] * n
    elif len(plant_vehicles) != n:
        raise ValueError(f"expected {n} plant vehicles, got {len(plant_vehicles)}")
    seeds = tuple(config.seed + i for i in range(n)) if seeds is None else tuple(int(s) for s in seeds)
    if len(seeds) != n:
        raise ValueError(f"expected {n} seeds, got {len(seeds)}")
    offset = np.zeros((n, 3)) if initial_offset_m is None else np.asarray(initial_offset_m, float).reshape(n, 3)
    scale = np.ones(n) if force_scale is None else np.asarray(force_scale, float).reshape(n)
    poses = np.tile(np.array(scenario.initial, dtype=float), (n, 1))
    poses[:, :3] += offset

    params = controller_params(vehicle, scheme=config.scheme, dt_s=rates.control_dt_s, gains=config.gains)
    ref = reference_trajectory(scenario, dt_s=rates.control_dt_s)
    R_ref, w_ref = reference_attitude(ref.rpy_rad, ref.rpy_rate_rad_s)
    plant = MultibodyPlant(
        plant_vehicles, rates=rates, initial_poses=poses, effects=config.effects, seeds=seeds,
        platform=scenario.platform, enclosure=scenario.enclosure,
        sensor_noise_scale=np.asarray(sensor_noise_scale, dtype=float) * config.sensor_noise_scale,
        threads=threads, nominal_vehicle=vehicle, integrator=config.integrator,
    )
    memory = initial_memory(params, (n,))

    K = len(ref.t_s)
    n_arms, n_joints = memory.joint_rad.shape[-2:]
    p_log = np.full((K, n, 3), np.nan)
    rpy_log = np.full((K, n, 3), np.nan)  # converted per tick: a (K, n, 3, 3) history is 3× larger
    shapes = {"v": (3,), "w": (3,), "p_meas": (3,), "R_meas": (3, 3), "wrench_cmd": (6,), "wrench_applied": (6,),
              "joint_cmd": (n_arms, n_joints), "joint_act": (n_arms, n_joints), "omega_cmd": (n_arms,),
              "omega_act": (n_arms,), "force_W_N": (3,)}
    signals = {name: np.full((K, n, *shp), np.nan) for name, shp in shapes.items()} if full_log else None
    if full_log:
        signals["saturated"] = np.zeros((K, n), dtype=bool)
        signals["singular"] = np.zeros((K, n), dtype=bool)
    extras: dict[str, np.ndarray] | None = {} if full_log else None
    failure: list[Failure | None] = [None] * n
    rows = np.zeros(n, dtype=np.int64)
    alive = np.ones(n, dtype=bool)
    force = np.zeros((n, 3))
    cos_tilt = np.cos(MAX_TILT_RAD)
    for k in range(K):
        meas = plant.observe()
        reference = Reference(
            np.broadcast_to(ref.p_W_m[k], (n, 3)), np.broadcast_to(ref.v_W_m_s[k], (n, 3)),
            np.broadcast_to(ref.rpy_rad[k], (n, 3)), np.broadcast_to(ref.rpy_rate_rad_s[k], (n, 3)),
            # contiguous rows per vehicle, as the laws would have computed them from the broadcast angles
            np.broadcast_to(R_ref[k], (n, 3, 3)).copy(), np.broadcast_to(w_ref[k], (n, 3)).copy(),
        )
        cmd, memory = controller_step(meas, reference, memory, params=params)
        plant.set_references(cmd.joint_rad, cmd.omega_rad_s)
        p, v, R, w = plant._truth()
        p_log[k, alive], rpy_log[k, alive] = p[alive], mat2euler_zyx(R[alive])
        np.multiply(scale[:, None], ref.force_W_N[k], out=force)
        if full_log:
            joint_act, omega_act = plant.actuator_state()
            for name, value in (("v", v), ("w", w), ("p_meas", meas.p_WB_m), ("R_meas", meas.R_WB),
                                ("wrench_cmd", cmd.wrench_B),
                                ("joint_cmd", cmd.joint_rad), ("joint_act", joint_act),
                                ("omega_cmd", cmd.omega_rad_s), ("omega_act", omega_act), ("force_W_N", force),
                                ("saturated", cmd.saturated), ("singular", cmd.singular)):
                signals[name][k, alive] = value[alive]
            for name, value in plant.log_arrays().items():
                if name not in extras:
                    extras[name] = np.full((K, *value.shape), np.nan)
                extras[name][k, alive] = value[alive]
        rows[alive] = k + 1
        # NaN fails both comparisons, so a non-finite state is caught here too.
        ok = (np.abs(p).max(axis=-1) < MAX_DISTANCE_M) & (R[:, 2, 2] > cos_tilt)
        for i in np.flatnonzero(alive & ~ok):
            failure[i] = divergence(Measurement(p[i], v[i], R[i], w[i]), ref.t_s[k])
        for i in np.flatnonzero(alive & ok):
            if plant.failures[i] is not None:
                failure[i] = plant.failures[i]
        alive &= np.array([f is None for f in failure])
        plant.alive[:] = alive
        if k == K - 1 or not alive.any():
            break
        plant.advance(rates.physics_per_control, force)
    if full_log:
        # Derived from the logged actuator states once (NaN after a failure, as the rows it derives from).
        signals["wrench_applied"][...] = plant.applied_wrench_B(signals["joint_act"], signals["omega_act"])
    return MultibodyBatchResult(
        t_s=ref.t_s, p_WB_m=p_log, rpy_rad=rpy_log, completed=np.array([f is None for f in failure]),
        failure=tuple(failure), rows=rows, seeds=seeds, signals=signals, extras=extras, reference=ref,
        vehicle=vehicle,
    )
