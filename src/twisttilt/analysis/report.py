"""Comparison report of several runs of one scenario: ``report.html`` (self-contained) and ``report.md``.

The report takes *generic* metrics: one dict per run in the layout of ``metrics.json`` (``completed``,
``failure`` and nested blocks of numbers such as ``rms_error`` and ``max_error``). Every nested dict whose
values are numbers (or None, "undefined for this run") becomes one table. How a value is shown — label, unit,
scale and what an undefined value means — comes from the metric metadata next to where the metrics are computed
(:func:`twisttilt.analysis.metrics.shown`, :data:`~twisttilt.analysis.metrics.KEY_UNITS`,
:data:`~twisttilt.analysis.metrics.METRIC_BLOCKS`), never from a key's spelling; a key the metadata does not know
is shown as stored, under its own name.

Layout (the same in both files; the HTML one is rendered from the Jinja templates in ``analysis/templates``)::

    title; a header table (scenario, schemes, seeds, model, files relative to the report)
    contents
    failures (red box) — or "all N runs completed"
    summary: the headline numbers (RMS and maximum position / attitude error, tracking held, charge)
    runs: one row per scheme and seed with its status
    figures
    whole-run metrics: one table per block (DOF | unit | scheme A | scheme B … | Δ = B − A | verdict)
    per phase: one collapsible section (<details>) per scenario phase with its tables
    configuration: what the results were judged with (settling band, tracking bounds, per-phase bands)
    extra section (e.g. "Charge consumption"), if given, as Markdown
    notes: how the numbers are formatted, the Δ convention and what the verdict means

Formatting rules (:func:`format_number`; all cells use it):

- Three significant digits in fixed point, but never more than three decimals; no exponent notation; a value
  whose magnitude is below 0.0005 (in the shown unit) prints as ``0``; NaN prints ``nan``.
- With more than one seed a cell is ``mean ± std``: std is the *sample* standard deviation (n − 1).
- Δ = B − A: every further scheme B is compared with the first one A, from the unrounded means.
- Verdict "larger than the seed-to-seed spread?": ``yes`` when |Δ| > std_A + std_B, else ``no``; ``no`` also when
  |Δ| is below the resolution. With one seed there is no spread, and the verdict column is left out.

Every image is saved as a PNG file beside the report and also embedded in ``report.html`` as a base64 ``data:``
URI. All files are written atomically.
"""

from __future__ import annotations

import base64
import io
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import cache
from pathlib import Path

import pandas as pd

from twisttilt.analysis.metrics import CONFIG_BLOCKS, KEY_UNITS, METRIC_BLOCKS, Shown, shown
from twisttilt.files import write_atomic

RESOLUTION = 0.0005  # below this magnitude (in the shown unit) a number prints as 0
MISSING = "—"
VERDICT = "larger than seed spread?"
TEMPLATES = Path(__file__).with_name("templates")

NOTES = (
    "Units are those of each table's unit column (positions in cm, angles in degrees, times in s), converted from "
    "the SI values of metrics.json.",
    "Numbers: 3 significant digits, at most 3 decimals; magnitudes below 0.0005 print as 0.",
    "With several seeds a cell is mean ± std over the seeds (sample standard deviation, n − 1).",
    "Δ = B − A everywhere in this report (the charge section too): A is the first scheme column, B the one named "
    "in the Δ column, and Δ is the difference of the unrounded means; a positive Δ means B's value is larger.",
    "'Larger than seed spread?' is yes when |Δ| > std_A + std_B (and |Δ| is not below the resolution), no "
    "otherwise. With one seed there is no spread and the column is left out (compare --seeds N, N ≥ 2).",
    "'did not settle': the error never stayed inside the settling band (see Configuration) to the end of a phase; "
    "the whole-run settling time is the longest of the phases', so one phase that does not settle leaves none.",
    "Metrics of a failed run cover only the part it flew; its cells are marked ⚠.",
)


# ---------------------------------------------------------------------------------------------- numbers


