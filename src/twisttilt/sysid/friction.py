"""Joint friction by grey box (dissertation section 4.2.2): Coulomb, viscous and Stribeck parameters of a gearmotor.

The bench experiment: one joint of the single-arm bench (Fig. 4.5, propeller off) is driven open loop by a
voltage sequence while its encoder is logged; the other joints hold their positions with their Table 5.2 loops.
The sequence (:func:`friction_experiment_volts`) has slow triangular ramps in both directions, so that the joint
creeps through the Stribeck region quasi-statically (its mechanical time constant is ~45 ms), and voltage steps
of several amplitudes in both directions, whose steady speeds separate Coulomb from viscous friction. Every
episode starts and ends at rest: the voltage is held at 0 for at least :data:`REST_S` in between, and the
unloaded joint stops well within that (friction and back-EMF braking).

The fit (:func:`fit_friction`) simulates the single-joint model of eq. 4.10–4.16 — the base vehicle's k_t, R,
N, J_in, L, the joint's output inertia and gravity load — from rest at the start of every episode, driven by
the recorded voltage, and fits the four friction parameters to the recorded positions by least squares
(``scipy.optimize.least_squares`` in log-parameters, from several starts). The plant it must reproduce is the
project's own: the truth data of :func:`synth_friction` come from the MuJoCo single-arm bench (``frictionloss``
+ ``damping`` + the Python-side Stribeck excess), which this module drives open loop; the single-joint model
is a separate, much faster implementation of the same physics (see :func:`simulate_joint`).

File format (:data:`JOINT_FRICTION`): ``joint_friction_<joint>.csv`` with ``time [s], voltage [V],
position [rad]`` sampled at the 500 Hz control rate; the voltage is what the H-bridge applied over the
following sample period, the position is the encoder reading at the sample time.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twisttilt.clock import LOW_LEVEL_HZ
from twisttilt.errors import InputError
from twisttilt.models import actuators as act
from twisttilt.rotations import AXIS_INDEX, axis_rotation
from twisttilt.sysid.csvio import write_bench_csv
from twisttilt.sysid.formats import BenchFormat
from twisttilt.sysid.result import BenchDataError, FittedParameter, IllConditionedFit
from twisttilt.vehicle.params import GearMotor, Vehicle

JOINT_FRICTION = BenchFormat(
    key="joint-friction",
    pattern="joint_friction_*.csv",
    description="joint friction (section 4.2.2): one joint of the single-arm bench driven open loop, propeller "
    "off; applied voltage and encoder position at the 500 Hz control rate, episodes separated by ≥ 0.3 s at 0 V",
    columns={"time": "s", "voltage": "V", "position": "rad"},
    min_rows=200,
    time_column="time",
)
"""The joint-friction bench format; the joint is named in the file name (``joint_friction_beta.csv``)."""

FRICTION_KEYS = ("coulomb_N_m", "viscous_N_m_s_rad", "stribeck_N_m", "stribeck_velocity_rad_s")
"""The gearmotor friction parameters this module fits, in the order of every parameter vector here."""
_UNITS = {
    "coulomb_N_m": "N*m",
    "viscous_N_m_s_rad": "N*m*s/rad",
    "stribeck_N_m": "N*m",
    "stribeck_velocity_rad_s": "rad/s",
}

CONTROL_DT_S = 1.0 / LOW_LEVEL_HZ
"""Sample period of the bench files and of the single-joint model: the MyRIO's 500 Hz loop."""
REST_S = 0.3
"""An episode starts after at least this long at 0 V (the joint is then at rest; see the module docstring)."""
MAX_RELATIVE_STDERR = 0.25
"""A fitted parameter whose 1σ standard error exceeds this fraction of its value is not identified."""
START_FLOOR = np.array([1e-3, 1e-3, 1e-3, 1e-2])
"""Smallest starting values (N·m, N·m·s/rad, N·m, rad/s) of the fit where the base vehicle has 0."""
NOISE_ENCODER_COUNTS = 0.5
"""Encoder noise (1σ, counts) added before quantization at ``noise_scale = 1`` (electrical jitter, backlash)."""
NOISE_VOLTS = 0.005
"""Noise (1σ, V) on the recorded voltage at ``noise_scale = 1`` (the sense channel, not the applied voltage)."""


