"""The comparison report and the experiments index: files written, what the tables say, and the progress bar."""

import base64
import io
import json
import re
import statistics
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest

from twisttilt.analysis.metrics import GEODESIC_KEYS, METRIC_KEYS, shown
from twisttilt.analysis.report import (
    VERDICT,
    format_number,
    markdown_anchor,
    markdown_to_html,
    verdict,
    write_report,
)
from twisttilt.app.experiments import experiment_scenarios, run_compare, run_experiments
from twisttilt.studies.engine import progress_bar

PNG = b"\x89PNG\r\n\x1a\n"
SHORT = """schema = 1
name = "{name}"
description = "short test scenario"
duration_s = 3.0
[slew]
position_m_s = 0.2
[[setpoints]]
t_s = 0.5
z_m = 0.1
x_m = {x}
"""
FLIP = ('schema = 1\nname = "flip"\ndescription = "loses tracking"\nduration_s = 2.0\n'
        "[[setpoints]]\nt_s = 0.1\nroll_deg = 170.0\n")  # a 170° roll step: > 30° off for 1 s, tracking lost
SCHEMES = ("12-input", "6-input")


class Page(HTMLParser):
    """Collects images, links and tables (header + body rows of cell texts) of an HTML page."""

    def __init__(self):
        super().__init__()
        self.imgs, self.links, self.tables, self.ids = [], [], {}, set()
        self._table = self._row = self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        if tag == "img":
            self.imgs.append(a)
        elif tag == "a" and "href" in a:
            self.links.append(a["href"])
        elif tag == "table":
            self._table = []
            self.tables[a.get("id", f"table-{len(self.tables)}")] = self._table
        elif tag == "tr" and self._table is not None:
            self._row = []
            self._table.append(self._row)
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None


def _parse(path: Path) -> Page:
    text = path.read_text(encoding="utf-8")
    ET.fromstring(text.split("\n", 1)[1])  # well-formed markup (after the DOCTYPE line)
    page = Page()
    page.feed(text)
    page.close()
    return page


def _expected_cell(values, factor):
    vals = [v * factor for v in values]
    if len(vals) == 1:
        return format_number(vals[0])
    return f"{format_number(statistics.mean(vals))} ± {format_number(statistics.stdev(vals))}"


def _run_metrics(out: Path, scheme: str, seeds: int) -> list[dict]:
    return [json.loads((out / "runs" / scheme / f"seed-{s}" / "metrics.json").read_text()) for s in range(seeds)]


