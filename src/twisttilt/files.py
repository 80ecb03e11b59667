"""Files: built-in data files (vehicles, scenarios, gains, sensors) shipped as ``<package>/data/*.toml``, found by
name or path; the one TOML reader every data file goes through; and atomic writes (a crash never leaves half a file).

Reading is two steps: :func:`read_toml` turns a file into a document (every failure an ``error`` naming the file),
and a :class:`TableReader` takes typed values out of it, each number a ``{ value = ..., source = "..." }`` table
whose source is recorded under its dotted key (every failure an ``error`` naming the file and the key).
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import stat
import tempfile
import tomllib
from collections.abc import Iterator
from importlib import resources
from pathlib import Path
from typing import Any

SOURCE_PREFIXES = ("dissertation", "assumed", "fitted")
"""How a ``source`` starts: read from the dissertation (table, section or figure named), assumed (the reason
follows), or fitted by ``twisttilt sysid fit``."""


MAX_TOML_CHARS = 1_000_000
"""Largest data file the reader accepts (the shipped ones are under 20 kB; a longer one is not a data file)."""


def builtin_names(package: str, *, folder: str = "data") -> list[str]:
    """Return the sorted names (file stems) of the TOML files in ``package``'s ``folder`` (e.g. ``data/sensors``)."""
    data = resources.files(package).joinpath(*folder.split("/"))
    return sorted(p.name.removesuffix(".toml") for p in data.iterdir() if p.name.endswith(".toml"))


def resolve(
    name_or_path: str | Path, *, package: str, kind: str, error: type[Exception], folder: str = "data"
) -> Path:
    """Return the file of a built-in ``kind`` name (in ``package``'s ``folder``), or ``name_or_path`` itself when it
    is a file.

    Raises ``error`` with a one-line message naming the file, or listing the built-in names.
    """
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise error(f"{p}: no such {kind} file")
        return p
    candidate = resources.files(package).joinpath(*folder.split("/"), f"{name_or_path}.toml")
    if not candidate.is_file():
        raise error(
            f"unknown {kind} {str(name_or_path)!r}: expected one of {builtin_names(package, folder=folder)} or a "
            ".toml path"
        )
    return Path(str(candidate))


