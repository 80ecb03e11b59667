"""The multibody model (docs/models.md): a MuJoCo model generated with ``mujoco.MjSpec`` from a Vehicle.

Nothing here is typed twice: every mass, inertia, motor constant and joint limit comes from the
:class:`~twisttilt.vehicle.params.Vehicle`; nothing assumes four arms or two joints per arm.

Tree (names in quotes)::

    world
    └── "frame"          free joint "root" (none on the single-arm bench); inertial = vehicle.body
        ├── "<offset mass>"   e.g. "myrio": jointless child, mass at its position, zero inertia (see below)
        └── per arm, for each joint of its chain, nested:
            "<arm>_<joint>"   hinge about its principal axis, at the rotor centre (arm.p_BA_m, arm.R_BA)
            └── "<arm>_propeller"   hinge "<arm>_spin" about spin·z (qvel > 0 when spinning the right way)

Modelling choices (all stated once here):

* **Inertials are explicit** (``inertiafromgeom`` off, every body ``explicitinertial``): geoms are massless, so
  the compiled mass properties are exactly the vehicle file's. Each moving part's
  :class:`~twisttilt.vehicle.params.Inertial` is expressed in the frame after its own joint's rotation with
  origin at the rotor centre, which is exactly the frame of the body its joint moves, so ``ipos = com_m`` and
  ``diaginertia = inertia_kg_m2`` with identity ``iquat``.
* **MyRIO (offset masses).** Table 2.1 lumps the MyRIO's inertia into the body's, so an offset mass is a
  jointless child body of the frame with its mass at ``position_m`` (or at B when ``offset_masses=False``) and
  *zero* rotational inertia. MuJoCo accepts a zero inertia on a body without joints: it only enters the
  composite rigid body of the frame, whose inertia is positive. The whole-body mass properties then equal
  :func:`~twisttilt.vehicle.params.lumped_mass_properties` exactly.
* **Motor bell.** The BLDC rotor (``PropellerMotor.rotor_inertia_kg_m2`` = J_bell) spins with the propeller,
  so it belongs to the spinning body, not to the joint armature: MuJoCo's armature has no gyroscopic
  (velocity-product) terms, the bell's angular momentum would then not precess. The bell is modelled as a thin
  disc at the propeller's centre of mass: J_bell about the spin axis and J_bell/2 about each diameter. The
  spinning inertia is then ``I_z = I_prop,z + J_bell`` (244.9 + 100 kg·mm² in the shipped file), and a thin disc
  keeps the triangle inequality of the propeller's tensor. This adds inertia without mass to the vehicle: the
  whole-body inertia is ``lumped_mass_properties`` plus ``Σ R_i diag(J/2, J/2, J) R_iᵀ``
  (:func:`bell_inertia_tensors_B`); mass and centre of mass are unchanged.
* **Gearmotors** (eq. 4.10–4.16) are ``general`` actuators on the joints, ``ctrl`` in volts (±supply_V):
  gain ``N k_t / R``, velocity bias ``−N² k_t k_e / R`` (back-EMF), joint ``armature = N² J_in``,
  ``damping = b_out`` and ``frictionloss`` = Coulomb friction when ``options.friction``. With
  ``options.inductance`` the voltage passes a first-order filter ``τ = L / R`` (``dyntype`` filterexact, but
  ``filter`` under RK4, see :func:`inductance_dyntype`):
  this lags the applied voltage, not the back-EMF term, which is exact only for τ much shorter than the
  mechanical time constant (true here: 0.55 ms against ~15 ms). The Stribeck excess is not native; it belongs
  to the Python-side joint model (MuJoCo's ``dcmotor`` actuator with LuGre friction would be the native
  alternative).
* **Propeller motor + ESC**: a ``general`` actuator on the spin joint, ``ctrl`` = average motor voltage
  (duty × supply) in [0, 1.1 · supply.nominal_V]; gain ``k_t / R``, velocity bias ``−k_t² / R``, force clamped to
  ``[0, k_t · current_limit]``: the ESC cannot brake and limits the current. The no-load loss is a Coulomb
  ``frictionloss = k_t · I_0`` on the spin joint (with ``options.friction``).
* **Thrust and drag**: a site actuator per rotor on the rotor site (z = thrust direction t) with
  ``gear = (0, 0, 1, 0, 0, −spin · C_τ / C_p)``: ``ctrl = C_p ω²`` (N) gives the thrust ``C_p ω² t`` and the drag
  torque ``−spin · C_τ ω² t`` on the propeller; its reaction reaches the body through the motor. MuJoCo has no
  native ω² force, so the simulation loop writes this control from the spin joint's speed
  (:func:`set_thrust_from_spin`, or at a slower rate from its own ESC model).
* **Collision geoms** are few and massless, sized by the vehicle file's ``[collision]`` table
  (:class:`~twisttilt.vehicle.params.CollisionGeometry`): a box for the centre frame, a capsule along each arm
  tube out to the rotor housing, and a thin disc per propeller (on the last joint body, so it does not spin).
  Vehicle geoms have ``contype = 0``: they never touch each other. The platform (``contype``
  :data:`PLATFORM_BIT`) touches only the frame box and arm tubes, the enclosure (``contype``
  :data:`ENCLOSURE_BIT`, five inward-facing planes) every vehicle collision geom.
* **Platform and enclosure** sizes are data, in the shipped laboratory file (:data:`LAB_PATH`).
* **Enclosure** (section 6.2): the dissertation's enclosure lets the copter *move* 12 cm in ±x and ±y and 1 m
  in z before a physical limit is hit. A 1.8 m vehicle cannot sit between walls 0.24 m apart, so the walls are
  placed where the vehicle's collision geometry, at its initial pose and zero joint angles, touches them after
  B has travelled 0.12 m in ±x/±y, and the ceiling where it touches after 1 m of climb.
* **Payloads** (a scenario's ``[[payloads]]``, :class:`~twisttilt.models.environment.Payload`): a jointless child
  body "payload<k>" of the frame at the payload's position, compiled with zero mass and inertia (as the offset
  masses, it only enters the frame's composite body). The plant sets its mass and inertia at the event and runs
  ``mj_setConst``, so the derived constants (subtree masses, inverse weights, mean inertia) are those of a model
  compiled with the payload on. Without payloads there is no such body.
* **Fixed arms** (an empty joint chain): the rotor hangs on a massless jointless mount body at the rotor centre.
* **Pose sensors** (section 6.1, Fig. 2.7): a site per sensor of the vehicle's suite (:func:`pose_sensor_suite`;
  the shipped vehicle names ``vehicle/data/sensors/crazyflie-lighthouse.toml``: two Crazyflies on opposite
  connector plates), at the mounts the sensor model uses too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from twisttilt.files import TableReader, read_toml
from twisttilt.models import INTEGRATORS
from twisttilt.rotations import axis_rotation, mat2quat_wxyz
from twisttilt.vehicle.params import CollisionGeometry, PoseSensorSuite, Vehicle

PLATFORM_BIT = 2
"""``contype`` of the takeoff platform; in the ``conaffinity`` of the frame geoms."""
ENCLOSURE_BIT = 4
"""``contype`` of the enclosure walls and ceiling; in the ``conaffinity`` of every vehicle collision geom."""

LAB_PATH = Path(str(resources.files("twisttilt.models.multibody") / "data" / "lab.toml"))
"""The shipped laboratory file: the takeoff platform and the enclosure (section 6.2), ``{value, source}``."""


class LabFileError(ValueError):
    """A laboratory file cannot be read: names the file, the key and what was expected."""


@dataclass(frozen=True, slots=True)
class Lab:
    """What the multibody model puts around the vehicle when asked: the takeoff platform and the enclosure, in m.

    The enclosure lets B travel ``enclosure_travel_xy_m`` in ±x and ±y and ``enclosure_travel_z_m`` in +z
    before the vehicle's collision geometry touches a wall or the ceiling (module docstring).
    """

    platform_half_size_m: tuple[float, float, float]
    enclosure_travel_xy_m: float
    enclosure_travel_z_m: float
    provenance: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)


def load_lab(path: str | Path = LAB_PATH) -> Lab:
    """Return the :class:`Lab` of a laboratory file (default: the shipped one); errors name the file and key."""
    doc = read_toml(path, kind="laboratory", error=LabFileError)
    r = TableReader(path, error=LabFileError)
    r.only(doc, {"schema", "name", "description", "platform", "enclosure"}, "")
    pt, et = r.table(doc, "platform", ""), r.table(doc, "enclosure", "")
    r.only(pt, {"half_size_m"}, "platform.")
    r.only(et, {"travel_xy_m", "travel_z_m"}, "enclosure.")
    return Lab(
        platform_half_size_m=r.number(pt, "half_size_m", "platform.", size=3, lo=0, lo_open=True, hi=100, unit="m"),
        enclosure_travel_xy_m=r.number(et, "travel_xy_m", "enclosure.", lo=0, lo_open=True, hi=100, unit="m"),
        enclosure_travel_z_m=r.number(et, "travel_z_m", "enclosure.", lo=0, lo_open=True, hi=100, unit="m"),
        provenance=dict(r.provenance),
    )


LAB = load_lab()
"""The shipped laboratory (:data:`LAB_PATH`), which the model builds its platform and enclosure from."""
ENCLOSURE_TRAVEL_XY_M = LAB.enclosure_travel_xy_m
"""Travel of B in ±x and ±y before the enclosure is touched (dissertation section 6.2)."""
ENCLOSURE_TRAVEL_Z_M = LAB.enclosure_travel_z_m
"""Climb of B before the ceiling is touched (dissertation section 6.2)."""
RK4_FILTER_MAX_STEP_PER_TAU = 2.5
"""Under RK4 the inductance lag uses ``filter`` while timestep ≤ this × τ (RK4's real stability limit is 2.78)."""
ENCLOSURE_LABELS = ("x+", "x-", "y+", "y-", "z")
"""Names of the enclosure geoms' sides, in the order of :attr:`ModelIndex.enclosure_geoms`."""

_ENCLOSURE_NORMALS = {"x+": (1, 0, 0), "x-": (-1, 0, 0), "y+": (0, 1, 0), "y-": (0, -1, 0), "z": (0, 0, 1)}

# The names live in twisttilt.models (light, for the command line); MuJoCo spells each enum mjINT_<NAME>.
_INTEGRATORS = {name: getattr(mujoco.mjtIntegrator, f"mjINT_{name.upper()}") for name in INTEGRATORS}
_HINGE = mujoco.mjtJoint.mjJNT_HINGE
_UNIT_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True, slots=True)
class MultibodyOptions:
    """Feature switches of the multibody model (ablations and test set-ups)."""

    timestep_s: float = 0.001
    integrator: str = "RK4"  # RK4 at 1 ms (tests/physics/test_multibody_physics.py); see RunConfig.integrator
    gravity: bool = True
    offset_masses: bool = True  # MyRIO off centre; False puts its mass at the body origin
    friction: bool = True  # joint damping b_out and Coulomb frictionloss (gearmotors and BLDC no-load loss)
    inductance: bool = True  # gearmotor voltage lag τ = L/R as actuator dynamics (see inductance_dyntype)
    spinning_propellers: bool = True  # False: propellers welded to the last joint body (no gyroscopic coupling)
    platform: bool = False  # takeoff platform under the frame; contact with the frame only
    enclosure: bool = False  # safety enclosure (travel limits ±0.12 m in x, y and 1 m up); contact = failure
    single_arm: bool = False  # bench (Fig. 4.5): only the first arm, its housing fixed to the world
    initial_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # where B starts
    # one massless welded body per scenario payload, at its position in B (m); its mass is set at the event
    payload_positions_m: tuple[tuple[float, float, float], ...] = ()
    # Hardware effects (twisttilt.models.hardware): a compliant hinge at each arm root, (radius of the root from B
    # m, stiffness N·m/rad, damping N·m·s/rad), None: rigid; each joint's gearhead dead band (full width rad, per
    # joint of the chain), None: none; the joint wires' range ± rad about zero, None: no wires (or slip rings).
    frame_flex: tuple[float, float, float] | None = None
    backlash_rad: tuple[float, ...] | None = None
    wire_range_rad: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timestep_s) and self.timestep_s > 0):
            raise ValueError(f"timestep_s must be > 0, got {self.timestep_s}")
        if self.integrator not in _INTEGRATORS:
            raise ValueError(f"integrator must be one of {sorted(_INTEGRATORS)}, got {self.integrator!r}")
        if len(self.initial_position_m) != 3:
            raise ValueError(f"initial_position_m needs 3 floats, got {self.initial_position_m!r}")


