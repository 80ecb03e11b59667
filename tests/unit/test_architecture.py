"""The tree's rules, checked from the source: layers import downward only, private names stay in their module,
and the light entry points import no physics engine or plotting library."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "twisttilt"

# Bottom to top: a module may import from its own layer and the ones before it, never from a later one.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("twisttilt.rotations", "twisttilt.files", "twisttilt.clock", "twisttilt.errors", "twisttilt.kernels"),
    ("twisttilt.vehicle",),
    ("twisttilt.kinematics",),
    ("twisttilt.models",),
    ("twisttilt.control",),
    ("twisttilt.scenarios",),
    ("twisttilt.sim",),
    ("twisttilt.analysis",),
    ("twisttilt.sysid", "twisttilt.studies"),
    ("twisttilt.link",),
    ("twisttilt.app", "twisttilt.__main__"),
)


def _layer(module: str) -> int | None:
    for rank, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return rank
    return None


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path):
    """Yield ``(imported module, imported names, line)`` of every twisttilt import in ``path``, lazy ones too."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("twisttilt"):
            yield node.module, [a.name for a in node.names], node.lineno
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("twisttilt"):
                    yield a.name, [], node.lineno


MODULES = sorted(SRC.rglob("*.py"))


def test_every_module_has_a_layer():
    missing = [name for name in map(_module_name, MODULES) if name != "twisttilt" and _layer(name) is None]
    assert missing == []


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_no_import_from_a_layer_above(path: Path):
    here = _module_name(path)
    if here == "twisttilt":  # the package's front door re-exports the vehicle loader
        return
    rank = _layer(here)
    upward = [f"line {line}: {mod}" for mod, _, line in _imports(path)
              if (r := _layer(mod)) is not None and rank is not None and r > rank]
    assert upward == [], f"{here} (layer {rank}) imports from a layer above"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_no_private_name_crosses_a_module_boundary(path: Path):
    here = _module_name(path)
    crossing = [f"line {line}: {name} from {mod}" for mod, names, line in _imports(path) if mod != here
                for name in names if name.startswith("_") and not name.startswith("__")]
    assert crossing == []


@pytest.mark.parametrize("code", ["import twisttilt.vehicle", "import twisttilt.app.cli"])
def test_light_entry_points_import_no_engine_or_plotting(code: str):
    heavy = ('mujoco', 'matplotlib', 'numba', 'dask', 'optuna', 'pymavlink')
    probe = f"{code}; import sys; print(sorted(m for m in {heavy!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_layout_page_names_every_package_and_module():
    """docs/layout.md (which the README's Layout section summarises) tells the tree's story: every package and
    every module of src/twisttilt is named there, and the README names every package."""
    root = SRC.parents[1]
    page = (root / "docs" / "layout.md").read_text(encoding="utf-8")
    readme = (root / "README.md").read_text(encoding="utf-8")
    for path in sorted(SRC.rglob("*.py")):
        if path.name == "__init__.py" or "__pycache__" in path.parts:
            continue
        assert path.name in page, f"docs/layout.md does not name {path.relative_to(SRC)}"
    for pkg in sorted(p for p in SRC.iterdir() if p.is_dir() and (p / "__init__.py").exists()):
        assert f"{pkg.name}/" in page, f"docs/layout.md does not name the package {pkg.name}/"
        assert f"`{pkg.name}/`" in readme, f"the README's Layout section does not name {pkg.name}/"
