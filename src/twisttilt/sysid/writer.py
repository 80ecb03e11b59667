"""Write fitted values back into a vehicle file, keeping every other line (comments included) as it was.

A fitted value replaces the ``key = { value = ..., source = "..." }`` line of its table (the
:class:`~twisttilt.sysid.result.FittedParameter` name is ``<table path>.<key>``, e.g.
``motors.propeller-bldc.kv_rpm_V`` is key ``kv_rpm_V`` of ``[motors.propeller-bldc]``) with
``{ value = <fit>, source = "fitted from FILE: <value> ± <σ> (1σ), R² …, n = …" }``. The result is checked by
loading it with :func:`twisttilt.load_vehicle` before it replaces the output file.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from twisttilt.errors import InputError
from twisttilt.sysid.result import FittedParameter
from twisttilt.vehicle import load_vehicle
from twisttilt.vehicle.loader import vehicle_path
from twisttilt.vehicle.params import Vehicle

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]\s][^\]]*?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^(\s*)([A-Za-z0-9_-]+)\s*=")
_INTEGER_KEYS = {"encoder_counts_per_rev"}


class VehicleWriteError(InputError):
    """A fitted value has no place in the base vehicle file (unknown table), or the result does not load."""


@dataclass(frozen=True, slots=True)
class SysidTargets:
    """The names the fits write to: the arm type of the first arm, its rotor's motor and its joints' motors.

    ``joint_motor`` is the first joint's (α's) gearmotor: the drag experiment reads its motor constant.
    ``joint_motors`` lists every distinct gearmotor of the arm type with the joints it drives, in joint order:
    ``(("alpha-gearmotor", ("alpha",)), ("beta-gearmotor", ("beta",)))`` for a file with a motor per joint,
    ``(("joint-gearmotor", ("alpha", "beta")),)`` for one whose joints share one entry.
    """

    arm_type: str
    rotor_motor: str
    joint_motor: str
    joint_motors: tuple[tuple[str, tuple[str, ...]], ...] = ()

    def __post_init__(self) -> None:
        if not self.joint_motors:
            object.__setattr__(self, "joint_motors", ((self.joint_motor, ()),))
        if self.joint_motors[0][0] != self.joint_motor:
            raise ValueError(f"SysidTargets: the first joint motor is {self.joint_motor!r} but joint_motors starts "
                             f"with {self.joint_motors[0][0]!r}")

    @property
    def shared(self) -> bool:
        """True when one gearmotor entry drives every joint of the arm type (one set of bench files)."""
        return len(self.joint_motors) == 1

    @classmethod
    def from_text(cls, text: str, *, where: str = "vehicle file") -> SysidTargets:
        """Return the targets read from the TOML ``text`` of a vehicle file."""
        doc = tomllib.loads(text)
        try:
            arm_type = doc["arms"][0]["type"]
            at = doc["arm_types"][arm_type]
            joints = [(j["name"], j["motor"]) for j in at["joints"]]
            by_motor: dict[str, list[str]] = {}
            for joint, motor in joints:
                by_motor.setdefault(motor, []).append(joint)
            return cls(arm_type=arm_type, rotor_motor=at["rotor"]["motor"], joint_motor=joints[0][1],
                       joint_motors=tuple((m, tuple(js)) for m, js in by_motor.items()))
        except (KeyError, IndexError, TypeError) as e:
            raise VehicleWriteError(
                f"{where}: cannot find the first arm's type, its rotor motor and its joints' names and motors ({e!r})"
            ) from None


def _toml_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ") + '"'


def _toml_number(key: str, value: float) -> str:
    if key in _INTEGER_KEYS:
        return str(round(value))
    if not math.isfinite(value):
        raise VehicleWriteError(f"{key}: cannot write the non-finite value {value}")
    return f"{value:.8g}" if "e" in f"{value:.8g}" or "." in f"{value:.8g}" else f"{value:.8g}.0"


def replace_values(text: str, values: Mapping[str, tuple[float, str]], *, where: str = "vehicle file") -> str:
    """Return ``text`` with each ``"table.path.key" → (value, source)`` written as ``key = { value, source }``.

    The key's existing line in ``[table.path]`` is replaced; a key the table lacks is added after the
    table's last key. A table path that the file does not have raises :class:`VehicleWriteError`.
    """
    lines = text.splitlines()
    wanted: dict[str, dict[str, tuple[float, str]]] = {}
    for name, vs in values.items():
        table, _, key = name.rpartition(".")
        if not table:
            raise VehicleWriteError(f"{where}: parameter name {name!r} has no table path")
        wanted.setdefault(table, {})[key] = vs
    found: set[str] = set()
    done: set[tuple[str, str]] = set()
    out: list[str] = []
    table: str | None = None
    last_key_index: dict[str, int] = {}

    def new_line(indent: str, key: str, value: float, source: str) -> str:
        return f"{indent}{key} = {{ value = {_toml_number(key, value)}, source = {_toml_string(source)} }}"

    for line in lines:
        h = _HEADER.match(line)
        if h and not line.lstrip().startswith("#"):
            # An array of tables ([[...]]) is not a target: fits address named tables only.
            table = h.group(2).strip() if h.group(1) == "[" else None
            if table is not None and table in wanted:
                found.add(table)
            out.append(line)
            continue
        k = _KEY.match(line)
        if k and table in wanted:
            last_key_index[table] = len(out)
            if k.group(2) in wanted[table]:
                value, source = wanted[table][k.group(2)]
                out.append(new_line(k.group(1), k.group(2), value, source))
                done.add((table, k.group(2)))
                continue
        out.append(line)
    missing_tables = sorted(set(wanted) - found)
    if missing_tables:
        raise VehicleWriteError(
            f"{where}: no table [{missing_tables[0]}] for the fitted values {sorted(wanted[missing_tables[0]])}"
        )
    # Keys the tables lack go after each table's last key, in a stable order (last table first keeps indices).
    for tbl in sorted(wanted, key=lambda t: -last_key_index.get(t, -1)):
        extra = [(key, vs) for key, vs in wanted[tbl].items() if (tbl, key) not in done]
        if not extra:
            continue
        if tbl not in last_key_index:
            raise VehicleWriteError(f"{where}: table [{tbl}] has no keys to place {sorted(k for k, _ in extra)} after")
        at = last_key_index[tbl] + 1
        out[at:at] = [new_line("", key, v, s) for key, (v, s) in extra]
    return "\n".join(out) + "\n"


def replace_name(text: str, name: str) -> str:
    """Return ``text`` with the top-level ``name = "..."`` line set to ``name``."""
    new, n = re.subn(r'(?m)^name\s*=\s*".*"\s*$', f"name = {_toml_string(name)}", text, count=1)
    if n != 1:
        raise VehicleWriteError("vehicle file has no top-level name line")
    return new


def base_text(base: str | Path) -> tuple[str, Path]:
    """Return (text, path) of a base vehicle: a built-in name or a file."""
    path = vehicle_path(base)
    return path.read_text(encoding="utf-8"), path


def write_vehicle_text(text: str, out: str | Path) -> Vehicle:
    """Write vehicle TOML ``text`` to ``out`` atomically after checking that it loads; return the Vehicle.

    The text is written to a temporary ``.toml`` next to ``out``, loaded with :func:`load_vehicle` (so every
    range check of the loader applies), and only then renamed over ``out``.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=".toml")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        load_vehicle(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return load_vehicle(out)


def write_fitted_vehicle(
    base: str | Path, params: Iterable[FittedParameter], out: str | Path, *, name: str | None = None
) -> Vehicle:
    """Write the base vehicle with every fitted parameter replaced (source "fitted from …") to ``out``.

    Returns the loaded fitted :class:`Vehicle`. Raises :class:`VehicleWriteError` for a parameter whose table
    the base file lacks, and the loader's error if a fitted value is out of the schema's range.
    """
    text, path = base_text(base)
    values = {p.name: (p.value, p.provenance()) for p in params}
    new = replace_values(text, values, where=str(path))
    if name is not None:
        new = replace_name(new, name)
    return write_vehicle_text(new, out)
