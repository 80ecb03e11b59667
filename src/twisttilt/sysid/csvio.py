"""Bench data files: CSV with a ``name [unit]`` header and ``# name [unit] = value`` constant lines.

Layout of every bench file (section 4.2 experiments; the per-experiment columns are in
:mod:`twisttilt.sysid.formats`)::

    # thrust on the fulcrum (dissertation section 4.2)      <- free comment
    # lever_arm_thrust [m] = 0.30                          <- a constant: name, unit, value
    omega [rad/s], scale [kg]                              <- header: one ``name [unit]`` per column
    100.0, 0.0123
    ...

Line numbers in errors count every line of the file from 1, as a text editor does. A unit is compared as
written (``rad/s`` is not ``rad s^-1``); a dimensionless column is written ``[1]``. Columns not asked for
are ignored, so a file may carry extra data.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twisttilt.files import read_user_bytes, write_atomic
from twisttilt.sysid.result import BenchDataError

MAX_CSV_BYTES = 100_000_000
"""Largest bench data file read (the 500 Hz single-arm runs of section 4.3 are a few MB)."""
MAX_LINE_CHARS = 100_000
"""Longest line of a bench data file (a header or a row of numbers is well under a few hundred characters)."""
_HEADER_CELL = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*\[([^\]]*)\]\s*$")
_CONSTANT = re.compile(r"^#\s*([A-Za-z_][A-Za-z0-9_]*)\s*\[([^\]]*)\]\s*=\s*(\S+)\s*$")


@dataclass(frozen=True, slots=True)
class BenchTable:
    """A parsed bench file: column arrays and constants in SI, with their units and the data lines.

    ``lines[i]`` is the file line (1-based) of row ``i``, so a fit can name the line of a bad point.
    """

    path: Path
    columns: Mapping[str, np.ndarray]
    units: Mapping[str, str]
    constants: Mapping[str, float] = field(default_factory=dict)
    constant_units: Mapping[str, str] = field(default_factory=dict)
    constant_lines: Mapping[str, int] = field(default_factory=dict)
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    def __post_init__(self) -> None:
        n = {len(v) for v in self.columns.values()}
        if len(n) > 1:
            raise ValueError(f"{self.path}: columns have different lengths {sorted(n)}")

    @property
    def n_rows(self) -> int:
        return len(self.lines)

    def constant(self, name: str, unit: str) -> float:
        """Return the constant ``name`` (a float in ``unit``); BenchDataError if absent or in another unit."""
        if name not in self.constants:
            raise BenchDataError(self.path, f"missing constant line '# {name} [{unit}] = <value>'")
        if self.constant_units[name] != unit:
            raise BenchDataError(
                self.path,
                f"constant {name} is in [{self.constant_units[name]}], expected [{unit}]",
                line=self.constant_lines[name],
            )
        return self.constants[name]


def _parse_float(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def read_bench_table(
    path: str | Path,
    *,
    columns: Mapping[str, str],
    optional: Mapping[str, str] | None = None,
    constants: Mapping[str, str] | None = None,
    min_rows: int,
    time_column: str | None = None,
) -> BenchTable:
    """Return the :class:`BenchTable` of ``path``: required ``columns`` and ``constants`` (name → unit).

    Raises :class:`BenchDataError` naming the file, line and column for: no header, a missing column or
    constant, a wrong unit (naming the expected one), a row with the wrong number of cells, a NaN, infinite or
    non-numeric cell, fewer than ``min_rows`` data rows, or a ``time_column`` that does not strictly increase.
    """
    path = Path(path)
    optional = dict(optional or {})
    constants = dict(constants or {})
    raw = read_user_bytes(path, kind="bench data", max_bytes=MAX_CSV_BYTES,
                          error=lambda msg: BenchDataError(path, msg.removeprefix(f"{path}: ")))
    try:
        # utf-8-sig: Excel's "CSV UTF-8" starts with a byte-order mark; CRLF line ends are split by splitlines.
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise BenchDataError(path, f"not a UTF-8 text file ({e.reason})") from None

    const_vals: dict[str, float] = {}
    const_units: dict[str, str] = {}
    const_lines: dict[str, int] = {}
    header: list[str] | None = None
    header_line = 0
    rows: list[tuple[int, list[str]]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            m = _CONSTANT.match(stripped)
            if m:
                value = _parse_float(m.group(3))
                if value is None or not math.isfinite(value):
                    raise BenchDataError(
                        path, f"constant {m.group(1)}: expected a finite number, got {m.group(3)!r}", line=lineno
                    )
                const_vals[m.group(1)] = value
                const_units[m.group(1)] = m.group(2).strip()
                const_lines[m.group(1)] = lineno
            continue
        if len(raw) > MAX_LINE_CHARS:
            raise BenchDataError(path, f"the line is {len(raw):,} characters long; a bench data line holds a few "
                                       f"numbers (at most {MAX_LINE_CHARS:,} characters)", line=lineno)
        try:
            cells = next(csv.reader([raw], skipinitialspace=True))
        except csv.Error as e:
            raise BenchDataError(path, f"not a CSV line ({e})", line=lineno) from None
        if header is None:
            header, header_line = cells, lineno
        else:
            rows.append((lineno, cells))
    if header is None:
        raise BenchDataError(path, "no header row; expected cells like 'omega [rad/s]'")

    names: list[str] = []
    units: dict[str, str] = {}
    for cell in header:
        m = _HEADER_CELL.match(cell)
        if not m:
            raise BenchDataError(path, f"header cell {cell!r}: expected 'name [unit]'", line=header_line)
        name, unit = m.group(1), m.group(2).strip()
        if name in units:
            raise BenchDataError(path, "column appears twice in the header", line=header_line, column=name)
        names.append(name)
        units[name] = unit

    wanted = {**columns, **{k: v for k, v in optional.items() if k in units}}
    for name, unit in columns.items():
        if name not in units:
            raise BenchDataError(
                path, f"missing column '{name} [{unit}]' (header has {names})", line=header_line, column=name
            )
    for name, unit in wanted.items():
        if units[name] != unit:
            raise BenchDataError(path, f"unit [{units[name]}], expected [{unit}]", line=header_line, column=name)
    for name, unit in constants.items():
        if name not in const_vals:
            raise BenchDataError(path, f"missing constant line '# {name} [{unit}] = <value>'")
        if const_units[name] != unit:
            raise BenchDataError(
                path, f"constant {name} is in [{const_units[name]}], expected [{unit}]", line=const_lines[name]
            )

    index = {n: i for i, n in enumerate(names)}
    data = {n: np.empty(len(rows)) for n in wanted}
    for r, (lineno, cells) in enumerate(rows):
        if len(cells) != len(names):
            raise BenchDataError(path, f"{len(cells)} cells, expected {len(names)} as in the header", line=lineno)
        for n in wanted:
            cell = cells[index[n]].strip()
            value = _parse_float(cell)
            if value is None or not math.isfinite(value):
                raise BenchDataError(path, f"{cell!r} is not a finite number", line=lineno, column=n)
            data[n][r] = value
    if len(rows) < min_rows:
        raise BenchDataError(path, f"{len(rows)} data rows, expected at least {min_rows}")
    lines = np.array([ln for ln, _ in rows], dtype=int)
    if time_column is not None:
        t = data[time_column]
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise BenchDataError(
                path,
                f"time {t[k]:g} does not increase after {t[k - 1]:g} (line {lines[k - 1]}); "
                "expected strictly increasing time",
                line=int(lines[k]),
                column=time_column,
            )
    return BenchTable(
        path=path,
        columns=data,
        units={n: units[n] for n in wanted},
        constants={n: const_vals[n] for n in const_vals},
        constant_units=const_units,
        constant_lines=const_lines,
        lines=lines,
    )


def read_bench_csv(
    path: str | Path,
    *,
    columns: Mapping[str, str],
    optional: Mapping[str, str] | None = None,
    min_rows: int,
    time_column: str | None = None,
) -> dict[str, np.ndarray]:
    """Return the ``(n,)`` arrays of the required (and present optional) columns of ``path``, by name.

    The checks are those of :func:`read_bench_table`; use that function for the ``#`` constant lines.
    """
    table = read_bench_table(path, columns=columns, optional=optional, min_rows=min_rows, time_column=time_column)
    return dict(table.columns)


def read_bench_constants(path: str | Path, constants: Mapping[str, str]) -> dict[str, float]:
    """Return the ``# name [unit] = value`` constants of ``path`` asked for in ``constants`` (name → unit)."""
    table = read_bench_table(path, columns={}, constants=constants, min_rows=0)
    return {n: table.constants[n] for n in constants}


