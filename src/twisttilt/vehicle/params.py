"""Vehicle parameters: frozen, validated dataclasses built by :mod:`twisttilt.vehicle.loader`.

Geometry conventions (docs/conventions.md): arm ``i`` is mounted at azimuth ψ_i about z_B; its frame A_i has x
radially outward and z up; its origin is the rotor centre (the intersection of the joint axes), at
``distance_m`` along x_A and ``height_m`` along z_B. Each joint rotates about a principal axis of the frame
left by the joints before it; the rotor spins about the z axis of the frame after the last joint.

Each moving part is an :class:`Inertial` expressed in the frame *after* its own joint's rotation, with
origin at the rotor centre. Nothing here assumes four arms or two joints per arm.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from twisttilt.errors import InputError
from twisttilt.rotations import AXIS_INDEX, axis_rotation


class VehicleError(InputError):
    """A vehicle description is physically or structurally invalid."""


def _check(cond: bool, where: str, msg: str) -> None:
    if not cond:
        raise VehicleError(f"{where}: {msg}")


@dataclass(frozen=True, slots=True)
class Inertial:
    """Mass, centre of mass and principal inertia (about the CoM, along the frame's axes) of one part."""

    name: str
    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kg_m2: tuple[float, float, float]

    def __post_init__(self) -> None:
        _check(math.isfinite(self.mass_kg) and self.mass_kg >= 0, self.name, f"mass {self.mass_kg} kg < 0")
        _check(len(self.com_m) == 3 and all(map(math.isfinite, self.com_m)), self.name, "com_m needs 3 floats")
        ia, ib, ic = self.inertia_kg_m2
        _check(min(ia, ib, ic) >= 0, self.name, f"principal inertia {self.inertia_kg_m2} must be ≥ 0")
        # Any real body satisfies the triangle inequality; MuJoCo rejects tensors that do not.
        tol = 1e-12 + 1e-9 * (ia + ib + ic)
        _check(
            ia + ib >= ic - tol and ib + ic >= ia - tol and ia + ic >= ib - tol,
            self.name,
            f"principal inertia {self.inertia_kg_m2} kg·m² breaks the triangle inequality A + B ≥ C",
        )

    def inertia_about_origin_axis(self, axis: str) -> float:
        """Return the moment of inertia in kg·m² about the frame axis through its origin (parallel axis)."""
        k = AXIS_INDEX[axis]
        r2 = sum(c * c for j, c in enumerate(self.com_m) if j != k)
        return self.inertia_kg_m2[k] + self.mass_kg * r2


@dataclass(frozen=True, slots=True)
class GearMotor:
    """Brushed DC gearmotor driving a joint (eq. 4.10–4.16), friction and encoder on its output shaft."""

    name: str
    gear_ratio: float  # N = ω_in / ω_out
    torque_constant_N_m_A: float  # k_t = k_e (SI), motor side
    resistance_ohm: float
    inductance_H: float
    rotor_inertia_kg_m2: float  # J_in, motor side; reflected armature N² J_in
    viscous_N_m_s_rad: float  # b_out, output side
    coulomb_N_m: float  # output side
    stribeck_N_m: float  # breakaway excess over Coulomb, output side
    stribeck_velocity_rad_s: float
    encoder_counts_per_rev: int  # output-shaft counts per revolution
    supply_V: float  # the H-bridge rail (7.4 V)

    def __post_init__(self) -> None:
        for f in ("gear_ratio", "torque_constant_N_m_A", "resistance_ohm", "supply_V", "stribeck_velocity_rad_s"):
            _check(getattr(self, f) > 0, f"motor {self.name}", f"{f} must be > 0")
        for f in ("inductance_H", "rotor_inertia_kg_m2", "viscous_N_m_s_rad", "coulomb_N_m", "stribeck_N_m"):
            _check(getattr(self, f) >= 0, f"motor {self.name}", f"{f} must be ≥ 0")
        _check(self.encoder_counts_per_rev >= 1, f"motor {self.name}", "encoder counts must be ≥ 1")

    @property
    def armature_kg_m2(self) -> float:
        """Return the reflected rotor inertia N² J_in in kg·m² (output side)."""
        return self.gear_ratio**2 * self.rotor_inertia_kg_m2

    @property
    def torque_per_volt_N_m_V(self) -> float:
        """Return the stall torque per volt N k_t / R at the output (eq. 4.15 numerator)."""
        return self.gear_ratio * self.torque_constant_N_m_A / self.resistance_ohm

    @property
    def back_emf_damping_N_m_s_rad(self) -> float:
        """Return N² k_t k_e / R, the back-EMF damping at the output (eq. 4.15)."""
        return self.gear_ratio**2 * self.torque_constant_N_m_A**2 / self.resistance_ohm


@dataclass(frozen=True, slots=True)
class PropellerMotor:
    """Brushless DC propeller motor behind an ESC that sets the average voltage and cannot brake."""

    name: str
    kv_rpm_V: float
    resistance_ohm: float
    no_load_current_A: float
    rotor_inertia_kg_m2: float  # motor bell, spinning with the propeller
    current_limit_A: float

    def __post_init__(self) -> None:
        for f in ("kv_rpm_V", "resistance_ohm", "current_limit_A"):
            _check(getattr(self, f) > 0, f"motor {self.name}", f"{f} must be > 0")
        for f in ("no_load_current_A", "rotor_inertia_kg_m2"):
            _check(getattr(self, f) >= 0, f"motor {self.name}", f"{f} must be ≥ 0")

    @property
    def torque_constant_N_m_A(self) -> float:
        """Return k_t = k_e = 60 / (2π Kv) in N·m/A (= V·s/rad)."""
        return 60.0 / (2.0 * math.pi * self.kv_rpm_V)


@dataclass(frozen=True, slots=True)
class Supply:
    """Propeller supply: ideal tether or battery (open-circuit voltage falls linearly with charge)."""

    nominal_V: float
    internal_resistance_ohm: float
    capacity_Ah: float
    empty_V: float  # open-circuit voltage at zero state of charge

    def __post_init__(self) -> None:
        _check(self.nominal_V > 0 and self.capacity_Ah > 0, "supply", "voltage and capacity must be > 0")
        _check(0 < self.empty_V <= self.nominal_V, "supply", "empty voltage must be in (0, nominal]")
        _check(self.internal_resistance_ohm >= 0, "supply", "internal resistance must be ≥ 0")


@dataclass(frozen=True, slots=True)
class JointLoop:
    """The position loop of one joint (dissertation Table 5.2): a PID on the encoder angle whose output is volts.

    The loops run at 500 Hz on the vehicle's MyRIO, below the plant/controller interface (a command is a set of
    joint-angle set-points), so they are part of the vehicle's description, read from its file. SI units:
    ``kp_V_rad`` in V/rad, ``ki_V_rad_s`` in V/(rad·s), ``kd_V_s_rad`` in V·s/rad; ``integral_limit_V`` bounds
    the integral term in volts (a second anti-windup guard inside the rail); ``derivative_filter_s`` is the time
    constant of the first-order low-pass on the measured-angle derivative (0: the raw backward difference).
    """

    kp_V_rad: float
    ki_V_rad_s: float
    kd_V_s_rad: float
    integral_limit_V: float
    derivative_filter_s: float = 0.0

    def __post_init__(self) -> None:
        for f in ("kp_V_rad", "ki_V_rad_s", "kd_V_s_rad", "derivative_filter_s"):
            v = getattr(self, f)
            _check(math.isfinite(v) and v >= 0, "joint loop", f"{f} must be a finite number ≥ 0, got {v!r}")
        _check(self.integral_limit_V > 0, "joint loop", f"integral_limit_V must be > 0, got {self.integral_limit_V}")


@dataclass(frozen=True, slots=True)
class Joint:
    """One revolute joint of an arm's chain, the part it moves, its gearmotor and its position loop."""

    name: str
    axis: str
    lower_rad: float
    upper_rad: float
    link: Inertial
    motor: GearMotor | None = None
    loop: JointLoop | None = None

    def __post_init__(self) -> None:
        _check(self.axis in AXIS_INDEX, f"joint {self.name}", f"axis must be x, y or z, got {self.axis!r}")
        _check(self.lower_rad < self.upper_rad, f"joint {self.name}", "lower limit must be below upper limit")


@dataclass(frozen=True, slots=True)
class JointLoopGains:
    """PID gains of joint position loops (Table 5.2), as arrays broadcastable against the joint batch.

    ``kp`` in V/rad, ``ki`` in V/(rad·s), ``kd`` in V·s/rad. ``integral_limit_V`` bounds the integral term
    (in volts) as a second anti-windup guard. ``derivative_filter_s`` is the time constant of a first-order
    low-pass on the measured-angle derivative (0: the raw backward difference). Build them from the vehicle's
    joints with :meth:`of_joints`.
    """

    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    integral_limit_V: np.ndarray = np.inf  # type: ignore[assignment]
    derivative_filter_s: np.ndarray = 0.0  # type: ignore[assignment]

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "integral_limit_V", "derivative_filter_s"):
            a = np.asarray(getattr(self, name), dtype=float)
            if np.any(np.isnan(a)) or np.any(a < 0):
                raise ValueError(f"JointLoopGains.{name} must be non-negative, got {getattr(self, name)!r}")
            a = a.copy()
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @classmethod
    def of_joints(cls, joints, *, derivative_filter_s: float | None = None) -> JointLoopGains:
        """Return the loops of ``joints`` stacked: a :class:`Joint` gives 0-d arrays, nested sequences of joints
        (an arm's chain, the arms of a vehicle) arrays of the nesting's shape, e.g. ``(n_arms, n_joints)``.

        The gains are each joint's own :attr:`Joint.loop` (keyed by the joint's place in its chain, not by
        its name); ``derivative_filter_s`` replaces every loop's filter time constant when given (0: the raw
        derivative of the law as printed). A joint without a loop is a :class:`VehicleError`.
        """

        def each(js, f):
            if isinstance(js, Joint):
                _check(js.loop is not None, f"joint {js.name}", "has no position loop (Table 5.2) in the vehicle")
                return f(js.loop)
            return [each(j, f) for j in js]

        kp = np.array(each(joints, lambda lp: lp.kp_V_rad), dtype=float)
        if derivative_filter_s is None:
            filt = np.array(each(joints, lambda lp: lp.derivative_filter_s), dtype=float)
        else:
            filt = np.broadcast_to(np.asarray(derivative_filter_s, dtype=float), kp.shape)
        return cls(
            kp=kp, ki=np.array(each(joints, lambda lp: lp.ki_V_rad_s), dtype=float),
            kd=np.array(each(joints, lambda lp: lp.kd_V_s_rad), dtype=float),
            integral_limit_V=np.array(each(joints, lambda lp: lp.integral_limit_V), dtype=float),
            derivative_filter_s=filt,
        )


