"""Write fitted values back into a vehicle file, keeping every other line (comments included) as it was (tomlkit).

A fitted value replaces the ``key = { value = ..., source = "..." }`` line of its table (the
:class:`~twisttilt.sysid.result.FittedParameter` name is ``<table path>.<key>``, e.g.
``motors.propeller-bldc.kv_rpm_V`` is key ``kv_rpm_V`` of ``[motors.propeller-bldc]``) with
``{ value = <fit>, source = "fitted from FILE: <value> ± <σ> (1σ), R² …, n = …" }``. The result is checked by
loading it with :func:`twisttilt.load_vehicle` before it replaces the output file.
"""

from __future__ import annotations

import math
import os
import tempfile
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import tomlkit
import tomlkit.exceptions
import tomlkit.items
from tomlkit.container import Container
from tomlkit.items import Table

from twisttilt.errors import InputError
from twisttilt.sysid.result import FittedParameter
from twisttilt.vehicle import load_vehicle
from twisttilt.vehicle.loader import vehicle_path
from twisttilt.vehicle.params import Vehicle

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


def _number(key: str, value: float) -> float | int:
    """Return the value as written: an integer for a count, else the float rounded to 8 significant digits (a fit's
    standard error is far above the ninth digit, and the file stays readable)."""
    if key in _INTEGER_KEYS:
        return round(value)
    if not math.isfinite(value):
        raise VehicleWriteError(f"{key}: cannot write the non-finite value {value}")
    return float(f"{value:.8g}")


def _entry(key: str, value: float, source: str) -> tomlkit.items.InlineTable:
    """Return ``{ value = …, source = "…" }`` as a tomlkit inline table in the vehicle files' spacing."""
    text = (f"x = {{ value = {tomlkit.item(_number(key, value)).as_string()}, "
            f"source = {tomlkit.string(source.replace(chr(10), ' ')).as_string()} }}")
    return tomlkit.parse(text)["x"]


def _table(doc: tomlkit.TOMLDocument, path: str) -> Container | Table | None:
    """Return the named table at dotted ``path`` (``motors.propeller-bldc``), or None if the file has none there.
    An array of tables is not a target: fits address named tables only."""
    node = doc
    for part in path.split("."):
        if not isinstance(node, Container | Table) or part not in node:
            return None
        node = node[part]
    return node if isinstance(node, Table) else None


def replace_values(text: str, values: Mapping[str, tuple[float, str]], *, where: str = "vehicle file") -> str:
    """Return ``text`` with each ``"table.path.key" → (value, source)`` written as ``key = { value, source }``.

    tomlkit edits the document in place: the key's existing entry in ``[table.path]`` takes the new value where
    it stands, a key the table lacks is appended to it, and every other line, comment and blank line is kept as
    it was. A table path that the file does not have raises :class:`VehicleWriteError`.
    """
    try:
        doc = tomlkit.parse(text)
    except tomlkit.exceptions.ParseError as e:
        raise VehicleWriteError(f"{where}: not valid TOML ({e})") from None
    for name, (value, source) in values.items():
        path, _, key = name.rpartition(".")
        if not path:
            raise VehicleWriteError(f"{where}: parameter name {name!r} has no table path")
        table = _table(doc, path)
        if table is None:
            keys = sorted(k.rpartition(".")[2] for k in values if k.rpartition(".")[0] == path)
            raise VehicleWriteError(f"{where}: no table [{path}] for the fitted values {keys}")
        table[key] = _entry(key, value, source)
    return tomlkit.dumps(doc)


def replace_name(text: str, name: str) -> str:
    """Return ``text`` with the top-level ``name = "..."`` entry set to ``name``."""
    doc = tomlkit.parse(text)
    if not isinstance(doc.get("name"), str):
        raise VehicleWriteError("vehicle file has no top-level name line")
    doc["name"] = name
    return tomlkit.dumps(doc)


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