def _check_report(out: Path, seeds: int, schemes=SCHEMES) -> Page:
    """Check report.html and report.md of ``out`` against the runs' own metrics.json files."""
    page = _parse(out / "report.html")
    assert page.imgs, "no image in the report"
    for img in page.imgs:
        src = img["src"]
        if src.startswith("data:"):
            head, data = src.split(",", 1)
            assert head == "data:image/png;base64"
            assert base64.b64decode(data)[:8] == PNG
            assert (out / img["data-file"]).read_bytes() == base64.b64decode(data)  # the same PNG is beside it
        else:
            assert (out / src).is_file(), src
    assert all(img["src"].startswith("data:") for img in page.imgs), "report.html must be self-contained"
    assert any("tracking" in img["data-file"] for img in page.imgs)
    for s in schemes:
        assert any(img["data-file"] == f"actuators-{s}.png" for img in page.imgs)

    runs = {s: _run_metrics(out, s, seeds) for s in schemes}
    for section in ("rms_error", "max_error"):
        table = page.tables[f"metrics-{section}"]
        header, rows = table[0], table[1:]
        assert header[:4] == ["DOF", "unit", *schemes]
        # Δ = B − A (the second scheme minus the first); the verdict only where seeds give a spread
        assert header[4:] == [f"Δ = {schemes[1]} − {schemes[0]}", *([VERDICT] if seeds > 1 else [])]
        assert len(rows) == len(METRIC_KEYS) + len(GEODESIC_KEYS)  # the Euler DOFs, then |Δp| and the geodesic
        for row in rows:
            key = next(k for k in runs[schemes[0]][0][section] if shown(section, k).label == row[0])
            unit = shown(section, key)
            assert row[1] == unit.unit == ("cm" if key.endswith("_m") else "deg")
            factor = unit.scale
            vals = {s: [m[section][key] for m in runs[s]] for s in schemes}
            for j, s in enumerate(schemes):
                assert row[2 + j].removesuffix(" ⚠") == _expected_cell(vals[s], factor), (section, key, s)
                if seeds > 1:
                    assert " ± " in row[2 + j]
            m0, m1 = (statistics.mean(v) * factor for v in vals.values())
            assert row[4] == format_number(m1 - m0, signed=True)
            if seeds > 1:
                s0, s1 = (statistics.stdev(v) * factor for v in vals.values())
                if abs(m0 - m1) >= 0.0005:
                    assert row[5].startswith("yes" if abs(m0 - m1) > s0 + s1 else "no (spread")
                else:
                    assert row[5] == "no (below resolution)"

    md = (out / "report.md").read_text(encoding="utf-8")
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert images and all(name.endswith(".png") and (out / name).read_bytes()[:8] == PNG for name in images)
    assert {"tracking.png", *(f"actuators-{s}.png" for s in schemes)} <= set(images)
    for section in ("rms_error", "max_error"):  # every HTML cell appears in the Markdown table row as well
        for row in page.tables[f"metrics-{section}"][1:]:
            assert "| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" in md
    return page


# ---------------------------------------------------------------------------------------------- unit checks


@pytest.mark.parametrize(("value", "text"), [
    (3.161791, "3.16"), (0.0316179, "0.032"), (12.3449, "12.3"), (123.4, "123"), (1234.6, "1235"),
    (9.996, "10.0"), (99.96, "100"), (0.99951, "1.00"), (0.0004, "0"), (0.0006, "0.001"), (-2.5e-16, "0"),
    (-0.1234, "-0.123"), (float("nan"), "nan"),
])
def test_format_number_uses_three_significant_digits_and_a_fixed_resolution(value, text):
    assert format_number(value) == text


def test_signed_format_and_units_come_from_the_metric_metadata_not_the_key():
    assert format_number(0.5, signed=True) == "+0.500"
    assert format_number(-0.5, signed=True) == "-0.500"
    assert format_number(1e-9, signed=True) == "0"
    x = shown("rms_error", "x_m")
    assert (x.label, x.unit, x.scale, x.si_unit) == ("x", "cm", 100.0, "m")
    assert (shown("max_error", "roll_deg").unit, shown("max_error", "roll_deg").scale) == ("deg", 1.0)
    # a block of times keyed by DOF: seconds whatever the key says (not cm for x_m, not deg for yaw_deg)
    for block in ("settling_time_s", "steady_from_s"):
        for key in ("x_m", "yaw_deg"):
            u = shown(block, key)
            assert (u.unit, u.scale) == ("s", 1.0), (block, key)
    assert shown("settling_time_s", "roll_deg").missing == "did not settle"
    assert shown("rms_error", "position_m").unit == "cm" and shown("oscillation_range", "z_m").scale == 100.0
    unknown = shown("whatever", "vx_m_s")  # no guessing from the suffix: shown as stored, under its own name
    assert (unknown.label, unknown.unit, unknown.scale) == ("vx_m_s", "as stored", 1.0)


