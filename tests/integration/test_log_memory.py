"""Long runs and memory (issue 14): a run whose log cannot fit is refused before it starts, and the estimate that
decides it bounds what a run really uses."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from twisttilt.errors import InputError
from twisttilt.scenarios import load_scenario
from twisttilt.sim.logschema import LogSchema
from twisttilt.sim.loop import (
    LOG_BYTES_PER_VALUE,
    RunConfig,
    fly,
    log_memory_estimate_bytes,
    require_log_memory,
)


def test_the_estimate_is_ticks_times_columns_times_bytes(vehicle):
    hover = load_scenario("hover")
    design, multibody = RunConfig(fidelity="design"), RunConfig(fidelity="multibody")
    columns = len(LogSchema.of(vehicle.arms).flight_columns())
    ticks = round(hover.duration_s * 100) + 1
    assert log_memory_estimate_bytes(vehicle, hover, design) == ticks * columns * LOG_BYTES_PER_VALUE
    assert log_memory_estimate_bytes(vehicle, hover, multibody) > log_memory_estimate_bytes(vehicle, hover, design)
    long = dataclasses.replace(hover, duration_s=hover.duration_s * 10)
    assert log_memory_estimate_bytes(vehicle, long, design, n=3) == pytest.approx(
        30 * log_memory_estimate_bytes(vehicle, hover, design), rel=1e-3)


def test_a_log_larger_than_the_memory_is_refused_before_the_run(vehicle, monkeypatch):
    import twisttilt.sim.loop as loop

    def no_plant(*args, **kwargs):
        raise AssertionError("the plant was built: the run was not refused up front")

    monkeypatch.setattr(loop, "plant_for", no_plant)
    long = dataclasses.replace(load_scenario("hover"), duration_s=1e5, source="long.toml")
    with pytest.raises(InputError, match=r"long\.toml: duration_s = 100000 s needs about 47\.\d GB"):
        fly(vehicle, long, RunConfig())
    with pytest.raises(InputError, match=r"0\.0 GB is available"):
        require_log_memory(vehicle, load_scenario("hover"), RunConfig(), available_bytes=10**6)
    require_log_memory(vehicle, long, RunConfig(), available_bytes=10**12)  # fits: no error


PROBE = """
import json, sys
from twisttilt.app.cli import main


def status_kB(key):
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(key + ":"))


# The warm-up compiles what a cold kernel cache lacks and loads the libraries; then the peak is reset (Linux's
# clear_refs 5), so the peak read after the run is the run's own.
assert main(["fly", "--scenario", sys.argv[1], "--fidelity", sys.argv[2], "--out", sys.argv[3] + "-warm"]) == 0
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")
rss_before = status_kB("VmRSS")
rc = main(["fly", "--scenario", sys.argv[4], "--fidelity", sys.argv[2], "--out", sys.argv[3]])
print(json.dumps({"rc": rc, "grown_B": (status_kB("VmHWM") - rss_before) * 1024}))
"""


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(),
                    reason="reads and resets the peak resident set in /proc (Linux)")
@pytest.mark.parametrize("fidelity,seconds", [("design", 120.0), ("multibody", 40.0)])
def test_the_estimate_bounds_the_memory_a_run_really_grows_by(tmp_path, vehicle, fidelity, seconds):
    """What `twisttilt fly` adds to its resident memory over a run (after a warm-up run that compiles the kernels
    and loads the libraries) is at most the estimate the refusal uses, and not far below it (≥ 30 %)."""
    text = Path(load_scenario("hover").source).read_text(encoding="utf-8")
    paths = {}
    for d in (5.0, seconds):
        paths[d] = tmp_path / f"hover-{d:g}.toml"
        lines = [f"duration_s = {d}" if line.startswith("duration_s") else line for line in text.splitlines()]
        paths[d].write_text("\n".join(lines) + "\n", encoding="utf-8")
    r = subprocess.run([sys.executable, "-c", PROBE, str(paths[5.0]), fidelity, str(tmp_path / "run"),
                        str(paths[seconds])], capture_output=True, text=True, timeout=900, check=True)
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["rc"] == 0
    estimate = log_memory_estimate_bytes(vehicle, dataclasses.replace(load_scenario("hover"), duration_s=seconds),
                                         RunConfig(fidelity=fidelity))
    assert 0.3 * estimate <= out["grown_B"] <= estimate, (out["grown_B"], estimate)