@dataclass(frozen=True, slots=True)
class Rotor:
    """Propeller: spin sense, aerodynamic coefficients (eq. 4.1–4.2) and its spinning part."""

    spin: int
    thrust_coefficient_N_s2: float
    drag_coefficient_N_m_s2: float
    max_speed_rad_s: float
    diameter_m: float
    link: Inertial
    motor: PropellerMotor | None = None

    def __post_init__(self) -> None:
        _check(self.spin in (-1, 1), "rotor", f"spin must be +1 (ccw) or -1 (cw), got {self.spin}")
        _check(self.thrust_coefficient_N_s2 > 0, "rotor", "thrust coefficient C_p must be > 0")
        _check(self.drag_coefficient_N_m_s2 >= 0, "rotor", "drag coefficient C_tau must be ≥ 0")
        _check(self.max_speed_rad_s > 0, "rotor", "max speed must be > 0")


@dataclass(frozen=True, slots=True)
class Arm:
    """One arm: mount pose on the body, joint chain (tuple, any length) and rotor."""

    name: str
    azimuth_rad: float
    distance_m: float
    height_m: float
    joints: tuple[Joint, ...]
    rotor: Rotor

    def __post_init__(self) -> None:
        _check(self.distance_m > 0, f"arm {self.name}", "distance must be > 0")
        names = [j.name for j in self.joints]
        _check(len(set(names)) == len(names), f"arm {self.name}", f"joint names repeat: {names}")

    @property
    def R_BA(self) -> np.ndarray:
        """Return the ``(3, 3)`` rotation from arm frame A to body frame B (about z_B by ψ)."""
        return axis_rotation("z", self.azimuth_rad)

    @property
    def p_BA_m(self) -> np.ndarray:
        """Return the ``(3,)`` position in m of the rotor centre (arm frame origin) in B."""
        return self.R_BA @ np.array([self.distance_m, 0.0, 0.0]) + np.array([0.0, 0.0, self.height_m])

    @property
    def joint_axes(self) -> tuple[str, ...]:
        return tuple(j.axis for j in self.joints)