def test_verdict_compares_the_difference_b_minus_a_with_the_sum_of_spreads():
    assert verdict([1.0, 1.2], [2.0, 2.2]) == ("+1.00", "yes (spread 0.283)")
    assert verdict([1.0, 2.0], [1.5, 2.5])[1] == "no (spread 1.41)"
    assert verdict([1.0], [2.0]) == ("+1.00", "n/a (1 seed)")
    assert verdict([1.0, 1.0], [1.0, 1.0]) == ("0", "no (below resolution)")
    assert verdict([0.01, 0.01], [0.02, 0.02], 100.0) == ("+1.00", "yes (spread 0)")  # m shown in cm
    settle = shown("settling_time_s", "x_m")
    assert verdict([1.0, None], [2.0, 2.0], settle) == ("+1.00", "n/a (did not settle in some runs)")
    assert verdict([None, None], [2.0, 2.0], settle) == ("—", "—")


def test_markdown_section_renders_tables_and_escapes_the_rest():
    md = ("# Charge\n\nTotal over the run, **per arm**:\n\n| arm | 12-input | 6-input |\n|---|--:|--:|\n"
          "| 1 | 180 | 184 |\n| total | 720 | 736 |\n\n- a <script>alert(1)</script> item\n")
    out = markdown_to_html(md)
    root = ET.fromstring(f"<div>{out}</div>")
    assert root.find("h4").text == "Charge"
    rows = [[c.text for c in tr] for tr in root.iter("tr")]
    assert rows == [["arm", "12-input", "6-input"], ["1", "180", "184"], ["total", "720", "736"]]
    assert markdown_anchor("Per phase (7 phases)") == "per-phase-7-phases"
    assert "<script>" not in out and "&lt;script&gt;" in out
    assert root.find("p/strong").text == "per arm"


def test_any_section_of_numbers_in_the_metrics_becomes_a_table(tmp_path):
    def run(v):
        return {"completed": True, "failure": None, "rms_error": {"x_m": v}, "settling": {"z_s": 2 * v},
                "phases": [{"name": "yaw", "offset": {"yaw_deg": 3 * v}}], "note": "ignored"}

    metrics = {"12-input": [run(0.01), run(0.02)], "6-input": [run(0.03), run(0.05)]}
    html_path, md_path = write_report(tmp_path, title="t", scenario="s", frames={}, metrics=metrics,
                                      extra_markdown="| a | b |\n|---|---|\n| 1 | 2 |")
    page = _parse(html_path)
    assert {"metrics-rms_error", "metrics-settling", "metrics-phases-yaw-offset"} <= set(page.tables)
    # a key the metadata does not know is shown as stored, under its own name
    assert page.tables["metrics-settling"][1][:4] == ["z_s", "as stored", "0.030 ± 0.014", "0.080 ± 0.028"]
    assert page.tables["metrics-settling"][0][0] == "quantity"  # not keyed by a degree of freedom
    assert page.tables["metrics-phases-yaw-offset"][0][0] == "DOF"
    assert page.tables["metrics-rms_error"][1][2:] == ["1.50 ± 0.707", "4.00 ± 1.41", "+2.50", "yes (spread 2.12)"]
    md = md_path.read_text()
    assert "### Phase yaw" in md and "#### offset" in md and "## Charge consumption" in md


def _bar(total: int, stream) -> object:
    """A progress bar as the CLI draws it, onto ``stream``, redrawn at every run (no time throttle)."""
    return progress_bar(total, desc="test", file=stream, mininterval=0)


def _counts(text: str, total: int) -> list[str]:
    """The distinct run counts a bar showed, in the order shown."""
    return list(dict.fromkeys(re.findall(rf"(\d+)/{total} ", text)))


def test_the_progress_bar_counts_to_the_total_and_a_disabled_one_writes_nothing():
    stream = io.StringIO()
    with _bar(3, stream) as bar:
        for i in range(3):
            bar.set_postfix_str(f"run {i}", refresh=False)
            bar.update(1)
    assert _counts(stream.getvalue(), 3) == ["0", "1", "2", "3"] and "run 2" in stream.getvalue()
    quiet = io.StringIO()
    with progress_bar(3, desc="test", file=quiet, enabled=False) as bar:
        bar.update(3)
    assert quiet.getvalue() == ""