def read_user_bytes(path: str | Path, *, kind: str, error: type[Exception], max_bytes: int) -> bytes:
    """Return the bytes of the user's ``kind`` file at ``path``: a regular file (a FIFO or device is refused
    without being opened, so nothing blocks) of at most ``max_bytes``. Raises ``error`` naming the file."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise error(f"{path}: no such {kind} file") from None
    except OSError as e:
        raise error(f"{path}: cannot read the {kind} file: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: not a regular file (a folder, pipe or device); expected a {kind} file")
    if st.st_size > max_bytes:
        raise error(f"{path}: the {kind} file is {st.st_size:,} bytes; expected at most {max_bytes:,}")
    try:
        return path.read_bytes()
    except OSError as e:
        raise error(f"{path}: cannot read the {kind} file: {e.strerror or e}") from None


def read_toml(path: str | Path, *, kind: str, error: type[Exception]) -> dict[str, Any]:
    """Return the parsed TOML document of the ``kind`` file at ``path`` (a UTF-8 byte-order mark is accepted).

    Raises ``error`` with a one-line message naming the file when it cannot be read, is not UTF-8 text or is
    not valid TOML.
    """
    path = Path(path)
    raw = read_user_bytes(path, kind=kind, error=error, max_bytes=4 * MAX_TOML_CHARS)
    try:
        # utf-8-sig: editors on Windows save UTF-8 with a byte-order mark, which tomllib rejects as a character.
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise error(f"{path}: not a UTF-8 text file: {e}") from None
    if len(text) > MAX_TOML_CHARS:
        raise error(f"{path}: the {kind} file is {len(text):,} characters long; expected at most {MAX_TOML_CHARS:,}")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: not a valid TOML file: {e}") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise error(f"{path}: arrays or tables nested too deeply to be a {kind} file") from None


class TableReader:
    """Reads typed, provenance-carrying values out of the nested tables of one TOML document.

    ``where`` arguments are dotted key prefixes ending in ``.`` (``"body."``, ``"arms[0]."``, ``""`` at the top);
    every error is ``error(f"{path}: key '{where}{key}': ...")``. :attr:`provenance` maps the dotted key of each
    ``{value, source}`` number read to its source.
    """

    def __init__(self, path: str | Path, *, error: type[Exception]) -> None:
        self.path = Path(path) if not isinstance(path, Path) else path
        self.error = error
        self.provenance: dict[str, str] = {}

    def fail(self, key: str, msg: str) -> Exception:
        """Return (to be raised) the reader's error for dotted ``key``."""
        return self.error(f"{self.path}: key '{key}': {msg}")

    def table(self, tbl: dict, key: str, where: str) -> dict:
        """Return the sub-table ``key`` of ``tbl`` (missing or not a table: an error)."""
        if key not in tbl:
            raise self.fail(f"{where}{key}", "missing table")
        if not isinstance(tbl[key], dict):
            raise self.fail(f"{where}{key}", f"expected a table, got {tbl[key]!r}")
        return tbl[key]

    def optional_table(self, tbl: dict, key: str, where: str) -> dict:
        """Return the sub-table ``key`` of ``tbl`` (absent: empty; present but not a table: an error)."""
        if key not in tbl:
            return {}
        return self.table(tbl, key, where)

    def tables(self, tbl: dict, key: str, where: str) -> list[dict]:
        """Return the array of tables ``[[key]]`` of ``tbl`` (absent: empty)."""
        raw = tbl.get(key, [])
        if not isinstance(raw, list) or not all(isinstance(t, dict) for t in raw):
            raise self.fail(f"{where}{key}", f"expected an array of tables [[...{key}]], got {raw!r}")
        return raw

    def string(self, tbl: dict, key: str, where: str, choices: tuple[str, ...] | None = None) -> str:
        """Return the string ``key`` of ``tbl``, one of ``choices`` when given."""
        if key not in tbl:
            raise self.fail(f"{where}{key}", "missing" + (f"; expected one of {list(choices)}" if choices else ""))
        val = tbl[key]
        if not isinstance(val, str) or (choices is not None and val not in choices):
            expected = f"one of {list(choices)}" if choices else "a string"
            raise self.fail(f"{where}{key}", f"expected {expected}, got {val!r}")
        return val

    def number(
        self, tbl: dict, key: str, where: str, *, size: int | None = None, lo: float = -math.inf,
        hi: float = math.inf, lo_open: bool = False, unit: str = "",
    ) -> Any:
        """Return a float (``size=None``) or a tuple of ``size`` floats from ``{value, source}``, in [lo, hi]."""
        full = f"{where}{key}"
        if key not in tbl:
            raise self.fail(full, f"missing; expected {{ value = ..., source = ... }} in {unit}")
        entry = tbl[key]
        if not isinstance(entry, dict) or set(entry) != {"value", "source"}:
            raise self.fail(full, f"expected {{ value = ..., source = \"...\" }}, got {entry!r}")
        source = entry["source"]
        if not isinstance(source, str) or not source.startswith(SOURCE_PREFIXES):
            raise self.fail(full, f"source must start with one of {list(SOURCE_PREFIXES)}, got {source!r}")
        raw = entry["value"]
        values = raw if isinstance(raw, list) else [raw]
        want = 1 if size is None else size
        if (size is None) == isinstance(raw, list) or len(values) != want:
            shape = "a number" if size is None else f"a list of {size} numbers"
            raise self.fail(full, f"expected {shape} in {unit}, got {raw!r}")
        out = []
        for v in values:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise self.fail(full, f"expected a finite number in {unit}, got {v!r}")
            bad = v <= lo if lo_open else v < lo
            if bad or v > hi:
                rng = f"{'(' if lo_open else '['}{lo}, {hi}]"
                raise self.fail(full, f"value {v} is outside the allowed range {rng} {unit}")
            out.append(float(v))
        self.provenance[full] = source
        return out[0] if size is None else tuple(out)

    def whole(self, tbl: dict, key: str, where: str, *, lo: int = 0, hi: float = math.inf, unit: str = "") -> int:
        """Return a whole number from ``{value, source}`` (an integer count: ticks, hertz, encoder counts)."""
        v = self.number(tbl, key, where, lo=lo, hi=hi, unit=unit)
        if v != int(v):
            raise self.fail(f"{where}{key}", f"expected a whole number of {unit}, got {v}")
        return int(v)

    def only(self, tbl: dict, allowed: set[str], where: str) -> None:
        """Raise the reader's error when ``tbl`` is not a table, or on its first key outside ``allowed``."""
        if not isinstance(tbl, dict):
            raise self.fail(where.removesuffix("."), f"expected a table, got {tbl!r}")
        extra = sorted(set(tbl) - allowed)
        if extra:
            raise self.fail(f"{where}{extra[0]}", f"unknown key; expected one of {sorted(allowed)}")


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, so a crash leaves no torso."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
        readable(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_folder(final: Path, *, error: type[Exception], overwrite: bool = False,
                  option: str = "--out") -> Iterator[Path]:
    """Yield a new temporary folder beside ``final`` to write a run's files into; when the block completes it
    becomes ``final`` (replacing a previous one whole with ``overwrite``), and when the block raises it is removed,
    so ``final`` is either the complete new run or untouched, never a mix of two runs' files.

    Checked before the block runs (``error`` naming ``option``): ``final`` must be a folder name, not an existing
    file, not a non-empty folder unless ``overwrite``, and its parent must be writable.
    """
    final = Path(final)
    if str(final) in ("", "."):
        raise error(f"{option} {str(final)!r}: expected the name of a new folder")
    if final.exists() and not final.is_dir():
        raise error(f"{option} {final}: it is a file; expected a new folder")
    check_output_path(final, error=error, option=option, folder=True)
    if final.is_dir() and any(final.iterdir()) and not overwrite:
        raise error(f"{option} {final}: the folder already holds files; expected a new or empty folder "
                    "(--overwrite replaces it whole)")
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.partial-"))
    except OSError as e:
        raise error(f"{option} {final}: cannot write there ({e.strerror or e})") from None
    try:
        yield tmp
        readable(tmp, folder=True)
        if final.exists():
            aside = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.old-"))
            os.replace(final, aside / final.name)
            os.replace(tmp, final)
            shutil.rmtree(aside, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def readable(path: str | Path, *, folder: bool = False) -> None:
    """Give a temporary file (``folder``: folder) the mode a plain ``open`` (``mkdir``) would: mkstemp and mkdtemp
    make them owner-only."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, (0o777 if folder else 0o666) & ~umask)


def check_output_path(path: Path, *, error: type[Exception], option: str, folder: bool = False) -> Path:
    """Return ``path`` after checking, before any work, that an output file (``folder``: an output folder) can be
    written there: not an existing folder (``folder``: not an existing file), no existing file among its parents,
    and a parent that exists or can be made and is writable. Refused as ``error`` naming ``option``."""
    path = Path(path)
    if str(path) in ("", "."):
        raise error(f"{option} {str(path)!r}: expected the name of a {'folder' if folder else 'file'}")
    if folder and path.exists() and not path.is_dir():
        raise error(f"{option} {path}: it is a file; expected a folder")
    if not folder and path.is_dir():
        raise error(f"{option} {path}: it is a folder; expected a file name")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise error(f"{option} {path}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise error(f"{option} {path}: cannot write in {parent}")
            break
    return path
