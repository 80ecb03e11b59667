"""Synthetic bench data: a known true vehicle and realistic section 4.2 bench files made from it.

The true vehicle is a base vehicle with its motor and rotor values scaled by seeded factors in
1 ± ``TRUTH_SPREAD``; it is written as ``truth.toml`` next to the CSVs so a fit can be compared with it.
Each file is made from the project's own models (eq. 4.1–4.2 for thrust and drag, the gearmotor of
eq. 4.10–4.14, the RL circuit of eq. 4.20, :func:`twisttilt.models.actuators.propeller_speed_derivative` for the ESC)
and then measured: Gaussian noise, the quantization of the instrument (scale 1 g, current ADC 10 mA,
8-bit oscilloscope, tachometer 1 rpm, whole encoder counts), a bias (tare, bias current) and a few outliers.
``noise_scale`` multiplies every noise level (not the quantization steps or the outliers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twisttilt.errors import InputError
from twisttilt.models.actuators import propeller_spin_inertia_kg_m2
from twisttilt.sysid.csvio import write_bench_csv
from twisttilt.sysid.fits import simulate_esc
from twisttilt.sysid.formats import ENCODER, GEARMOTOR, INDUCTANCE
from twisttilt.sysid.writer import SysidTargets, base_text, replace_name, replace_values, write_vehicle_text
from twisttilt.vehicle.params import GearMotor, PropellerMotor, Vehicle

TRUTH_SPREAD = 0.05
"""True values differ from the base vehicle's by a seeded factor in [1 − 5 %, 1 + 5 %]."""

_PERTURBED_ROTOR = ("thrust_coefficient_N_s2", "drag_coefficient_N_m_s2")
_PERTURBED_GEAR = (
    "torque_constant_N_m_A",
    "inductance_H",
    "viscous_N_m_s_rad",
    "coulomb_N_m",
    "stribeck_N_m",
    "stribeck_velocity_rad_s",
)
_PERTURBED_BLDC = ("kv_rpm_V", "resistance_ohm", "no_load_current_A", "rotor_inertia_kg_m2", "current_limit_A")
ESC_SUPPLIES_V = (24.0, 22.2, 20.4)
"""Supply voltages of the ESC step files: a full 6S pack, and two sagged ones (section 6.4.2)."""
ESC_DUTY_STEPS = (0.0, 0.35, 0.7, 0.45, 0.2, 0.6, 0.3, 0.65, 0.15, 0.5)
"""Duty holds of the ESC step test (Fig. 4.6's alternating steps), each ``ESC_HOLD_S`` long."""
ESC_HOLD_S = 1.0
ESC_SAMPLE_HZ = 200.0


@dataclass(frozen=True, slots=True)
class SynthResult:
    """What :func:`synth_bench` wrote: the folder, truth.toml, the true vehicle and every bench file."""

    out_dir: Path
    truth_path: Path
    truth: Vehicle
    files: tuple[Path, ...]


FRICTION_JOINT = "beta"
"""The joint of the synthetic friction experiment: β carries no gravity load, so 0 V leaves it at rest between
episodes (α's offset centre of mass would swing it); α's friction has no synthetic experiment."""


def _gear(v: Vehicle, t: SysidTargets) -> GearMotor:
    m = v.arms[0].joints[0].motor
    assert m is not None and m.name == t.joint_motor
    return m


def _gear_named(v: Vehicle, name: str) -> GearMotor:
    """Return the gearmotor ``name`` of the first arm (the bench arm)."""
    for j in v.arms[0].joints:
        if j.motor is not None and j.motor.name == name:
            return j.motor
    raise InputError(f"{v.source}: the first arm has no joint driven by gearmotor {name!r}")


def _perturbed_gear_keys(joints: tuple[str, ...], *, friction_joint: str = FRICTION_JOINT) -> tuple[str, ...]:
    """Return the gearmotor keys synth perturbs for a motor driving ``joints``: all of them where one of its joints
    has the friction experiment, else only those its own bench files identify (k_t and L; its friction is then
    the base vehicle's, which the fit keeps)."""
    if not joints or friction_joint in joints:
        return _PERTURBED_GEAR
    return ("torque_constant_N_m_A", "inductance_H")


