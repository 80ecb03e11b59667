"""The command line's manners: defaults in every --help, --version, a notice before the kernels compile, one progress
bar style, the dashboard link of a local cluster, and the terminal summary's units."""

from __future__ import annotations

import argparse
import subprocess
import sys

import numpy as np
import pytest

from twisttilt.app.cli import build_parser


def _parsers(parser: argparse.ArgumentParser, name: str = "twisttilt"):
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


def test_every_option_with_a_default_shows_it_in_help():
    missing = []
    for name, parser in _parsers(build_parser()):
        text = "".join(parser.format_help().split())  # argparse wraps lines, at hyphens too
        for action in parser._actions:
            if not action.option_strings or action.default in (None, False, [], "", argparse.SUPPRESS):
                continue
            if action.required or isinstance(action, argparse._HelpAction):
                continue
            d = action.default
            values = {"".join(str(d).split())} | ({str(int(d))} if isinstance(d, float) and d.is_integer() else set())
            shown = any(f"default:{v}" in text or f"default{v}" in text for v in values)
            if not shown:
                missing.append(f"{name} {action.option_strings[0]} (default {action.default!r})")
    assert missing == []


def test_version():
    done = subprocess.run([sys.executable, "-m", "twisttilt", "--version"], capture_output=True, text=True, timeout=60)
    import twisttilt

    assert done.returncode == 0 and done.stdout.strip() == f"twisttilt {twisttilt.__version__}"


NOTICE_PROBE = """
import numba
from twisttilt.app.cli import announce_kernel_compilation

announce_kernel_compilation()
announce_kernel_compilation()  # registering twice must not print twice


@numba.njit
def fresh(x):  # a new function: numba compiles it now (no cache)
    return x + 1


assert fresh(1) == 2
assert fresh(1.5) == 2.5  # a second signature: compiled too, no second notice
"""


def test_a_notice_precedes_the_first_compilation_only():
    """In a process of its own: the notice is once a process, so an earlier compilation in this test session (a
    cold kernel cache in a fresh clone) would already have said it."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", NOTICE_PROBE], capture_output=True, text=True, timeout=300, check=True)
    assert r.stderr.count("compiling the simulation kernels") == 1, r.stderr


def test_the_summary_states_cm_and_degrees():
    from twisttilt.app.commands import summary_table

    text = summary_table({"rms_error": {"x_m": 0.0123, "roll_deg": 0.5}, "max_error": {"x_m": 0.05, "roll_deg": 2.0}})
    assert "1.230 cm" in text and "5.000 cm" in text and "0.500 deg" in text and " m " not in text


def test_fly_reports_progress_without_changing_the_run():
    import twisttilt
    from twisttilt.scenarios import load_scenario
    from twisttilt.sim.loop import RunConfig, fly

    vehicle, scenario = twisttilt.load_vehicle("twist-tilt-quad"), load_scenario("hover")
    seen: list[float] = []
    with_bar = fly(vehicle, scenario, RunConfig(fidelity="design"), progress=seen.append)
    plain = fly(vehicle, scenario, RunConfig(fidelity="design"))
    assert seen == sorted(seen) and seen[0] == 0.0 and seen[-1] == pytest.approx(scenario.duration_s)
    assert len(seen) == pytest.approx(scenario.duration_s + 2, abs=1)  # about once per simulated second
    a, b = with_bar.log.to_frame(), plain.log.to_frame()
    assert list(a.columns) == list(b.columns)
    np.testing.assert_array_equal(a.to_numpy(dtype=float), b.to_numpy(dtype=float))


@pytest.mark.slow
def test_a_local_cluster_announces_its_dashboard(capfd):
    from twisttilt.studies.engine import dask_client

    with dask_client(workers=1, announce=True) as client:
        link = client.dashboard_link
    err = capfd.readouterr().err
    assert f"Dask dashboard (this host only): {link}" in err and "127.0.0.1" in link


@pytest.mark.slow
def test_sysid_fit_counts_its_steps(tmp_path, capfd):
    from twisttilt.sysid.pipeline import _STEPS, fit_bench
    from twisttilt.sysid.synth import synth_bench

    bench = synth_bench(tmp_path / "bench", seed=0, friction=False, single_arm=False)
    capfd.readouterr()
    fit_bench(bench.out_dir, out=tmp_path / "fitted.toml", friction=False, validation=False, progress=True)
    err = capfd.readouterr().err
    assert f"{_STEPS}/{_STEPS}" in err and "sysid fit" in err
