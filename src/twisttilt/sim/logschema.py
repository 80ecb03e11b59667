"""The log's column names, in one place: built from the vehicle (arms, joints) and the plant's extra signals, and
read back from a log's columns (analysis finds arms, joints and currents through it, not by parsing names).

A flight log (:func:`twisttilt.sim.loop.fly`) has, in this order::

    time_s
    x_ref_m y_ref_m z_ref_m roll_ref_rad pitch_ref_rad yaw_ref_rad          reference
    x_m y_m z_m roll_rad pitch_rad yaw_rad                                  true pose of B (Z-Y-X Euler angles)
    qw_ref qx_ref qy_ref qz_ref  qw qx qy qz                                reference and true attitude as unit
                                                                            quaternions q_WB (w first; signs kept
                                                                            continuous along the log)
    vx_m_s vy_m_s vz_m_s wx_rad_s wy_rad_s wz_rad_s                         true v_WB in W, Ω in B
    uF_x_N … utau_z_N_m   applied_uF_x_N … applied_utau_z_N_m               wrench asked for / applied, in B
    disturbance_x_N disturbance_y_N disturbance_z_N                         external force in W
    per arm i = 1…: <joint>_cmd_rad_i <joint>_rad_i (each joint), omega_cmd_rad_s_i omega_rad_s_i
    x_meas_m … yaw_meas_rad                                                 what the controller saw
    the plant's extra signals (multibody: <joint>_current_A_i, <joint>_volts_V_i, prop_current_A_i,
      prop_charge_As_i (motor side), esc_supply_current_A_i, esc_supply_charge_As_i (the ESC's supply side),
      esc_duty_i per arm, then supply_V, supply_charge_As; either model, when the scenario
      has them: wind_x_m_s wind_y_m_s wind_z_m_s drag_x_N drag_y_N drag_z_N (air velocity and drag at B, in W),
      payload_kg (mass attached so far)), then the controller's diagnostics (12-input with allocator "qp":
      alloc_solve_time_s, alloc_iterations, alloc_residual_Fx_N … alloc_residual_tz_N_m, alloc_active_limits,
      alloc_degraded, alloc_transiting, alloc_gave_up_Fx … alloc_gave_up_tz)
    saturated singular                                                      allocator flags

A real-time flight log (:func:`twisttilt.link.runtime.run_realtime`) is a flight log followed by the timing
columns :data:`TIMING_COLUMNS` (:meth:`LogSchema.realtime_columns`).

A single-arm bench log (:func:`twisttilt.sim.bench.fly_bench`) has ``time_s``, ``<joint>_ref_rad_1`` and
``<joint>_rad_1`` per joint, ``omega_cmd_rad_s_1``, ``omega_rad_s_1`` and the plant's extra signals of arm 1.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

POSITION_AXES = ("x", "y", "z")
ATTITUDE_ANGLES = ("roll", "pitch", "yaw")
QUATERNION_PARTS = ("w", "x", "y", "z")


def quaternion_columns(*, ref: bool = False) -> tuple[str, ...]:
    """Return the four columns of the true (or reference) attitude quaternion q_WB, w first."""
    return tuple(f"q{c}{'_ref' if ref else ''}" for c in QUATERNION_PARTS)

# The level of an extra signal follows from its per-tick array's shape after the vehicle axis.
VEHICLE, ARM, JOINT = "vehicle", "arm", "joint"
_LEVEL_OF_NDIM = {0: VEHICLE, 1: ARM, 2: JOINT}
_JOINT_PREFIX = "joint_"  # a per-joint extra signal "joint_current_A" is logged as "<joint>_current_A_<arm>"
_FLAGS = ("saturated", "singular")

TIMING_COLUMNS = ("wall_s", "loop_period_s", "jitter_s", "late_tick", "busy_s", "pose_age_s", "inner_jitter_max_s")
"""A real-time run's timing per high-level tick (monotonic clock, s): the tick's start since the run's start, the
time since the previous tick's start (NaN on the first), the start minus its deadline, whether it started late,
the tick's own work (observe → command → log → physics or link), the pose's age when the command computed from it
was sent, and the largest start-minus-deadline of the joint-loop-rate sub-ticks (NaN where none are paced)."""


@dataclass(frozen=True, slots=True)
class Column:
    """A column name read back (:meth:`LogSchema.parse`): its signal, and the arm (1-based) and joint it is of.

    ``signal`` is the name without arm and joint: ``"x_m"``, ``"cmd_rad"``, ``"omega_rad_s"``, ``"current_A"``,
    ``"prop_charge_As"``, ``"supply_V"`` …; ``arm`` and ``joint`` are None where the column is not per arm/joint.
    """

    signal: str
    arm: int | None = None
    joint: str | None = None


@dataclass(frozen=True, slots=True)
class LogSchema:
    """The names of a run's log columns: ``arm_joints[a]`` are arm a + 1's joint names (vehicle order), ``extras``
    the plant's extra signals as ``(signal, level)`` with level ``"vehicle"``, ``"arm"`` or ``"joint"``."""

    arm_joints: tuple[tuple[str, ...], ...]
    extras: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "arm_joints", tuple(tuple(str(j) for j in a) for a in self.arm_joints))
        object.__setattr__(self, "extras", tuple((str(s), str(lv)) for s, lv in self.extras))
        for signal, level in self.extras:
            if level not in (VEHICLE, ARM, JOINT):
                raise ValueError(f"extra signal {signal!r}: level must be vehicle, arm or joint, got {level!r}")
            if level == JOINT and not signal.startswith(_JOINT_PREFIX):
                raise ValueError(f"per-joint extra signal {signal!r} must start with {_JOINT_PREFIX!r}")

    # ------------------------------------------------------------------------------------------------ building
    @classmethod
    def of(cls, arms: Sequence, extras: Mapping[str, np.ndarray] | None = None) -> LogSchema:
        """Return the schema of a vehicle's ``arms`` (:class:`~twisttilt.vehicle.params.Arm`, with ``joints``) and a
        plant's extra signals ``extras``: one tick of :meth:`~twisttilt.models.plant.Plant.log_arrays`, ``(n, …)``
        arrays whose shape after the vehicle axis gives their level."""
        levels = tuple((name, _LEVEL_OF_NDIM[np.ndim(a) - 1]) for name, a in (extras or {}).items())
        return cls(arm_joints=tuple(tuple(j.name for j in arm.joints) for arm in arms), extras=levels)

    @property
    def arms(self) -> tuple[int, ...]:
        """Return the arm numbers, 1-based as in the column names."""
        return tuple(range(1, len(self.arm_joints) + 1))

    def joints(self, arm: int = 1) -> tuple[str, ...]:
        """Return arm ``arm``'s joint names (1-based arm number)."""
        return self.arm_joints[arm - 1]

    def joint_column(self, arm: int, joint: str, *, cmd: bool = False, ref: bool = False) -> str:
        """Return the name of joint ``joint``'s angle on arm ``arm`` (rad): reached, commanded or bench reference."""
        if cmd and ref:
            raise ValueError("a joint column is the command or the reference, not both")
        return f"{joint}_{'cmd_' if cmd else 'ref_' if ref else ''}rad_{arm}"

    @staticmethod
    def omega_column(arm: int, *, cmd: bool = False) -> str:
        """Return the name of arm ``arm``'s rotor speed (rad/s), reached or commanded."""
        return f"omega_{'cmd_' if cmd else ''}rad_s_{arm}"

    @staticmethod
    def extra_column(signal: str, arm: int | None = None, joint: str | None = None) -> str:
        """Return the column of a plant's extra signal: ``supply_V``, ``prop_charge_As_2``, ``alpha_current_A_1``
        (``signal`` as the plant names it, ``"joint_current_A"`` for the last)."""
        if joint is not None:
            return f"{joint}_{signal.removeprefix(_JOINT_PREFIX)}_{arm}"
        return signal if arm is None else f"{signal}_{arm}"

    def extra_columns(self, arms: Iterable[int] | None = None) -> tuple[str, ...]:
        """Return the extra signals' columns in log order: per arm its joints' then its own, then the vehicle's."""
        out = []
        for arm in self.arms if arms is None else arms:
            for joint in self.joints(arm):
                out += [self.extra_column(s, arm, joint) for s, lv in self.extras if lv == JOINT]
            out += [self.extra_column(s, arm) for s, lv in self.extras if lv == ARM]
        return (*out, *(s for s, lv in self.extras if lv == VEHICLE))

    def flight_columns(self) -> tuple[str, ...]:
        """Return every column of a flight log, in order (see the module docstring)."""
        names = ["time_s"]
        names += [f"{c}_ref_m" for c in POSITION_AXES] + [f"{a}_ref_rad" for a in ATTITUDE_ANGLES]
        names += [f"{c}_m" for c in POSITION_AXES] + [f"{a}_rad" for a in ATTITUDE_ANGLES]
        names += [*quaternion_columns(ref=True), *quaternion_columns()]
        names += [f"v{c}_m_s" for c in POSITION_AXES] + [f"w{c}_rad_s" for c in POSITION_AXES]
        for prefix in ("", "applied_"):
            names += [f"{prefix}uF_{c}_N" for c in POSITION_AXES] + [f"{prefix}utau_{c}_N_m" for c in POSITION_AXES]
        names += [f"disturbance_{c}_N" for c in POSITION_AXES]
        for arm in self.arms:
            for joint in self.joints(arm):
                names += [self.joint_column(arm, joint, cmd=True), self.joint_column(arm, joint)]
            names += [self.omega_column(arm, cmd=True), self.omega_column(arm)]
        names += [f"{c}_meas_m" for c in POSITION_AXES] + [f"{a}_meas_rad" for a in ATTITUDE_ANGLES]
        return (*names, *self.extra_columns(), *_FLAGS)

    def realtime_columns(self) -> tuple[str, ...]:
        """Return every column of a real-time flight log: :meth:`flight_columns` then :data:`TIMING_COLUMNS`."""
        return (*self.flight_columns(), *TIMING_COLUMNS)

    def bench_columns(self) -> tuple[str, ...]:
        """Return every column of a single-arm bench log (arm 1), in order."""
        names = ["time_s"]
        for joint in self.joints(1):
            names += [self.joint_column(1, joint, ref=True), self.joint_column(1, joint)]
        names += [self.omega_column(1, cmd=True), self.omega_column(1)]
        return (*names, *self.extra_columns(arms=(1,)))

    def flight_log(self, *, t_s, p_ref_W_m, rpy_ref_rad, p_WB_m, rpy_rad, q_ref_WB_wxyz, q_WB_wxyz, v_WB_m_s,
                   w_WB_B_rad_s, wrench_cmd_B, wrench_applied_B, force_W_N, joint_cmd_rad, joint_rad,
                   omega_cmd_rad_s, omega_rad_s, p_meas_W_m, rpy_meas_rad, extras: Mapping[str, np.ndarray],
                   saturated, singular) -> dict[str, np.ndarray]:
        """Return one vehicle's flight-log columns (name → ``(K,)``) from its ``(K, …)`` histories.

        Vectors are ``(K, 3)`` (wrenches ``(K, 6)``: u_F N then u_τ N·m; quaternions ``(K, 4)``, w first), joints
        ``(K, n_arms, n_joints)``, rotor speeds ``(K, n_arms)``; ``extras`` the plant's signals by name, ``(K,)``,
        ``(K, n_arms)`` or ``(K, n_arms, n_joints)``. The names and their order are :meth:`flight_columns`.
        """
        values: list[np.ndarray] = [t_s]
        for arr in (p_ref_W_m, rpy_ref_rad, p_WB_m, rpy_rad, q_ref_WB_wxyz, q_WB_wxyz, v_WB_m_s, w_WB_B_rad_s,
                    wrench_cmd_B, wrench_applied_B, force_W_N):
            values += [arr[:, i] for i in range(arr.shape[1])]
        for a in range(len(self.arm_joints)):
            for j in range(len(self.arm_joints[a])):
                values += [joint_cmd_rad[:, a, j], joint_rad[:, a, j]]
            values += [omega_cmd_rad_s[:, a], omega_rad_s[:, a]]
        for arr in (p_meas_W_m, rpy_meas_rad):
            values += [arr[:, i] for i in range(3)]
        values += self._extra_values(extras, range(len(self.arm_joints)))
        values += [saturated, singular]
        return dict(zip(self.flight_columns(), values, strict=True))

    def bench_log(self, *, t_s, joint_ref_rad, joint_rad, omega_cmd_rad_s, omega_rad_s,
                  extras: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Return a bench log's columns from its histories: joints ``(K, n_joints)`` of arm 1, rotor speeds
        ``(K,)``, ``extras`` as for :meth:`flight_log` (arm 1)."""
        values: list[np.ndarray] = [t_s]
        for j in range(len(self.joints(1))):
            values += [joint_ref_rad[:, j], joint_rad[:, j]]
        values += [omega_cmd_rad_s, omega_rad_s]
        values += self._extra_values(extras, (0,))
        return dict(zip(self.bench_columns(), values, strict=True))

    def _extra_values(self, extras: Mapping[str, np.ndarray], arm_indices) -> list[np.ndarray]:
        """Return the extra signals' ``(K,)`` columns in :meth:`extra_columns` order (arms by 0-based index)."""
        out = []
        for a in arm_indices:
            for j in range(len(self.arm_joints[a])):
                out += [extras[s][:, a, j] for s, lv in self.extras if lv == JOINT]
            out += [extras[s][:, a] for s, lv in self.extras if lv == ARM]
        return out + [extras[s] for s, lv in self.extras if lv == VEHICLE]

    # ------------------------------------------------------------------------------------------------ reading
    @classmethod
    def from_columns(cls, columns: Iterable[str]) -> LogSchema:
        """Return the schema a log's ``columns`` were written with: arms and joints from the rotor-speed and joint
        columns (flight or bench), extra signals from what is left. Inverse of :meth:`flight_columns` /
        :meth:`bench_columns` for the arms, joints and extras."""
        columns = [str(c) for c in columns]
        # Every per-arm column ends in _<arm number>: the largest is the arm count (a log of extra signals
        # alone, e.g. currents, has arms too).
        arms = range(1, 1 + max((int(tail) for c in columns if (tail := _arm_number(c)) is not None), default=0))
        arm_joints = []
        for arm in arms:
            suffix = f"_rad_{arm}"
            joints = [c.removesuffix(suffix) for c in columns if c.endswith(suffix) and _is_word(c.removesuffix(suffix))
                      and c.removesuffix(suffix) != "omega"]
            arm_joints.append(tuple(joints))
        schema = cls(arm_joints=tuple(arm_joints))
        known = set(schema.flight_columns()) | set(TIMING_COLUMNS) | (set(schema.bench_columns()) if arms else set())
        extras: dict[str, str] = {}
        for c in columns:
            if c in known or c in _FLAGS or c == "time_s":
                continue
            col = schema._parse_extra(c)
            if col is not None:
                level = JOINT if col.joint is not None else ARM if col.arm is not None else VEHICLE
                extras.setdefault(col.signal if level != JOINT else _JOINT_PREFIX + col.signal, level)
        return cls(arm_joints=schema.arm_joints, extras=tuple(extras.items()))

    def parse(self, name: str) -> Column:
        """Return what column ``name`` is of (:class:`Column`); raises ValueError for a name this schema does not
        write."""
        for arm in self.arms:
            tail = f"_{arm}"
            if not name.endswith(tail):
                continue
            stem = name.removesuffix(tail)
            if stem in ("omega_rad_s", "omega_cmd_rad_s"):
                return Column(stem, arm)
            for joint in self.joints(arm):
                for signal in ("rad", "cmd_rad", "ref_rad"):
                    if stem == f"{joint}_{signal}":
                        return Column(signal, arm, joint)
        col = self._parse_extra(name)
        if col is not None and self.extra_column(
                col.signal if col.joint is None else _JOINT_PREFIX + col.signal, col.arm, col.joint) in (
                self.extra_columns()):
            return col
        if name in self.flight_columns():
            return Column(name)
        raise ValueError(f"{name!r} is not a column of this log schema")

    def _parse_extra(self, name: str) -> Column | None:
        """Return an extra signal's :class:`Column` by the layout alone (per joint, per arm or per vehicle)."""
        head, _, tail = name.rpartition("_")
        if not (head and tail.isdigit()):
            return Column(name)
        arm = int(tail)
        if 1 <= arm <= len(self.arm_joints):
            for joint in self.joints(arm):
                if head.startswith(joint + "_"):
                    return Column(head.removeprefix(joint + "_"), arm, joint)
        return Column(head, arm)


def _arm_number(name: str) -> str | None:
    """Return the arm number's digits of a per-arm column ``<name>_<digits>``, else None."""
    head, _, tail = name.rpartition("_")
    return tail if head and tail.isdigit() else None


def _is_word(s: str) -> bool:
    """A joint name in a column: lower-case letters only (as ``alpha``, ``beta``), so ``x_cmd`` is not one."""
    return s.isalpha() and s.islower()
