"""The README's and the documentation's code blocks work as written (a snippet that fails is the first thing a
newcomer meets), their links resolve, and nothing refers to files outside the repository.

- ```python blocks run, each in a fresh interpreter in an empty folder. A block whose first line is
  ``# not run: <reason>`` is compiled and its imports executed instead (minutes of Dask work, say); one whose first
  line is ``# slow: <reason>`` runs in the slow tier.
- ```sh blocks: every ``twisttilt …`` line without placeholders (``NAME``, ``[…]``, ``…``) must parse with the real
  command-line parser (it is not run: the tutorials' Python blocks run the same work, and the CLI tests run the
  commands), every ``make TARGET`` must be a Makefile target and every ``pip install '.[EXTRA]'`` an extra of
  pyproject.toml. Other programs (a ground station, openssl) are not checked: they are not part of twisttilt.
- ```toml blocks parse as TOML.
"""

from __future__ import annotations

import ast
import os
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", flags=re.S | re.M)
PLACEHOLDER = re.compile(r"\[|\]|\.\.\.|…|\b(NAME|FILE|DIR|PATH|SPEC|HOST|PORT|ADDRESS|K|N|S|T|B|C|OUT_DIR|VEHICLE)\b")


def _blocks(lang: str) -> list[tuple[str, int, str]]:
    out = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for m in FENCE.finditer(text):
            if m.group(1) == lang:
                out.append((str(page.relative_to(ROOT)), text[: m.start()].count("\n") + 1, m.group(2)))
    return out


PYTHON = _blocks("python")
SHELL = _blocks("sh")
TOML = _blocks("toml")


def _param(block: tuple[str, int, str]):
    page, line, code = block
    first = code.splitlines()[0] if code.strip() else ""
    marks = [pytest.mark.slow] if first.startswith("# slow:") else []
    return pytest.param(code, id=f"{page}:{line}", marks=marks)


def test_the_readme_and_every_tutorial_have_python_blocks():
    pages = {page for page, _, _ in PYTHON}
    assert "README.md" in pages
    tutorials = {p.relative_to(ROOT).as_posix() for p in (ROOT / "docs" / "tutorials").glob("*.md")}
    assert len(tutorials) >= 7 and tutorials <= pages, sorted(tutorials - pages)


def _imports_only(code: str) -> str:
    """The block's import statements (a block marked not run: a renamed or moved name still fails)."""
    tree = ast.parse(code)
    return "\n".join(ast.unparse(node) for node in tree.body if isinstance(node, ast.Import | ast.ImportFrom))


@pytest.mark.parametrize("code", [_param(b) for b in PYTHON])
def test_python_block_runs(code: str, tmp_path: Path):
    first = code.splitlines()[0]
    if first.startswith("# not run:"):
        assert len(first) > len("# not run: ") + 5, "say why the block is not run"
        compile(code, "<block>", "exec")
        code = _imports_only(code)
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900, cwd=tmp_path,
                          env=env)
    assert done.returncode == 0, done.stderr[-3000:]


def _commands(code: str) -> list[str]:
    """The lines of a shell block, comments and a trailing ``&`` removed, continuation lines joined."""
    joined = code.replace("\\\n", " ")
    lines = []
    for raw in joined.splitlines():
        line = raw.split(" #", 1)[0].strip() if not raw.lstrip().startswith("#") else ""
        line = line.removesuffix("&").strip()
        if line:
            lines.append(line)
    return lines


@pytest.mark.parametrize("code", [_param(b) for b in SHELL])
def test_shell_block_names_real_commands_options_targets_and_extras(code: str):
    from twisttilt.app.cli import build_parser

    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["optional-dependencies"]
    commands = set(build_parser()._subparsers._group_actions[0].choices)  # the subcommand names
    for line in _commands(code):
        words = line.split()
        if words[0] == "twisttilt":
            named = [w for w in words[1:] if not w.startswith("-")][:1]
            assert not named or named[0] in commands or PLACEHOLDER.search(named[0]), f"{line!r}: no such command"
            if PLACEHOLDER.search(line) or "|" in line:
                continue  # a synopsis: its command name at least must exist
            try:
                build_parser().parse_args(shlex.split(line)[1:])
            except SystemExit as e:
                pytest.fail(f"{line!r} does not parse (exit {e.code})")
        elif words[0] == "make":
            for target in words[1:]:
                assert re.search(rf"^{re.escape(target)}:", makefile, flags=re.M), f"no make target {target!r}"
        elif words[:2] == ["pip", "install"]:
            for arg in shlex.split(line)[2:]:
                m = re.fullmatch(r"(?:-e\s*)?\.(?:\[(\w+)\])?", arg)
                if arg == "-e":
                    continue
                assert m, f"{line!r}: expected . or .[extra]"
                assert m.group(1) is None or m.group(1) in extras, f"{line!r}: no extra {m.group(1)!r}"


@pytest.mark.parametrize("code", [_param(b) for b in TOML])
def test_toml_block_parses(code: str):
    tomllib.loads(code)


LINK = re.compile(r"\]\(([^)\s]+)\)")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page: Path):
    """Every relative link of a page names a file of the repository (the docs site's build checks its own pages'
    links and anchors; the README is outside the site, so its links are checked here)."""
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    for target in LINK.findall(text):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue
        path = (page.parent / target.split("#", 1)[0]).resolve()
        assert path.exists(), f"{page.relative_to(ROOT)}: link {target!r} names no file"


def test_nothing_refers_to_files_outside_the_repository():
    """The specification's files (a design note and the dissertation's text) live outside the repository: what the
    code relies on is written in docs/, and nothing may point at them."""
    pattern = re.compile(r"shared/|DESIGN\.md|seeds/0")
    offenders = []
    for folder in ("src", "tests", "bench", "examples", "docs"):
        for path in (ROOT / folder).rglob("*"):
            if path.suffix not in {".py", ".md", ".toml", ".txt", ".yml", ".cff", ".csv"} or "egg-info" in str(path):
                continue
            if path == Path(__file__).resolve():
                continue
            for k, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
                if pattern.search(line):
                    offenders.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()[:100]}")
    for name in ("README.md", "Makefile", "pyproject.toml", "mkdocs.yml", "CITATION.cff"):
        for k, line in enumerate((ROOT / name).read_text(encoding="utf-8").splitlines(), start=1):
            if pattern.search(line):
                offenders.append(f"{name}:{k}: {line.strip()[:100]}")
    assert offenders == []


def test_the_readme_stays_short():
    assert len(README.read_text(encoding="utf-8").splitlines()) <= 160


def test_citation_names_the_dissertation_and_the_license():
    yaml = pytest.importorskip("yaml")

    doc = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert doc["license"] == "MIT" and doc["cff-version"].startswith("1.2")
    (thesis,) = [r for r in doc["references"] if r["type"] == "thesis"]
    assert thesis["title"].startswith("Rotor Dynamics and Control Applications")
    assert thesis["authors"][0]["family-names"] == "Alawadhi" and thesis["year"] == 2022
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert pyproject["license"] == "MIT" and (ROOT / "LICENSE").read_text().startswith("MIT License")
