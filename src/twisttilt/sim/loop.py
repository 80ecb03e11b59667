"""The multi-rate simulation loop: reference → controller → plant, on integer ticks of the physics step."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from twisttilt.clock import Rates
from twisttilt.control.laws import HighLevelGains
from twisttilt.control.schemes import (
    Reference,
    Scheme,
    controller_params,
    controller_step,
    initial_memory,
    reference_attitude,
)
from twisttilt.models import DEFAULT_PHYSICS_HZ, Fidelity
from twisttilt.models.design.plant import DesignBackend
from twisttilt.models.effects import Effects
from twisttilt.models.signals import Failure, FailureKind, Measurement, failure_message
from twisttilt.rotations import mat2euler_zyx
from twisttilt.scenarios import Scenario, reference_trajectory
from twisttilt.sim.log import Log
from twisttilt.vehicle.params import Vehicle

# A run is declared diverged past these bounds (the design model has no enclosure to hit).
MAX_DISTANCE_M = 100.0
MAX_TILT_RAD = np.radians(120.0)
COS_MAX_TILT = np.cos(MAX_TILT_RAD)


@dataclass(frozen=True, slots=True)
class RunConfig:
    """How to fly: scheme, plant fidelity, rates, seed and plant options."""

    scheme: Scheme = Scheme.TWELVE_INPUT
    fidelity: Fidelity = Fidelity.DESIGN
    seed: int = 0
    physics_hz: int | None = None  # None: the fidelity's default
    control_hz: int = 100
    offset_masses: bool = False  # design model: keep the MyRIO off centre (the controller never knows it)
    effects: Effects = field(default_factory=Effects)  # multibody: which plant effects are on
    # None: Table 5.1. Not compared: PID3 holds arrays, whose == is elementwise (see control/gains.py for files).
    gains: HighLevelGains | None = field(default=None, compare=False)
    sensor_noise_scale: float = 1.0  # multibody: factor on every pose-sensor noise std (robustness sweeps)
    # multibody: MuJoCo's integrator. RK4 (the validated default) or implicitfast, which is 3.1–3.4× the batch
    # throughput and within 0.2 mm and 0.021° of RK4 at 2 kHz on composite-40s (tests/test_multibody_flight.py).
    integrator: str = "RK4"

    def __post_init__(self) -> None:
        object.__setattr__(self, "scheme", Scheme(self.scheme))
        object.__setattr__(self, "fidelity", Fidelity(self.fidelity))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.gains is not None and not isinstance(self.gains, HighLevelGains):
            raise ValueError(f"gains must be HighLevelGains or None, got {type(self.gains).__name__}")
        s = self.sensor_noise_scale
        if isinstance(s, bool) or not isinstance(s, int | float) or not (np.isfinite(s) and s >= 0):
            raise ValueError(f"sensor_noise_scale must be a finite number ≥ 0, got {s!r}")
        from twisttilt.models.multibody.builder import INTEGRATORS

        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}")

    @property
    def rates(self) -> Rates:
        return Rates(physics_hz=self.physics_hz or DEFAULT_PHYSICS_HZ[self.fidelity], control_hz=self.control_hz)


@dataclass(frozen=True, slots=True)
class RunResult:
    """The log of a run and how it ended: ``failure`` is None when it completed."""

    log: Log
    completed: bool
    failure: Failure | None
    config: RunConfig
    scenario: Scenario
    vehicle_name: str

    @property
    def failure_message(self) -> str | None:
        """Return the failure's one-line reason (what metrics.json and the CLI print), or None."""
        return failure_message(self.failure)


def _backend(vehicle: Vehicle, scenario: Scenario, config: RunConfig, *, nominal: Vehicle):
    pose = np.array(scenario.initial, dtype=float)
    if config.fidelity is Fidelity.DESIGN:
        return DesignBackend(vehicle, rates=config.rates, initial_pose=pose, offset_masses=config.offset_masses)
    from twisttilt.models.multibody.plant import MultibodyBackend

    return MultibodyBackend(
        vehicle, rates=config.rates, initial_pose=pose, effects=config.effects, seed=config.seed,
        platform=scenario.platform, enclosure=scenario.enclosure, sensor_noise_scale=config.sensor_noise_scale,
        nominal_vehicle=nominal, integrator=config.integrator,
    )


