"""Load a vehicle TOML file into a validated :class:`~twisttilt.vehicle.params.Vehicle`.

Every error names the file, the dotted key, the value found and what was expected.
"""

from __future__ import annotations

import math
from pathlib import Path

from twisttilt.files import TableReader, builtin_names, read_toml, resolve
from twisttilt.rotations import AXIS_INDEX
from twisttilt.vehicle.params import (
    Arm,
    CollisionGeometry,
    GearMotor,
    Inertial,
    Joint,
    JointLoop,
    PointMass,
    PoseSensor,
    PoseSensorSuite,
    PropellerMotor,
    Rotor,
    Supply,
    Vehicle,
    VehicleError,
)

_SPIN = {"ccw": 1, "cw": -1}

PER_DEGREE_TO_PER_RAD = 180.0 / math.pi
"""Factor from Table 5.2's gains to SI (V/rad): the table gives no units, and the file reads them per degree.

Per radian, the α loop (back-EMF N k_e ≈ 1 V·s/rad against k_p = 6.5 V/rad) lags 18° at Table 5.1's yaw
frequency (2.1 rad/s, ζ ≈ 0.02), and the 12-input scheme, which yaws through α, cannot hover the multibody
model — the hardware flew it (section 6.4). Per degree the loops are stiff, an α step rises on the 7.4 V
rail (the "rise time slope" of section 4.3.3) with slight overshoot, and both schemes fly.
(tests/physics/test_multibody_flight.py, tests/unit/test_actuators.py)"""


class VehicleFileError(VehicleError):
    """A vehicle file cannot be read: names the file, the key and what was expected."""


SENSORS_FOLDER = "data/sensors"
"""Where in the vehicle package the shipped pose-sensor suites live."""


def builtin_vehicles() -> list[str]:
    """Return the names of the vehicle files shipped with twisttilt."""
    return builtin_names("twisttilt.vehicle")


def vehicle_path(name_or_path: str | Path) -> Path:
    """Return the path of a built-in vehicle name or of an existing file."""
    return resolve(name_or_path, package="twisttilt.vehicle", kind="vehicle", error=VehicleFileError)


COM_LIMIT_M = 2.0
"""Largest |centre-of-mass| coordinate of a part the vehicle file accepts, m (a vehicle is not metres wide)."""
_PART_KEYS = {"mass_kg", "axis_inertia_kg_m2", "com_m", "transverse_inertia_kg_m2"}


def _part(r: TableReader, tbl: dict, where: str, name: str, axis: str) -> Inertial:
    """Build an Inertial whose inertia about the joint ``axis`` (through the origin) equals the table's.

    The principal moment along ``axis`` is the tabulated axis inertia minus the parallel-axis term of the
    centre-of-mass offset; the other two are the ``transverse_inertia_kg_m2`` pair, in x, y, z order.
    """
    mass = r.number(tbl, "mass_kg", where, lo=0.0, lo_open=True, hi=100.0, unit="kg")
    i_axis = r.number(tbl, "axis_inertia_kg_m2", where, lo=0.0, lo_open=True, hi=10.0, unit="kg·m²")
    com = r.number(tbl, "com_m", where, size=3, lo=-COM_LIMIT_M, hi=COM_LIMIT_M, unit="m")
    transverse = r.number(tbl, "transverse_inertia_kg_m2", where, size=2, lo=0.0, hi=10.0, unit="kg·m²")
    k = AXIS_INDEX[axis]
    offset2 = sum(c * c for j, c in enumerate(com) if j != k)
    i_com_axis = i_axis - mass * offset2
    if i_com_axis <= 0:
        raise r.fail(
            f"{where}com_m",
            f"a {math.sqrt(offset2):.3f} m offset of {mass} kg alone exceeds the axis inertia {i_axis} kg·m²",
        )
    principal = list(transverse)
    principal.insert(k, i_com_axis)
    try:
        return Inertial(name=name, mass_kg=mass, com_m=com, inertia_kg_m2=tuple(principal))
    except VehicleError as e:
        raise r.fail(f"{where}transverse_inertia_kg_m2", str(e)) from None