@dataclass(frozen=True, slots=True)
class Friction:
    """Friction on a joint's output shaft: Coulomb F_c, viscous b_out, Stribeck excess F_s − F_c and velocity v_s.

    Each field is an array broadcastable against a batch (one set of parameters is a batch of shape ``()``).
    """

    coulomb_N_m: np.ndarray
    viscous_N_m_s_rad: np.ndarray
    stribeck_N_m: np.ndarray
    stribeck_velocity_rad_s: np.ndarray

    def __post_init__(self) -> None:
        for name in FRICTION_KEYS:
            a = np.asarray(getattr(self, name), dtype=float)
            if np.any(~np.isfinite(a)) or np.any(a < 0) or (name == "stribeck_velocity_rad_s" and np.any(a <= 0)):
                raise ValueError(
                    f"Friction.{name} must be finite and {'> 0' if 'velocity' in name else '≥ 0'}, "
                    f"got {getattr(self, name)!r}"
                )
            object.__setattr__(self, name, a)

    @classmethod
    def of(cls, motor: GearMotor) -> Friction:
        """Return the friction parameters of a gearmotor."""
        return cls(*(getattr(motor, k) for k in FRICTION_KEYS))

    def vector(self) -> np.ndarray:
        """Return the ``(..., 4)`` parameter vector in the order of :data:`FRICTION_KEYS`."""
        return np.stack(np.broadcast_arrays(*(getattr(self, k) for k in FRICTION_KEYS)), axis=-1)


@dataclass(frozen=True, slots=True)
class JointPlant:
    """The single-joint model's known constants (eq. 4.10–4.16), for one joint of a single-arm bench.

    ``inertia_kg_m2`` is everything the joint moves about its axis plus the armature N² J_in; the gravity load
    is τ_g(θ) = ``gravity_cos_N_m``·cos θ + ``gravity_sin_N_m``·sin θ (a hinge with the joints before it at 0).
    """

    joint: str
    inertia_kg_m2: float
    torque_per_volt_N_m_V: float
    back_emf_damping_N_m_s_rad: float
    lag_s: float
    gravity_cos_N_m: float
    gravity_sin_N_m: float
    supply_V: float
    counts_per_rev: int

    def __post_init__(self) -> None:
        for f in ("inertia_kg_m2", "torque_per_volt_N_m_V", "back_emf_damping_N_m_s_rad", "supply_V"):
            if not getattr(self, f) > 0:
                raise ValueError(f"JointPlant {self.joint}: {f} must be > 0, got {getattr(self, f)}")
        if not self.lag_s >= 0:
            raise ValueError(f"JointPlant {self.joint}: lag_s must be ≥ 0, got {self.lag_s}")

    @property
    def resolution_rad(self) -> float:
        """Return the encoder step 2π / counts in rad."""
        return 2.0 * math.pi / self.counts_per_rev


def _joint_index(vehicle: Vehicle, joint: str, arm_index: int) -> int:
    names = [j.name for j in vehicle.arms[arm_index].joints]
    if joint not in names:
        raise InputError(
            f"vehicle {vehicle.name}: arm {vehicle.arms[arm_index].name} has no joint {joint!r} (it has {names})"
        )
    if vehicle.arms[arm_index].joints[names.index(joint)].motor is None:
        raise InputError(f"vehicle {vehicle.name}: joint {joint!r} has no gearmotor")
    return names.index(joint)


def joint_plant(vehicle: Vehicle, joint: str, *, arm_index: int = 0) -> JointPlant:
    """Return the :class:`JointPlant` of ``joint`` on arm ``arm_index`` with every other joint at 0.

    The inertia about the joint axis sums the parts it moves (its own link, the links after it, the propeller
    and the motor bell, a thin disc as in the multibody builder) by the parallel-axis theorem, plus N² J_in.
    The gravity load is Σ m_i ê·(R(θ) c_i × g) over the same parts, with gravity along −z of the arm frame.
    """
    arm = vehicle.arms[arm_index]
    k = _joint_index(vehicle, joint, arm_index)
    axis = arm.joints[k].axis
    e = np.zeros(3)
    e[AXIS_INDEX[axis]] = 1.0
    parts = [
        (j.link.mass_kg, np.asarray(j.link.com_m, float), np.asarray(j.link.inertia_kg_m2, float))
        for j in arm.joints[k:]
    ]
    rotor = arm.rotor
    bell = 0.0 if rotor.motor is None else rotor.motor.rotor_inertia_kg_m2
    parts.append(
        (
            rotor.link.mass_kg,
            np.asarray(rotor.link.com_m, float),
            np.asarray(rotor.link.inertia_kg_m2, float) + np.array([0.5 * bell, 0.5 * bell, bell]),
        )
    )
    # With the later joints at 0 every part's frame is aligned with the joint's own frame.
    inertia = sum(float(e @ (I * e)) + m * float(c @ c - (e @ c) ** 2) for m, c, I in parts)
    g = np.array([0.0, 0.0, -vehicle.gravity_m_s2])

    def tau_g(theta: float) -> float:
        R = axis_rotation(axis, theta)
        return sum(m * float(e @ np.cross(R @ c, g)) for m, c, _ in parts)

    motor = arm.joints[k].motor
    return JointPlant(
        joint=joint,
        inertia_kg_m2=inertia + motor.armature_kg_m2,
        torque_per_volt_N_m_V=motor.torque_per_volt_N_m_V,
        back_emf_damping_N_m_s_rad=motor.back_emf_damping_N_m_s_rad,
        lag_s=motor.inductance_H / motor.resistance_ohm,
        gravity_cos_N_m=tau_g(0.0),
        gravity_sin_N_m=tau_g(math.pi / 2),
        supply_V=motor.supply_V,
        counts_per_rev=motor.encoder_counts_per_rev,
    )