@dataclass(frozen=True, slots=True)
class PointMass:
    """A part fixed to the body whose inertia is already lumped into the body's (e.g. the MyRIO).

    One switch, under one name, says whether a model puts these masses at ``position_m`` (``offset_masses=True``)
    or at the B origin (``False``): :func:`lumped_mass_properties`, the design model (``design_plant``,
    ``RunConfig.offset_masses``), the multibody model (``Effects.offset_masses``, ``MultibodyOptions``) and the
    controller's own model (``controller_model`` and ``controller_params``, ``offset_masses=...``).
    Its default differs by model, because each default is what that model has always flown:
    the design model **centred** (False: Gerber's design model has the centre of mass at B), the multibody model
    **off centre** (True: the vehicle as built), the controller's model **centred** (False: it never knows the
    MyRIO offset, which is what the integrators of section 6.3 cancel).
    """

    name: str
    mass_kg: float
    position_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        _check(self.mass_kg >= 0, self.name, "mass must be ≥ 0")


@dataclass(frozen=True, slots=True)
class CollisionGeometry:
    """The vehicle's massless collision shapes (for the multibody model's platform and enclosure contacts), in m.

    A box of half sizes ``frame_half_size_m`` for the centre frame; per arm a capsule of ``arm_tube_radius_m``
    from the box out to ``arm_tube_clearance_m`` (plus its radius) before the rotor centre; per propeller a disc
    of the rotor's diameter and ``propeller_disc_half_height_m``.
    """

    frame_half_size_m: tuple[float, float, float]
    arm_tube_radius_m: float
    arm_tube_clearance_m: float
    propeller_disc_half_height_m: float

    def __post_init__(self) -> None:
        _check(len(self.frame_half_size_m) == 3 and min(self.frame_half_size_m) > 0, "collision",
               f"frame_half_size_m needs 3 sizes > 0, got {self.frame_half_size_m!r}")
        _check(self.arm_tube_radius_m > 0 and self.propeller_disc_half_height_m > 0, "collision",
               "the arm tube radius and the propeller disc half height must be > 0")
        _check(self.arm_tube_clearance_m >= 0, "collision", "the arm tube clearance must be ≥ 0")