_GEAR_KEYS = {
    "gear_ratio": (1.0, 1e4, "-"), "torque_constant_N_m_A": (1e-6, 10, "N·m/A"), "resistance_ohm": (1e-4, 1e3, "Ω"),
    "inductance_H": (0, 1, "H"), "rotor_inertia_kg_m2": (0, 1, "kg·m²"), "viscous_N_m_s_rad": (0, 100, "N·m·s/rad"),
    "coulomb_N_m": (0, 100, "N·m"), "stribeck_N_m": (0, 100, "N·m"), "stribeck_velocity_rad_s": (1e-6, 100, "rad/s"),
    "encoder_counts_per_rev": (1, 1e9, "counts"), "supply_V": (0.1, 1e3, "V"),
}
_BLDC_KEYS = {
    "kv_rpm_V": (1, 1e5, "rpm/V"), "resistance_ohm": (1e-5, 100, "Ω"), "no_load_current_A": (0, 100, "A"),
    "rotor_inertia_kg_m2": (0, 1, "kg·m²"), "current_limit_A": (0.01, 1e4, "A"),
}


def _motors(r: TableReader, doc: dict) -> dict[str, GearMotor | PropellerMotor]:
    out: dict[str, GearMotor | PropellerMotor] = {}
    for name, tbl in r.optional_table(doc, "motors", "").items():
        w = f"motors.{name}."
        if not isinstance(tbl, dict):
            raise r.fail(f"motors.{name}", "expected a table")
        kind = r.string(tbl, "kind", w, choices=("gearmotor", "bldc"))
        keys = _GEAR_KEYS if kind == "gearmotor" else _BLDC_KEYS
        r.only(tbl, {"kind", *keys}, w)
        vals = {k: r.number(tbl, k, w, lo=lo, hi=hi, unit=u) for k, (lo, hi, u) in keys.items()}
        try:
            if kind == "gearmotor":
                counts = vals["encoder_counts_per_rev"]
                if counts != int(counts):
                    raise r.fail(f"{w}encoder_counts_per_rev", f"expected a whole number of counts, got {counts}")
                vals["encoder_counts_per_rev"] = int(counts)
                out[name] = GearMotor(name=name, **vals)
            else:
                out[name] = PropellerMotor(name=name, **vals)
        except VehicleFileError:
            raise
        except VehicleError as e:
            raise r.fail(f"motors.{name}", str(e)) from None
    return out


def _loop(r: TableReader, tbl: dict, where: str) -> JointLoop | None:
    """Return the joint's position loop (Table 5.2, gains per degree in the file, per radian in the result)."""
    if "loop" not in tbl:
        return None
    lt = r.table(tbl, "loop", where)
    lw = f"{where}loop."
    r.only(lt, {"kp_V_deg", "ki_V_deg_s", "kd_V_s_deg", "integral_limit_V", "derivative_filter_s"}, lw)
    u = PER_DEGREE_TO_PER_RAD
    return JointLoop(
        kp_V_rad=r.number(lt, "kp_V_deg", lw, lo=0, hi=1e4, unit="V/deg") * u,
        ki_V_rad_s=r.number(lt, "ki_V_deg_s", lw, lo=0, hi=1e4, unit="V/(deg·s)") * u,
        kd_V_s_rad=r.number(lt, "kd_V_s_deg", lw, lo=0, hi=1e4, unit="V·s/deg") * u,
        integral_limit_V=r.number(lt, "integral_limit_V", lw, lo=0, lo_open=True, hi=1e3, unit="V"),
        derivative_filter_s=r.number(lt, "derivative_filter_s", lw, lo=0, hi=10, unit="s"),
    )


def _motor_ref(r: TableReader, tbl: dict, where: str, motors: dict, kind: type):
    if "motor" not in tbl:
        return None
    name = r.string(tbl, "motor", where, choices=tuple(n for n, m in motors.items() if isinstance(m, kind)))
    return motors[name]