# ---------------------------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def short_toml(tmp_path_factory):
    path = tmp_path_factory.mktemp("scen") / "short.toml"
    path.write_text(SHORT.format(name="short", x=0.05))
    return path


@pytest.fixture(scope="module")
def two_seed_compare(tmp_path_factory, short_toml):
    out = tmp_path_factory.mktemp("cmp") / "short"
    stream = io.StringIO()
    with _bar(4, stream) as bar:
        outcome = run_compare(scenario=str(short_toml), seeds=2, out=out, progress=bar)
    return outcome, stream.getvalue()


def test_compare_writes_runs_and_a_report_whose_tables_are_the_runs_metrics(two_seed_compare):
    outcome, progress = two_seed_compare
    out = outcome.out_dir
    assert outcome.completed and outcome.n_runs == 4
    for s in SCHEMES:
        for seed in range(2):
            run = out / "runs" / s / f"seed-{seed}"
            assert (run / "log.parquet").stat().st_size > 0
            m = json.loads((run / "metrics.json").read_text())
            assert m["controller"] == s and m["seed"] == seed and m["completed"] and m["fidelity"] == "design"
    page = _check_report(out, seeds=2)
    assert "all-completed" in page.ids and "failures" not in page.ids
    assert "identical-seeds" in page.ids  # the design model has no noise: both seeds agree
    assert [r[:2] for r in page.tables["runs"][1:]] == [[s, str(k)] for s in SCHEMES for k in range(2)]
    assert _counts(progress, 4) == ["0", "1", "2", "3", "4"]
    assert "short 6-input seed 1" in progress  # the last run is named
    summary = json.loads((out / "compare.json").read_text())
    assert summary["metrics"] == outcome.metrics and summary["seeds"] == 2


@pytest.mark.slow
def test_multibody_seeds_give_a_spread_and_the_charge_section_is_plugged_in(tmp_path, short_toml):
    def charge(frames):
        rows = [f"| {s} | " + " | ".join(f"{f[f'prop_charge_As_{i}'].iloc[-1]:.2f}" for i in range(1, 5)) + " |"
                for s, f in frames.items()]
        return "| scheme | arm 1 | arm 2 | arm 3 | arm 4 |\n|---|---|---|---|---|\n" + "\n".join(rows)

    out = tmp_path / "mb"
    outcome = run_compare(scenario=short_toml, seeds=2, out=out, fidelity="multibody", charge=charge)
    page = _check_report(out, seeds=2)
    assert "identical-seeds" not in page.ids
    cells = [c for r in page.tables["metrics-rms_error"][1:] for c in r[2:4]]
    assert any(not c.endswith("± 0") for c in cells), "sensor noise must give a seed-to-seed spread"
    assert "extra" in page.ids
    charge_table = next(t for t in page.tables.values() if t[0][0] == "scheme" and t[0][1] == "arm 1")
    assert [r[0] for r in charge_table[1:]] == list(SCHEMES)
    log = pd.read_parquet(out / "runs" / "6-input" / "seed-0" / "log.parquet")
    assert charge_table[2][1] == f"{log['prop_charge_As_1'].iloc[-1]:.2f}"
    md = (out / "report.md").read_text()
    logs = {s: pd.read_parquet(out / "runs" / s / "seed-0" / "log.parquet") for s in SCHEMES}
    assert "## Charge consumption" in md and charge(logs) in md
    assert outcome.completed