def stribeck_smoothing(friction: Friction, *, inertia_kg_m2, dt_s: float = CONTROL_DT_S) -> np.ndarray:
    """Return the sign-smoothing velocity ε ``(...)`` rad/s the plant uses (:func:`act.stribeck_smoothing_velocity`)."""
    return np.maximum(0.1 * friction.stribeck_velocity_rad_s, 2.0 * friction.stribeck_N_m * dt_s / inertia_kg_m2)


def simulate_joint(
    volts_V,
    theta0_rad,
    friction: Friction,
    *,
    inertia_kg_m2,
    torque_per_volt_N_m_V,
    back_emf_damping_N_m_s_rad,
    lag_s,
    gravity_cos_N_m=0.0,
    gravity_sin_N_m=0.0,
    dt_s: float = CONTROL_DT_S,
) -> np.ndarray:
    """Return the joint angle ``(..., K)`` rad at the start of each control period, from rest at ``theta0_rad``.

    The single-joint model of eq. 4.10–4.16: J θ̈ = N k_t/R · v_L − (N² k_t k_e/R + b_out) θ̇ − friction + τ_g(θ),
    where v_L is the applied voltage ``volts_V[..., k]`` (held over period k) through the inductance lag
    τ = L/R, and the friction is Coulomb F_c (stick–slip) plus the Stribeck excess of
    :func:`act.stribeck_excess` held over each period from the speed at its start, as the plant's 500 Hz loop
    applies it. Every argument broadcasts against the batch ``(...)``: parameter sets × episodes at once.

    Integration is exact for the linear part: over a period the torque is constant (the lag enters through the
    period's mean voltage, gravity through its value at the period's start), so the speed relaxes
    exponentially to (u ∓ F_c)/D. If it would cross zero inside the period the joint stops there and sticks
    while |u| ≤ F_c — the ideal Coulomb law, which MuJoCo's soft ``frictionloss`` approximates (its creep
    under a sub-breakaway load is ~1e-3 s × the load's acceleration; tests/physics/test_sysid_friction.py compares).
    """
    V = np.asarray(volts_V, dtype=float)
    J = np.asarray(inertia_kg_m2, dtype=float)
    D = np.asarray(back_emf_damping_N_m_s_rad, dtype=float) + friction.viscous_N_m_s_rad
    Fc = friction.coulomb_N_m
    eps = stribeck_smoothing(friction, inertia_kg_m2=J, dt_s=dt_s)
    a = np.exp(-dt_s * D / J)
    JD = J / D
    lag = float(lag_s)
    if lag > 0:
        b = math.exp(-dt_s / lag)
        mean_gain = lag / dt_s * (1.0 - b)  # mean over a period of the lag's decaying part
    else:
        b = mean_gain = 0.0
    shape = np.broadcast_shapes(
        V.shape[:-1],
        np.shape(theta0_rad),
        J.shape,
        D.shape,
        Fc.shape,
        eps.shape,
        np.shape(gravity_cos_N_m),
        np.shape(torque_per_volt_N_m_V),
    )
    th = np.broadcast_to(np.asarray(theta0_rad, dtype=float), shape).copy()
    w = np.zeros(shape)
    vf = np.zeros(shape)
    K = V.shape[-1]
    out = np.empty((*shape, K))
    for k in range(K):
        out[..., k] = th
        v = V[..., k]
        v_mean = v + (vf - v) * mean_gain
        vf = v + (vf - v) * b
        u = (
            torque_per_volt_N_m_V * v_mean
            + gravity_cos_N_m * np.cos(th)
            + gravity_sin_N_m * np.sin(th)
            - friction.stribeck_N_m * np.exp(-np.square(w / friction.stribeck_velocity_rad_s)) * np.tanh(w / eps)
        )
        moving = w != 0
        s = np.where(moving, np.sign(w), np.sign(u))
        stuck = ~moving & (np.abs(u) <= Fc)
        w_ss = (u - s * Fc) / D
        w_end = w_ss + (w - w_ss) * a
        th_end = th + w_ss * dt_s + (w - w_ss) * JD * (1.0 - a)
        crossed = ~stuck & (w_end * s < 0)
        # Zero crossing at t* = (J/D) ln((w − w_ss)/(−w_ss)); the angle there is θ + w_ss t* + w J/D.
        ratio = np.where(crossed, (w - w_ss) / np.where(crossed, -w_ss, 1.0), 1.0)
        th_cross = th + w_ss * JD * np.log(ratio) + w * JD
        th = np.where(stuck, th, np.where(crossed, th_cross, th_end))
        w = np.where(stuck | crossed, 0.0, w_end)
    return out