def _arm_type(r: TableReader, tbl: dict, where: str, spin: int, motors: dict) -> dict:
    r.only(tbl, {"distance_m", "height_m", "joints", "rotor"}, where)
    joints_raw = tbl.get("joints", [])
    if not isinstance(joints_raw, list):
        raise r.fail(f"{where}joints", "expected an array of tables [[...joints]]")
    joints = []
    for k, jt in enumerate(joints_raw):
        jw = f"{where}joints[{k}]."
        r.only(jt, {"name", "axis", "limits_deg", "motor", "loop"} | _PART_KEYS, jw)
        name = r.string(jt, "name", jw)
        axis = r.string(jt, "axis", jw, choices=tuple(AXIS_INDEX))
        lo, hi = r.number(jt, "limits_deg", jw, size=2, lo=-720.0, hi=720.0, unit="deg")
        if lo >= hi:
            raise r.fail(f"{jw}limits_deg", f"lower limit {lo} must be below upper limit {hi}")
        joints.append(
            Joint(name, axis, math.radians(lo), math.radians(hi), _part(r, jt, jw, f"{name} arm", axis),
                  motor=_motor_ref(r, jt, jw, motors, GearMotor), loop=_loop(r, jt, jw))
        )
    rw = f"{where}rotor."
    rt = r.table(tbl, "rotor", where)
    r.only(rt, {"thrust_coefficient_N_s2", "drag_coefficient_N_m_s2", "max_speed_rad_s", "diameter_m", "motor"}
           | _PART_KEYS, rw)
    rotor = Rotor(
        spin=spin,
        thrust_coefficient_N_s2=r.number(rt, "thrust_coefficient_N_s2", rw, lo=0, lo_open=True, hi=1, unit="N·s²"),
        drag_coefficient_N_m_s2=r.number(rt, "drag_coefficient_N_m_s2", rw, lo=0, hi=1, unit="N·m·s²"),
        max_speed_rad_s=r.number(rt, "max_speed_rad_s", rw, lo=0, lo_open=True, hi=1e5, unit="rad/s"),
        diameter_m=r.number(rt, "diameter_m", rw, lo=0, lo_open=True, hi=10, unit="m"),
        link=_part(r, rt, rw, "propeller", "z"),
        motor=_motor_ref(r, rt, rw, motors, PropellerMotor),
    )
    return {
        "distance_m": r.number(tbl, "distance_m", where, lo=0, lo_open=True, hi=20, unit="m"),
        "height_m": r.number(tbl, "height_m", where, lo=-5, hi=5, unit="m"),
        "joints": tuple(joints),
        "rotor": rotor,
    }


