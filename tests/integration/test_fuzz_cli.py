"""Fuzzing the command line (issue 14): every option of every command, read from the parser itself, is given values
a careless or unlucky user types — empty, negative, zero, NaN, infinite, huge, not a number, an existing file, a
path under a file, a non-empty folder — on top of a cheap valid command. The contract for each: exit 2 with one
stderr line, no traceback and nothing written, or a run that finishes (exit 0 or 1). Exit 3 (an internal error) or
any escaping exception is a bug.

Options of the expensive and the real-time commands (sweep, tune, experiments, sysid fit, run, sim-vehicle) get only
values that must be refused; each case has a time limit, so a mutation a command accepted and ran for ever fails as
"hung". The slow tier runs every case.
"""

from __future__ import annotations

import argparse
import os
import signal

import pytest

from terminal import terminal_lines
from twisttilt.app.cli import build_parser, main

SHORT = ('schema = 1\nname = "short"\ndescription = "test"\nduration_s = 0.5\n[slew]\nposition_m_s = 0.2\n'
         '[[setpoints]]\nt_s = 0.2\nz_m = 0.2\n')

NUMBERS = ("", "-1", "0", "nan", "inf", "-inf", "abc", "1e12", "1e309", "99999999999999999999", "0x10", "1,5")
PATHS = ("", "{file}", "{file}/x", "{folder}", "/nonexistent-twisttilt/x")
TEXTS = ("", "x", ",", "a,b", "1e309", ":::", "=")

# The valid command each option is added to (``{scen}``: a 0.5 s scenario file); None: the command is only fuzzed
# with values that must be refused before any work.
BASE = {
    "fly": ["fly", "--scenario", "{scen}", "--fidelity", "design"],
    "compare": ["compare", "--scenario", "{scen}", "--fidelity", "design"],
    "margins": ["margins", "--controller", "6-input"],
    "sysid synth": ["sysid", "synth"],
    "sweep": None,
    "tune": None,
    "experiments": None,
    "sysid fit": None,
    "run": None,  # real time: an accepted --duration 1e12 would run for ever
    "sim-vehicle": None,
    "realism": None,  # minutes of multibody flights
    "calibrate": None,
}
EXPENSIVE_BASE = {
    "sweep": ["sweep", "--scenario", "{scen}", "--fidelity", "design", "--runs", "2"],
    "tune": ["tune", "--controller", "6-input", "--scenario", "{scen}", "--fidelity", "design", "--trials", "1"],
    "experiments": ["experiments", "--fidelity", "design"],
    "sysid fit": ["sysid", "fit", "{bench}"],
    "run": ["run", "--scenario", "{scen}", "--fidelity", "design", "--duration", "0.3"],
    "sim-vehicle": ["sim-vehicle", "--scenario", "{scen}", "--fidelity", "design", "--duration", "0.2", "--port", "0"],
    "realism": ["realism", "--seeds", "1"],
    # one scheme: a trial flies hover, roll, pitch and yaw per scheme, then the held-out rpy (both schemes ran past
    # the case limit on the busy two-core machine)
    "calibrate": ["calibrate", "--trials", "1", "--workers", "0", "--controller", "12-input"],
}
# Values of the expensive commands' options that must be refused (no valid run can follow).
MUST_REFUSE_NUMBERS = ("", "-1", "0", "nan", "inf", "abc", "1e309", "0x10")
MUST_REFUSE_PATHS = ("", "{file}/x")
CASE_LIMIT_S = 240
NEEDS_OUT = {"fly", "compare", "run", "sysid synth", "sweep", "tune", "experiments", "sysid fit", "calibrate"}


def _commands(parser: argparse.ArgumentParser, prefix=()) -> dict[str, argparse.ArgumentParser]:
    out = {}
    for action in parser._actions:  # argparse has no public walk of its subcommands
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                inner = _commands(sub, (*prefix, name))
                out.update(inner or {" ".join((*prefix, name)): sub})
    return out


def _kind(action: argparse.Action) -> str | None:
    if action.option_strings and action.nargs == 0:
        return None  # a flag: nothing to mutate
    if action.choices is not None:
        return "choice"
    t = getattr(action.type, "__name__", "")
    if "int" in t or "float" in t:
        return "number"
    if (action.type is not None and getattr(action.type, "__name__", "") == "Path") or action.dest in (
            "out", "scenario", "vehicle", "gains", "base", "bench_dir", "tuned", "resume", "stats", "signing_key"):
        return "path"
    return "text"


