"""The simulation loop: reference → controller → plant, on integer ticks of the physics step, for n vehicles.

One loop (:func:`fly_plant`) flies every run: a single :func:`fly` is its n = 1 case on either fidelity, and the
design and multibody batches (:mod:`twisttilt.sim.batch`, :mod:`twisttilt.sim.multibody_batch`) are it with n
vehicles. The plant is any :class:`~twisttilt.models.plant.Plant`, the controller any
:class:`~twisttilt.control.protocol.Controller`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from twisttilt.clock import Rates
from twisttilt.control.laws import HighLevelGains
from twisttilt.control.protocol import Controller
from twisttilt.control.schemes import ALLOCATORS, Reference, Scheme, SchemeController
from twisttilt.kernels import inside_bounds, inside_tracking
from twisttilt.models import DEFAULT_PHYSICS_HZ, Fidelity
from twisttilt.models.design.plant import RigidBodyPlant
from twisttilt.models.effects import Effects
from twisttilt.models.plant import Plant
from twisttilt.models.signals import Failure, FailureKind, Measurement, failure_message
from twisttilt.rotations import continuous_quaternions, mat2euler_zyx, mat2quat_wxyz
from twisttilt.scenarios import ReferenceTrajectory, Scenario, TrackingBounds, reference_trajectory
from twisttilt.sim.log import Log
from twisttilt.sim.logschema import LogSchema
from twisttilt.vehicle.params import Vehicle, require_multibody

# There is no attitude bound: a run may fly any attitude. It fails on a non-finite state, on leaving its
# distance bound, on losing tracking (the scenario's TrackingBounds) and on whatever its plant reports (contact).
_NO_TILT_BOUND = -np.inf  # inside_bounds' cos-tilt argument that every finite attitude passes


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
    # None: the scheme's default preset (HighLevelGains.default, issue 13); Table 5.1 is
    # HighLevelGains.table_5_1() (preset "dissertation"). Not compared: PID3 holds arrays, whose == is elementwise.
    gains: HighLevelGains | None = field(default=None, compare=False)
    # multibody: the ESC map divides by the measured supply voltage instead of the nominal one it was made at
    # (section 6.7; issue 13). A no-op at the nominal voltage; False is the dissertation's vehicle.
    supply_compensation: bool = True
    sensor_noise_scale: float = 1.0  # multibody: factor on every pose-sensor noise std (robustness sweeps)
    # multibody: MuJoCo's integrator. RK4 (the validated default) or implicitfast, which is 3.1–3.4× the batch
    # throughput and within 0.2 mm and 0.021° of RK4 at 2 kHz on composite-40s (tests/physics/test_multibody_flight.py).
    integrator: str = "RK4"
    # multibody: the joint loops add the precession feed-forward of eq. 4.24–4.25 (issue 13; the dissertation's
    # bench attempt, section 4.3.3, showed no gain on its hardware). False is the dissertation's vehicle.
    precession_feedforward: bool = False
    # wrench mapper: "pinv" (W⁺U, eq. 5.11, the dissertation's) or "qp" (the joint-aware constrained allocator,
    # twisttilt.control.qp_allocation; its solver's per-tick figures are logged as alloc_* columns). The 6-input
    # scheme hands over to it past φ = 65° with "qp", and blends toward W⁺U with "pinv".
    allocator: str = "pinv"
    # multibody: the hardware effects' parameters (twisttilt.models.hardware.HardwareParams) when one is on; None:
    # the vehicle's hardware set (the shipped dissertation-2022 one for an "ideal" vehicle). A calibration sets it.
    hardware: object | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "scheme", Scheme(self.scheme))
        object.__setattr__(self, "fidelity", Fidelity(self.fidelity))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not isinstance(self.precession_feedforward, bool):
            raise ValueError(f"precession_feedforward must be a bool, got {self.precession_feedforward!r}")
        if not isinstance(self.supply_compensation, bool):
            raise ValueError(f"supply_compensation must be a bool, got {self.supply_compensation!r}")
        if self.gains is not None and not isinstance(self.gains, HighLevelGains):
            raise ValueError(f"gains must be HighLevelGains or None, got {type(self.gains).__name__}")
        s = self.sensor_noise_scale
        if isinstance(s, bool) or not isinstance(s, int | float) or not (np.isfinite(s) and s >= 0):
            raise ValueError(f"sensor_noise_scale must be a finite number ≥ 0, got {s!r}")
        from twisttilt.models.multibody.builder import INTEGRATORS

        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}")
        if self.allocator not in ALLOCATORS:
            raise ValueError(f"allocator must be one of {', '.join(ALLOCATORS)}, got {self.allocator!r}")
        if self.hardware is not None:
            from twisttilt.models.hardware import HardwareParams

            if not isinstance(self.hardware, HardwareParams):
                raise ValueError(f"hardware must be HardwareParams or None, got {type(self.hardware).__name__}")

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


def plant_for(config: RunConfig, scenario: Scenario, plant_vehicles: Sequence[Vehicle] | Vehicle, *, n: int,
              initial_poses: np.ndarray, nominal: Vehicle, seeds: Sequence[int] | None = None,
              sensor_noise_scale: np.ndarray | float = 1.0, threads: int = 0) -> Plant:
    """Return the :class:`~twisttilt.models.plant.Plant` of ``n`` vehicles that ``config.fidelity`` names.

    ``plant_vehicles``: one vehicle (the design model then shares its constants) or ``n``; ``initial_poses``
    ``(n, 6)``; ``nominal`` is the controller's vehicle (the multibody ESCs' PWM→speed map is its).
    """
    # The scenario's payloads and wind; vehicle i's turbulence is seeded as its sensors are (config.seed + i).
    env = dict(environment=scenario.environment, duration_s=scenario.duration_s)
    if config.fidelity is Fidelity.DESIGN:
        return RigidBodyPlant(plant_vehicles, n=n, rates=config.rates, initial_poses=initial_poses,
                              offset_masses=config.offset_masses,
                              seeds=[config.seed + i for i in range(n)] if seeds is None else seeds, **env)
    from twisttilt.models.multibody.plant import MultibodyPlant

    vehicles = [plant_vehicles] * n if isinstance(plant_vehicles, Vehicle) else plant_vehicles
    for v in {id(v): v for v in (nominal, *vehicles)}.values():
        require_multibody(v)
    return MultibodyPlant(
        vehicles, rates=config.rates, initial_poses=initial_poses, effects=config.effects,
        seeds=[config.seed] if seeds is None else seeds, platform=scenario.platform, enclosure=scenario.enclosure,
        sensor_noise_scale=np.asarray(sensor_noise_scale, dtype=float) * config.sensor_noise_scale,
        threads=threads, nominal_vehicle=nominal, integrator=config.integrator,
        precession_feedforward=config.precession_feedforward, supply_compensation=config.supply_compensation,
        hardware=config.hardware, **env,
    )


LOG_BYTES_PER_VALUE = 64
"""Peak memory per logged value of a full-log run, B: an upper bound with a margin (measured: ``twisttilt fly``'s
peak RSS grows 3.5 kB a tick with the design model's 74 columns, 47 B a value, and 3.65 kB with the multibody
model's then 104, 35 B a value — the loop's histories, the log, its DataFrame and Parquet table, and the metrics'
copies). The log is held in memory until the run ends: it does not stream to disk."""
MULTIBODY_COLUMNS_PER_ARM = 10
"""The multibody plant's own log columns per arm (joint volts and currents, motor- and supply-side rotor current and
charge, duty …; 38 for the shipped four-arm vehicle), rounded up: the estimate knows them before the plant exists."""
LOG_MEMORY_FRACTION = 0.8
"""A run whose estimated log needs more than this fraction of the available memory is refused."""


def log_memory_estimate_bytes(vehicle: Vehicle, scenario: Scenario, config: RunConfig, *, n: int = 1) -> int:
    """Return the estimated peak memory (B) of the full logs of ``n`` runs of ``scenario``: ticks × columns ×
    :data:`LOG_BYTES_PER_VALUE` (columns of :meth:`LogSchema.flight_columns`, plus
    :data:`MULTIBODY_COLUMNS_PER_ARM` per arm on the multibody model)."""
    ticks = int(np.floor(scenario.duration_s * config.control_hz + 1e-9)) + 1
    columns = len(LogSchema.of(vehicle.arms).flight_columns())
    if config.fidelity is Fidelity.MULTIBODY:
        columns += MULTIBODY_COLUMNS_PER_ARM * len(vehicle.arms)
    return ticks * columns * LOG_BYTES_PER_VALUE * int(n)


def available_memory_bytes() -> int | None:
    """Return the memory the system can give a process without swapping (Linux ``MemAvailable``; elsewhere the free
    physical pages), None when it cannot tell."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        import os

        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def require_log_memory(vehicle: Vehicle, scenario: Scenario, config: RunConfig, *, n: int = 1,
                       available_bytes: int | None = None) -> None:
    """Raise :class:`~twisttilt.errors.InputError` naming the scenario's file when its full log
    (:func:`log_memory_estimate_bytes`) needs more than :data:`LOG_MEMORY_FRACTION` of the available memory
    (``available_bytes``, else :func:`available_memory_bytes`; unknown: no check)."""
    from twisttilt.errors import InputError

    have = available_memory_bytes() if available_bytes is None else available_bytes
    need = log_memory_estimate_bytes(vehicle, scenario, config, n=n)
    if have is not None and need > LOG_MEMORY_FRACTION * have:
        raise InputError(
            f"{scenario.source}: duration_s = {scenario.duration_s:g} s needs about {need / 1e9:.1f} GB of memory for "
            f"its log ({need / (scenario.duration_s * config.control_hz + 1) / 1e3:.1f} kB a tick at "
            f"{config.control_hz} Hz, held until the run ends); {have / 1e9:.1f} GB is available. Shorten the "
            "scenario or split it into several runs")