def load_vehicle(name_or_path: str | Path = "twist-tilt-quad") -> Vehicle:
    """Return the :class:`Vehicle` of a built-in name (e.g. ``"twist-tilt-quad"``) or a TOML path."""
    path = vehicle_path(name_or_path)
    doc = read_toml(path, kind="vehicle", error=VehicleFileError)
    r = TableReader(path, error=VehicleFileError)
    r.only(doc, {"schema", "name", "description", "environment", "body", "offset_masses", "motors", "supply",
                 "arm_types", "arms", "collision", "pose_sensors", "hardware"}, "")
    if doc.get("schema") != 1:
        raise r.fail("schema", f"expected 1, got {doc.get('schema')!r}")
    name = r.string(doc, "name", "")

    env = r.table(doc, "environment", "")
    r.only(env, {"gravity_m_s2"}, "environment.")
    gravity = r.number(env, "gravity_m_s2", "environment.", lo=0, lo_open=True, hi=100, unit="m/s²")

    bt = r.table(doc, "body", "")
    r.only(bt, {"mass_kg", "principal_inertia_kg_m2", "com_m"}, "body.")
    body_mass = r.number(bt, "mass_kg", "body.", lo=0, lo_open=True, hi=1000, unit="kg")
    body_com = r.number(bt, "com_m", "body.", size=3, lo=-COM_LIMIT_M, hi=COM_LIMIT_M, unit="m")
    body_inertia = r.number(bt, "principal_inertia_kg_m2", "body.", size=3, lo=0, lo_open=True, hi=1e3,
                            unit="kg·m²")
    try:
        body = Inertial(name="body", mass_kg=body_mass, com_m=body_com, inertia_kg_m2=body_inertia)
    except VehicleError as e:
        raise r.fail("body.principal_inertia_kg_m2", str(e)) from None

    offset_masses = []
    for k, om in enumerate(r.tables(doc, "offset_masses", "")):
        w = f"offset_masses[{k}]."
        r.only(om, {"name", "mass_kg", "position_m"}, w)
        offset_masses.append(
            PointMass(
                name=r.string(om, "name", w),
                mass_kg=r.number(om, "mass_kg", w, lo=0, hi=100, unit="kg"),
                position_m=r.number(om, "position_m", w, size=3, lo=-5, hi=5, unit="m"),
            )
        )

    motors = _motors(r, doc)
    supply = None
    if "supply" in doc:
        st = r.table(doc, "supply", "")
        r.only(st, {"nominal_V", "empty_V", "internal_resistance_ohm", "capacity_Ah"}, "supply.")
        vals = {
            "nominal_V": r.number(st, "nominal_V", "supply.", lo=0, lo_open=True, hi=1e3, unit="V"),
            "empty_V": r.number(st, "empty_V", "supply.", lo=0, lo_open=True, hi=1e3, unit="V"),
            "internal_resistance_ohm": r.number(st, "internal_resistance_ohm", "supply.", lo=0, hi=100, unit="Ω"),
            "capacity_Ah": r.number(st, "capacity_Ah", "supply.", lo=0, lo_open=True, hi=1e4, unit="A·h"),
        }
        try:
            supply = Supply(**vals)
        except VehicleError as e:
            raise r.fail("supply", str(e)) from None

    collision = None
    if "collision" in doc:
        ct = r.table(doc, "collision", "")
        w = "collision."
        r.only(ct, {"frame_half_size_m", "arm_tube_radius_m", "arm_tube_clearance_m",
                    "propeller_disc_half_height_m"}, w)
        collision = CollisionGeometry(
            frame_half_size_m=r.number(ct, "frame_half_size_m", w, size=3, lo=0, lo_open=True, hi=10, unit="m"),
            arm_tube_radius_m=r.number(ct, "arm_tube_radius_m", w, lo=0, lo_open=True, hi=1, unit="m"),
            arm_tube_clearance_m=r.number(ct, "arm_tube_clearance_m", w, lo=0, hi=10, unit="m"),
            propeller_disc_half_height_m=r.number(ct, "propeller_disc_half_height_m", w, lo=0, lo_open=True, hi=1,
                                                  unit="m"),
        )

    pose_sensors = None
    if "pose_sensors" in doc:
        # A built-in suite's name, or a .toml path (relative to this file's folder).
        ref = Path(r.string(doc, "pose_sensors", ""))
        target = path.parent / ref if ref.suffix == ".toml" and not ref.is_absolute() else ref
        try:
            pose_sensors = load_pose_sensors(target if ref.suffix == ".toml" else str(ref))
        except VehicleFileError as e:
            raise r.fail("pose_sensors", str(e)) from None

    # The multibody plant's default hardware effects (twisttilt.models.hardware.HARDWARE_NAMES; kept in step there).
    hardware = r.string(doc, "hardware", "", choices=("ideal", "dissertation-2022")) if "hardware" in doc else "ideal"

    types = r.table(doc, "arm_types", "")
    arms_raw = doc.get("arms")
    if not isinstance(arms_raw, list) or not arms_raw:
        raise r.fail("arms", "expected at least one [[arms]] table")
    arms = []
    for k, at in enumerate(arms_raw):
        w = f"arms[{k}]."
        r.only(at, {"name", "type", "azimuth_deg", "spin", "distance_m", "height_m"}, w)
        type_name = r.string(at, "type", w, choices=tuple(types))
        spin = _SPIN[r.string(at, "spin", w, choices=tuple(_SPIN))]
        spec = _arm_type(r, types[type_name], f"arm_types.{type_name}.", spin, motors)
        for override in ("distance_m", "height_m"):
            if override in at:
                spec[override] = r.number(at, override, w, lo=-20, hi=20, unit="m")
        azimuth = r.number(at, "azimuth_deg", w, lo=-360, hi=360, unit="deg")
        arm_name = r.string(at, "name", w)
        try:
            arms.append(Arm(name=arm_name, azimuth_rad=math.radians(azimuth), **spec))
        except VehicleError as e:
            raise r.fail(f"arms[{k}]", str(e)) from None
    try:
        return Vehicle(
            name=name, body=body, offset_masses=tuple(offset_masses), arms=tuple(arms), gravity_m_s2=gravity,
            supply=supply, collision=collision, pose_sensors=pose_sensors, hardware=hardware,
            provenance=dict(r.provenance),
            source=str(path),
        )
    except VehicleError as e:
        raise VehicleFileError(f"{path}: {e}") from None