def format_number(value: float, *, signed: bool = False) -> str:
    """Return ``value`` with 3 significant digits in fixed point, at most 3 decimals (see the module notes)."""
    v = float(value)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return ("+inf" if signed else "inf") if v > 0 else "-inf"
    if abs(v) < RESOLUTION:
        return "0"
    decimals = _decimals(abs(v))
    text = f"{v:.{decimals}f}"
    again = _decimals(abs(float(text)))  # rounding can cross a decade: 9.996 → 10.00 → 10.0
    if again < decimals:
        text = f"{v:.{again}f}"
    return f"+{text}" if signed and v > 0 else text


def _decimals(a: float) -> int:
    return min(3, max(0, 2 - math.floor(math.log10(a)))) if a > 0 else 3


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Return the mean and the sample standard deviation (n − 1; NaN for one value) of ``values``."""
    vals = [float(v) for v in values]
    n = len(vals)
    if n == 0:
        return math.nan, math.nan
    mean = math.fsum(vals) / n
    if n == 1:
        return mean, math.nan
    return mean, math.sqrt(math.fsum((v - mean) ** 2 for v in vals) / (n - 1))


def _defined(values: Sequence[float | None]) -> list[float]:
    return [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]


def cell_text(values: Sequence[float | None], unit: Shown | float = 1.0) -> str:
    """Return a table cell: the value, or ``mean ± std`` over several values, in the shown unit.

    ``values`` are stored values (None: undefined for that run); ``unit`` a :class:`Shown` (or a bare scale).
    All undefined: the unit's ``missing`` text (e.g. "did not settle"); some: the statistics of the others and
    how many runs had none."""
    u = unit if isinstance(unit, Shown) else Shown("", "", float(unit), "")
    if not values:
        return MISSING
    vals = [v * u.scale for v in _defined(values)]
    if not vals:
        return u.missing
    mean, std = mean_std(vals)
    text = format_number(mean) if len(vals) == 1 else f"{format_number(mean)} ± {format_number(std)}"
    if len(vals) < len(values):
        text += f" ({len(values) - len(vals)} of {len(values)} {u.missing})"
    return text


def verdict(a: Sequence[float | None], b: Sequence[float | None], unit: Shown | float = 1.0) -> tuple[str, str]:
    """Return (Δ text, verdict) of Δ = ``mean(b) − mean(a)`` (B − A): is |Δ| larger than ``std(a) + std(b)``?"""
    u = unit if isinstance(unit, Shown) else Shown("", "", float(unit), "")
    da, db = _defined(a), _defined(b)
    if not da or not db:
        return MISSING, MISSING
    ma, sa = mean_std([v * u.scale for v in da])
    mb, sb = mean_std([v * u.scale for v in db])
    delta = mb - ma
    text = format_number(delta, signed=True)
    if len(da) < len(a) or len(db) < len(b):
        return text, f"n/a ({u.missing} in some runs)"
    if len(da) < 2 or len(db) < 2:
        return text, "n/a (1 seed)"
    if math.isnan(delta) or math.isnan(sa + sb):
        return text, "n/a (nan)"
    spread = sa + sb
    if abs(delta) < RESOLUTION:
        return text, "no (below resolution)"
    return text, f"{'yes' if abs(delta) > spread else 'no'} (spread {format_number(spread)})"


# ---------------------------------------------------------------------------------------------- tables


@dataclass(frozen=True, slots=True)
class Table:
    """One table of the report: ``frame`` holds the cell texts (columns = header), ``id`` its HTML id."""

    id: str
    title: str
    frame: pd.DataFrame
    note: str = ""

    @property
    def header(self) -> list[str]:
        return [str(c) for c in self.frame.columns]

    @property
    def rows(self) -> list[list[str]]:
        return [[str(c) for c in row] for row in self.frame.itertuples(index=False, name=None)]


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _number_dicts(doc, path: tuple[str, ...]) -> Iterable[tuple[str, ...]]:
    if isinstance(doc, Mapping):
        vals = list(doc.values())
        if (path and vals and all(_is_number(v) or v is None for v in vals)
                and (any(_is_number(v) for v in vals) or path[-1] in METRIC_BLOCKS)):
            yield path
            return
        for k, v in doc.items():
            yield from _number_dicts(v, (*path, str(k)))
    elif isinstance(doc, list | tuple):
        for i, v in enumerate(doc):
            name = str(v.get("name", i)) if isinstance(v, Mapping) else str(i)
            yield from _number_dicts(v, (*path, name))


def _lookup(doc, path: tuple[str, ...]):
    for part in path:
        if isinstance(doc, Mapping):
            doc = doc.get(part)
        elif isinstance(doc, list | tuple):
            doc = next((v for i, v in enumerate(doc)
                        if (str(v.get("name", i)) if isinstance(v, Mapping) else str(i)) == part), None)
        else:
            return None
    return doc


def _kind(path: tuple[str, ...]) -> str:
    """Return where a block of numbers goes: ``config``, ``phase``, ``charge`` (its own section) or ``run``."""
    if path[-1] in CONFIG_BLOCKS or path[0] in CONFIG_BLOCKS:
        return "config"
    if path[0] == "charge":
        return "charge"
    return "phase" if path[0] == "phases" and len(path) > 2 else "run"


def block_paths(metrics: Mapping[str, Sequence[Mapping]]) -> list[tuple[str, ...]]:
    """Return the path of every block of numbers found in any run's metrics, in report order (known blocks first,
    in :data:`~twisttilt.analysis.metrics.METRIC_BLOCKS` order, within their parent)."""
    found: dict[tuple[str, ...], None] = {}
    for runs in metrics.values():
        for run in runs:
            for path in _number_dicts(run, ()):
                found.setdefault(path)
    order = list(METRIC_BLOCKS)
    first_seen = {p: i for i, p in enumerate(found)}

    def key(p):
        parent = p[:-1]
        parent_rank = min(first_seen[q] for q in found if q[:-1] == parent)
        return (len(p) > 1 and p[0] != "phases", parent_rank,
                order.index(p[-1]) if p[-1] in order else len(order), first_seen[p])

    return sorted(found, key=key)


def _title(path: tuple[str, ...]) -> str:
    names = {"after_liftoff": "after lift-off"}
    parts = [names.get(p, METRIC_BLOCKS[p].title if p in METRIC_BLOCKS else p.replace("_", " ")) for p in path]
    return " / ".join(parts)


def _values(metrics, scheme: str, path: tuple[str, ...], key: str) -> list[float | None]:
    """Return the stored value of ``path/key`` of every run of ``scheme`` that has the block (None: undefined)."""
    out = []
    for run in metrics[scheme]:
        d = _lookup(run, path)
        if isinstance(d, Mapping) and key in d and (_is_number(d[key]) or d[key] is None):
            out.append(d[key])
    return out


def _verdicts(n_seeds: int) -> bool:
    return n_seeds > 1


def section_table(metrics: Mapping[str, Sequence[Mapping]], path: tuple[str, ...], *, table_id: str | None = None,
                  title: str | None = None) -> Table:
    """Return the table of one metric block: one row per key (label, unit), one value column per scheme, then
    Δ = B − A (and, with several seeds, the verdict) for every further scheme B against the first, A."""
    schemes = list(metrics)
    keys: dict[str, None] = {}
    for runs in metrics.values():
        for run in runs:
            d = _lookup(run, path)
            for k, v in (d.items() if isinstance(d, Mapping) else ()):
                if _is_number(v) or v is None:
                    keys.setdefault(k)
    seeds = max((len(v) for v in metrics.values()), default=0)
    by_dof = all(k in KEY_UNITS for k in keys)
    first = schemes[0] if schemes else None
    rows = []
    for key in keys:
        u = shown(path[-1], key)
        vals = {s: _values(metrics, s, path, key) for s in schemes}
        row = {"DOF" if by_dof else "quantity": u.label, "unit": u.unit}
        for s in schemes:
            text = cell_text(vals[s], u)
            if any(not run.get("completed", True) for run in metrics[s]):
                text += " ⚠"
            row[s] = text
        for other in schemes[1:]:
            d, v = verdict(vals[first], vals[other], u)
            row[f"Δ = {other} − {first}"] = d
            if _verdicts(seeds):
                row[f"{VERDICT} ({other})" if len(schemes) > 2 else VERDICT] = v
        rows.append(row)
    frame = pd.DataFrame(rows) if rows else pd.DataFrame(columns=["DOF", "unit", *schemes])
    return Table(table_id or "metrics-" + slug("-".join(path)), title or _title(path), frame)


def runs_table(metrics: Mapping[str, Sequence[Mapping]]) -> Table:
    """Return the runs: scheme, seed, status."""
    rows = []
    for scheme, runs in metrics.items():
        for i, run in enumerate(runs):
            status = "completed" if run.get("completed", True) else f"FAILED: {run.get('failure') or 'unknown'}"
            rows.append({"scheme": scheme, "seed": str(run.get("seed", i)), "status": status})
    return Table("runs", "Runs", pd.DataFrame(rows, columns=["scheme", "seed", "status"]))


def failures(metrics: Mapping[str, Sequence[Mapping]]) -> list[str]:
    """Return one line per failed run (``completed`` false)."""
    return [f"{scheme}, seed {run.get('seed', i)}: {run.get('failure') or 'failed'}"
            for scheme, runs in metrics.items() for i, run in enumerate(runs) if not run.get("completed", True)]


def larger_than_spread_count(metrics: Mapping[str, Sequence[Mapping]]) -> tuple[int, int]:
    """Return (yes, decided) over every verdict cell of every result block (decided excludes n/a)."""
    yes = decided = 0
    for path in block_paths(metrics):
        if _kind(path) not in ("run", "phase"):
            continue
        t = section_table(metrics, path)
        for col in (c for c in t.header if c.startswith(VERDICT)):
            for cell in t.frame[col]:
                if cell.startswith(("yes", "no")):
                    decided += 1
                    yes += cell.startswith("yes")
    return yes, decided


# ---------------------------------------------------------------------------------------------- headline

# (label, unit metadata key, path of the value in metrics.json): the numbers a reader looks at first
HEADLINE: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("RMS position error |p − p_ref|", "position_m", ("rms_error", "position_m")),
    ("RMS attitude error (geodesic)", "attitude_deg", ("rms_error", "attitude_deg")),
    ("max position error |p − p_ref|", "position_m", ("max_error", "position_m")),
    ("max attitude error (geodesic)", "attitude_deg", ("max_error", "attitude_deg")),
    ("RMS alpha error", "alpha_deg", ("rms_error", "alpha_deg")),
    ("RMS beta error", "beta_deg", ("rms_error", "beta_deg")),
)
_CHARGE_HEADLINE = (("propeller charge, total", ("charge", "total_As")),
                    ("propeller charge, spread between arms", ("charge", "spread_As")))


def headline_table(metrics: Mapping[str, Sequence[Mapping]]) -> Table:
    """Return the summary table: the :data:`HEADLINE` numbers each run has, tracking held (runs of each scheme) and
    the propeller charge of a multibody run (A·s), with Δ = B − A and the verdict as in the metric tables."""
    schemes = list(metrics)
    seeds = max((len(v) for v in metrics.values()), default=0)
    rows = []

    def add(label: str, u: Shown, path: tuple[str, ...]) -> None:
        vals = {s: _values(metrics, s, path[:-1], path[-1]) for s in schemes}
        if not any(vals.values()):
            return
        row = {"quantity": label, "unit": u.unit} | {s: cell_text(vals[s], u) for s in schemes}
        for other in schemes[1:]:
            d, v = verdict(vals[schemes[0]], vals[other], u)
            row[f"Δ = {other} − {schemes[0]}"] = d
            if _verdicts(seeds):
                row[f"{VERDICT} ({other})" if len(schemes) > 2 else VERDICT] = v
        rows.append(row)

    for label, key, path in HEADLINE:
        add(label, KEY_UNITS[key], path)
    for label, path in _CHARGE_HEADLINE:
        add(label, Shown(label, "A·s", 1.0, "A·s"), path)
    if any("tracking_held" in run for runs in metrics.values() for run in runs):
        row = {"quantity": "tracking held (runs)", "unit": ""}
        for s in schemes:
            held = [bool(r.get("tracking_held")) for r in metrics[s]]
            row[s] = f"{sum(held)} of {len(held)}"
        rows.append(row)
    frame = pd.DataFrame(rows).fillna("") if rows else pd.DataFrame(columns=["quantity", "unit", *schemes])
    return Table("summary", "Summary", frame)


def headline_numbers(metrics: Mapping[str, Sequence[Mapping]]) -> dict[str, str]:
    """Return ``{column: text}`` of the index's headline: RMS position (cm) and attitude (deg) error of every
    scheme (mean ± std over the seeds), or the bench joints' RMS errors (deg)."""
    out = {}
    for label, key, path in HEADLINE[:2] + HEADLINE[4:]:
        for s in metrics:
            vals = _values(metrics, s, path[:-1], path[-1])
            if vals:
                short = label.split(" |")[0].replace(" (geodesic)", "")
                out[f"{short}, {s} ({KEY_UNITS[key].unit})"] = cell_text(vals, KEY_UNITS[key])
    return out