@dataclass(frozen=True, slots=True, eq=False)
class ModelIndex:
    """Addresses into ``MjModel`` / ``MjData`` that the simulation loop needs; -1 marks "absent".

    Arrays over joints have shape ``(n_arms, n_joints)`` with ``n_joints`` the longest chain (shorter chains
    padded with -1).
    """

    free_qpos: np.ndarray | None  # (7,) position (3) and quaternion w-first (4) of B; None on the bench
    free_qvel: np.ndarray | None  # (6,) linear velocity in W (3) and angular velocity in B (3)
    joint_qpos: np.ndarray  # (n_arms, n_joints)
    joint_qvel: np.ndarray  # (n_arms, n_joints)
    joint_ids: np.ndarray  # (n_arms, n_joints) MuJoCo joint ids
    prop_qpos: np.ndarray  # (n_arms,) -1 when the propellers do not spin
    prop_qvel: np.ndarray  # (n_arms,)
    joint_actuator: np.ndarray  # (n_arms, n_joints) gearmotors, ctrl = volts
    prop_actuator: np.ndarray  # (n_arms,) BLDC + ESC, ctrl = average motor volts (duty × supply)
    thrust_actuator: np.ndarray  # (n_arms,) site actuators, ctrl = C_p ω² in N
    thrust_site: np.ndarray  # (n_arms,) site ids, z axis = thrust direction t
    sensor_sites: np.ndarray  # (2,) pose-sensor site ids on the connector plates
    origin_site: int  # site at B
    frame_body: int
    offset_mass_bodies: np.ndarray  # (n_offset_masses,)
    joint_bodies: np.ndarray  # (n_arms, n_joints) the body each joint moves
    prop_body: np.ndarray  # (n_arms,) propeller bodies (welded when not spinning)
    vehicle_geoms: np.ndarray  # collision geoms of the vehicle
    enclosure_geoms: np.ndarray  # (5,) in the order of ENCLOSURE_LABELS; empty without enclosure
    enclosure_sensordata: np.ndarray  # (5,) sensordata addresses of the sides' contact counts; empty without
    platform_geom: int  # -1 without platform
    spin: np.ndarray  # (n_arms,) +1 ccw, -1 cw
    thrust_coefficient_N_s2: np.ndarray  # (n_arms,) C_p, for set_thrust_from_spin
    payload_bodies: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))  # (n_payloads,)
    # hardware effects: each arm root's flex hinge (n_arms,) and each joint's backlash hinge (n_arms, n_joints)
    # qpos addresses, -1 where absent
    flex_qpos: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    play_qpos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=np.intp))

    @property
    def n_arms(self) -> int:
        return int(self.spin.shape[0])


