"""The baseline code path of the speed-ups, imported beside the current one in the same process.

:func:`load_baseline` exports ``src/twisttilt`` of a git revision into a temporary folder as the package
``twisttilt_base`` (every ``twisttilt`` name in its sources renamed), so a benchmark can time the old and
the new functions side by side on the same machine load and report their ratio.
"""

from __future__ import annotations

import importlib
import io
import re
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from types import ModuleType

# Design-model speed-up (issue 6): the last commit before it. Override with --baseline REV.
BASELINE_REV = "9f7439a"
_NAME = re.compile(r"\btwisttilt\b")


def load_baseline(rev: str = BASELINE_REV, *, repo: Path | None = None) -> tuple[ModuleType | None, str]:
    """Return (the ``twisttilt_base`` package of ``rev`` or None, a note saying which commit or why not)."""
    repo = repo or Path(__file__).resolve().parents[1]
    try:
        sha = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", rev], check=True,
                             capture_output=True, text=True).stdout.strip()
        tar = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", rev, "src/twisttilt"],
                             check=True, capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        err = getattr(e, "stderr", b"") or b""
        return None, f"baseline {rev} not available ({err.decode(errors='replace').strip() or e})"
    root = Path(tempfile.mkdtemp(prefix="twisttilt_base_"))
    with tarfile.open(fileobj=io.BytesIO(tar)) as tf:
        tf.extractall(root, filter="data")
    pkg = root / "twisttilt_base"
    (root / "src" / "twisttilt").rename(pkg)
    for py in pkg.rglob("*.py"):
        py.write_text(_NAME.sub("twisttilt_base", py.read_text()))
    sys.path.insert(0, str(root))
    return importlib.import_module("twisttilt_base"), f"baseline = commit {sha}"