# ---------------------------------------------------------------------------------------------- configuration


def _same(values: list) -> bool:
    return all(v == values[0] for v in values[1:])


def config_tables(metrics: Mapping[str, Sequence[Mapping]]) -> list[Table]:
    """Return the configuration the results were judged with (no Δ: these are inputs, not results): the settling
    band, the tracking bounds and every phase's band half-widths and time span. One value column when every run
    agrees, else one column per scheme (its first run)."""
    schemes = list(metrics)
    runs = [r for s in schemes for r in metrics[s]]
    firsts = {s: metrics[s][0] for s in schemes if metrics[s]}
    tables = []

    def columns(get) -> dict[str, str]:
        if _same([get(r) for r in runs]):
            return {"value": _cfg(get(runs[0]))}
        return {s: _cfg(get(r)) for s, r in firsts.items()}

    band = [r.get("settle_band") for r in runs if isinstance(r.get("settle_band"), Mapping)]
    if band:
        spec = {"relative": ("relative width (of the phase's step)", "%", 100.0),
                "floor_m": ("floor, positions", "cm", 100.0), "floor_deg": ("floor, attitudes", "deg", 1.0),
                "min_dwell_s": ("must stay inside for at least", "s", 1.0)}
        rows = [{"setting": lab, "unit": unit} | columns(lambda r, k=k, f=f: _scaled(r, ("settle_band", k), f))
                for k, (lab, unit, f) in spec.items() if k in band[0]]
        tables.append(Table("config-settle-band", "Settling band: |error| ≤ max(relative · |step|, floor)",
                            pd.DataFrame(rows)))
    bounds = [_lookup(r, ("tracking", "bounds")) for r in runs]
    if bounds and all(isinstance(b, Mapping) for b in bounds):
        spec = {"attitude_deg": ("attitude error (geodesic)", "deg", 1.0),
                "position_m": ("position error |p − p_ref|", "cm", 100.0),
                "hold_s": ("for at least", "s", 1.0), "distance_m": ("distance from the origin |p|∞", "m", 1.0)}
        rows = [{"setting": lab, "unit": unit}
                | columns(lambda r, k=k, f=f: _scaled(r, ("tracking", "bounds", k), f))
                for k, (lab, unit, f) in spec.items() if k in bounds[0]]
        tables.append(Table("config-tracking-bounds", "Tracking is lost beyond these bounds", pd.DataFrame(rows)))
    phases = next((r["phases"] for r in runs if isinstance(r.get("phases"), list) and r["phases"]), [])
    if phases:
        rows = []
        for p in phases:
            row = {"phase": str(p.get("name", "")), "from (s)": _cfg(p.get("t_start_s")),
                   "to (s)": _cfg(p.get("t_end_s"))}
            for k, w in (p.get("band") or {}).items():
                u = KEY_UNITS.get(k, Shown(k, "as stored", 1.0, ""))
                row[f"band {u.label} ({u.unit})"] = _cfg(None if w is None else w * u.scale)
            rows.append(row)
        tables.append(Table("config-phases", "Phases and their settling band half-widths", pd.DataFrame(rows)))
    return tables