# ---------------------------------------------------------------------------------------------- geometry


def _support_box(center: np.ndarray, half: np.ndarray) -> Callable[[np.ndarray], float]:
    return lambda u: float(center @ u + np.abs(u) @ half)


def _support_capsule(a: np.ndarray, b: np.ndarray, r: float) -> Callable[[np.ndarray], float]:
    return lambda u: float(max(a @ u, b @ u) + r)


def _support_disc(center: np.ndarray, normal: np.ndarray, r: float, h: float) -> Callable[[np.ndarray], float]:
    def f(u: np.ndarray) -> float:
        un = float(normal @ u)
        return float(center @ u + r * math.sqrt(max(0.0, 1.0 - un * un)) + h * abs(un))

    return f


def bell_inertia_B(vehicle: Vehicle, arm_index: int) -> np.ndarray:
    """Return the ``(3,)`` principal inertia (kg·m²) the motor bell adds to the propeller (thin disc)."""
    motor = vehicle.arms[arm_index].rotor.motor
    j = 0.0 if motor is None else motor.rotor_inertia_kg_m2
    return np.array([0.5 * j, 0.5 * j, j])


def bell_inertia_tensors_B(vehicle: Vehicle, joint_angles_rad: np.ndarray | None = None) -> np.ndarray:
    """Return the ``(3, 3)`` sum in B of the bell inertias the multibody model adds (about each rotor)."""
    total = np.zeros((3, 3))
    for i, arm in enumerate(vehicle.arms):
        R = arm.R_BA
        for k, joint in enumerate(arm.joints):
            R = R @ axis_rotation(joint.axis, 0.0 if joint_angles_rad is None else joint_angles_rad[i][k])
        total += R @ np.diag(bell_inertia_B(vehicle, i)) @ R.T
    return total