def _cases() -> list[tuple[str, str, str]]:
    cases = []
    for command, sub in _commands(build_parser()).items():
        expensive = BASE.get(command, None) is None
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction) or action.dest in ("help", "version"):
                continue
            kind = _kind(action)
            if kind is None:
                continue
            name = action.option_strings[0] if action.option_strings else f"<{action.dest}>"
            if kind == "choice":
                values = ("", "x")
            elif kind == "number":
                values = MUST_REFUSE_NUMBERS if expensive else NUMBERS
            elif kind == "path":
                values = MUST_REFUSE_PATHS if expensive else PATHS
            else:
                values = ("",) if expensive else TEXTS
            cases += [(command, name, v) for v in values]
    return cases


CASES = _cases()


def test_there_are_enough_cli_fuzz_inputs():
    assert len(CASES) >= 200
    assert {c for c, _, _ in CASES} >= set(BASE)


@pytest.fixture(autouse=True)
def _sim_vehicle_waits_briefly(monkeypatch):
    """sim-vehicle waits 60 s for a runtime to say HELLO; no runtime comes here, so an accepted case waits 1 s."""
    import functools

    import twisttilt.app.realtime as rt

    monkeypatch.setattr(rt, "sim_vehicle_command", functools.partial(rt.sim_vehicle_command, hello_timeout_s=1.0))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli-fuzz")
    (root / "short.toml").write_text(SHORT)
    (root / "a-file.txt").write_text("not a folder\n")
    (root / "folder").mkdir()
    (root / "folder" / "keep.txt").write_text("x\n")
    bench = root / "bench"
    assert main(["sysid", "synth", "--out", str(bench)]) == 0
    return root


def _argv(command: str, option: str, value: str, world, out) -> list[str]:
    fill = {"scen": str(world / "short.toml"), "bench": str(world / "bench"), "file": str(world / "a-file.txt"),
            "folder": str(world / "folder")}
    base = [a.format(**fill) for a in (BASE.get(command) or EXPENSIVE_BASE[command])]
    value = value.format(**fill)
    if option.startswith("<"):  # a positional: replace the base's
        base = [a for a in base if a != fill.get("bench")]
        argv = [*base, value]
    else:
        # The option replaces the base's own value of it, if any.
        if option in base:
            i = base.index(option)
            del base[i:i + 2]
        argv = [*base, option, value]
    if command in NEEDS_OUT and option != "--out" and "--out" not in argv:
        argv += ["--out", str(out)]
    return argv


def _check(command, option, value, world, tmp_path, capsys):
    out = tmp_path / "out"
    argv = _argv(command, option, value, world, out)
    before = set(os.listdir(world))
    # Each case runs in an empty folder of its own: an empty --out or --report once wrote a run's files into the
    # current directory (the repository's root), and a refusal must write nothing there either.
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    os.chdir(cwd)

    def hung(signum, frame):
        raise TimeoutError(f"{argv} ran past {CASE_LIMIT_S} s")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(CASE_LIMIT_S)
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own refusals exit from inside main, as on the command line
        code = e.code
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    err = capsys.readouterr().err
    assert code in (0, 1, 2), (argv, code, err)
    assert "Traceback" not in err, (argv, err)
    if code == 2:
        lines = [line for line in terminal_lines(err) if not line.startswith("twisttilt: warning")]
        assert len(lines) == 1, (argv, err)
        assert not out.exists(), (argv, "wrote its output folder though refused")
        assert set(os.listdir(world)) == before, (argv, "wrote beside the inputs though refused")
        assert os.listdir(cwd) == [], (argv, "wrote into the current directory though refused")
    assert (world / "folder" / "keep.txt").exists() and (world / "a-file.txt").read_text() == "not a folder\n"


SAMPLE = [c for i, c in enumerate(CASES) if i % 7 == 0]


@pytest.mark.parametrize(("command", "option", "value"), SAMPLE, ids=[f"{c}:{o}={v!r}" for c, o, v in SAMPLE])
def test_a_mutated_option_is_refused_in_one_line_or_runs(command, option, value, world, tmp_path, capsys,
                                                        monkeypatch):
    monkeypatch.chdir(tmp_path)  # restored after the case (_check moves into a folder below it)
    _check(command, option, value, world, tmp_path, capsys)


@pytest.mark.slow
@pytest.mark.parametrize(("command", "option", "value"), [c for i, c in enumerate(CASES) if i % 7],
                         ids=[f"{c}:{o}={v!r}" for i, (c, o, v) in enumerate(CASES) if i % 7])
def test_every_mutated_option_is_refused_in_one_line_or_runs(command, option, value, world, tmp_path, capsys,
                                                            monkeypatch):
    monkeypatch.chdir(tmp_path)  # restored after the case (_check moves into a folder below it)
    _check(command, option, value, world, tmp_path, capsys)