def _bldc(v: Vehicle) -> PropellerMotor:
    m = v.arms[0].rotor.motor
    if m is None:
        raise InputError(f"{v.source}: the first arm's rotor has no motor; the ESC experiment needs one")
    return m


def truth_values(base: Vehicle, targets: SysidTargets, rng: np.random.Generator) -> dict[str, float]:
    """Return the true values (vehicle-file key path → value) of the perturbed motor and rotor parameters.

    Every joint gearmotor of the arm type gets its own factors (distinct truths for α and β where the vehicle
    has a motor per joint); a shared motor is perturbed once, with the same draws as before motors were per joint.
    """
    rotor, bldc = base.arms[0].rotor, _bldc(base)
    out: dict[str, float] = {}
    for key in _PERTURBED_ROTOR:
        out[f"arm_types.{targets.arm_type}.rotor.{key}"] = getattr(rotor, key)
    for name, joints in targets.joint_motors:
        gear = _gear_named(base, name)
        for key in _perturbed_gear_keys(joints):
            out[f"motors.{name}.{key}"] = getattr(gear, key)
    for key in _PERTURBED_BLDC:
        out[f"motors.{targets.rotor_motor}.{key}"] = getattr(bldc, key)
    factors = 1.0 + TRUTH_SPREAD * rng.uniform(-1.0, 1.0, size=len(out))
    return {k: float(v * f) for (k, v), f in zip(out.items(), factors, strict=True)}


def write_truth(base: str | Path, out: Path, *, seed: int) -> tuple[Vehicle, SysidTargets]:
    """Write ``truth.toml`` (the base with perturbed motor/rotor values) to ``out``; return it and its targets."""
    text, path = base_text(base)
    targets = SysidTargets.from_text(text, where=str(path))
    from twisttilt.vehicle import load_vehicle

    base_vehicle = load_vehicle(path)
    rng = np.random.default_rng([seed, 0x5EED])
    values = truth_values(base_vehicle, targets, rng)
    src = (
        f"assumed: synthetic truth of `twisttilt sysid synth` (seed {seed}, base {path.name} scaled by "
        f"1 ± {TRUTH_SPREAD:.0%})"
    )
    new = replace_values(text, {k: (v, src) for k, v in values.items()}, where=str(path))
    new = replace_name(new, f"{base_vehicle.name}-truth-seed{seed}")
    return write_vehicle_text(new, out), targets


# ------------------------------------------------------------------------------------------------------------
# One function per experiment: true vehicle in, a measured bench file out
# ------------------------------------------------------------------------------------------------------------