# ---------------------------------------------------------------------------------------------- builder


def _name(*parts: str) -> str:
    return "_".join(parts)


def _add_gearmotor(spec: mujoco.MjSpec, joint_name: str, motor, options: MultibodyOptions) -> None:
    act = spec.add_actuator(name=_name(joint_name, "motor"), target=joint_name,
                            trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    act.gainprm[0] = motor.torque_per_volt_N_m_V
    act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    act.biasprm[2] = -motor.back_emf_damping_N_m_s_rad
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.ctrlrange = [-motor.supply_V, motor.supply_V]
    tau = motor.inductance_H / motor.resistance_ohm
    if options.inductance and tau > 0:
        act.dyntype = inductance_dyntype(options, tau)
        act.dynprm[0] = tau
    else:
        act.dyntype = mujoco.mjtDyn.mjDYN_NONE


def inductance_dyntype(options: MultibodyOptions, tau_s: float) -> mujoco.mjtDyn:
    """Return the activation dynamics of the gearmotor voltage lag ``τ = L / R`` for these options.

    ``filterexact`` is exact under Euler and the implicit integrators. Under RK4 MuJoCo applies the exact
    update to the Runge-Kutta average of the stage derivatives, which is not consistent: at h/τ = 1.8 (1 ms,
    0.55 ms) the lag becomes about three times longer and the error shrinks only at first order (measured in
    tests/physics/test_multibody_physics.py). RK4 integrates the plain ``filter`` at fourth order and stably for
    h/τ < 2.78, so RK4 gets ``filter`` while h ≤ 2.5 τ and ``filterexact`` (stable, lag below one step) beyond.
    """
    if options.integrator == "RK4" and options.timestep_s <= RK4_FILTER_MAX_STEP_PER_TAU * tau_s:
        return mujoco.mjtDyn.mjDYN_FILTER
    return mujoco.mjtDyn.mjDYN_FILTEREXACT


def _add_bldc(spec: mujoco.MjSpec, joint_name: str, motor, vehicle: Vehicle) -> None:
    kt = motor.torque_constant_N_m_A
    act = spec.add_actuator(name=_name(joint_name.removesuffix("_spin"), "esc"), target=joint_name,
                            trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    act.gainprm[0] = kt / motor.resistance_ohm
    act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    act.biasprm[2] = -kt * kt / motor.resistance_ohm
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = [0.0, kt * motor.current_limit_A]
    if vehicle.supply is not None:
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [0.0, 1.1 * vehicle.supply.nominal_V]
    else:
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE


def _vehicle_geom(body, *, platform: bool, **kw) -> None:
    aff = ENCLOSURE_BIT | (PLATFORM_BIT if platform else 0)
    body.add_geom(contype=0, conaffinity=aff, group=0, **kw)


def collision_geometry(vehicle: Vehicle) -> CollisionGeometry:
    """Return the vehicle's collision geometry (its file's ``[collision]`` table); without one it is an error."""
    if vehicle.collision is None:
        raise ValueError(f"vehicle {vehicle.name} ({vehicle.source}) has no [collision] table: the multibody model "
                         "needs the frame box, arm tube and propeller disc sizes")
    return vehicle.collision


def pose_sensor_suite(vehicle: Vehicle) -> PoseSensorSuite:
    """Return the vehicle's pose sensors (its file's ``pose_sensors`` suite); without them it is an error."""
    if vehicle.pose_sensors is None:
        raise ValueError(f"vehicle {vehicle.name} ({vehicle.source}) names no pose_sensors suite: the multibody "
                         "model needs the sensors' mounts, noise and latency")
    return vehicle.pose_sensors


def build_spec(vehicle: Vehicle, options: MultibodyOptions = MultibodyOptions()) -> mujoco.MjSpec:
    """Return the ``MjSpec`` of the multibody model of ``vehicle`` (see the module docstring)."""
    spec = mujoco.MjSpec()
    spec.modelname = vehicle.name
    spec.compiler.degree = False
    spec.compiler.autolimits = False
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.timestep = options.timestep_s
    spec.option.integrator = _INTEGRATORS[options.integrator]
    spec.option.gravity = [0.0, 0.0, -vehicle.gravity_m_s2 if options.gravity else 0.0]

    p0 = np.asarray(options.initial_position_m, dtype=float)
    arms = vehicle.arms[:1] if options.single_arm else vehicle.arms
    body = vehicle.body
    frame = spec.worldbody.add_body(
        name="frame", pos=p0.tolist(), explicitinertial=True, mass=body.mass_kg, ipos=list(body.com_m),
        inertia=list(body.inertia_kg_m2),
    )
    if not options.single_arm:
        frame.add_freejoint(name="root")
    frame.add_site(name="B", pos=[0.0, 0.0, 0.0], size=[0.01, 0, 0])
    for k, pos in enumerate(pose_sensor_suite(vehicle).mount_B_m):
        frame.add_site(name=f"sensor{k + 1}", pos=list(pos), size=[0.015, 0, 0], rgba=[0.1, 0.8, 0.1, 1])
    for pm in vehicle.offset_masses:
        pos = list(pm.position_m) if options.offset_masses else [0.0, 0.0, 0.0]
        # Zero inertia: Table 2.1 lumps the offset mass's inertia into the body's (module docstring).
        om = frame.add_body(name=pm.name, pos=pos, explicitinertial=True, mass=pm.mass_kg, ipos=[0, 0, 0],
                            inertia=[0, 0, 0])
        om.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.04, 0.04, 0.02], contype=0, conaffinity=0,
                    group=2, rgba=[0.9, 0.6, 0.1, 1])

    for k, pos in enumerate(options.payload_positions_m):
        # Massless until the plant attaches it (module docstring); sameframe (ipos 0), so its inertia is along B.
        frame.add_body(name=f"payload{k + 1}", pos=[float(x) for x in pos], explicitinertial=True, mass=0.0,
                       ipos=[0, 0, 0], inertia=[0, 0, 0])

    # Collision geometry, with support functions (in B) to place the enclosure.
    geo = collision_geometry(vehicle)
    supports: list[Callable[[np.ndarray], float]] = []
    half = np.array(geo.frame_half_size_m)
    _vehicle_geom(frame, platform=True, name="frame_box", type=mujoco.mjtGeom.mjGEOM_BOX,
                  size=half.tolist(), rgba=[0.2, 0.2, 0.2, 1])
    supports.append(_support_box(np.zeros(3), half))

    for i, arm in enumerate(arms):
        p = arm.p_BA_m
        radial = arm.R_BA[:, 0]
        r0 = float(np.min(half[:2]))
        r1 = arm.distance_m - geo.arm_tube_clearance_m - geo.arm_tube_radius_m
        if r1 > r0:
            a = radial * r0 + np.array([0.0, 0.0, arm.height_m])
            b = radial * r1 + np.array([0.0, 0.0, arm.height_m])
            _vehicle_geom(frame, platform=True, name=_name(arm.name, "tube"),
                          type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[*a, *b], size=[geo.arm_tube_radius_m, 0, 0],
                          rgba=[0.3, 0.3, 0.3, 1])
            supports.append(_support_capsule(a, b, geo.arm_tube_radius_m))

        parent = frame
        for k, joint in enumerate(arm.joints):
            link = joint.link
            child = parent.add_body(
                name=_name(arm.name, joint.name),
                pos=(p if k == 0 else np.zeros(3)).tolist(),
                quat=(mat2quat_wxyz(arm.R_BA) if k == 0 else np.array([1.0, 0, 0, 0])).tolist(),
                explicitinertial=True, mass=link.mass_kg, ipos=list(link.com_m), inertia=list(link.inertia_kg_m2),
            )
            jname = _name(arm.name, joint.name)
            motor = joint.motor
            if k == 0 and options.frame_flex is not None:
                # The arm root's compliance: a hinge about the arm's tangential axis (y of the arm frame, whose x
                # is radial) at the root, before the first joint; a spring about zero (springref 0).
                root_r, stiffness, damping = options.frame_flex
                child.add_joint(name=_name(arm.name, "flex"), type=_HINGE, axis=[0.0, 1.0, 0.0],
                                pos=[-(arm.distance_m - root_r), 0.0, 0.0], limited=mujoco.mjtLimited.mjLIMITED_FALSE,
                                stiffness=stiffness, damping=damping, armature=0.0)
            play = options.backlash_rad is not None and options.backlash_rad[k] > 0
            lower, upper = joint.lower_rad, joint.upper_rad
            if options.wire_range_rad is not None:
                lower, upper = max(lower, -options.wire_range_rad), min(upper, options.wire_range_rad)
            child.add_joint(
                name=jname, type=_HINGE, axis=list(_UNIT_AXES[joint.axis]),
                limited=mujoco.mjtLimited.mjLIMITED_TRUE, range=[lower, upper],
                armature=0.0 if motor is None else motor.armature_kg_m2,
                damping=motor.viscous_N_m_s_rad if (motor is not None and options.friction) else 0.0,
                # with backlash the Coulomb friction (the joint's bearing) acts on the output side, below
                frictionloss=motor.coulomb_N_m if (motor is not None and options.friction and not play) else 0.0,
            )
            if motor is not None:
                _add_gearmotor(spec, jname, motor, options)
            if play:
                # The gearhead's dead band: the output turns within ±b/2 of the motor side (the hinge above, which
                # carries the motor, its armature, viscous friction and encoder) and is driven at the stops. The
                # bearing's Coulomb friction acts on the output's own angle, motor side + play: a fixed tendon of the
                # two hinges carries it, so it holds the output where the motor side leaves it.
                half_play = 0.5 * options.backlash_rad[k]
                child.add_joint(name=_name(jname, "play"), type=_HINGE, axis=list(_UNIT_AXES[joint.axis]),
                                limited=mujoco.mjtLimited.mjLIMITED_TRUE, range=[-half_play, half_play], armature=0.0)
                if motor is not None and options.friction:
                    output = spec.add_tendon(name=_name(jname, "output"), frictionloss=motor.coulomb_N_m)
                    output.wrap_joint(jname, 1.0)
                    output.wrap_joint(_name(jname, "play"), 1.0)
            parent = child
        if not arm.joints:  # a fixed arm: a massless jointless mount at the rotor centre carries the rotor
            parent = frame.add_body(name=_name(arm.name, "mount"), pos=p.tolist(),
                                    quat=mat2quat_wxyz(arm.R_BA).tolist(), explicitinertial=True, mass=0.0,
                                    inertia=[0, 0, 0])
        last = parent

        # Propeller disc for the enclosure, on the last joint body: it does not spin.
        rotor = arm.rotor
        radius = 0.5 * rotor.diameter_m
        _vehicle_geom(last, platform=False, name=_name(arm.name, "disc"),
                      type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[radius, geo.propeller_disc_half_height_m, 0],
                      rgba=[0.6, 0.6, 0.9, 0.3])
        # At zero joint angles the spin axis is z_A = z_B.
        supports.append(_support_disc(p, arm.R_BA[:, 2], radius, geo.propeller_disc_half_height_m))

        inertia = np.asarray(rotor.link.inertia_kg_m2) + bell_inertia_B(vehicle, i)
        prop = last.add_body(name=_name(arm.name, "propeller"), explicitinertial=True, mass=rotor.link.mass_kg,
                             ipos=list(rotor.link.com_m), inertia=inertia.tolist())
        prop.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[radius, 0.015, 0.002], contype=0, conaffinity=0,
                      group=2, rgba=[0.1, 0.1, 0.1, 1])
        site_body = last
        if options.spinning_propellers:
            sname = _name(arm.name, "spin")
            pmotor = rotor.motor
            noload = 0.0
            if pmotor is not None and options.friction:
                noload = pmotor.torque_constant_N_m_A * pmotor.no_load_current_A
            prop.add_joint(name=sname, type=_HINGE, axis=[0.0, 0.0, float(rotor.spin)], armature=0.0,
                           limited=mujoco.mjtLimited.mjLIMITED_FALSE, frictionloss=noload)
            if pmotor is not None:
                _add_bldc(spec, sname, pmotor, vehicle)
            site_body = prop
        site_body.add_site(name=_name(arm.name, "rotor"), pos=[0.0, 0.0, 0.0], size=[0.01, 0, 0])
        thrust = spec.add_actuator(name=_name(arm.name, "thrust"), target=_name(arm.name, "rotor"),
                                   trntype=mujoco.mjtTrn.mjTRN_SITE)
        thrust.gear = [0.0, 0.0, 1.0, 0.0, 0.0,
                       -rotor.spin * rotor.drag_coefficient_N_m_s2 / rotor.thrust_coefficient_N_s2]
        thrust.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        thrust.gainprm[0] = 1.0
        thrust.biastype = mujoco.mjtBias.mjBIAS_NONE
        thrust.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE

    def reach(u) -> float:
        return max(f(np.asarray(u, dtype=float)) for f in supports)

    if options.platform:
        ph = np.array(LAB.platform_half_size_m)
        top = p0[2] - reach((0.0, 0.0, -1.0))
        spec.worldbody.add_geom(name="platform", type=mujoco.mjtGeom.mjGEOM_BOX, size=ph.tolist(),
                                pos=[p0[0], p0[1], top - ph[2]], contype=PLATFORM_BIT, conaffinity=0,
                                rgba=[0.5, 0.4, 0.3, 1])
    if options.enclosure:
        # Infinite planes facing inward: the cheapest static collider (plane-box/capsule/cylinder tests are
        # analytic), and the vehicle can never get round one. ``size`` only sets how they are drawn.
        ex = {lab: reach(u) for lab, u in zip(ENCLOSURE_LABELS, _ENCLOSURE_NORMALS.values(), strict=True)}
        draw = max(ex.values()) + ENCLOSURE_TRAVEL_XY_M
        for lab, u in _ENCLOSURE_NORMALS.items():
            u = np.asarray(u, dtype=float)
            travel = ENCLOSURE_TRAVEL_Z_M if lab == "z" else ENCLOSURE_TRAVEL_XY_M
            spec.worldbody.add_geom(
                name=f"enclosure_{lab}", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[draw, draw, 0.1],
                pos=(p0 + (ex[lab] + travel) * u).tolist(), quat=_quat_z_to(-u).tolist(),
                contype=ENCLOSURE_BIT, conaffinity=0, rgba=[0.8, 0.8, 0.8, 0.15],
            )
            # A native contact sensor per side ("found": how many contacts touch it), so that a batch of
            # simulations, whose contact lists are not bound, reads the contacts from sensordata.
            spec.add_sensor(name=f"enclosure_{lab}_contact", type=mujoco.mjtSensor.mjSENS_CONTACT,
                            objtype=mujoco.mjtObj.mjOBJ_GEOM, objname=f"enclosure_{lab}",
                            intprm=[1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND), 0, 1])
    return spec


