"""Bench CSV reader: header with units, constants, and errors naming file, line and column."""

from __future__ import annotations

import numpy as np
import pytest

from twisttilt.sysid.csvio import format_bench_csv, read_bench_constants, read_bench_csv, read_bench_table
from twisttilt.sysid.result import BenchDataError, FittedParameter

COLS = {"time": "s", "voltage": "V", "alpha": "rad"}

GOOD = """# friction run
# lever_arm_thrust [m] = 0.30

time [s], voltage [V], alpha [rad], extra [A]
0.0, 1.0, 0.10, 9
0.1, 1.5, 0.20, 9
0.2, 2.0, 0.30, 9
"""


def _write(tmp_path, text, name="bench.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_reads_columns_constants_and_lines(tmp_path):
    p = _write(tmp_path, GOOD)
    t = read_bench_table(p, columns=COLS, constants={"lever_arm_thrust": "m"}, min_rows=3, time_column="time")
    np.testing.assert_allclose(t.columns["alpha"], [0.1, 0.2, 0.3])
    assert set(t.columns) == set(COLS)  # the extra column is ignored
    assert t.constant("lever_arm_thrust", "m") == pytest.approx(0.30)
    assert list(t.lines) == [5, 6, 7]  # as a text editor counts
    assert read_bench_constants(p, {"lever_arm_thrust": "m"}) == {"lever_arm_thrust": pytest.approx(0.3)}
    assert set(read_bench_csv(p, columns=COLS, min_rows=1)) == set(COLS)


def test_round_trip_of_the_writer(tmp_path):
    x = np.linspace(0, 1, 7)
    text = format_bench_csv({"time": ("s", x), "alpha": ("rad", x**2)}, constants={"k": ("N*m/A", 0.0123)})
    p = _write(tmp_path, text)
    t = read_bench_table(p, columns={"time": "s", "alpha": "rad"}, constants={"k": "N*m/A"}, min_rows=7)
    np.testing.assert_allclose(t.columns["alpha"], x**2, rtol=1e-9)
    assert t.constants["k"] == pytest.approx(0.0123)


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        (
            GOOD.replace("voltage [V], ", "").replace("1.0, ", "").replace("1.5, ", "").replace("2.0, ", ""),
            ["bench.csv", "line 4", "'voltage'", "missing column 'voltage [V]'"],
        ),
        (GOOD.replace("alpha [rad]", "alpha [deg]"), ["bench.csv", "line 4", "'alpha'", "expected [rad]"]),
        (GOOD.replace("0.1, 1.5, 0.20", "0.1, nan, 0.20"), ["line 6", "'voltage'", "finite number"]),
        (GOOD.replace("0.1, 1.5, 0.20", "0.1, abc, 0.20"), ["line 6", "'voltage'", "'abc'"]),
        (GOOD.replace("0.1, 1.5, 0.20", "0.1, , 0.20"), ["line 6", "'voltage'"]),
        (GOOD.replace("0.2, 2.0", "0.05, 2.0"), ["line 7", "'time'", "strictly increasing"]),
        (GOOD.replace("0.2, 2.0", "0.1, 2.0"), ["line 7", "'time'", "strictly increasing"]),
        (GOOD.replace("0.1, 1.5, 0.20, 9", "0.1, 1.5, 0.20"), ["line 6", "3 cells, expected 4"]),
        (GOOD.replace("alpha [rad]", "alpha"), ["line 4", "expected 'name [unit]'"]),
        ("# only comments\n", ["no header row"]),
    ],
)
def test_bad_input_names_file_line_column(tmp_path, text, needles):
    p = _write(tmp_path, text)
    with pytest.raises(BenchDataError) as e:
        read_bench_table(p, columns=COLS, min_rows=3, time_column="time")
    for needle in needles:
        assert needle in str(e.value), (needle, str(e.value))


def test_too_few_rows_and_constant_errors(tmp_path):
    p = _write(tmp_path, GOOD)
    with pytest.raises(BenchDataError, match=r"bench.csv: 3 data rows, expected at least 4"):
        read_bench_table(p, columns=COLS, min_rows=4)
    with pytest.raises(BenchDataError, match=r"line 2.*expected \[mm\]"):
        read_bench_table(p, columns=COLS, constants={"lever_arm_thrust": "mm"}, min_rows=1)
    with pytest.raises(BenchDataError, match=r"missing constant line '# lever_arm_drag \[m\]"):
        read_bench_table(p, columns=COLS, constants={"lever_arm_drag": "m"}, min_rows=1)
    bad = _write(tmp_path, GOOD.replace("= 0.30", "= zero"), "b.csv")
    with pytest.raises(BenchDataError, match=r"b.csv, line 2: constant lever_arm_thrust"):
        read_bench_table(bad, columns=COLS, min_rows=1)
    with pytest.raises(BenchDataError, match=r"nothere.csv: no such bench data file"):
        read_bench_table(tmp_path / "nothere.csv", columns=COLS, min_rows=1)


def test_provenance_text():
    p = FittedParameter(
        "arm_types.twist-tilt.rotor.thrust_coefficient_N_s2",
        8.31e-5,
        8.31e-5 * 0.006,
        "N*s^2",
        "thrust.csv",
        40,
        0.01,
        0.99961,
    )
    assert p.provenance() == "fitted from thrust.csv: 8.31e-05 ± 0.6 % (1σ), R² 0.9996, n = 40"
    assert p.key == "thrust_coefficient_N_s2"
    with pytest.raises(ValueError, match="not finite"):
        FittedParameter("x", float("nan"), 0.0, "1", "f.csv", 3, 0.0, None)