def scheme_controller(vehicle: Vehicle, config: RunConfig) -> SchemeController:
    """Return the controller ``config`` names for ``vehicle``: its scheme at the control rate with its gains (the
    scheme's default preset when ``config.gains`` is None)."""
    return SchemeController.for_vehicle(vehicle, scheme=config.scheme, dt_s=config.rates.control_dt_s,
                                        gains=config.gains, allocator=config.allocator)


def fly(
    vehicle: Vehicle, scenario: Scenario, config: RunConfig | None = None, *, plant_vehicle: Vehicle | None = None,
    controller: Controller | None = None, progress: Callable[[float], None] | None = None,
) -> RunResult:
    """Return the :class:`RunResult` of flying ``scenario`` with ``vehicle`` under ``config``.

    The controller is ``controller`` when given (any object with the :class:`~twisttilt.control.protocol.Controller`
    methods, called every ``1 / config.control_hz`` s on ``(1, …)`` arrays), else the scheme of ``config`` modelling
    ``vehicle`` with ``config.gains`` (the scheme's default preset when None; Table 5.1 is
    ``HighLevelGains.table_5_1()``). The plant is ``plant_vehicle`` when given (a vehicle
    that differs from the controller's model: a heavier body, other rotor coefficients …). On the multibody model
    the ESC's PWM→speed map stays the controller's (``vehicle``'s motor, C_τ and nominal supply), and
    ``config.sensor_noise_scale`` scales the pose-sensor noise.

    The run is the n = 1 case of the batch loop (:func:`fly_plant`): the high level runs every
    ``physics_hz / control_hz`` physics ticks; commands are held in between. A run that diverges, loses
    tracking (the scenario's :attr:`~twisttilt.scenarios.Scenario.tracking_bounds`) or whose plant fails stops at
    once and keeps the rows logged so far, with the reason in ``failure``. ``progress`` (see :func:`fly_plant`) is
    told the simulated time as the run goes.
    """
    config = config or RunConfig()
    require_log_memory(vehicle, scenario, config)
    plant = plant_for(config, scenario, plant_vehicle or vehicle, n=1,
                      initial_poses=np.array(scenario.initial, dtype=float)[None], nominal=vehicle)
    flight = fly_plant(plant, controller or scheme_controller(vehicle, config), scenario, config, arms=vehicle.arms,
                       full_log=True, progress=progress)
    return RunResult(log=flight.log(0), completed=flight.failure[0] is None, failure=flight.failure[0],
                     config=config, scenario=scenario, vehicle_name=vehicle.name)


