"""Built-in data files (vehicles, scenarios) shipped as ``<package>/data/*.toml``, found by name or path."""

from __future__ import annotations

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