def fly(
    vehicle: Vehicle, scenario: Scenario, config: RunConfig | None = None, *, plant_vehicle: Vehicle | None = None
) -> RunResult:
    """Return the :class:`RunResult` of flying ``scenario`` with ``vehicle`` under ``config``.

    The controller always models ``vehicle``, with ``config.gains`` (Table 5.1 when None); the plant is
    ``plant_vehicle`` when given (a vehicle that differs from the controller's model: a heavier body, other
    rotor coefficients …). On the multibody model the ESC's PWM→speed map stays the controller's (``vehicle``'s
    motor, C_τ and nominal supply), and ``config.sensor_noise_scale`` scales the pose-sensor noise.

    The high level runs every ``physics_hz / control_hz`` physics ticks; commands are held in between.
    A run that diverges stops at once and keeps the rows logged so far, with the reason in ``failure``.
    """
    config = config or RunConfig()
    rates = config.rates
    params = controller_params(vehicle, scheme=config.scheme, dt_s=rates.control_dt_s, gains=config.gains)
    ref = reference_trajectory(scenario, dt_s=rates.control_dt_s)
    R_ref, w_ref = reference_attitude(ref.rpy_rad, ref.rpy_rate_rad_s)
    backend = _backend(plant_vehicle or vehicle, scenario, config, nominal=vehicle)
    memory = initial_memory(params)

    K = len(ref.t_s)
    n_arms, n_joints = memory.joint_rad.shape[-2:]
    # Per-tick signals go into preallocated arrays; derived columns (Euler angles) are computed once at the end.
    p = np.full((K, 3), np.nan)
    v = np.full((K, 3), np.nan)
    R = np.full((K, 3, 3), np.nan)
    w = np.full((K, 3), np.nan)
    wrench_cmd = np.full((K, 6), np.nan)
    wrench_applied = np.full((K, 6), np.nan)
    joint_cmd = np.full((K, n_arms, n_joints), np.nan)
    joint_act = np.full((K, n_arms, n_joints), np.nan)
    omega_cmd = np.full((K, n_arms), np.nan)
    omega_act = np.full((K, n_arms), np.nan)
    saturated = np.zeros(K, dtype=bool)
    singular = np.zeros(K, dtype=bool)
    p_meas = np.full((K, 3), np.nan)
    R_meas = np.full((K, 3, 3), np.nan)
    extra_names = backend.log_names()
    extras = np.full((K, len(extra_names)), np.nan)  # the backend's extra signals, one row per tick
    failure: Failure | None = None
    k_done = 0
    for k in range(K):
        meas = backend.observe()
        reference = Reference(ref.p_W_m[k], ref.v_W_m_s[k], ref.rpy_rad[k], ref.rpy_rate_rad_s[k], R_ref[k], w_ref[k])
        cmd, memory = controller_step(meas, reference, memory, params=params)
        backend.actuate(cmd)
        joint_act[k], omega_act[k] = backend.actuator_state()
        truth = backend.true_state()
        p[k], v[k], R[k], w[k] = truth.p_WB_m, truth.v_WB_m_s, truth.R_WB, truth.w_WB_B_rad_s
        p_meas[k], R_meas[k] = meas.p_WB_m, meas.R_WB
        backend.log_values(extras[k])
        wrench_cmd[k] = cmd.wrench_B
        joint_cmd[k], omega_cmd[k] = cmd.joint_rad, cmd.omega_rad_s
        saturated[k], singular[k] = cmd.saturated, cmd.singular
        k_done = k + 1
        # NaN fails both comparisons, so a non-finite state is caught here too.
        if not (np.abs(truth.p_WB_m).max() < MAX_DISTANCE_M and truth.R_WB[2, 2] > COS_MAX_TILT):
            failure = divergence(truth, ref.t_s[k])
            break
        failure = backend.failure()
        if failure is not None:
            break
        if k < K - 1:
            backend.advance(rates.physics_per_control, ref.force_W_N[k])

    s = slice(0, k_done)
    # Derived from the logged actuator states once, not per tick (the same bits: see applied_wrench_B).
    wrench_applied[s] = backend.applied_wrench_B(joint_act[s], omega_act[s])
    cols: dict[str, np.ndarray] = {"time_s": ref.t_s[s]}
    for i, c in enumerate("xyz"):
        cols[f"{c}_ref_m"] = ref.p_W_m[s, i]
    for i, a in enumerate(("roll", "pitch", "yaw")):
        cols[f"{a}_ref_rad"] = ref.rpy_rad[s, i]
    rpy = mat2euler_zyx(R[s])
    for i, c in enumerate("xyz"):
        cols[f"{c}_m"] = p[s, i]
    for i, a in enumerate(("roll", "pitch", "yaw")):
        cols[f"{a}_rad"] = rpy[:, i]
    for i, c in enumerate("xyz"):
        cols[f"v{c}_m_s"] = v[s, i]
    for i, c in enumerate("xyz"):
        cols[f"w{c}_rad_s"] = w[s, i]
    for prefix, arr in (("", wrench_cmd), ("applied_", wrench_applied)):
        for i, c in enumerate("xyz"):
            cols[f"{prefix}uF_{c}_N"] = arr[s, i]
        for i, c in enumerate("xyz"):
            cols[f"{prefix}utau_{c}_N_m"] = arr[s, 3 + i]
    for i, c in enumerate("xyz"):
        cols[f"disturbance_{c}_N"] = ref.force_W_N[s, i]
    for a, arm in enumerate(vehicle.arms):
        for j, joint in enumerate(arm.joints):
            cols[f"{joint.name}_cmd_rad_{a + 1}"] = joint_cmd[s, a, j]
            cols[f"{joint.name}_rad_{a + 1}"] = joint_act[s, a, j]
        cols[f"omega_cmd_rad_s_{a + 1}"] = omega_cmd[s, a]
        cols[f"omega_rad_s_{a + 1}"] = omega_act[s, a]
    rpy_meas = mat2euler_zyx(R_meas[s])
    for i, c in enumerate("xyz"):
        cols[f"{c}_meas_m"] = p_meas[s, i]
    for i, a in enumerate(("roll", "pitch", "yaw")):
        cols[f"{a}_meas_rad"] = rpy_meas[:, i]
    for j, name in enumerate(extra_names):
        cols[name] = extras[s, j]
    cols["saturated"] = saturated[s]
    cols["singular"] = singular[s]
    return RunResult(
        log=Log(cols), completed=failure is None, failure=failure, config=config, scenario=scenario,
        vehicle_name=vehicle.name,
    )


def divergence(truth: Measurement, t_s: float) -> Failure:
    """Return the :class:`Failure` of one vehicle whose true state ``truth`` (unbatched) left the bounds at ``t_s``."""
    values = np.concatenate([truth.p_WB_m, truth.v_WB_m_s, truth.R_WB.ravel(), truth.w_WB_B_rad_s])
    if not np.all(np.isfinite(values)):
        return Failure(float(t_s), FailureKind.NOT_FINITE)
    dist = float(np.abs(truth.p_WB_m).max())
    if dist >= MAX_DISTANCE_M:
        return Failure(float(t_s), FailureKind.LEFT_BOUNDS, value=dist, limit=MAX_DISTANCE_M)
    tilt = float(np.arccos(np.clip(truth.R_WB[2, 2], -1, 1)))
    return Failure(float(t_s), FailureKind.TILT, value=tilt, limit=float(MAX_TILT_RAD))