@dataclass(frozen=True, slots=True)
class Flight:
    """Histories of n vehicles flown by :func:`fly_plant`, at the control rate (vehicle axis second).

    A vehicle's rows after the tick it failed on are NaN; ``rows[i]`` counts its logged rows. With a full log
    (``signals`` not None) :meth:`log` gives vehicle i's :class:`~twisttilt.sim.log.Log`, named by ``schema``.
    """

    t_s: np.ndarray  # (K,)
    p_WB_m: np.ndarray  # (K, n, 3)
    rpy_rad: np.ndarray  # (K, n, 3)
    failure: tuple[Failure | None, ...]  # (n,)
    rows: np.ndarray  # (n,) int
    reference: ReferenceTrajectory
    schema: LogSchema
    signals: dict[str, np.ndarray] | None = None  # full log: the other signals, (K, n, …)
    extras: dict[str, np.ndarray] | None = None  # full log: the plant's log_arrays histories, (K, n, …)

    @property
    def completed(self) -> np.ndarray:
        """Return ``(n,)`` bool: which vehicles flew the whole scenario."""
        return np.array([f is None for f in self.failure], dtype=bool)

    def log(self, i: int) -> Log:
        """Return vehicle i's log with every column of :meth:`LogSchema.flight_columns` (needs a full log)."""
        if self.signals is None:
            raise ValueError("this batch kept only the poses: fly it with full_log=True to get whole logs")
        sig, ref, s = self.signals, self.reference, slice(0, int(self.rows[i]))

        def at(name):
            return sig[name][s, i]

        return Log(self.schema.flight_log(
            t_s=ref.t_s[s], p_ref_W_m=ref.p_W_m[s], rpy_ref_rad=ref.rpy_rad[s], p_WB_m=self.p_WB_m[s, i],
            rpy_rad=self.rpy_rad[s, i], q_ref_WB_wxyz=continuous_quaternions(mat2quat_wxyz(ref.R_WB[s])),
            q_WB_wxyz=continuous_quaternions(mat2quat_wxyz(at("R"))), v_WB_m_s=at("v"), w_WB_B_rad_s=at("w"),
            wrench_cmd_B=at("wrench_cmd"),
            wrench_applied_B=at("wrench_applied"), force_W_N=at("force_W_N"), joint_cmd_rad=at("joint_cmd"),
            joint_rad=at("joint_act"), omega_cmd_rad_s=at("omega_cmd"), omega_rad_s=at("omega_act"),
            p_meas_W_m=at("p_meas"), rpy_meas_rad=mat2euler_zyx(at("R_meas")),
            extras={name: arr[s, i] for name, arr in self.extras.items()}, saturated=at("saturated"),
            singular=at("singular"),
        ))