def _scaled(run, path, factor):
    v = _lookup(run, path)
    return v * factor if _is_number(v) else v


def _cfg(v) -> str:
    return MISSING if v is None else format_number(v) if _is_number(v) else str(v)


# ---------------------------------------------------------------------------------------------- phases


@dataclass(frozen=True, slots=True)
class PhaseSection:
    """One collapsible per-phase section: its id, title, one-line summary and tables."""

    id: str
    title: str
    summary: str
    tables: list[Table] = field(default_factory=list)


def phase_sections(metrics: Mapping[str, Sequence[Mapping]], paths: Sequence[tuple[str, ...]]) -> list[PhaseSection]:
    """Return one :class:`PhaseSection` per phase with its result tables and a summary (time span, and per scheme
    how many channels settled in every run)."""
    by_phase: dict[str, list[tuple[str, ...]]] = {}
    for p in paths:
        if _kind(p) == "phase":
            by_phase.setdefault(p[1], []).append(p)
    out = []
    for n, (name, ps) in enumerate(by_phase.items()):
        block = next((b for runs in metrics.values() for r in runs
                      if isinstance(b := _lookup(r, ("phases", name)), Mapping)), {})
        bits = []
        if _is_number(block.get("t_start_s")) and _is_number(block.get("t_end_s")):
            bits.append(f"t = {format_number(block['t_start_s'])}–{format_number(block['t_end_s'])} s")
        if any(p[-1] == "settling_time_s" for p in ps):
            for s in metrics:
                d = [_lookup(r, ("phases", name, "settling_time_s")) for r in metrics[s]]
                d = [x for x in d if isinstance(x, Mapping)]
                if d:
                    keys = list(d[0])
                    ok = sum(all(_is_number(x.get(k)) for x in d) for k in keys)
                    bits.append(f"{s}: {ok} of {len(keys)} channels settled")
        out.append(PhaseSection(f"phase-{n}", name, "; ".join(bits),
                                [section_table(metrics, p, title=_title(p[2:])) for p in ps]))
    return out


