"""The documentation's images: the committed ones are small PNGs, and the script that renders them runs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
IMAGES = ("vehicle.png", "arm-geometry.png", "tracking.png")
LIMIT_BYTES = 250_000


@pytest.mark.parametrize("name", IMAGES)
def test_committed_images_are_small_pngs(name: str):
    data = (ROOT / "docs" / "images" / name).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) < LIMIT_BYTES


@pytest.mark.slow
def test_make_images_renders_every_image(tmp_path: Path):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, str(ROOT / "docs" / "make_images.py"), "--quick", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600, env=env)
    if done.returncode != 0 and any(w in done.stderr for w in ("EGL", "OpenGL", "OSMesa", "GLFW", "gladLoadGL")):
        pytest.skip(f"no headless OpenGL context on this machine (MUJOCO_GL={env['MUJOCO_GL']}): "
                    f"{done.stderr.strip().splitlines()[-1]}")
    assert done.returncode == 0, done.stderr[-3000:]
    for name in IMAGES:
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and 10_000 < len(data) < LIMIT_BYTES, name