def fly_plant(
    plant: Plant, controller: Controller, scenario: Scenario, config: RunConfig, *, arms,
    force_scale: np.ndarray | None = None, full_log: bool = False, measure: bool = True,
    progress: Callable[[float], None] | None = None,
) -> Flight:
    """Return the :class:`Flight` of ``plant``'s ``n`` vehicles flying ``scenario`` with ``controller``: the loop.

    Every control tick: observe → one controller call on ``(n, …)`` arrays → actuate → log → check → advance
    ``physics_hz / control_hz`` physics ticks under the scenario's disturbance (times ``force_scale`` ``(n,)``
    per vehicle). A vehicle whose true state is not finite or leaves the distance bound, whose tracking is lost
    (the true geodesic attitude error |log(R_refᵀR)| or position error beyond the scenario's
    :class:`~twisttilt.scenarios.TrackingBounds` for ``hold_s`` without a break; flight scenarios only), or whose
    plant fails (contact, silent sensors …) is frozen with its :class:`~twisttilt.models.signals.Failure`; the
    others go on, and the loop stops when none is left. There is no attitude bound. A controller's
    ``Command.diagnostics`` (the constrained allocator's solver figures) are logged as extra columns. ``arms``
    (the controller's vehicle's) name the log columns. ``full_log`` keeps every signal of a flight log;
    otherwise only the poses. ``measure=False`` runs open loop: no sensor is read, the controller is handed the
    true state (a bench schedule that ignores it, :mod:`twisttilt.sim.bench`). ``progress(t_s)``, when given, is
    called with the simulated time in s about once per simulated second and at the end (a progress bar; it sees
    nothing of the state, so it cannot change a run).
    """
    rates = config.rates
    n = plant.n
    ref = reference_trajectory(scenario, dt_s=rates.control_dt_s)
    R_ref, w_ref = ref.R_WB, ref.w_B_rad_s
    bounds = scenario.tracking_bounds
    watch = scenario.kind == "flight"  # a bench run has no flight reference to track
    # (K, 1, …) views: row k is the (1, …) reference of one vehicle without a copy, repeated for n vehicles.
    P, V, A, AR, RR, WR = (a[:, None] for a in (ref.p_W_m, ref.v_W_m_s, ref.rpy_rad, ref.rpy_rate_rad_s, R_ref, w_ref))
    # The angular acceleration is fed forward where the reference is the SO(3) generator's own, smooth profile
    # (issue 12); slewed Euler angles step their rates, whose difference is a one-tick impulse, and fly eq. 5.2.
    DW = ref.dw_B_rad_s2[:, None] if scenario.attitude_on_so3 else None
    scale = np.ones(n) if force_scale is None else np.asarray(force_scale, dtype=float).reshape(n)
    memory = controller.initial_memory((n,))
    n_arms, n_joints = len(arms), max((len(arm.joints) for arm in arms), default=0)
    first_extras = dict(plant.log_arrays())  # one tick of the extra signals: the schema's levels (after the loop)

    K = len(ref.t_s)
    p_log = np.full((K, n, 3), np.nan)
    # Poses only (large batches): Euler angles converted per tick, as a (K, n, 3, 3) history is 3× larger; a full
    # log keeps R and converts it once at the end (mat2euler_zyx is elementwise: the same bits, ~30 µs a tick less).
    rpy_log = np.full((K, n, 3), np.nan)
    signals = extras = None
    if full_log:
        shapes = {"R": (3, 3), "v": (3,), "w": (3,), "p_meas": (3,), "R_meas": (3, 3), "wrench_cmd": (6,),
                  "wrench_applied": (6,), "joint_cmd": (n_arms, n_joints), "joint_act": (n_arms, n_joints),
                  "omega_cmd": (n_arms,), "omega_act": (n_arms,), "force_W_N": (3,)}
        signals = {name: np.full((K, n, *shp), np.nan) for name, shp in shapes.items()}
        signals["saturated"] = np.zeros((K, n), dtype=bool)
        signals["singular"] = np.zeros((K, n), dtype=bool)
        # The histories written every tick, in the order of the tick's values below.
        per_tick = [signals[name] for name in ("R", "v", "w", "p_meas", "R_meas", "wrench_cmd", "joint_cmd",
                                               "joint_act", "omega_cmd", "omega_act", "force_W_N", "saturated",
                                               "singular")]
        extras = {}
    failure: list[Failure | None] = [None] * n
    rows = np.zeros(n, dtype=np.int64)
    alive = np.ones(n, dtype=bool)
    all_alive = True
    rows_all = 0
    force = np.zeros((n, 3))
    scale_col = scale[:, None]
    all_inside = np.ones(n, dtype=bool)  # read only
    lost = TrackingWatch(bounds, n=n, dt_s=rates.control_dt_s)
    for k in range(K):
        meas = plant.observe() if measure else plant.true_state()
        # One reference row per vehicle, contiguous, as the laws would have computed R and Ω from (n, 3) angles
        # (a view at n = 1; np.broadcast_to would cost ~8 µs a call here).
        if n == 1:
            reference = Reference(P[k], V[k], A[k], AR[k], RR[k], WR[k], None if DW is None else DW[k])
        else:
            reference = Reference(*(a[k].repeat(n, axis=0) for a in (P, V, A, AR, RR, WR)),
                                  None if DW is None else DW[k].repeat(n, axis=0))
        cmd, memory = controller.step(meas, reference, memory)
        plant.actuate(cmd)
        truth = plant.true_state()
        p, R = truth.p_WB_m, truth.R_WB
        np.multiply(scale_col, ref.force_W_N[k], out=force)
        if all_alive:  # the common case: plain row copies instead of masked scatters
            p_log[k] = p
            if not full_log:
                rpy_log[k] = mat2euler_zyx(R)
        else:
            p_log[k, alive] = p[alive]
            if not full_log:
                rpy_log[k, alive] = mat2euler_zyx(R[alive])
        if full_log:
            joint_act, omega_act = plant.actuator_state()
            values = (R, truth.v_WB_m_s, truth.w_WB_B_rad_s, meas.p_WB_m, meas.R_WB, cmd.wrench_B, cmd.joint_rad,
                      joint_act, cmd.omega_rad_s, omega_act, force, cmd.saturated, cmd.singular)
            if all_alive:
                for history, value in zip(per_tick, values, strict=True):
                    history[k] = value
            else:
                for history, value in zip(per_tick, values, strict=True):
                    history[k, alive] = value[alive]
            tick_extras = plant.log_arrays()
            if cmd.diagnostics:
                tick_extras = {**tick_extras, **cmd.diagnostics}
                if k == 0:
                    first_extras.update(cmd.diagnostics)
            for name, value in tick_extras.items():
                if name not in extras:
                    extras[name] = np.full((K, *value.shape), np.nan)
                if all_alive:
                    extras[name][k] = value
                else:
                    extras[name][k, alive] = value[alive]
        if all_alive:
            rows_all = k + 1  # every vehicle logged this row; written into rows once they part ways
        else:
            rows[alive] = k + 1
        # The common case in one compiled call: every vehicle inside both bounds (NaN fails both comparisons, so
        # a non-finite state goes to the per-vehicle check too).
        inside = inside_bounds(p, R, bounds.distance_m, _NO_TILT_BOUND)
        ok = all_inside if inside else (np.abs(p).max(axis=-1) < bounds.distance_m) & np.isfinite(R).all(
            axis=(-2, -1))
        diverged = False
        if not (all_alive and inside):
            for i in np.flatnonzero(alive & ~ok):
                failure[i] = divergence(Measurement(p[i], truth.v_WB_m_s[i], R[i], truth.w_WB_B_rad_s[i]),
                                        ref.t_s[k], distance_m=bounds.distance_m)
                diverged = True
        if watch:
            for i, lost_failure in lost.update(p, R, P[k, 0], RR[k, 0], ref.t_s[k], alive & ok):
                failure[i] = lost_failure
                diverged = True
        reported = plant.failure()
        plant_failed = reported.count(None) != n  # C speed: the common case at n = 1024 costs no Python loop
        if plant_failed:
            for i in np.flatnonzero(alive & ok):
                if reported[i] is not None and failure[i] is None:
                    failure[i] = reported[i]
        if plant_failed or diverged:
            if all_alive:
                rows[:] = rows_all
            alive &= np.array([f is None for f in failure])
            all_alive = bool(alive.all())
            plant.freeze(alive)
        if k == K - 1 or not (all_alive or alive.any()):
            break
        if progress is not None and k % rates.control_hz == 0:
            progress(float(ref.t_s[k]))
        plant.advance(rates.physics_per_control, force)
    if progress is not None:
        progress(float(ref.t_s[k]))
    if all_alive:
        rows[:] = rows_all
    if full_log:
        # Derived from the logged actuator states once, not per tick (the same bits: see applied_wrench_B),
        # over the rows any vehicle logged (NaN after a vehicle's failure, as the rows it derives from).
        s = slice(0, int(rows.max()))
        signals["wrench_applied"][s] = plant.applied_wrench_B(signals["joint_act"][s], signals["omega_act"][s])
        with np.errstate(invalid="ignore"):  # NaN rows of failed vehicles stay NaN
            rpy_log[s] = mat2euler_zyx(signals["R"][s])
    schema = LogSchema.of(arms, first_extras)
    return Flight(t_s=ref.t_s, p_WB_m=p_log, rpy_rad=rpy_log, failure=tuple(failure), rows=rows, reference=ref,
                  schema=schema, signals=signals, extras=extras)


