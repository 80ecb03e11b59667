"""The README's Python blocks run as written (a snippet that fails is the first thing a newcomer meets)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)


def test_the_readme_has_python_blocks():
    assert BLOCKS


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_block_runs(index: int, tmp_path: Path):
    code = BLOCKS[index]
    if "run_tune(" in code or "run_sweep(" in code:
        # Minutes of Dask work (tests/test_sweep.py and test_tune.py run these functions): here its imports, so a
        # renamed or moved name in the README still fails.
        code = "\n".join(line for line in code.splitlines() if line.startswith(("import ", "from ")))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