def simulate_plant(
    plant: JointPlant, volts_V, theta0_rad, friction: Friction, *, dt_s: float = CONTROL_DT_S
) -> np.ndarray:
    """Return :func:`simulate_joint` ``(..., K)`` rad with the constants of ``plant``."""
    return simulate_joint(
        volts_V,
        theta0_rad,
        friction,
        inertia_kg_m2=plant.inertia_kg_m2,
        torque_per_volt_N_m_V=plant.torque_per_volt_N_m_V,
        back_emf_damping_N_m_s_rad=plant.back_emf_damping_N_m_s_rad,
        lag_s=plant.lag_s,
        gravity_cos_N_m=plant.gravity_cos_N_m,
        gravity_sin_N_m=plant.gravity_sin_N_m,
        dt_s=dt_s,
    )


# ----------------------------------------------------------------------------------------------------------
# The experiment and its truth data from the multibody bench
# ----------------------------------------------------------------------------------------------------------


def friction_experiment_volts(*, dt_s: float = CONTROL_DT_S, rest_s: float = 0.5) -> np.ndarray:
    """Return the ``(K,)`` open-loop voltage sequence (V) of the friction experiment, one value per period.

    Episodes, each followed by ``rest_s`` at 0 V: triangular ramps 0 → ±0.2 V and 0 → ±0.35 V → 0 over 3 s
    (with the shipped gearmotor the joint breaks away near 0.07 V and creeps at 0–0.3 rad/s through the Stribeck
    region), then steps of ±0.15, ±0.5, ±1.5 and ±4 V (steady speeds up to ~4 rad/s, where the viscous term
    is 2 % of the damping). Signs alternate so that the joint returns near its start and stays inside ±2.5 rad.
    """

    def n(t: float) -> int:
        return round(t / dt_s)

    parts: list[np.ndarray] = [np.zeros(n(rest_s))]
    for peak in (0.2, -0.2, 0.35, -0.35):
        up = np.linspace(0.0, peak, n(1.5), endpoint=False)
        parts += [up, peak - up, np.zeros(n(rest_s))]
    for amp, dur in ((0.15, 1.0), (0.5, 0.8), (1.5, 0.6), (4.0, 0.5)):
        for sign in (1.0, -1.0):
            parts += [np.full(n(dur), sign * amp), np.zeros(n(rest_s))]
    return np.concatenate(parts)


def open_loop_bench(
    vehicle: Vehicle, volts_V, *, joint: str = "beta", physics_hz: int = 1000, low_level_hz: int = LOW_LEVEL_HZ
) -> tuple[np.ndarray, np.ndarray]:
    """Return (time ``(K,)`` s, true joint angle ``(K,)`` rad) of the MuJoCo single-arm bench driven open loop.

    The multibody plant's bench (:class:`~twisttilt.models.multibody.plant.MultibodyBackend`, ``single_arm=True``, every
    effect on) with ``joint`` driven by ``volts_V[k]`` (PWM-quantised, as the H-bridge applies them) over each
    500 Hz period; the other joints hold their initial angles with their Table 5.2 loops on the encoder
    (integrators primed with the gravity-holding voltage); the propeller is off. Friction is the plant's:
    MuJoCo ``damping`` and ``frictionloss`` and the Stribeck excess. The angle is sampled at the start of each
    period, before its voltage is applied.
    """
    from twisttilt.clock import Rates
    from twisttilt.models.effects import Effects
    from twisttilt.models.multibody.plant import MultibodyBackend

    j = _joint_index(vehicle, joint, 0)
    bench = MultibodyBackend(vehicle, rates=Rates(physics_hz=physics_hz, control_hz=low_level_hz),
                             initial_pose=np.zeros(6), effects=Effects(), seed=0, single_arm=True,
                             low_level_hz=low_level_hz)
    hold, _ = bench.actuator_state()
    bench.set_references(hold, np.zeros(1))
    V = np.asarray(volts_V, dtype=float)
    drive = np.full(hold.shape, np.nan)
    theta = np.empty(len(V))
    for k in range(len(V)):
        theta[k] = bench.actuator_state()[0][0, j]
        drive[0, j] = V[k]
        bench.set_open_loop_volts(drive)
        bench.advance(bench.physics_per_low, np.zeros(3))
    return np.arange(len(V)) / low_level_hz, theta