@dataclass(frozen=True, slots=True)
class PoseSensor:
    """One pose sensor (a Crazyflie with a Lighthouse deck) rigidly mounted with the axes of B at ``mount_B_m``."""

    name: str
    mount_B_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        _check(len(self.mount_B_m) == 3 and all(map(math.isfinite, self.mount_B_m)), f"sensor {self.name}",
               f"mount_B_m needs 3 finite numbers in m, got {self.mount_B_m!r}")


@dataclass(frozen=True, slots=True)
class PoseSensorSuite:
    """The pose sensors of a vehicle and their link to the MyRIO, as their file gives them (SI units).

    ``rate_hz`` is the link's sample rate, ``latency_ticks`` its delay in those ticks; the dropout model is a
    Bernoulli loss per sample plus Gilbert–Elliott bursts (enter/leave probabilities per tick); the noise is
    white, one standard deviation per signal. :class:`twisttilt.models.sensors.SensorParams` takes its
    defaults from the shipped suite. ``provenance`` maps each dotted key of the file to its source.
    """

    name: str
    sensors: tuple[PoseSensor, ...]
    rate_hz: int
    latency_ticks: int
    dropout_probability: float
    burst_enter_probability: float
    burst_leave_probability: float
    position_noise_std_m: float
    attitude_noise_std_rad: float
    velocity_noise_std_m_s: float
    gyro_noise_std_rad_s: float
    provenance: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)
    source: str = field(default="<memory>", compare=False)

    def __post_init__(self) -> None:
        _check(len(self.sensors) >= 1, self.name, "a pose-sensor suite needs at least one sensor")
        names = [s.name for s in self.sensors]
        _check(len(set(names)) == len(names), self.name, f"sensor names repeat: {names}")
        _check(self.rate_hz >= 1 and self.latency_ticks >= 0, self.name, "rate must be ≥ 1 Hz, latency ≥ 0 ticks")

    @property
    def mount_B_m(self) -> tuple[tuple[float, float, float], ...]:
        """Return the ``n_sensors`` mount positions in B, in m (the one value the sensor model and the multibody
        model's sensor sites both use)."""
        return tuple(s.mount_B_m for s in self.sensors)