def format_bench_csv(
    columns: Mapping[str, tuple[str, np.ndarray]],
    *,
    constants: Mapping[str, tuple[str, float]] | None = None,
    comment: str = "",
    digits: int = 10,
) -> str:
    """Return the text of a bench file: ``columns`` maps name → (unit, (n,) values), constants name → (unit, value)."""
    out = io.StringIO()
    for line in comment.splitlines():
        out.write(f"# {line}\n" if line else "#\n")
    for name, (unit, value) in (constants or {}).items():
        out.write(f"# {name} [{unit}] = {float(value):.{digits}g}\n")
    out.write(", ".join(f"{n} [{u}]" for n, (u, _) in columns.items()) + "\n")
    arrays = [np.asarray(v, dtype=float) for _, v in columns.values()]
    n = {a.shape for a in arrays}
    if len(n) != 1 or len(next(iter(n))) != 1:
        raise ValueError(f"bench columns must be 1-D and of one length, got shapes {sorted(n)}")
    for row in zip(*arrays, strict=True):
        out.write(", ".join(f"{x:.{digits}g}" for x in row) + "\n")
    return out.getvalue()


def write_bench_csv(
    path: str | Path,
    columns: Mapping[str, tuple[str, np.ndarray]],
    *,
    constants: Mapping[str, tuple[str, float]] | None = None,
    comment: str = "",
) -> Path:
    """Write a bench file atomically (see :func:`format_bench_csv`) and return its path."""
    path = Path(path)
    write_atomic(path, format_bench_csv(columns, constants=constants, comment=comment))
    return path