def test_failed_runs_are_shown_first_and_their_cells_marked(tmp_path):
    scen = tmp_path / "flip.toml"
    scen.write_text(FLIP)
    out = tmp_path / "flip"
    outcome = run_compare(scenario=scen, seeds=1, out=out)
    assert not outcome.completed and outcome.failures == 2
    page = _check_report(out, seeds=1)
    assert "failures" in page.ids
    html_text = (out / "report.html").read_text()
    assert html_text.index('id="failures"') < html_text.index('<h2 id="figures">Figures</h2>')
    assert "lost tracking at t =" in html_text
    assert all(r[2].startswith("FAILED: lost tracking") for r in page.tables["runs"][1:])
    assert all(c.endswith(" ⚠") for r in page.tables["metrics-rms_error"][1:] for c in r[2:4])
    md = (out / "report.md").read_text()
    assert "## ⚠ FAILED RUNS (2 of 2)" in md and md.index("FAILED RUNS") < md.index("## Figures")


@pytest.mark.slow
def test_experiments_writes_an_index_linking_every_report(tmp_path):
    scens = []
    for name, x in (("alpha", 0.05), ("beta", -0.05)):
        p = tmp_path / f"{name}.toml"
        p.write_text(SHORT.format(name=name, x=x))
        scens.append(p)
    stream = io.StringIO()
    out = tmp_path / "exp"
    with _bar(4, stream) as bar:
        outcome = run_experiments(out=out, scenarios=scens, progress=bar)
    assert set(outcome.reports) == {"alpha", "beta"} and outcome.completed
    page = _parse(out / "index.html")
    header, rows = page.tables["index"][0], page.tables["index"][1:]
    assert [r[0] for r in rows] == ["alpha", "beta"]
    col = {h: i for i, h in enumerate(header)}
    assert all(r[2] == "2/2 completed" and r[col["differences larger than seed spread"]] == "n/a (1 seed)"
               for r in rows)
    for name, r in zip(("alpha", "beta"), rows, strict=True):  # the headline numbers are the reports' own
        m = _run_metrics(out / name, "6-input", 1)[0]
        assert r[col["RMS position error, 6-input (cm)"]] == format_number(100 * m["rms_error"]["position_m"])
        assert r[col["RMS attitude error, 6-input (deg)"]] == format_number(m["rms_error"]["attitude_deg"])
    assert sorted(page.links) == ["alpha/report.html", "alpha/report.md", "beta/report.html", "beta/report.md"]
    assert all((out / link).is_file() for link in page.links)
    md_links = re.findall(r"\]\(([^)]+)\)", (out / "index.md").read_text())
    assert sorted(md_links) == sorted(page.links) and all((out / link).is_file() for link in md_links)
    for name in ("alpha", "beta"):
        _check_report(out / name, seeds=1)
    assert _counts(stream.getvalue(), 4) == ["0", "1", "2", "3", "4"]  # one bar counts all runs


def test_experiments_default_set_skips_the_bench_unless_multibody():
    all_attitude = {"flip-pitch-360", "flip-roll-180", "flip-roll-180-fast", "hold-pitch-90", "orientation-sweep"}
    names, skipped = experiment_scenarios("design")
    assert {"hover", "composite-40s"} <= set(names)
    bench = {n for n in skipped if n not in all_attitude}
    assert bench and all(n.startswith("single-arm") for n in bench) and not set(skipped) & set(names)
    names_mb, skipped_mb = experiment_scenarios("multibody")
    assert bench <= set(names_mb)
    # The issue-12 manoeuvres are compare's, not the chapter 6 set's, on either model.
    assert set(skipped_mb) == all_attitude <= set(skipped)


BENCH = """schema = 1
name = "bench-short"
kind = "single-arm"
description = "short bench"
duration_s = 1.0
[bench]
propeller_speed_fraction = 0.0
[[bench.setpoints]]
t_s = 0.2
alpha_deg = 20.0
"""