@dataclass(frozen=True, slots=True)
class Vehicle:
    """A whole vehicle; ``provenance`` maps each dotted parameter key to its source text."""

    name: str
    body: Inertial
    offset_masses: tuple[PointMass, ...]
    arms: tuple[Arm, ...]
    gravity_m_s2: float
    supply: Supply | None = None
    collision: CollisionGeometry | None = None  # the multibody model needs it; the design model does not
    pose_sensors: PoseSensorSuite | None = None  # likewise (the file names its suite)
    # which hardware the multibody plant models by default: "ideal" (none of section 6.7's flaws) or a hardware
    # set of twisttilt.models.hardware ("dissertation-2022"); the vehicle file's key ``hardware``
    hardware: str = "ideal"
    provenance: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)
    source: str = field(default="<memory>", compare=False)

    def __post_init__(self) -> None:
        _check(len(self.arms) >= 1, self.name, "a vehicle needs at least one arm")
        _check(self.gravity_m_s2 > 0, self.name, "gravity must be > 0")
        names = [a.name for a in self.arms]
        _check(len(set(names)) == len(names), self.name, f"arm names repeat: {names}")

    @property
    def n_arms(self) -> int:
        return len(self.arms)

    @property
    def mass_kg(self) -> float:
        """Return the total mass in kg (body, offset masses, every moving part)."""
        m = self.body.mass_kg + sum(p.mass_kg for p in self.offset_masses)
        for arm in self.arms:
            m += sum(j.link.mass_kg for j in arm.joints) + arm.rotor.link.mass_kg
        return m

    def arrays(self) -> ArmArrays:
        """Return the per-arm geometry and rotor coefficients stacked as arrays."""
        return ArmArrays.from_vehicle(self)


@dataclass(frozen=True, slots=True)
class ArmArrays:
    """Per-arm quantities stacked along a leading ``n_arms`` axis, for vectorised kinematics."""

    R_BA: np.ndarray  # (n, 3, 3)
    p_BA_m: np.ndarray  # (n, 3) rotor centres in B
    spin: np.ndarray  # (n,) +1 ccw, -1 cw
    thrust_coefficient_N_s2: np.ndarray  # (n,)
    drag_coefficient_N_m_s2: np.ndarray  # (n,)
    max_speed_rad_s: np.ndarray  # (n,)
    joint_axes: tuple[str, ...]  # common chain, e.g. ('x', 'y')
    lower_rad: np.ndarray  # (n, n_joints)
    upper_rad: np.ndarray  # (n, n_joints)

    @classmethod
    def from_vehicle(cls, v: Vehicle) -> ArmArrays:
        chains = {a.joint_axes for a in v.arms}
        _check(len(chains) == 1, v.name, f"vectorised kinematics need one joint chain for all arms, got {chains}")
        return cls(
            R_BA=np.stack([a.R_BA for a in v.arms]),
            p_BA_m=np.stack([a.p_BA_m for a in v.arms]),
            spin=np.array([a.rotor.spin for a in v.arms], dtype=float),
            thrust_coefficient_N_s2=np.array([a.rotor.thrust_coefficient_N_s2 for a in v.arms]),
            drag_coefficient_N_m_s2=np.array([a.rotor.drag_coefficient_N_m_s2 for a in v.arms]),
            max_speed_rad_s=np.array([a.rotor.max_speed_rad_s for a in v.arms]),
            joint_axes=next(iter(chains)),
            lower_rad=np.array([[j.lower_rad for j in a.joints] for a in v.arms]).reshape(v.n_arms, -1),
            upper_rad=np.array([[j.upper_rad for j in a.joints] for a in v.arms]).reshape(v.n_arms, -1),
        )


@dataclass(frozen=True, slots=True)
class MassProperties:
    """Lumped rigid-body mass properties of the design model (eq. 4.5–4.6), expressed in B."""

    mass_kg: float
    com_B_m: np.ndarray  # (3,) centre of mass relative to the B origin
    inertia_com_B_kg_m2: np.ndarray  # (3, 3) about the CoM
    inertia_origin_B_kg_m2: np.ndarray  # (3, 3) about the B origin