# ---------------------------------------------------------------------------------------------- rendering


@cache
def _env():
    import jinja2

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=jinja2.select_autoescape(
        enabled_extensions=("html.j2",), default_for_string=False), trim_blocks=True, lstrip_blocks=True,
        undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    env.filters["md"] = _md_cell
    env.filters["cell_class"] = _cell_class
    env.filters["anchor"] = markdown_anchor
    return env


def markdown_anchor(heading: str) -> str:
    """Return the anchor GitHub and most Markdown viewers give a heading: lower case, spaces as ``-``, other
    punctuation dropped (``"Per phase (7 phases)"`` → ``"per-phase-7-phases"``)."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _md_cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _cell_class(text) -> str:
    t = str(text)
    if "⚠" in t or t.startswith("FAILED"):
        return "bad"
    if t.startswith("yes"):
        return "yes"
    return "unsettled" if ("did not settle" in t or "never steady" in t) else ""


def render(template: str, **context) -> str:
    """Return ``template`` (a file of ``analysis/templates``) rendered with ``context``."""
    return _env().get_template(template).render(**context)


def markdown_to_html(md: str) -> str:
    """Return the HTML of a Markdown section (Python-Markdown with tables, XHTML output: it parses as XML), its
    headings shifted three levels down to nest in the report (``#`` becomes ``<h4>``); raw HTML is escaped."""
    import markdown

    text = re.sub(r"^(#{1,3})(\s)", lambda m: "#" * min(6, len(m.group(1)) + 3) + m.group(2), md, flags=re.M)
    return markdown.markdown(_escape_raw_html(text), extensions=["tables"], output_format="xhtml")


def _escape_raw_html(md: str) -> str:
    # Python-Markdown passes raw HTML through; a section is text and tables, so every < and & becomes an entity.
    return md.replace("&", "&amp;").replace("<", "&lt;")


def slug(text: str) -> str:
    """Return ``text`` as a file-name-safe slug (letters, digits, ``.``, ``_`` and ``-``)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", str(text)).strip("-.") or "run"


def relative_path(path: str | Path, start: str | Path) -> str:
    """Return how a report names a file: ``built-in <name>`` for a file shipped in the package, else its path
    relative to the report's folder ``start`` (POSIX separators), never an absolute local path."""
    p = Path(path)
    pkg = Path(__file__).resolve().parents[1]
    try:
        return f"built-in {p.resolve().relative_to(pkg).name}"
    except ValueError:
        pass
    if not p.is_absolute() and not str(path).startswith("."):
        p = Path.cwd() / p
    try:
        return Path(os.path.relpath(p.resolve(), Path(start).resolve())).as_posix()
    except ValueError:  # another drive (Windows): the name alone
        return p.name


# ---------------------------------------------------------------------------------------------- figures


def _png_bytes(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _figures(out_dir: Path, title: str, frames: Mapping[str, pd.DataFrame]) -> list[tuple[str, str, bytes]]:
    """Render and write the figures; return (file name, caption, PNG bytes) of each."""
    from twisttilt.analysis.plots import actuator_figure, bench_figure, tracking_figure

    flight = {k: f for k, f in frames.items() if "x_ref_m" in f.columns}
    bench = {k: f for k, f in frames.items() if k not in flight and "time_s" in f.columns}
    figs = []
    if flight:
        figs.append(("tracking.png", f"Tracking, {' vs '.join(flight)} (reference dashed black; last row: errors)",
                     _png_bytes(tracking_figure(dict(flight), f"{title} — tracking"))))
        for label, f in flight.items():
            figs.append((f"actuators-{slug(label)}.png",
                         f"Actuators, {label} scheme (actual thick, command thin dashed on top)",
                         _png_bytes(actuator_figure(f, f"{title} — actuators, {label}"))))
    for label, f in bench.items():
        name = "bench.png" if label == "bench" else f"bench-{slug(label)}.png"
        figs.append((name, f"Single-arm bench, {label}: joints against their references, tracking error and the "
                     "coupled joint zoomed", _png_bytes(bench_figure(f, f"{title} — {label}"))))
    for name, _, data in figs:
        write_atomic(out_dir / name, data)
    return figs


# ---------------------------------------------------------------------------------------------- report

_IDENTICAL = ("Every seed gave the same metrics (the model has no random input at this fidelity): "
              "the seed-to-seed spread is zero.")


def _strip_seed(run: Mapping) -> dict:
    return {k: v for k, v in run.items() if k != "seed"}


def write_report(
    out_dir: Path, *, title: str, scenario: str, frames: Mapping[str, pd.DataFrame],
    metrics: Mapping[str, Sequence[Mapping]], extra_markdown: str | None = None,
    extra_title: str = "Charge consumption", description: str = "", details: Mapping[str, str] | None = None,
) -> tuple[Path, Path]:
    """Write ``report.html`` (self-contained) and ``report.md`` plus the PNG figures into ``out_dir``.

    ``frames`` maps a scheme to one representative run log (seed 0); ``metrics`` maps a scheme to one metrics
    dict per seed (the ``metrics.json`` layout). ``extra_markdown``, if given, becomes a section titled
    ``extra_title``. ``details`` adds lines to the header (e.g. fidelity, vehicle; paths in it should already be
    relative, :func:`relative_path`). Returns (html, md) paths.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = {str(k): list(v) for k, v in metrics.items()}
    figs = _figures(out_dir, title, frames)
    n_seeds = max((len(v) for v in metrics.values()), default=0)
    n_runs = sum(len(v) for v in metrics.values())
    from twisttilt import __version__

    schemes = list(metrics)
    meta = {"scenario": scenario, **({"description": description} if description else {}),
            "schemes": ", ".join(schemes) + (f" (A = {schemes[0]}; Δ = B − A)" if len(schemes) > 1 else ""),
            "seeds": str(n_seeds) + ("" if n_seeds > 1 else " (no seed-to-seed spread: compare --seeds N)"),
            **dict(details or {}), "generated": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "twisttilt": __version__}
    paths = block_paths(metrics)
    whole = [section_table(metrics, p) for p in paths if _kind(p) == "run"]
    phases = phase_sections(metrics, paths)
    config = config_tables(metrics)
    identical = n_seeds > 1 and all(
        all(_strip_seed(r) == _strip_seed(runs[0]) for r in runs) for runs in metrics.values() if runs)
    contents = [("summary", "Summary"), ("runs", "Runs"), ("figures", "Figures"), ("metrics", "Whole-run metrics")]
    if phases:
        contents.append(("phases", f"Per phase ({len(phases)} phases)"))
    if config:
        contents.append(("configuration", "Configuration"))
    if extra_markdown:
        contents.append(("extra", extra_title))
    contents.append(("notes", "Notes"))
    context = dict(
        title=title, meta=list(meta.items()), contents=contents, failed=failures(metrics), n_runs=n_runs,
        summary=headline_table(metrics), runs=runs_table(metrics),
        figures=[{"name": n, "caption": c, "uri": "data:image/png;base64," + base64.b64encode(d).decode("ascii")}
                 for n, c, d in figs],
        identical=_IDENTICAL if identical else "", whole=whole, phases=phases, config=config,
        extra_title=extra_title, extra_md=(extra_markdown or "").strip(),
        extra_html=markdown_to_html(extra_markdown) if extra_markdown else "", notes=NOTES,
    )
    html_path, md_path = out_dir / "report.html", out_dir / "report.md"
    write_atomic(html_path, render("report.html.j2", **context))
    write_atomic(md_path, render("report.md.j2", **context).rstrip("\n") + "\n")
    return html_path, md_path


def write_index(out_dir: Path, *, title: str, entries: Sequence[Mapping], details: Mapping[str, str] | None = None
                ) -> tuple[Path, Path]:
    """Write ``index.html`` and ``index.md`` linking each entry's report.

    Each entry has ``name``, ``description``, ``html`` and ``md`` (paths relative to ``out_dir``), ``runs``
    (e.g. "4/4 completed"), ``differences`` (verdict summary) and optionally ``headline`` (column → text, e.g.
    :func:`headline_numbers`; the index shows the union of the entries' columns); returns (html, md) paths.
    """
    out_dir = Path(out_dir)
    columns: dict[str, None] = {}
    for e in entries:
        for c in e.get("headline", {}):
            columns.setdefault(c)
    rows = []
    for e in entries:
        rows.append({"scenario": e["name"], "description": e.get("description", ""), "runs": e.get("runs", ""),
                     **{c: e.get("headline", {}).get(c, MISSING) for c in columns},
                     "differences larger than seed spread": e.get("differences", ""),
                     "html": e["html"], "md": e["md"]})
    context = dict(title=title, meta=list(dict(details or {}).items()), headline=list(columns), rows=rows)
    html_path, md_path = out_dir / "index.html", out_dir / "index.md"
    write_atomic(html_path, render("index.html.j2", **context))
    write_atomic(md_path, render("index.md.j2", **context).rstrip("\n") + "\n")
    return html_path, md_path
