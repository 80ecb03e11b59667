"""Every script in examples/ runs as a user would run it, and says what it promises."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

# What each example must print (a run that completes but says nothing useful is a failure too), and its
# arguments besides the output folder.
EXPECTED = {
    "fly_and_plot.py": "completed: True",
    "custom_scenario.py": "6-input: completed True",
    "custom_vehicle.py": "heavy-quad: total mass 6.188 kg",
    "batch.py": "64/64 completed",
    "own_controller.py": "design: completed=True",
}
ARGS = {"own_controller.py": ["design"]}


@pytest.mark.slow
def test_own_controller_flies_composite_40s_on_the_multibody_model():
    """The user's controller through fly() on the multibody model, every effect on, the whole scenario."""
    done = subprocess.run([sys.executable, str(EXAMPLES / "own_controller.py"), "multibody"], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "multibody: completed=True" in done.stdout
    assert ", 4001 rows," in done.stdout  # all 40 s at 100 Hz


def test_every_example_is_checked():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(EXPECTED)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_example_runs(name: str, tmp_path: Path):
    if not (EXAMPLES / name).exists():
        pytest.fail(f"examples/{name} is missing")
    args = ARGS.get(name, [str(tmp_path)])
    done = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True,
                          timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert EXPECTED[name] in done.stdout
    if name == "fly_and_plot.py":
        assert (tmp_path / "tracking.png").stat().st_size > 10_000
        assert (tmp_path / "actuators.png").stat().st_size > 10_000