def _quat_z_to(n: np.ndarray) -> np.ndarray:
    """Return a w-first quaternion rotating z onto the unit vector ``n``."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ n)
    if c < -1.0 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([1.0 + c, *np.cross(z, n)])
    return q / np.linalg.norm(q)


def _id(model: mujoco.MjModel, objtype, name: str) -> int:
    return int(mujoco.mj_name2id(model, objtype, name))


def model_index(
    model: mujoco.MjModel, vehicle: Vehicle, options: MultibodyOptions = MultibodyOptions()
) -> ModelIndex:
    """Return the :class:`ModelIndex` of a model compiled from :func:`build_spec` (by element names)."""
    O = mujoco.mjtObj
    arms = vehicle.arms[:1] if options.single_arm else vehicle.arms
    n = len(arms)
    nj = max((len(a.joints) for a in arms), default=0)
    jq = -np.ones((n, nj), dtype=np.intp)
    jv, jid, jact, jbody = jq.copy(), jq.copy(), jq.copy(), jq.copy()
    pq = -np.ones(n, dtype=np.intp)
    pv, pact, tact, tsite, pbody = pq.copy(), pq.copy(), pq.copy(), pq.copy(), pq.copy()
    for i, arm in enumerate(arms):
        for k, joint in enumerate(arm.joints):
            name = _name(arm.name, joint.name)
            j = _id(model, O.mjOBJ_JOINT, name)
            jid[i, k] = j
            jq[i, k] = model.jnt_qposadr[j]
            jv[i, k] = model.jnt_dofadr[j]
            jact[i, k] = _id(model, O.mjOBJ_ACTUATOR, _name(name, "motor"))
            jbody[i, k] = _id(model, O.mjOBJ_BODY, name)
        s = _id(model, O.mjOBJ_JOINT, _name(arm.name, "spin"))
        if s >= 0:
            pq[i], pv[i] = model.jnt_qposadr[s], model.jnt_dofadr[s]
        pact[i] = _id(model, O.mjOBJ_ACTUATOR, _name(arm.name, "esc"))
        tact[i] = _id(model, O.mjOBJ_ACTUATOR, _name(arm.name, "thrust"))
        tsite[i] = _id(model, O.mjOBJ_SITE, _name(arm.name, "rotor"))
        pbody[i] = _id(model, O.mjOBJ_BODY, _name(arm.name, "propeller"))
    flex = -np.ones(n, dtype=np.intp)
    play = -np.ones((n, nj), dtype=np.intp)
    for i, arm in enumerate(arms):
        f = _id(model, O.mjOBJ_JOINT, _name(arm.name, "flex"))
        flex[i] = model.jnt_qposadr[f] if f >= 0 else -1
        for k, joint in enumerate(arm.joints):
            g = _id(model, O.mjOBJ_JOINT, _name(_name(arm.name, joint.name), "play"))
            play[i, k] = model.jnt_qposadr[g] if g >= 0 else -1
    root = _id(model, O.mjOBJ_JOINT, "root")
    free_qpos = free_qvel = None
    if root >= 0:
        a, d = model.jnt_qposadr[root], model.jnt_dofadr[root]
        free_qpos, free_qvel = np.arange(a, a + 7), np.arange(d, d + 6)
    vgeoms = [g for g in range(model.ngeom) if model.geom_contype[g] == 0 and model.geom_conaffinity[g] != 0]
    enc = [_id(model, O.mjOBJ_GEOM, f"enclosure_{lab}") for lab in ENCLOSURE_LABELS]
    enc_sensors = [_id(model, O.mjOBJ_SENSOR, f"enclosure_{lab}_contact") for lab in ENCLOSURE_LABELS]
    return ModelIndex(
        free_qpos=free_qpos,
        free_qvel=free_qvel,
        joint_qpos=jq,
        joint_qvel=jv,
        joint_ids=jid,
        prop_qpos=pq,
        prop_qvel=pv,
        joint_actuator=jact,
        prop_actuator=pact,
        thrust_actuator=tact,
        thrust_site=tsite,
        sensor_sites=np.array([_id(model, O.mjOBJ_SITE, f"sensor{k + 1}")
                               for k in range(len(pose_sensor_suite(vehicle).sensors))]),
        origin_site=_id(model, O.mjOBJ_SITE, "B"),
        frame_body=_id(model, O.mjOBJ_BODY, "frame"),
        offset_mass_bodies=np.array([_id(model, O.mjOBJ_BODY, pm.name) for pm in vehicle.offset_masses],
                                    dtype=np.intp),
        joint_bodies=jbody,
        prop_body=pbody,
        vehicle_geoms=np.array(vgeoms, dtype=np.intp),
        enclosure_geoms=np.array([g for g in enc if g >= 0], dtype=np.intp),
        enclosure_sensordata=np.array([model.sensor_adr[k] for k in enc_sensors if k >= 0], dtype=np.intp),
        platform_geom=_id(model, O.mjOBJ_GEOM, "platform"),
        spin=np.array([a.rotor.spin for a in arms], dtype=float),
        thrust_coefficient_N_s2=np.array([a.rotor.thrust_coefficient_N_s2 for a in arms]),
        payload_bodies=np.array([_id(model, O.mjOBJ_BODY, f"payload{k + 1}")
                                 for k in range(len(options.payload_positions_m))], dtype=np.intp),
        flex_qpos=flex, play_qpos=play,
    )


def build_model(
    vehicle: Vehicle, options: MultibodyOptions = MultibodyOptions()
) -> tuple[mujoco.MjModel, ModelIndex]:
    """Compile the multibody model of ``vehicle``; return it with its :class:`ModelIndex`."""
    model = build_spec(vehicle, options).compile()
    return model, model_index(model, vehicle, options)


def enclosure_contact(model: mujoco.MjModel, data: mujoco.MjData, index: ModelIndex) -> str | None:
    """Return the label (``"x+"``, ``"x-"``, ``"y+"``, ``"y-"``, ``"z"``) of an enclosure side the vehicle touches.

    Reads the contacts of the last ``mj_forward`` / ``mj_step``; returns None when nothing touches (or there is no
    enclosure).
    """
    if index.enclosure_geoms.size == 0 or data.ncon == 0:
        return None
    geoms = data.contact.geom[: data.ncon]
    dist = data.contact.dist[: data.ncon]
    for side, g in zip(ENCLOSURE_LABELS, index.enclosure_geoms, strict=True):
        hit = np.any(geoms == g, axis=1) & (dist <= 0.0)
        if np.any(hit):
            return side
    return None


def enclosure_side_touched(sensordata: np.ndarray, index: ModelIndex) -> np.ndarray:
    """Return ``(...)`` int: the index into :data:`ENCLOSURE_LABELS` of the first side touched, or -1.

    ``sensordata`` is ``(..., nsensordata)`` of the last step (one simulation or a batch); the enclosure's
    contact sensors count the contacts each side has, which are those :func:`enclosure_contact` reads.
    """
    sd = np.asarray(sensordata)
    if index.enclosure_sensordata.size == 0:
        return np.full(sd.shape[:-1], -1)
    touched = sd[..., index.enclosure_sensordata] > 0
    return np.where(touched.any(-1), touched.argmax(-1), -1)


def set_thrust_from_spin(data: mujoco.MjData, index: ModelIndex) -> None:
    """Write the thrust controls ``C_p ω²`` from the spin joints' speeds (only where the propellers spin)."""
    spinning = index.prop_qvel >= 0
    w = data.qvel[index.prop_qvel[spinning]]
    data.ctrl[index.thrust_actuator[spinning]] = index.thrust_coefficient_N_s2[spinning] * w * w