def test_a_bench_scenario_is_flown_once_per_seed_at_multibody_fidelity(tmp_path):
    scen = tmp_path / "bench.toml"
    scen.write_text(BENCH)
    out = tmp_path / "exp"
    outcome = run_experiments(out=out, scenarios=[scen], fidelity="multibody", progress=False)
    report = outcome.reports["bench-short"]
    assert list(report.metrics) == ["bench"] and report.completed
    m = json.loads((out / "bench-short" / "runs" / "bench" / "seed-0" / "metrics.json").read_text())
    assert m["controller"] == "none (single-arm bench)" and set(m["rms_error"]) == {"alpha_deg", "beta_deg"}
    page = _parse(out / "bench-short" / "report.html")
    assert [img["data-file"] for img in page.imgs] == ["bench.png"]
    rows = page.tables["metrics-rms_error"]
    assert rows[0] == ["DOF", "unit", "bench"]
    assert rows[1] == ["alpha", "deg", format_number(m["rms_error"]["alpha_deg"])]
    index = _parse(out / "index.html").tables["index"]
    assert index[1][index[0].index("differences larger than seed spread")] == "n/a (one scheme)"


@pytest.mark.parametrize(("kwargs", "expect"), [
    ({"schemes": ("12-input", "13-input")}, "unknown scheme '13-input'"),
    ({"seeds": 0}, "seeds must be a positive integer"),
    ({"fidelity": "quantum"}, "unknown fidelity 'quantum'"),
    ({"scenario": "single-arm-off"}, "needs --fidelity multibody"),
    ({"scenario": "nope"}, "unknown scenario 'nope'"),
    ({"schemes": ("6-input", "6-input")}, "must not repeat"),
])
def test_input_errors_raise_before_anything_is_written(tmp_path, short_toml, kwargs, expect):
    out = tmp_path / "o"
    with pytest.raises(ValueError, match=re.escape(expect)):
        run_compare(**{"scenario": short_toml, "out": out, **kwargs})
    assert not out.exists()
    with pytest.raises(ValueError, match=re.escape(expect)):
        rest = {k: v for k, v in kwargs.items() if k != "scenario"}
        run_experiments(out=out, progress=False, scenarios=[kwargs.get("scenario", short_toml)], **rest)
    assert not out.exists()


# ---------------------------------------------------------------------------------------------- what the report says


def _flight_run(settle_roll, seed=0):
    """A run in the metrics.json layout of a flight (run_metrics), small."""
    return {
        "completed": True, "failure": None, "seed": seed, "tracking_held": True,
        "rms_error": {"x_m": 0.01 + 0.001 * seed, "roll_deg": 0.5, "position_m": 0.012, "attitude_deg": 0.6},
        "settling_time_s": {"x_m": 2.0 + 0.1 * seed, "roll_deg": settle_roll},
        "settle_band": {"relative": 0.05, "floor_m": 0.01, "floor_deg": 0.5, "min_dwell_s": 1.0},
        "tracking": {"longest_beyond_s": 0.0,
                     "bounds": {"attitude_deg": 30.0, "position_m": 0.5, "hold_s": 1.0, "distance_m": 100.0,
                                "sources": {"attitude_deg": "assumed"}}},
        "phases": [{"name": "1: x → (0.5)", "index": 1, "t_start_s": 1.0, "t_end_s": 7.0, "channels": ["x"],
                    "n_samples": 600, "band": {"x_m": 0.025, "roll_deg": 0.5},
                    "settling_time_s": {"x_m": 2.0, "roll_deg": settle_roll},
                    "steady_from_s": {"x_m": 2.5, "roll_deg": 3.0}}],
    }