def builtin_sensor_suites() -> list[str]:
    """Return the names of the pose-sensor suite files shipped with twisttilt."""
    return builtin_names("twisttilt.vehicle", folder=SENSORS_FOLDER)


def load_pose_sensors(name_or_path: str | Path = "crazyflie-lighthouse") -> PoseSensorSuite:
    """Return the :class:`PoseSensorSuite` of a built-in name (e.g. ``"crazyflie-lighthouse"``) or a TOML path.

    The file has ``[[sensors]]`` (name, ``mount_B_m``), ``[link]`` (rate, latency, dropouts) and ``[noise]``
    (standard deviations; angles in degrees), every number ``{value, source}``; errors name the file and the key.
    """
    path = resolve(name_or_path, package="twisttilt.vehicle", kind="pose-sensor suite", error=VehicleFileError,
                   folder=SENSORS_FOLDER)
    doc = read_toml(path, kind="pose-sensor suite", error=VehicleFileError)
    r = TableReader(path, error=VehicleFileError)
    r.only(doc, {"schema", "name", "description", "sensors", "link", "noise"}, "")
    if doc.get("schema") != 1:
        raise r.fail("schema", f"expected 1, got {doc.get('schema')!r}")
    sensors = []
    for k, st in enumerate(r.tables(doc, "sensors", "")):
        w = f"sensors[{k}]."
        r.only(st, {"name", "mount_B_m"}, w)
        sensors.append(PoseSensor(name=r.string(st, "name", w),
                                  mount_B_m=r.number(st, "mount_B_m", w, size=3, lo=-5, hi=5, unit="m")))
    lk = r.table(doc, "link", "")
    r.only(lk, {"rate_hz", "latency_ticks", "dropout_probability", "burst_enter_probability",
                "burst_leave_probability"}, "link.")
    nz = r.table(doc, "noise", "")
    r.only(nz, {"position_std_m", "attitude_std_deg", "velocity_std_m_s", "gyro_std_deg_s"}, "noise.")
    try:
        return PoseSensorSuite(
            name=r.string(doc, "name", ""), sensors=tuple(sensors),
            rate_hz=r.whole(lk, "rate_hz", "link.", lo=1, hi=1e6, unit="Hz"),
            latency_ticks=r.whole(lk, "latency_ticks", "link.", lo=0, hi=1e6, unit="ticks"),
            dropout_probability=r.number(lk, "dropout_probability", "link.", lo=0, hi=1, unit="-"),
            burst_enter_probability=r.number(lk, "burst_enter_probability", "link.", lo=0, hi=1, unit="-"),
            burst_leave_probability=r.number(lk, "burst_leave_probability", "link.", lo=0, hi=1, unit="-"),
            position_noise_std_m=r.number(nz, "position_std_m", "noise.", lo=0, hi=10, unit="m"),
            # math.radians, as the defaults were written before they became data: the same bits.
            attitude_noise_std_rad=math.radians(r.number(nz, "attitude_std_deg", "noise.", lo=0, hi=180, unit="deg")),
            velocity_noise_std_m_s=r.number(nz, "velocity_std_m_s", "noise.", lo=0, hi=100, unit="m/s"),
            gyro_noise_std_rad_s=math.radians(r.number(nz, "gyro_std_deg_s", "noise.", lo=0, hi=1e4, unit="deg/s")),
            provenance=dict(r.provenance), source=str(path),
        )
    except VehicleFileError:
        raise
    except VehicleError as e:
        raise VehicleFileError(f"{path}: {e}") from None
