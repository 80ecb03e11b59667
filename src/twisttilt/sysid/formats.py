"""The bench data formats, one per section 4.2 experiment: file name, columns, constants, minimum rows.

This table is the single place the formats are defined; the README table is generated from the same words.
The gearmotor experiments (:data:`JOINT_MOTOR_KEYS`) are done once per joint gearmotor: ``gearmotor_alpha.csv``
and ``gearmotor_beta.csv`` where the vehicle has a motor per joint, ``gearmotor.csv`` where its joints share one.
Every file is read by :func:`twisttilt.sysid.csvio.read_bench_table` (``name [unit]`` header, ``# name [unit] =
value`` constant lines). Units are SI; ``[1]`` is dimensionless; ``[count]`` and ``[rev]`` are counts.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from twisttilt.sysid.csvio import BenchTable, read_bench_table
from twisttilt.sysid.result import BenchDataError


@dataclass(frozen=True, slots=True)
class BenchFormat:
    """One experiment's file layout; ``pattern`` is the file name (a glob for one file per supply voltage)."""

    key: str
    pattern: str
    description: str
    columns: Mapping[str, str]
    constants: Mapping[str, str] = field(default_factory=dict)
    optional: Mapping[str, str] = field(default_factory=dict)
    min_rows: int = 5
    time_column: str | None = None

    def __post_init__(self) -> None:
        if self.time_column is not None and self.time_column not in self.columns:
            raise ValueError(f"format {self.key}: time column {self.time_column!r} is not a column")
        if self.min_rows < 1:
            raise ValueError(f"format {self.key}: min_rows must be ≥ 1")

    def read(self, path: str | Path) -> BenchTable:
        """Return the parsed :class:`BenchTable` of ``path``; BenchDataError naming file, line, column if bad."""
        return read_bench_table(
            path,
            columns=self.columns,
            optional=self.optional,
            constants=self.constants,
            min_rows=self.min_rows,
            time_column=self.time_column,
        )

    def files(self, bench_dir: str | Path) -> list[Path]:
        """Return the sorted files of this format in ``bench_dir`` (empty if there are none)."""
        return sorted(Path(bench_dir).glob(self.pattern))

    def joint_file_name(self, joint: str) -> str:
        """Return the name of this experiment's file for one joint's own motor: ``gearmotor_beta.csv``.

        Only the single-file gearmotor experiments (gearmotor, inductance, encoder) have one file per joint
        motor; a bench whose joints share one gearmotor has the plain ``gearmotor.csv`` instead.
        """
        if self.key not in JOINT_MOTOR_KEYS:
            raise ValueError(f"format {self.key} is not a per-joint-motor experiment (those are {JOINT_MOTOR_KEYS})")
        stem, dot, ext = self.pattern.rpartition(".")
        return f"{stem}_{joint}{dot}{ext}"

    def motor_file(self, bench_dir: str | Path, joints: tuple[str, ...]) -> tuple[Path | None, str | None]:
        """Return (the file of the gearmotor that drives ``joints``, a note on the choice, or None).

        The motor's own file ``<stem>_<joint>.csv`` of one of its joints, else the shared ``<stem>.csv`` (a bench
        made for a vehicle whose joints share one motor, or for either motor when only that one exists); None when
        neither exists. A motor with several own files (joints that share it in the base vehicle, each with its
        own file) is ambiguous: BenchDataError naming them.
        """
        d = Path(bench_dir)
        own = [p for j in joints if (p := d / self.joint_file_name(j)).is_file()]
        shared = d / self.pattern
        if len(own) > 1:
            raise BenchDataError(own[1], f"joints {', '.join(joints)} share one gearmotor in the base vehicle, but "
                                 f"the bench has a file for each ({', '.join(p.name for p in own)}); give the base "
                                 "vehicle a [motors.*] entry per joint, or keep one file")
        if own:
            note = f"{shared.name} not used for joint {own[0].stem.rsplit('_', 1)[1]}: {own[0].name} is its own" \
                if shared.is_file() else None
            return own[0], note
        return (shared, None) if shared.is_file() else (None, None)


THRUST = BenchFormat(
    key="thrust",
    pattern="thrust.csv",
    description="thrust on the fulcrum (Fig. 4.2): steady propeller speed and the scale reading on the other "
    "side; force = scale · g · lever_arm_scale / lever_arm_propeller",
    columns={"omega": "rad/s", "scale": "kg"},
    constants={"lever_arm_propeller": "m", "lever_arm_scale": "m", "gravity": "m/s^2"},
    min_rows=5,
)
DRAG = BenchFormat(
    key="drag",
    pattern="drag.csv",
    description="drag from the α-motor current (Fig. 4.3, eq. 4.17–4.19): α held with β = 90°, steady speed "
    "and α-motor current; bias current (propeller off) and output-shaft motor constant N·k_t as constants",
    columns={"omega": "rad/s", "current": "A"},
    constants={"bias_current": "A", "motor_constant": "N*m/A"},
    min_rows=5,
)
GEARMOTOR = BenchFormat(
    key="gearmotor",
    pattern="gearmotor.csv",
    description="gearmotor constant: applied voltage and steady output-shaft speed, unloaded; the optional "
    "current column removes the friction bias (V − R·i = N·k_e·ω)",
    columns={"voltage": "V", "omega": "rad/s"},
    optional={"current": "A"},
    constants={"gear_ratio": "1", "resistance": "ohm"},
    min_rows=5,
)
INDUCTANCE = BenchFormat(
    key="inductance",
    pattern="inductance.csv",
    description="inductance (Fig. 4.4, eq. 4.20–4.23): square-wave input and the voltage across R1, "
    "uniformly sampled (oscilloscope)",
    columns={"time": "s", "v_in": "V", "v_r1": "V"},
    constants={"r1": "ohm", "motor_resistance": "ohm"},
    min_rows=50,
    time_column="time",
)
ENCODER = BenchFormat(
    key="encoder",
    pattern="encoder.csv",
    description="encoder counts per revolution: whole output-shaft turns made by hand and the counts read",
    columns={"turns": "rev", "counts": "count"},
    min_rows=3,
)
ESC = BenchFormat(
    key="esc",
    pattern="esc_*.csv",
    description="ESC steps (Fig. 4.6), one file per supply voltage: PWM duty steps and the measured "
    "propeller speed over time",
    columns={"time": "s", "duty": "1", "omega": "rad/s"},
    constants={"supply": "V"},
    min_rows=50,
    time_column="time",
)

JOINT_MOTOR_KEYS = ("gearmotor", "inductance", "encoder")
"""The experiments done once per joint gearmotor: ``<stem>_<joint>.csv`` for a joint's own motor, ``<stem>.csv``
for one shared by every joint (section 4.2: each of α and β has its own N, k_t, R, J_in, J_out, b_out and L)."""

FORMATS: dict[str, BenchFormat] = {f.key: f for f in (THRUST, DRAG, GEARMOTOR, INDUCTANCE, ENCODER, ESC)}
"""The formats this module fits, by key (joint friction and the single-arm runs are in friction/validation)."""
