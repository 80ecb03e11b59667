"""Fuzzing the bench CSV files (issue 14): each synthetic bench file of section 4.2 is mutated line by line and cell
by cell the way a spreadsheet, a hand edit or a bad export does it — numbers that are not numbers, empty, NaN,
infinite or huge cells, a cell too few or too many, a line deleted or doubled, another unit in the header (grams
under ``[kg]``'s place, rpm for rad/s), a renamed column, a file cut in the middle, empty, with a byte-order mark,
CRLF line ends, NUL bytes or a 2 MB line — and read and fitted as ``sysid fit`` does. The contract: the fit
succeeds, or raises bad input (:class:`~twisttilt.errors.InputError`: a malformed file, or a fit the data cannot
determine) whose one-line message names the file. Anything else is a bug.

The fast tier runs a seeded sample; the slow tier every mutation, and a sample through ``twisttilt sysid fit``.
"""

from __future__ import annotations

import random
import shutil

import pytest

from terminal import terminal_lines
from twisttilt.app.cli import main
from twisttilt.errors import InputError
from twisttilt.sysid import fits
from twisttilt.sysid.synth import synth_bench

CELLS = ("x", "", "nan", "inf", "-inf", "1e400", "-1e12", "0x10", "1,5", "--1")


def _fitters():
    """File name → the fit ``sysid fit`` runs on it (the built-in vehicle's names)."""
    arm, a, b = "twist-tilt", "alpha-gearmotor", "beta-gearmotor"
    return {
        "thrust.csv": lambda p: fits.fit_thrust(p, arm_type=arm),
        "drag.csv": lambda p: fits.fit_drag(p, arm_type=arm),
        "gearmotor_alpha.csv": lambda p: fits.fit_gearmotor(p, motor=a),
        "gearmotor_beta.csv": lambda p: fits.fit_gearmotor(p, motor=b),
        "inductance_alpha.csv": lambda p: fits.fit_inductance(p, motor=a),
        "inductance_beta.csv": lambda p: fits.fit_inductance(p, motor=b),
        "encoder_alpha.csv": lambda p: fits.fit_encoder(p, motor=a),
        "encoder_beta.csv": lambda p: fits.fit_encoder(p, motor=b),
    }


def _mutations(text: str) -> list[tuple[str, bytes]]:
    """Return ``(label, mutated file bytes)`` for one file's text."""
    lines = text.splitlines()
    header = next(i for i, line in enumerate(lines) if line and not line.startswith("#"))
    data = list(range(header + 1, len(lines)))
    out: list[tuple[str, bytes]] = []

    def put(label: str, new_lines: list[str]) -> None:
        out.append((label, ("\n".join(new_lines) + "\n").encode()))

    rows = sorted({data[0], data[len(data) // 2], data[-1]}) if data else []
    for i in rows:
        cells = lines[i].split(",")
        for c in range(len(cells)):
            for v in CELLS:
                new = list(lines)
                new[i] = ",".join(v if k == c else x for k, x in enumerate(cells))
                put(f"line {i + 1} cell {c} = {v!r}", new)
        put(f"line {i + 1} one cell short", [*lines[:i], ",".join(cells[:-1]), *lines[i + 1:]])
        put(f"line {i + 1} one cell more", [*lines[:i], lines[i] + ", 1.0", *lines[i + 1:]])
        put(f"line {i + 1} deleted", lines[:i] + lines[i + 1:])
        put(f"line {i + 1} doubled", lines[:i + 1] + lines[i:])
        put(f"line {i + 1} cut in the middle", [*lines[:i], lines[i][: len(lines[i]) // 2]])
    for i in range(header + 1):
        put(f"line {i + 1} deleted", lines[:i] + lines[i + 1:])
    cells = lines[header].split(",")
    for c, cell in enumerate(cells):
        for old, new_unit in (("[kg]", "[g]"), ("[rad/s]", "[rpm]"), ("[V]", "[mV]"), ("[s]", "[ms]")):
            if old in cell:
                put(f"header cell {c} {old}→{new_unit}", [*lines[:header], ",".join(
                    x.replace(old, new_unit) if k == c else x for k, x in enumerate(cells)), *lines[header + 1:]])
        put(f"header cell {c} renamed", [*lines[:header], ",".join(
            "renamed [1]" if k == c else x for k, x in enumerate(cells)), *lines[header + 1:]])
        put(f"header cell {c} without unit", [*lines[:header], ",".join(
            x.split("[")[0] if k == c else x for k, x in enumerate(cells)), *lines[header + 1:]])
    for i, line in enumerate(lines[:header]):
        if "=" in line:
            for v in ("x", "", "nan", "-1", "0"):
                put(f"constant line {i + 1} = {v!r}", [*lines[:i], line.split("=")[0] + "= " + v, *lines[i + 1:]])
    put("only the header", lines[: header + 1])
    out.append(("empty file", b""))
    out.append(("byte-order mark", b"\xef\xbb\xbf" + text.encode()))
    out.append(("CRLF", text.replace("\n", "\r\n").encode()))
    out.append(("NUL bytes", text.encode()[:40] + b"\x00\x00" + text.encode()[40:]))
    out.append(("a 2 MB line", (text + "1" * 2_000_000 + "\n").encode()))
    out.append(("not UTF-8", text.encode()[:30] + b"\xff\xfe" + text.encode()[30:]))
    return out


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench-fuzz")
    synth_bench(root / "bench", seed=0, friction=False, single_arm=False)
    return root / "bench"


def _cases(bench_dir) -> list[tuple[str, str, bytes]]:
    return [(name, label, data) for name in _fitters()
            for label, data in _mutations((bench_dir / name).read_text(encoding="utf-8"))]


def _check(tmp_path, name: str, label: str, data: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(data)
    try:
        _fitters()[name](path)
    except InputError as e:
        msg = str(e)
        assert path.name in msg, (name, label, msg)  # the reader names the path, a fit the file in its folder
        assert "\n" not in msg.strip(), (name, label, msg)


def test_there_are_enough_bench_fuzz_inputs(bench):
    assert len(_cases(bench)) >= 500


def test_a_mutated_bench_file_fits_or_is_refused_naming_itself(bench, tmp_path):
    cases = _cases(bench)
    for name, label, data in random.Random(11).sample(cases, 60):
        _check(tmp_path, name, label, data)


@pytest.mark.slow
def test_every_mutated_bench_file_fits_or_is_refused_naming_itself(bench, tmp_path):
    for name, label, data in _cases(bench):
        _check(tmp_path, name, label, data)


@pytest.mark.slow
def test_mutated_bench_files_through_sysid_fit_exit_2_with_one_line_and_write_nothing(bench, tmp_path, capsys):
    cases = random.Random(12).sample(_cases(bench), 12)
    for k, (name, label, data) in enumerate(cases):
        folder = tmp_path / f"b{k}"
        shutil.copytree(bench, folder)
        (folder / name).write_bytes(data)
        out = tmp_path / f"v{k}.toml"
        code = main(["sysid", "fit", str(folder), "--out", str(out)])
        err = capsys.readouterr().err
        assert code in (0, 2), (name, label, code, err)
        assert "Traceback" not in err and "internal error" not in err, (name, label, err)
        if code == 2:
            lines = [line for line in terminal_lines(err) if not line.startswith("twisttilt: warning")]
            assert len(lines) == 1 and str(folder) in lines[0], (name, label, err)
            assert not out.exists(), (name, label)
