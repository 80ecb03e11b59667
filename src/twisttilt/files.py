"""Files: built-in data files (vehicles, scenarios) shipped as ``<package>/data/*.toml``, found by name or path,
and atomic writes (a crash never leaves half a file)."""

from __future__ import annotations

import os
import tempfile
from importlib import resources
from pathlib import Path


def builtin_names(package: str) -> list[str]:
    """Return the sorted names (file stems) of the TOML files in ``package``'s ``data`` folder."""
    data = resources.files(package) / "data"
    return sorted(p.name.removesuffix(".toml") for p in data.iterdir() if p.name.endswith(".toml"))


def resolve(name_or_path: str | Path, *, package: str, kind: str, error: type[Exception]) -> Path:
    """Return the file of a built-in ``kind`` name, or ``name_or_path`` itself when it is a file.

    Raises ``error`` with a one-line message naming the file, or listing the built-in names.
    """
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise error(f"{p}: no such {kind} file")
        return p
    candidate = resources.files(package) / "data" / f"{name_or_path}.toml"
    if not candidate.is_file():
        raise error(
            f"unknown {kind} {str(name_or_path)!r}: expected one of {builtin_names(package)} or a .toml path"
        )
    return Path(str(candidate))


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


def readable(path: str) -> None:
    """Give a temporary file the mode a plain ``open`` would (mkstemp makes it owner-only)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)