def _inertia_tensor_in_B(link: Inertial, R_B: np.ndarray, p_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (CoM position in B, inertia about that CoM in B) of ``link`` posed by (R_B, p_B)."""
    c = p_B + R_B @ np.asarray(link.com_m)
    inertia = R_B @ np.diag(link.inertia_kg_m2) @ R_B.T
    return c, inertia


def lumped_mass_properties(
    vehicle: Vehicle, *, joint_angles_rad: np.ndarray | None = None, offset_masses: bool = True
) -> MassProperties:
    """Return the lumped mass properties with every joint at ``joint_angles_rad`` (default 0).

    Offset masses (the MyRIO) contribute mass at their position but no inertia: Table 2.1 lumps the
    MyRIO's inertia into the body's. With ``offset_masses=False`` they are placed at the B origin
    (the "no MyRIO offset" ablation and the controller's own model); see :class:`PointMass` for the switch.
    """
    parts: list[tuple[float, np.ndarray, np.ndarray]] = []
    body = vehicle.body
    parts.append((body.mass_kg, np.asarray(body.com_m, float), np.diag(body.inertia_kg_m2)))
    for pm in vehicle.offset_masses:
        pos = np.asarray(pm.position_m, float) if offset_masses else np.zeros(3)
        parts.append((pm.mass_kg, pos, np.zeros((3, 3))))
    for i, arm in enumerate(vehicle.arms):
        R = arm.R_BA
        p = arm.p_BA_m
        for k, joint in enumerate(arm.joints):
            angle = 0.0 if joint_angles_rad is None else float(joint_angles_rad[i][k])
            R = R @ axis_rotation(joint.axis, angle)
            c, inertia = _inertia_tensor_in_B(joint.link, R, p)
            parts.append((joint.link.mass_kg, c, inertia))
        c, inertia = _inertia_tensor_in_B(arm.rotor.link, R, p)
        parts.append((arm.rotor.link.mass_kg, c, inertia))

    m = sum(pm for pm, _, _ in parts)
    com = sum(pm * c for pm, c, _ in parts) / m

    def about(point: np.ndarray) -> np.ndarray:
        total = np.zeros((3, 3))
        for pm, c, inertia in parts:
            r = c - point
            total += inertia + pm * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
        return total

    return MassProperties(
        mass_kg=m, com_B_m=com, inertia_com_B_kg_m2=about(com), inertia_origin_B_kg_m2=about(np.zeros(3))
    )


def multibody_gaps(vehicle: Vehicle) -> tuple[str, ...]:
    """Return what ``vehicle`` lacks for the multibody model (empty when nothing): each a phrase naming the file's
    part — a gearmotor and a position loop (Table 5.2) for every joint, a propeller motor for every rotor, the
    ``[supply]`` and ``[collision]`` tables. The design model needs none of them."""
    gaps = []
    for arm in vehicle.arms:
        for joint in arm.joints:
            if joint.motor is None:
                gaps.append(f"arm {arm.name} joint {joint.name}: no gearmotor ('motor = …' naming a [motors] entry)")
            if joint.loop is None:
                gaps.append(f"arm {arm.name} joint {joint.name}: no position loop (a 'loop' table, Table 5.2)")
        if arm.rotor.motor is None:
            gaps.append(f"arm {arm.name} rotor: no propeller motor ('motor = …' naming a bldc [motors] entry)")
    if vehicle.supply is None:
        gaps.append("no [supply] table (the ESCs' supply: nominal_V, empty_V, …)")
    if vehicle.collision is None:
        gaps.append("no [collision] table (the contact geometry)")
    return tuple(gaps)


def require_multibody(vehicle: Vehicle) -> None:
    """Raise :class:`VehicleError` naming ``vehicle``'s file and every gap of :func:`multibody_gaps`, if any: a run
    on the multibody model checks this before anything is built or written."""
    gaps = multibody_gaps(vehicle)
    if gaps:
        shown = "; ".join(gaps[:4]) + (f"; and {len(gaps) - 4} more" if len(gaps) > 4 else "")
        raise VehicleError(f"{vehicle.source}: vehicle {vehicle.name!r} cannot fly on the multibody model: {shown} "
                           "(--fidelity design needs none of these)")