def test_settling_time_says_did_not_settle_times_are_seconds_and_configuration_is_apart(tmp_path):
    metrics = {"12-input": [_flight_run(1.5, 0), _flight_run(1.7, 1)], "6-input": [_flight_run(None, 0),
                                                                                   _flight_run(None, 1)]}
    html_path, md_path = write_report(tmp_path, title="t", scenario="s", frames={}, metrics=metrics)
    page = _parse(html_path)
    settle = {r[0]: r for r in page.tables["metrics-settling_time_s"][1:]}
    assert settle["roll"][1] == "s" and settle["roll"][2] == "1.60 ± 0.141" and settle["roll"][3] == "did not settle"
    assert settle["roll"][4] == "—"  # no Δ against a run that has no value
    assert settle["x"][1] == "s" and settle["x"][2] == "2.05 ± 0.071"  # seconds, not ×100 "cm"
    steady = {r[0]: r for r in page.tables["metrics-phases-1-x-0.5--steady_from_s"][1:]}
    assert steady["x"][1:3] == ["s", "2.50 ± 0"] and steady["roll"][1:3] == ["s", "3.00 ± 0"]  # not deg
    # configuration: in its own tables, without Δ or verdict columns, never among the metric tables
    assert not [t for t in page.tables if t.startswith("metrics-") and ("band" in t or "bounds" in t)]
    band = page.tables["config-settle-band"]
    assert band[0] == ["setting", "unit", "value"] and ["floor, positions", "cm", "1.00"] in band
    assert ["position error |p − p_ref|", "cm", "50.0"] in page.tables["config-tracking-bounds"]
    assert page.tables["config-phases"][1][:3] == ["1: x → (0.5)", "1.00", "7.00"]
    assert "band x (cm)" in page.tables["config-phases"][0]
    text = html_path.read_text()
    assert '<details id="phase-0">' in text and "12-input: 2 of 2 channels settled" in text
    assert "6-input: 1 of 2 channels settled" in text
    assert "Δ = B − A" in text  # the convention is stated
    nav = text[text.index('<nav class="contents"'):text.index("</nav>")]
    targets = re.findall(r'href="#([^"]+)"', nav)
    assert targets and set(targets) <= page.ids  # every contents entry leads somewhere
    md = md_path.read_text()
    for name, anchor in re.findall(r"^\d+\. \[([^\]]+)\]\(#([^)]+)\)", md, flags=re.M):
        assert f"\n## {name}\n" in md and anchor == markdown_anchor(name)
    summary = {r[0]: r for r in page.tables["summary"][1:]}
    assert summary["RMS position error |p − p_ref|"][1:4] == ["cm", "1.20 ± 0", "1.20 ± 0"]
    assert summary["tracking held (runs)"][2:4] == ["2 of 2", "2 of 2"]


def test_one_seed_leaves_the_verdict_out_and_the_header_names_no_absolute_path(two_seed_compare, short_toml,
                                                                               tmp_path):
    metrics = {"12-input": [_flight_run(1.5)], "6-input": [_flight_run(2.0)]}
    page = _parse(write_report(tmp_path, title="t", scenario="s", frames={}, metrics=metrics)[0])
    assert page.tables["metrics-rms_error"][0] == ["DOF", "unit", "12-input", "6-input", "Δ = 6-input − 12-input"]
    outcome, _ = two_seed_compare
    for path in (outcome.html_path, outcome.md_path):
        text = path.read_text()
        assert str(Path(short_toml).parent) not in text and str(outcome.out_dir) not in text
    import os

    rel = Path(os.path.relpath(short_toml, outcome.out_dir)).as_posix()
    assert f"<dt>scenario file</dt><dd>{rel}</dd>" in outcome.html_path.read_text()


def test_every_block_a_flight_writes_has_its_units_in_the_metric_metadata(two_seed_compare):
    from twisttilt.analysis.metrics import CONFIG_BLOCKS, KEY_UNITS, METRIC_BLOCKS
    from twisttilt.analysis.report import block_paths

    outcome, _ = two_seed_compare
    paths = block_paths(outcome.metrics)
    assert paths
    for path in paths:
        assert path[-1] in METRIC_BLOCKS or path[-1] in CONFIG_BLOCKS or path[0] in CONFIG_BLOCKS, path
        run = outcome.metrics["12-input"][0]
        block = run
        for part in path:
            block = block[part] if isinstance(block, dict) else next(p for p in block if p["name"] == part)
        assert set(block) <= set(KEY_UNITS) | {"relative", "floor_m", "floor_deg", "min_dwell_s"}, (path, block)