@functools.lru_cache(maxsize=4)
def _truth(vehicle: Vehicle, joint: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (t, applied volts, true angle) of the friction experiment on the bench (deterministic: cached)."""
    motor = vehicle.arms[0].joints[_joint_index(vehicle, joint, 0)].motor
    volts = act.quantised_volts(friction_experiment_volts(), supply_V=motor.supply_V)
    t, theta = open_loop_bench(vehicle, volts, joint=joint)
    return t, volts, theta


def synth_friction(
    true_vehicle: Vehicle, out_dir: Path, *, rng: np.random.Generator, noise_scale: float, joint: str = "beta"
) -> list[Path]:
    """Write ``joint_friction_<joint>.csv`` of the friction experiment on ``true_vehicle`` into ``out_dir``; return it.

    Truth from :func:`open_loop_bench` (the multibody single-arm bench, propeller off) driven by
    :func:`friction_experiment_volts`. The position column is the encoder reading of the true angle plus
    Gaussian noise of ``noise_scale`` × :data:`NOISE_ENCODER_COUNTS` counts before quantization; the voltage
    column is the applied voltage plus ``noise_scale`` × :data:`NOISE_VOLTS` of sense noise. The default β
    joint carries no gravity load, so 0 V leaves it at rest between episodes.
    """
    if not (math.isfinite(noise_scale) and noise_scale >= 0):
        raise ValueError(f"noise_scale must be finite and ≥ 0, got {noise_scale}")
    t, volts, theta = _truth(true_vehicle, joint)
    plant = joint_plant(true_vehicle, joint)
    q = plant.resolution_rad
    noisy = theta + rng.normal(0.0, noise_scale * NOISE_ENCODER_COUNTS * q, theta.shape)
    position = act.encoder_angle(noisy, counts_per_rev=plant.counts_per_rev)
    v_rec = np.where(volts != 0, volts + rng.normal(0.0, noise_scale * NOISE_VOLTS, volts.shape), 0.0)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"joint_friction_{joint}.csv"
    comment = (
        f"joint friction (section 4.2.2): {joint} of the single-arm bench driven open loop, propeller off\n"
        f"synthetic: MuJoCo single-arm bench of vehicle {true_vehicle.name}, noise_scale {noise_scale:g}"
    )
    write_bench_csv(path, {"time": ("s", t), "voltage": ("V", v_rec), "position": ("rad", position)}, comment=comment)
    return [path]


# ----------------------------------------------------------------------------------------------------------
# The fit
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Episodes:
    """A bench file cut into episodes that start at rest, padded to one length ``(S, K)``.

    ``volts`` are zero past each episode's end, ``mask`` is true on its samples, ``theta0`` is the rest angle
    it starts from (the mean reading over the rest before it, which averages the encoder noise).
    """

    volts: np.ndarray
    measured: np.ndarray
    mask: np.ndarray
    theta0: np.ndarray
    start_lines: tuple[int, ...]


def split_episodes(
    volts: np.ndarray,
    position: np.ndarray,
    *,
    lines: np.ndarray,
    path: Path,
    dt_s: float = CONTROL_DT_S,
    rest_s: float = REST_S,
) -> Episodes:
    """Return the :class:`Episodes` of a record: each starts where the voltage leaves 0 after ≥ ``rest_s`` at 0 V.

    Samples before the first rest are dropped (the joint's state is unknown there). Raises BenchDataError
    naming the file and line when no episode follows a rest, or an episode does not end in ``rest_s`` at 0 V.
    """
    n_rest = max(1, round(rest_s / dt_s))
    zero = volts == 0.0
    run = np.zeros(len(volts), dtype=int)  # length of the run of zeros ending at each sample
    c = 0
    for i, z in enumerate(zero):
        c = c + 1 if z else 0
        run[i] = c
    starts = [i for i in range(1, len(volts)) if not zero[i] and run[i - 1] >= n_rest]
    if not starts:
        raise BenchDataError(
            path,
            f"no episode: the voltage must rest at 0 V for ≥ {rest_s:g} s before each excitation",
            line=int(lines[0]) if len(lines) else None,
            column="voltage",
        )
    ends = [*starts[1:], len(volts)]
    if run[-1] < n_rest:
        raise BenchDataError(
            path,
            f"the last episode does not end with ≥ {rest_s:g} s at 0 V (the joint must come to rest)",
            line=int(lines[-1]),
            column="voltage",
        )
    K = max(e - s for s, e in zip(starts, ends, strict=True))
    S = len(starts)
    V = np.zeros((S, K))
    meas = np.zeros((S, K))
    mask = np.zeros((S, K), dtype=bool)
    theta0 = np.zeros(S)
    n_avg = max(1, round(0.1 / dt_s))
    for r, (s, e) in enumerate(zip(starts, ends, strict=True)):
        V[r, : e - s] = volts[s:e]
        meas[r, : e - s] = position[s:e]
        mask[r, : e - s] = True
        theta0[r] = float(np.mean(position[s - n_avg : s]))
        meas[r, e - s :] = position[e - 1]
    return Episodes(volts=V, measured=meas, mask=mask, theta0=theta0, start_lines=tuple(int(lines[s]) for s in starts))


def _joint_of(path: Path, vehicle: Vehicle) -> str:
    joint = path.stem.removeprefix("joint_friction_")
    names = [j.name for j in vehicle.arms[0].joints]
    if joint not in names:
        raise BenchDataError(
            path, f"file name names joint {joint!r}; expected joint_friction_<joint>.csv with <joint> one of {names}"
        )
    return joint


def _relative_stderr_note(rel: np.ndarray) -> str:
    return ", ".join(f"{k} ±{100 * r:.3g} %" for k, r in zip(FRICTION_KEYS, rel, strict=True))


def friction_file(bench_dir: Path, joint: str) -> Path:
    """Return the path of ``joint``'s friction file in ``bench_dir`` (``joint_friction_<joint>.csv``)."""
    return Path(bench_dir) / f"joint_friction_{joint}.csv"


def check_friction_joints(bench_dir: Path, vehicle: Vehicle) -> None:
    """Raise BenchDataError for a ``joint_friction_*.csv`` in ``bench_dir`` that names no joint of ``vehicle``."""
    for path in JOINT_FRICTION.files(bench_dir):
        _joint_of(path, vehicle)


def _motor_of_joints(vehicle: Vehicle, joints: list[str]) -> str:
    """Return the one gearmotor driving ``joints`` on the first arm; InputError if they have several."""
    arm = vehicle.arms[0]
    names = sorted({arm.joints[_joint_index(vehicle, j, 0)].motor.name for j in joints})
    if len(names) != 1:
        raise InputError(f"vehicle {vehicle.name}: the friction files' joints {sorted(set(joints))} are driven by "
                         f"different gearmotors {names}; fit each with motor_name and joints")
    return names[0]


def fit_friction(
    bench_dir: Path, *, base_vehicle: Vehicle, motor_name: str | None = None, joints: tuple[str, ...] | None = None,
    spread: float = 2.0,
) -> list[FittedParameter]:
    """Return the four fitted friction parameters of ``motor_name`` from the ``joint_friction_*.csv`` files.

    ``joints``: only the files of these joints (default: every file); ``motor_name`` defaults to the one
    gearmotor that drives the files' joints (an InputError where they are driven by different motors).

    Grey box: :func:`simulate_joint` with the base vehicle's other constants (:func:`joint_plant`) reproduces
    every episode of every file from rest, driven by the recorded voltage; ``least_squares`` (trust region,
    log-parameters, Jacobian by central differences of 1 % computed in one batched simulation) minimises the
    position residuals, started from the best of a screen of the base vehicle's friction and all 16 corners of
    the box base ×/÷ ``spread`` (the cost is not convex in v_s). Standard errors: σ̂² (JᵀJ)⁻¹ at the optimum
    (σ̂² = RSS/(n − 4)) or, where larger, the episode-clustered sandwich (JᵀJ)⁻¹ (Σ_e J_eᵀ r_e r_eᵀ J_e) (JᵀJ)⁻¹:
    residuals within an episode are far from white (model error and quantization are slow), and treating the
    episodes as the independent units keeps the standard errors from claiming n independent points. Both are
    mapped from log-parameters (relative). Raises IllConditionedFit with four episodes or fewer (no standard
    error can be given), when JᵀJ is singular or when a relative standard error exceeds
    :data:`MAX_RELATIVE_STDERR` (e.g. no low-speed motion: the Stribeck pair is not identified), and
    BenchDataError for bad files.
    """
    from scipy.optimize import least_squares

    files = JOINT_FRICTION.files(bench_dir)
    if joints is not None:
        files = [p for p in files if p.stem.removeprefix("joint_friction_") in joints]
    if not files:
        where = JOINT_FRICTION.pattern if joints is None else f"joint_friction_{'/'.join(joints)}.csv"
        raise BenchDataError(Path(bench_dir) / where, "no joint-friction bench file")
    if motor_name is None:
        motor_name = _motor_of_joints(base_vehicle, [_joint_of(p, base_vehicle) for p in files])
    arm = base_vehicle.arms[0]
    for p in files:
        if arm.joints[_joint_index(base_vehicle, _joint_of(p, base_vehicle), 0)].motor.name != motor_name:
            raise BenchDataError(p, f"its joint is not driven by gearmotor {motor_name!r} in vehicle "
                                 f"{base_vehicle.name}")
    vols, meas, mask, th0, plants = [], [], [], [], []
    for path in files:
        joint = _joint_of(path, base_vehicle)
        table = JOINT_FRICTION.read(path)
        t = table.columns["time"]
        dt = np.diff(t)
        off = np.flatnonzero(np.abs(dt - CONTROL_DT_S) > 1e-3 * CONTROL_DT_S)
        if off.size:
            k = int(off[0]) + 1
            raise BenchDataError(
                path,
                f"sample period {dt[k - 1]:g} s; expected the {CONTROL_DT_S:g} s of the 500 Hz loop throughout",
                line=int(table.lines[k]),
                column="time",
            )
        ep = split_episodes(table.columns["voltage"], table.columns["position"], lines=table.lines, path=path)
        vols.append(ep.volts)
        meas.append(ep.measured)
        mask.append(ep.mask)
        th0.append(ep.theta0)
        plants += [joint_plant(base_vehicle, joint)] * len(ep.theta0)
    K = max(v.shape[1] for v in vols)

    def pad(a: np.ndarray, fill) -> np.ndarray:
        return np.concatenate([a, np.full((a.shape[0], K - a.shape[1]), fill, dtype=a.dtype)], axis=1)

    V = np.concatenate([pad(v, 0.0) for v in vols])
    Y = np.concatenate([pad(m, 0.0) for m in meas])
    M = np.concatenate([pad(m, False) for m in mask])
    theta0 = np.concatenate(th0)
    consts = {
        f: np.array([getattr(p, f) for p in plants])
        for f in (
            "inertia_kg_m2",
            "torque_per_volt_N_m_V",
            "back_emf_damping_N_m_s_rad",
            "gravity_cos_N_m",
            "gravity_sin_N_m",
        )
    }
    lag = plants[0].lag_s
    y = Y[M]
    n = y.size

    def residuals(logp: np.ndarray) -> np.ndarray:
        """(P, n) residuals of P log-parameter vectors, simulated together."""
        p = np.exp(np.atleast_2d(logp))[:, :, None]  # (P, 4, 1) against the (S,) episodes
        fr = Friction(*(p[:, i] for i in range(4)))
        th = simulate_joint(V, theta0, fr, lag_s=lag, **consts)  # (P, S, K)
        return th[:, M] - y

    h = 0.01
    cache: dict[bytes, np.ndarray] = {}

    def fun(x):
        # The batch costs little more than one run (the loop is per-step overhead), so every evaluation also
        # computes the central-difference Jacobian at x, which least_squares asks for at accepted points.
        r = residuals(np.concatenate([x[None], x + h * np.eye(4), x - h * np.eye(4)]))
        cache.clear()
        cache[x.tobytes()] = ((r[1:5] - r[5:]) / (2 * h)).T
        return r[0]

    def jac(x):
        if x.tobytes() not in cache:
            fun(x)
        return cache[x.tobytes()]

    motor = _motor(base_vehicle, motor_name)
    # A base value of 0 (friction switched off) has no logarithm: start such a parameter from a small one.
    x_base = np.log(np.maximum(Friction.of(motor).vector(), START_FLOOR))
    # Multi-start screen in one batched run: the base values and every combination of ×½ and ×2 per parameter;
    # the trust-region fit starts from the cheapest (the cost is not convex in the Stribeck pair).
    grid = np.array(np.meshgrid(*[[-1.0, 1.0]] * 4, indexing="ij")).reshape(4, -1).T * math.log(spread)
    candidates = np.concatenate([x_base[None], x_base + grid])
    costs = np.sum(residuals(candidates) ** 2, axis=1)
    x0 = candidates[int(np.argmin(costs))]
    lo, hi = np.log(1e-6), np.log(1e2)
    best = least_squares(
        fun,
        np.clip(x0, lo + 1e-9, hi - 1e-9),
        jac=jac,
        method="trf",
        bounds=(lo, hi),
        xtol=1e-6,
        ftol=1e-8,
        max_nfev=50,
    )
    x = best.x
    r = fun(x)
    Jm = jac(x)
    rss = float(r @ r)
    rmse = math.sqrt(rss / n)
    tss = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - rss / tss if tss > 0 else None
    JTJ = Jm.T @ Jm
    sv = np.linalg.svd(Jm, compute_uv=False)
    names = [f"motors.{motor_name}.{k}" for k in FRICTION_KEYS]
    if sv[-1] <= 1e-10 * sv[0]:
        raise IllConditionedFit(
            f"{', '.join(map(str, files))}: the friction fit's Jacobian is rank-deficient "
            f"(singular values {sv}); the data do not identify all of {FRICTION_KEYS}"
        )
    S = M.shape[0]
    if S <= 4:
        raise IllConditionedFit(
            f"{', '.join(map(str, files))}: {S} episodes; the episode-clustered standard "
            "errors of four parameters need at least 5"
        )
    inv = np.linalg.inv(JTJ)
    cov_white = (rss / max(n - 4, 1)) * inv
    # Cluster-robust (sandwich) covariance with the episodes as clusters: residuals within an episode are
    # correlated (model error and quantization are slow), so the white-noise formula would claim too much.
    episode = np.broadcast_to(np.arange(S)[:, None], M.shape)[M]
    g = np.stack([Jm[episode == e].T @ r[episode == e] for e in range(S)])
    cov_robust = inv @ (g.T @ g) @ inv * (S / max(S - 1, 1))
    # log-parameter stderr = relative stderr of the parameter; the larger of the two estimates
    rel = np.sqrt(np.maximum(np.diag(cov_white), np.diag(cov_robust)))
    bad = [k for k, s in zip(FRICTION_KEYS, rel, strict=True) if not s <= MAX_RELATIVE_STDERR]
    value = np.exp(x)
    if bad:
        raise IllConditionedFit(
            f"{', '.join(map(str, files))}: the data do not identify {bad} (relative standard errors "
            f"{_relative_stderr_note(rel)}; limit {100 * MAX_RELATIVE_STDERR:g} %). Add slow ramps through "
            "breakaway (Stribeck) and steps of several amplitudes in both directions (Coulomb vs viscous)."
        )
    source = ", ".join(p.name for p in files)
    d = np.sqrt(np.diag(cov_robust))
    corr = cov_robust / np.outer(d, d)
    note = (
        f"grey-box single-joint position fit, {len(theta0)} episodes, episode-clustered standard errors; "
        f"largest |correlation| {np.max(np.abs(corr - np.eye(4))):.2f}"
    )
    return [
        FittedParameter(
            name=nm,
            value=float(v),
            stderr=float(v * s),
            unit=_UNITS[k],
            source_file=source,
            n_points=n,
            rmse=rmse,
            r2=r2,
            note=note,
        )
        for nm, k, v, s in zip(names, FRICTION_KEYS, value, rel, strict=True)
    ]


def _motor(vehicle: Vehicle, motor_name: str) -> GearMotor:
    for arm in vehicle.arms:
        for j in arm.joints:
            if j.motor is not None and j.motor.name == motor_name:
                return j.motor
    raise InputError(f"vehicle {vehicle.name} has no gearmotor {motor_name!r}")


def with_friction(
    vehicle: Vehicle, friction: Friction | dict, *, motor_name: str | None = None, source: str = ""
) -> Vehicle:
    """Return a copy of ``vehicle`` whose gearmotor ``motor_name`` (default: every joint gearmotor) has the given
    friction parameters.

    ``friction`` is a :class:`Friction` of scalars or a dict ``{key: value}`` over (a subset of)
    :data:`FRICTION_KEYS`; every joint driven by that motor changes. ``source`` becomes the provenance text.
    """
    if motor_name is None:
        names = list(dict.fromkeys(j.motor.name for a in vehicle.arms for j in a.joints if j.motor is not None))
        for name in names:
            vehicle = with_friction(vehicle, friction, motor_name=name, source=source)
        return vehicle
    changes = (
        {k: float(getattr(friction, k)) for k in FRICTION_KEYS}
        if isinstance(friction, Friction)
        else {k: float(v) for k, v in friction.items()}
    )
    unknown = set(changes) - set(FRICTION_KEYS)
    if unknown:
        raise ValueError(f"unknown friction keys {sorted(unknown)}; expected some of {FRICTION_KEYS}")
    _motor(vehicle, motor_name)
    new_motor = None

    def joint(j):
        nonlocal new_motor
        if j.motor is None or j.motor.name != motor_name:
            return j
        new_motor = new_motor or dataclasses.replace(j.motor, **changes)
        return dataclasses.replace(j, motor=new_motor)

    arms = tuple(dataclasses.replace(a, joints=tuple(joint(j) for j in a.joints)) for a in vehicle.arms)
    prov = dict(vehicle.provenance)
    if source:
        prov.update({f"motors.{motor_name}.{k}": source for k in changes})
    return dataclasses.replace(vehicle, arms=arms, provenance=prov)


__all__ = [
    "CONTROL_DT_S",
    "FRICTION_KEYS",
    "JOINT_FRICTION",
    "Episodes",
    "Friction",
    "JointPlant",
    "check_friction_joints",
    "fit_friction",
    "friction_experiment_volts",
    "friction_file",
    "joint_plant",
    "open_loop_bench",
    "simulate_joint",
    "simulate_plant",
    "split_episodes",
    "synth_friction",
    "with_friction",
]