def _outliers(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    """Return the indices of ``k`` distinct outlier rows among ``n``."""
    return rng.choice(n, size=min(k, n), replace=False)


def synth_thrust(v: Vehicle, path: Path, *, rng: np.random.Generator, noise_scale: float) -> Path:
    """Write ``thrust.csv``: fulcrum with the propeller 0.30 m and the scale 0.15 m from the pivot (Fig. 4.2)."""
    rotor = v.arms[0].rotor
    lp, ls, g = 0.30, 0.15, v.gravity_m_s2
    omega = np.linspace(0.15, 1.0, 30) * rotor.max_speed_rad_s
    force = rotor.thrust_coefficient_N_s2 * omega**2
    tare_kg = 0.021  # the scale is not zeroed with the rig on it: the intercept of the fit
    scale = force * lp / (g * ls) + tare_kg + rng.normal(0, 0.002 * noise_scale, omega.size)
    scale[_outliers(rng, omega.size, 2)] += np.array([0.25, -0.3])  # a knock on the scale, a misread digit
    scale = np.round(scale, 3)  # 1 g resolution
    omega_meas = np.round(omega + rng.normal(0, 0.3 * noise_scale, omega.size), 2)
    return write_bench_csv(
        path,
        {"omega": ("rad/s", omega_meas), "scale": ("kg", scale)},
        constants={"lever_arm_propeller": ("m", lp), "lever_arm_scale": ("m", ls), "gravity": ("m/s^2", g)},
        comment="thrust on the fulcrum (dissertation section 4.2.1, Fig. 4.2); synthetic",
    )


def synth_drag(v: Vehicle, path: Path, *, rng: np.random.Generator, noise_scale: float, motor: GearMotor) -> Path:
    """Write ``drag.csv``: α held at β = 90°, α-motor current against speed (eq. 4.17–4.19).

    The bias current holds the α arm's gravity moment (its mass at its centre-of-mass offset from the α axis);
    the joint's static friction is left out, as the dissertation's moment balance leaves it out.
    """
    rotor, alpha = v.arms[0].rotor, v.arms[0].joints[0]
    K = motor.gear_ratio * motor.torque_constant_N_m_A
    c = alpha.link.com_m
    lever = math.hypot(*(c[j] for j in range(3) if j != "xyz".index(alpha.axis)))
    bias_A = alpha.link.mass_kg * v.gravity_m_s2 * lever / K
    omega = np.concatenate([np.zeros(4), np.linspace(0.1, 1.0, 30) * rotor.max_speed_rad_s])
    current = bias_A + rotor.drag_coefficient_N_m_s2 * omega**2 / K + rng.normal(0, 0.004 * noise_scale, omega.size)
    current[_outliers(rng, omega.size, 2)] += np.array([0.15, -0.12])
    current = np.round(current, 2)  # 10 mA current-sensor ADC
    bias_measured = bias_A + rng.normal(0, 0.0003 * noise_scale)  # the mean of many propeller-off readings
    omega_meas = np.round(omega + rng.normal(0, 0.3 * noise_scale, omega.size) * (omega > 0), 2)
    return write_bench_csv(
        path,
        {"omega": ("rad/s", omega_meas), "current": ("A", current)},
        constants={"bias_current": ("A", round(bias_measured, 5)), "motor_constant": ("N*m/A", K)},
        comment="drag from the alpha-motor current (section 4.2.1, Fig. 4.3, eq. 4.17-4.19); synthetic",
    )


def synth_gearmotor(path: Path, *, rng: np.random.Generator, noise_scale: float, motor: GearMotor) -> Path:
    """Write ``gearmotor.csv`` (or a joint's ``gearmotor_<joint>.csv``) of ``motor``: steady unloaded output speed
    and current at ±1…7 V (eq. 4.10–4.14 with friction).

    Steady state: N k_t/R (V − N k_e ω) = b ω + F_c sgn ω (the Stribeck excess has died out at these speeds).
    """
    N, kt, R = motor.gear_ratio, motor.torque_constant_N_m_A, motor.resistance_ohm
    volts = np.concatenate([np.linspace(1.0, 7.0, 7), -np.linspace(1.0, 7.0, 7)])
    drive = N * kt * np.abs(volts) / R - motor.coulomb_N_m
    omega = np.sign(volts) * np.maximum(drive, 0.0) / (N**2 * kt**2 / R + motor.viscous_N_m_s_rad)
    current = (volts - N * kt * omega) / R
    v_meas = np.round(volts + rng.normal(0, 0.003 * noise_scale, volts.size), 3)
    w_meas = omega + rng.normal(0, 0.01 * noise_scale, volts.size)
    w_meas[_outliers(rng, volts.size, 1)] *= 1.2  # a speed read before it had settled
    i_meas = np.round(current + rng.normal(0, 0.003 * noise_scale, volts.size), 3)
    return write_bench_csv(
        path,
        {"voltage": ("V", v_meas), "omega": ("rad/s", np.round(w_meas, 4)), "current": ("A", i_meas)},
        constants={"gear_ratio": ("1", N), "resistance": ("ohm", R)},
        comment=f"gearmotor constant of {motor.name}: steady unloaded speed at each voltage (section 4.2.2); synthetic",
    )


def synth_inductance(path: Path, *, rng: np.random.Generator, noise_scale: float, motor: GearMotor) -> Path:
    """Write ``inductance.csv`` (or ``inductance_<joint>.csv``): 5 V square wave through the motor and R1 = 47 Ω,
    V1 on an 8-bit scope (eq. 4.20).

    V1 follows the closed form of eq. 4.20 after each edge, from the value the previous half period left.
    """
    r1, rm, L = 47.0, motor.resistance_ohm, motor.inductance_H
    tau = L / (r1 + rm)
    dt = tau / 40.0
    half = round(6.0 * tau / dt)
    n = 6 * half
    t = np.arange(n) * dt
    level = np.where((np.arange(n) // half) % 2 == 0, 5.0, 0.0)
    level[: half // 4] = 0.0  # the record starts a little before the first rising edge
    gain = r1 / (r1 + rm)
    v1 = np.empty(n)
    y, t_edge, target = 0.0, 0.0, 0.0
    for k in range(n):
        if k == 0 or level[k] != level[k - 1]:
            y0 = v1[k - 1] if k else 0.0
            y, t_edge, target = y0, t[k], gain * level[k]
        v1[k] = target + (y - target) * math.exp(-(t[k] - t_edge) / tau)
    lsb = 12.0 / 256  # 8 bits over ±6 V
    v_in = np.round((level + rng.normal(0, 0.005 * noise_scale, n)) / lsb) * lsb
    v_r1 = v1 + rng.normal(0, 0.01 * noise_scale, n)
    v_r1[_outliers(rng, n, 3)] += 1.5  # switching spikes
    v_r1 = np.round(v_r1 / lsb) * lsb
    return write_bench_csv(
        path,
        {"time": ("s", t), "v_in": ("V", v_in), "v_r1": ("V", v_r1)},
        constants={"r1": ("ohm", r1), "motor_resistance": ("ohm", rm)},
        comment=f"inductance of {motor.name}: square wave into motor + R1, voltage across R1 (section 4.2.2, "
        "Fig. 4.4); synthetic",
    )


def synth_encoder(path: Path, *, rng: np.random.Generator, noise_scale: float, motor: GearMotor) -> Path:
    """Write ``encoder.csv`` (or ``encoder_<joint>.csv``): whole turns by hand and the counts read, with ±2 counts
    of hand positioning."""
    turns = np.array([1, 1, 2, 3, 5, -1, -2, 10, 4, -5], dtype=float)
    counts = np.round(turns * motor.encoder_counts_per_rev + rng.normal(0, 2.0 * noise_scale, turns.size))
    return write_bench_csv(
        path,
        {"turns": ("rev", turns), "counts": ("count", counts)},
        comment=f"encoder counts per revolution of {motor.name} (section 4.2.2); synthetic",
    )


def esc_truth(v: Vehicle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (time ``(n,)`` s, duty ``(n,)``, true speed ``(n, len(ESC_SUPPLIES_V))`` rad/s) of the ESC step test.

    The speed is the simulator's propeller ODE (:func:`~twisttilt.sysid.fits.simulate_esc`, RK4 at 0.5 ms)
    sampled at 200 Hz, one column per supply voltage; it does not depend on the noise, so callers may reuse it.
    """
    rotor = v.arms[0].rotor
    n_per = round(ESC_HOLD_S * ESC_SAMPLE_HZ)
    duty = np.repeat(np.asarray(ESC_DUTY_STEPS), n_per)
    t = np.arange(duty.size) / ESC_SAMPLE_HZ
    supplies = np.asarray(ESC_SUPPLIES_V)
    omega = simulate_esc(
        np.repeat(duty[:, None], supplies.size, axis=1),
        t,
        supply_V=supplies,
        motor=_bldc(v),
        drag_coefficient=rotor.drag_coefficient_N_m_s2,
        inertia_kg_m2=propeller_spin_inertia_kg_m2(rotor),
        omega0_rad_s=np.zeros(supplies.size),
        substep_s=5e-4,
    )
    return t, duty, omega


def synth_esc(
    v: Vehicle,
    out_dir: Path,
    *,
    rng: np.random.Generator,
    noise_scale: float,
    truth: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> list[Path]:
    """Write ``esc_<V>V.csv`` per supply voltage: duty steps and the tachometer speed (Fig. 4.6).

    The true speed is :func:`esc_truth` (or ``truth``, its earlier result for the same vehicle), measured
    with 1 rad/s noise (× ``noise_scale``), 1 rpm resolution and three missed-pulse readings per file.
    """
    t, duty, omega = esc_truth(v) if truth is None else truth
    rpm = 2 * math.pi / 60
    paths = []
    for j, vs in enumerate(ESC_SUPPLIES_V):
        w = omega[:, j] + rng.normal(0, 1.0 * noise_scale, t.size)
        w[_outliers(rng, t.size, 3)] *= 0.5  # a missed tachometer pulse halves one reading
        w = np.maximum(np.round(w / rpm) * rpm, 0.0)
        paths.append(
            write_bench_csv(
                out_dir / f"esc_{vs:.1f}V.csv",
                {"time": ("s", t), "duty": ("1", duty), "omega": ("rad/s", np.round(w, 3))},
                constants={"supply": ("V", float(vs))},
                comment=f"ESC duty steps at {vs:.1f} V supply (section 4.3.1, Fig. 4.6); synthetic",
            )
        )
    return paths


def synth_bench(
    out_dir: str | Path,
    *,
    vehicle: str | Path = "twist-tilt-quad",
    seed: int = 0,
    noise_scale: float = 1.0,
    friction: bool = True,
    single_arm: bool = True,
) -> SynthResult:
    """Write truth.toml and every bench file of section 4.2 to ``out_dir``; return what was written.

    The joint-friction and single-arm files come from :mod:`twisttilt.sysid.friction` and
    :mod:`twisttilt.sysid.validation` (``friction`` / ``single_arm`` switch them off, e.g. for fast tests).
    """
    if not (math.isfinite(noise_scale) and noise_scale >= 0):
        raise ValueError(f"noise scale must be a finite number ≥ 0, got {noise_scale}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    truth, targets = write_truth(vehicle, out_dir / "truth.toml", seed=seed)
    rng = np.random.default_rng(seed)
    files = [
        synth_thrust(truth, out_dir / "thrust.csv", rng=rng, noise_scale=noise_scale),
        synth_drag(truth, out_dir / "drag.csv", rng=rng, noise_scale=noise_scale, motor=_gear(truth, targets)),
    ]
    # One set of gearmotor files per joint motor (gearmotor_alpha.csv …), or the plain names for a shared one.
    for name, joints in targets.joint_motors:
        gear = _gear_named(truth, name)

        def file(fmt, joints=joints):
            return out_dir / (fmt.pattern if targets.shared else fmt.joint_file_name(joints[0]))

        files += [
            synth_gearmotor(file(GEARMOTOR), rng=rng, noise_scale=noise_scale, motor=gear),
            synth_inductance(file(INDUCTANCE), rng=rng, noise_scale=noise_scale, motor=gear),
            synth_encoder(file(ENCODER), rng=rng, noise_scale=noise_scale, motor=gear),
        ]
    files += synth_esc(truth, out_dir, rng=rng, noise_scale=noise_scale)
    if friction:
        from twisttilt.sysid.friction import synth_friction

        files += synth_friction(truth, out_dir, rng=rng, noise_scale=noise_scale, joint=FRICTION_JOINT)
    if single_arm:
        from twisttilt.sysid.validation import synth_single_arm

        files += synth_single_arm(truth, out_dir, rng=rng, noise_scale=noise_scale)
    return SynthResult(out_dir=out_dir, truth_path=out_dir / "truth.toml", truth=truth, files=tuple(files))