def divergence(truth: Measurement, t_s: float, *, distance_m: float) -> Failure:
    """Return the :class:`Failure` of one vehicle whose true state ``truth`` (unbatched) is not finite or is
    ``distance_m`` or more from the origin along an axis at ``t_s``."""
    values = np.concatenate([truth.p_WB_m, truth.v_WB_m_s, truth.R_WB.ravel(), truth.w_WB_B_rad_s])
    if not np.all(np.isfinite(values)):
        return Failure(float(t_s), FailureKind.NOT_FINITE)
    dist = float(np.abs(truth.p_WB_m).max())
    return Failure(float(t_s), FailureKind.LEFT_BOUNDS, value=dist, limit=float(distance_m))


class TrackingWatch:
    """Per-vehicle clocks of how long each has been beyond its :class:`~twisttilt.scenarios.TrackingBounds`.

    :meth:`update` is called once a control tick with the true poses; a vehicle whose geodesic attitude error
    ``arccos((tr(R_refᵀR) − 1)/2)`` exceeds ``attitude_rad`` or whose position error exceeds ``position_m`` on
    every tick of a stretch of ``hold_s`` or more has lost tracking. The common case (every vehicle inside) is one
    compiled call (:func:`~twisttilt.kernels.inside_tracking`, cosines, not angles).
    """

    def __init__(self, bounds: TrackingBounds, *, n: int, dt_s: float) -> None:
        self.bounds = bounds
        self.cos_bound = float(np.cos(bounds.attitude_rad))
        self.pos2 = bounds.position_m**2
        self.hold_ticks = max(1, int(np.ceil(bounds.hold_s / dt_s - 1e-9)))
        self.dt_s = dt_s
        self.beyond = np.zeros(n, dtype=np.int64)  # consecutive ticks beyond a bound, per vehicle
        self.clocks_running = False  # some vehicle was beyond a bound at the last tick

    def update(self, p_WB_m: np.ndarray, R_WB: np.ndarray, p_ref_W_m: np.ndarray, R_ref_WB: np.ndarray, t_s: float,
               alive: np.ndarray) -> list[tuple[int, Failure]]:
        """Return ``[(vehicle, Failure)]`` of the vehicles (among ``alive``) that lose tracking at this tick.

        ``p_WB_m`` ``(n, 3)``, ``R_WB`` ``(n, 3, 3)`` true poses; ``p_ref_W_m`` ``(3,)``, ``R_ref_WB`` ``(3, 3)``
        the reference of this tick (the same for every vehicle).
        """
        if inside_tracking(p_WB_m, R_WB, p_ref_W_m, R_ref_WB, self.cos_bound, self.pos2):
            if self.clocks_running:
                self.beyond[:] = 0
                self.clocks_running = False
            return []
        self.clocks_running = True
        cos_err = 0.5 * (np.einsum("ij,nij->n", R_ref_WB, R_WB) - 1.0)  # (tr(R_refᵀR) − 1)/2
        d = p_WB_m - p_ref_W_m
        pos2 = np.einsum("ni,ni->n", d, d)
        out_att = ~(cos_err >= self.cos_bound)  # NaN: beyond (the divergence check names a non-finite state first)
        out_pos = ~(pos2 <= self.pos2)
        beyond = out_att | out_pos
        self.beyond = np.where(beyond, self.beyond + 1, 0)
        lost = []
        for i in np.flatnonzero(beyond & alive & (self.beyond >= self.hold_ticks)):
            since = float(t_s) - (int(self.beyond[i]) - 1) * self.dt_s
            if out_att[i]:
                value = float(np.arccos(np.clip(cos_err[i], -1.0, 1.0)))
                lost.append((int(i), Failure(float(t_s), FailureKind.TRACKING_LOST, "attitude", value=value,
                                             limit=self.bounds.attitude_rad, since_s=since)))
            else:
                lost.append((int(i), Failure(float(t_s), FailureKind.TRACKING_LOST, "position",
                                             value=float(np.sqrt(pos2[i])), limit=self.bounds.position_m,
                                             since_s=since)))
        return lost
