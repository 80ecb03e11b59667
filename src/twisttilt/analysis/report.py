"""Comparison report of several runs of one scenario: ``report.html`` (self-contained) and ``report.md``.

The report takes *generic* metrics: one dict per run in the layout of ``metrics.json`` (``completed``,
``failure`` and nested sections of numbers such as ``rms_error`` and ``max_error``). Every nested dict whose
values are numbers becomes one table; deeper nesting (per-phase metrics, say) becomes one table per path.
An optional Markdown section (the charge tables of section 6.6, or anything else) is appended as given.

Layout (the same in both files)::

    title, scenario, description, schemes, seeds
    failures (red box) — or "all N runs completed"
    runs: one row per scheme and seed with its status
    figures: tracking overlay of all schemes (Fig. 6.3); one actuator figure per scheme (Fig. 6.4)
    one table per metric section: DOF | unit | scheme 1 | scheme 2 … | Δ and verdict per further scheme
    extra section (e.g. "Charge consumption"), if given
    notes: how the numbers are formatted and what the verdict means

Formatting rules (:func:`format_number`; all cells use it):

- Units: keys ending in ``_m`` are shown in cm, ``_deg`` and ``_rad`` in degrees, ``_m_s`` in cm/s,
  ``_rad_s`` in deg/s; other suffixes (``_s``, ``_pct``, ``_As``, ``_A``, ``_N`` …) keep their unit.
- Three significant digits in fixed point, but never more than three decimals (resolution 0.001 cm =
  10 µm, 0.001°); no exponent notation (values ≥ 1000 show all their integer digits); a value whose
  magnitude is below 0.0005 prints as ``0``; NaN prints ``nan``.
- With more than one seed a cell is ``mean ± std``: std is the *sample* standard deviation (n − 1).
- Δ (``scheme_1 − scheme_k``) is computed from the unrounded means and formatted with a sign.
- Verdict "larger than the seed-to-seed spread?": ``yes`` when |Δ| > std_1 + std_k, else ``no``; ``no``
  also when |Δ| is below the table's resolution (it would print as 0); ``n/a (1 seed)`` with one seed.

HTML is written with the standard library only (``html.escape``); the page is well-formed XHTML-style
markup (it parses with ``xml.etree`` as well as ``html.parser``). Every image is saved as a PNG file beside
the report and also embedded in ``report.html`` as a base64 ``data:`` URI. All files are written atomically.
"""

from __future__ import annotations

import base64
import html
import io
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from twisttilt.files import write_atomic

KNOWN_SECTIONS = {"rms_error": "RMS error", "max_error": "Maximum error"}
SECTION_ORDER = ("rms_error", "max_error")
# (key suffix, unit shown, factor from the SI value to the shown value); the longest suffix wins.
UNIT_SUFFIXES: tuple[tuple[str, str, float], ...] = tuple(sorted(
    [
        ("_m", "cm", 100.0), ("_deg", "deg", 1.0), ("_rad", "deg", math.degrees(1.0)),
        ("_m_s", "cm/s", 100.0), ("_rad_s", "deg/s", math.degrees(1.0)), ("_deg_s", "deg/s", 1.0),
        ("_s", "s", 1.0), ("_pct", "%", 1.0), ("_As", "A·s", 1.0), ("_A", "A", 1.0), ("_N", "N", 1.0),
        ("_N_m", "N·m", 1.0), ("_V", "V", 1.0), ("_J", "J", 1.0), ("_W", "W", 1.0),
    ],
    key=lambda s: -len(s[0]),
))
RESOLUTION = 0.0005  # below this magnitude (in the shown unit) a number prints as 0
NOT_APPLICABLE_1_SEED = "n/a (1 seed)"
MISSING = "—"

NOTES = (
    "Units: positions in cm, angles in degrees (keys ending in _m and _deg/_rad); other keys keep their unit.",
    "Numbers: 3 significant digits, at most 3 decimals (resolution 0.001 cm or 0.001 deg); "
    "magnitudes below 0.0005 print as 0.",
    "With several seeds a cell is mean ± std over the seeds (sample standard deviation, n − 1).",
    "Δ is the difference of the unrounded means. 'Larger than seed spread?' is yes when |Δ| > std₁ + std₂ "
    "(and |Δ| is not below the resolution), no otherwise, and n/a with a single seed.",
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


def display_unit(key: str) -> tuple[str, str, float]:
    """Return (label, unit, factor) of a metric key: ``"x_m"`` → ``("x", "cm", 100)``."""
    for suffix, unit, factor in UNIT_SUFFIXES:
        if key.endswith(suffix) and len(key) > len(suffix):
            return key[: -len(suffix)], unit, factor
    return key, "", 1.0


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


def cell_text(values: Sequence[float], factor: float = 1.0) -> str:
    """Return a table cell: the value, or ``mean ± std`` over several values, in the shown unit."""
    if not values:
        return MISSING
    mean, std = mean_std([v * factor for v in values])
    return format_number(mean) if len(values) == 1 else f"{format_number(mean)} ± {format_number(std)}"


def verdict(a: Sequence[float], b: Sequence[float], factor: float = 1.0) -> tuple[str, str]:
    """Return (Δ text, verdict) of Δ = ``mean(a) − mean(b)``: is |Δ| larger than ``std(a) + std(b)``?"""
    if not a or not b:
        return MISSING, MISSING
    ma, sa = mean_std([v * factor for v in a])
    mb, sb = mean_std([v * factor for v in b])
    delta = ma - mb
    text = format_number(delta, signed=True)
    if len(a) < 2 or len(b) < 2:
        return text, NOT_APPLICABLE_1_SEED
    if math.isnan(delta) or math.isnan(sa + sb):
        return text, "n/a (nan)"
    spread = sa + sb
    if abs(delta) < RESOLUTION:
        return text, "no (below resolution)"
    return text, f"{'yes' if abs(delta) > spread else 'no'} (spread {format_number(spread)})"


# ---------------------------------------------------------------------------------------------- tables


def metric_sections(metrics: Mapping[str, Sequence[Mapping]]) -> list[tuple[str, tuple[str, ...]]]:
    """Return the (title, path) of every section of numbers found in any run's metrics, in report order."""
    found: dict[tuple[str, ...], None] = {}
    for runs in metrics.values():
        for run in runs:
            for path in _number_dicts(run, ()):
                found.setdefault(path)
    paths = sorted(found, key=lambda p: (SECTION_ORDER.index(p[0]) if len(p) == 1 and p[0] in SECTION_ORDER
                                         else len(SECTION_ORDER)))
    return [(_section_title(p), p) for p in paths]


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _number_dicts(doc, path: tuple[str, ...]) -> Iterable[tuple[str, ...]]:
    if isinstance(doc, Mapping):
        if path and doc and all(_is_number(v) for v in doc.values()):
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
    return doc if isinstance(doc, Mapping) else None


def _section_title(path: tuple[str, ...]) -> str:
    return " / ".join(KNOWN_SECTIONS.get(p, p.replace("_", " ")) for p in path)


def section_table(metrics: Mapping[str, Sequence[Mapping]], path: tuple[str, ...]) -> tuple[list[str], list[list[str]]]:
    """Return (header, rows) of one metric section: one row per key, one value column per scheme, then Δ/verdict.

    Δ (first − other) and the verdict compare every further scheme with the first one.
    """
    schemes = list(metrics)
    keys: dict[str, None] = {}
    for runs in metrics.values():
        for run in runs:
            for k, v in (_lookup(run, path) or {}).items():
                if _is_number(v):
                    keys.setdefault(k)
    header = ["DOF" if path[-1] in KNOWN_SECTIONS else "quantity", "unit", *schemes]
    first = schemes[0] if schemes else None
    for other in schemes[1:]:
        header += [f"Δ ({first} − {other})", "larger than seed spread?"]
    rows = []
    for key in keys:
        label, unit, factor = display_unit(key)
        values = {s: [float(d[key]) for run in metrics[s] if (d := _lookup(run, path)) and _is_number(d.get(key))]
                  for s in schemes}
        row = [label, unit]
        for s in schemes:
            text = cell_text(values[s], factor)
            if any(not run.get("completed", True) for run in metrics[s]):
                text += " ⚠"
            row.append(text)
        for other in schemes[1:]:
            row += list(verdict(values[first], values[other], factor))
        rows.append(row)
    return header, rows


def runs_table(metrics: Mapping[str, Sequence[Mapping]]) -> tuple[list[str], list[list[str]]]:
    """Return (header, rows) of the runs: scheme, seed, status."""
    rows = []
    for scheme, runs in metrics.items():
        for i, run in enumerate(runs):
            status = "completed" if run.get("completed", True) else f"FAILED: {run.get('failure') or 'unknown'}"
            rows.append([scheme, str(run.get("seed", i)), status])
    return ["scheme", "seed", "status"], rows


def failures(metrics: Mapping[str, Sequence[Mapping]]) -> list[str]:
    """Return one line per failed run (``completed`` false)."""
    return [f"{scheme}, seed {run.get('seed', i)}: {run.get('failure') or 'failed'}"
            for scheme, runs in metrics.items() for i, run in enumerate(runs) if not run.get("completed", True)]


def larger_than_spread_count(metrics: Mapping[str, Sequence[Mapping]]) -> tuple[int, int]:
    """Return (yes, decided) over every verdict cell of every section (decided excludes n/a)."""
    yes = decided = 0
    for _, path in metric_sections(metrics):
        header, rows = section_table(metrics, path)
        cols = [i for i, h in enumerate(header) if h == "larger than seed spread?"]
        for row in rows:
            for i in cols:
                if row[i].startswith(("yes", "no")):
                    decided += 1
                    yes += row[i].startswith("yes")
    return yes, decided


# ---------------------------------------------------------------------------------------------- markdown


def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """Return a GitHub pipe table."""
    lines = ["| " + " | ".join(_md_cell(h) for h in header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


_INLINE = re.compile(r"`([^`]+)`|\*\*([^*]+)\*\*|\[([^\]]+)\]\(([^)\s]+)\)")


def _inline(text: str) -> str:
    out, pos = [], 0
    for m in _INLINE.finditer(text):
        out.append(html.escape(text[pos:m.start()]))
        if m.group(1) is not None:
            out.append(f"<code>{html.escape(m.group(1))}</code>")
        elif m.group(2) is not None:
            out.append(f"<strong>{html.escape(m.group(2))}</strong>")
        else:
            out.append(f'<a href="{html.escape(m.group(4))}">{html.escape(m.group(3))}</a>')
        pos = m.end()
    out.append(html.escape(text[pos:]))
    return "".join(out)


def _split_row(line: str) -> list[str]:
    s = line.strip()
    s = s[1:] if s.startswith("|") else s
    s = s[:-1] if s.endswith("|") and not s.endswith("\\|") else s
    return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", s)]


def markdown_to_html(md: str, *, heading_offset: int = 2) -> str:
    """Return HTML for a small Markdown subset: ATX headings, pipe tables, ``-`` lists, paragraphs,
    and inline ``code``, ``**bold**`` and ``[links](url)``. Everything else is escaped text.

    Headings are shifted down by ``heading_offset`` levels (``#`` becomes ``<h3>``) to nest in the report.
    """
    lines = md.splitlines()
    out: list[str] = []
    para: list[str] = []
    i = 0

    def flush() -> None:
        if para:
            out.append(f"<p>{_inline(' '.join(para))}</p>")
            para.clear()

    sep = re.compile(r"^\s*\|?\s*:?-+:?\s*(\|\s*:?-+:?\s*)*\|?\s*$")
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            flush()
            i += 1
        elif m := re.match(r"^(#{1,6})\s+(.*?)\s*#*\s*$", line):
            flush()
            level = min(6, len(m.group(1)) + heading_offset)
            out.append(f"<h{level}>{_inline(m.group(2))}</h{level}>")
            i += 1
        elif "|" in line and i + 1 < len(lines) and sep.match(lines[i + 1]):
            flush()
            header = _split_row(line)
            i += 2
            body = []
            while i < len(lines) and "|" in lines[i] and lines[i].strip():
                body.append(_split_row(lines[i]))
                i += 1
            out.append(_html_table(header, body, inline=True))
        elif re.match(r"^\s*[-*]\s+", line):
            flush()
            items = []
            while i < len(lines) and re.match(r"^\s*[-*]\s+", lines[i]):
                item = _inline(re.sub(r"^\s*[-*]\s+", "", lines[i]))
                items.append(f"<li>{item}</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
        else:
            para.append(line.strip())
            i += 1
    flush()
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------- html


def _html_table(header: Sequence[str], rows: Sequence[Sequence[str]], *, table_id: str | None = None,
                css: str = "", inline: bool = False) -> str:
    esc = _inline if inline else html.escape
    attrs = (f' id="{html.escape(table_id)}"' if table_id else "") + (f' class="{css}"' if css else "")
    head = "".join(f"<th>{esc(str(h))}</th>" for h in header)
    body = []
    for row in rows:
        cells = []
        for c in row:
            c = str(c)
            cls = ' class="bad"' if ("⚠" in c or c.startswith("FAILED")) else (
                ' class="yes"' if c.startswith("yes") else "")
            cells.append(f"<td{cls}>{esc(c)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table{attrs}><thead><tr>{head}</tr></thead><tbody>" + "".join(body) + "</tbody></table>"


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1300px; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th { background: #eee; } td:first-child, th:first-child { text-align: left; }
td.bad { background: #fdd; font-weight: bold; } td.yes { background: #dfd; }
.failures { border: 3px solid #c00; background: #fee; padding: 0.5em 1em; margin: 1em 0; }
.failures h2 { color: #c00; margin-top: 0.2em; }
.ok { border: 1px solid #080; background: #efe; padding: 0.5em 1em; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
dl.meta dt { font-weight: bold; float: left; width: 9em; } dl.meta dd { margin-left: 10em; }
"""


def html_page(title: str, body: str) -> str:
    """Return a complete, well-formed HTML page (inline CSS, no external resources)."""
    return (
        '<!DOCTYPE html>\n<html xmlns="http://www.w3.org/1999/xhtml" lang="en">\n<head>\n<meta charset="utf-8"/>\n'
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n"
    )


# ---------------------------------------------------------------------------------------------- figures


def _png_bytes(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def slug(text: str) -> str:
    """Return ``text`` as a file-name-safe slug (letters, digits, ``.``, ``_`` and ``-``)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", str(text)).strip("-.") or "run"


def _figures(out_dir: Path, title: str, frames: Mapping[str, pd.DataFrame]) -> list[tuple[str, str, bytes]]:
    """Render and write the figures; return (file name, caption, PNG bytes) of each."""
    from twisttilt.analysis.plots import actuator_figure, bench_figure, tracking_figure

    flight = {k: f for k, f in frames.items() if "x_ref_m" in f.columns}
    bench = {k: f for k, f in frames.items() if k not in flight and "time_s" in f.columns}
    figs = []
    if flight:
        figs.append(("tracking.png", f"Tracking, {' vs '.join(flight)} (reference dashed)",
                     _png_bytes(tracking_figure(dict(flight), f"{title} — tracking"))))
        for label, f in flight.items():
            figs.append((f"actuators-{slug(label)}.png", f"Actuators, {label} scheme (command dashed)",
                         _png_bytes(actuator_figure(f, f"{title} — actuators, {label}"))))
    for label, f in bench.items():
        name = "bench.png" if label == "bench" else f"bench-{slug(label)}.png"
        figs.append((name, f"Single-arm bench, {label}" if label != "bench" else "Single-arm bench (reference dashed)",
                     _png_bytes(bench_figure(f, f"{title} — {label}"))))
    for name, _, data in figs:
        write_atomic(out_dir / name, data)
    return figs


# ---------------------------------------------------------------------------------------------- report


def write_report(
    out_dir: Path, *, title: str, scenario: str, frames: Mapping[str, pd.DataFrame],
    metrics: Mapping[str, Sequence[Mapping]], extra_markdown: str | None = None,
    extra_title: str = "Charge consumption", description: str = "", details: Mapping[str, str] | None = None,
) -> tuple[Path, Path]:
    """Write ``report.html`` (self-contained) and ``report.md`` plus the PNG figures into ``out_dir``.

    ``frames`` maps a scheme to one representative run log (seed 0); ``metrics`` maps a scheme to one metrics
    dict per seed (the ``metrics.json`` layout). ``extra_markdown``, if given, becomes a section titled
    ``extra_title``. ``details`` adds lines to the header (e.g. fidelity, vehicle). Returns (html, md) paths.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = {str(k): list(v) for k, v in metrics.items()}
    figs = _figures(out_dir, title, frames)
    n_seeds = max((len(v) for v in metrics.values()), default=0)
    n_runs = sum(len(v) for v in metrics.values())
    from twisttilt import __version__

    meta = {"scenario": scenario, **({"description": description} if description else {}),
            "schemes": ", ".join(metrics), "seeds": str(n_seeds), **dict(details or {}),
            "generated": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"), "twisttilt": __version__}
    failed = failures(metrics)
    sections = [(t, p, *section_table(metrics, p)) for t, p in metric_sections(metrics)]
    runs_header, runs_rows = runs_table(metrics)
    identical = n_seeds > 1 and all(
        all(_strip_seed(r) == _strip_seed(runs[0]) for r in runs) for runs in metrics.values() if runs)

    # Markdown
    md = [f"# {title}", ""]
    md += [f"- **{k}:** {v}" for k, v in meta.items()] + [""]
    if failed:
        md += [f"## ⚠ FAILED RUNS ({len(failed)} of {n_runs})", ""] + [f"- **{f}**" for f in failed] + [""]
    else:
        md += [f"All {n_runs} runs completed.", ""]
    md += ["## Runs", "", markdown_table(runs_header, runs_rows), ""]
    md += ["## Figures", ""]
    for name, caption, _ in figs:
        md += [f"![{caption}]({name})", "", f"*{caption}*", ""]
    md += ["## Metrics", ""]
    if identical:
        md += [_IDENTICAL, ""]
    for stitle, _, header, rows in sections:
        md += [f"### {stitle}", "", markdown_table(header, rows), ""]
    if extra_markdown:
        md += [f"## {extra_title}", "", extra_markdown.strip(), ""]
    md += ["## Notes", ""] + [f"- {n}" for n in NOTES] + [""]

    # HTML
    h = [f"<h1>{html.escape(title)}</h1>", '<dl class="meta">']
    h += [f"<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>" for k, v in meta.items()] + ["</dl>"]
    if failed:
        h += ['<div class="failures" id="failures">', f"<h2>⚠ FAILED RUNS ({len(failed)} of {n_runs})</h2><ul>"]
        h += [f"<li><strong>{html.escape(f)}</strong></li>" for f in failed] + ["</ul></div>"]
    else:
        h += [f'<p class="ok" id="all-completed">All {n_runs} runs completed.</p>']
    h += ["<h2>Runs</h2>", _html_table(runs_header, runs_rows, table_id="runs")]
    h += ["<h2>Figures</h2>"]
    for name, caption, data in figs:
        uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        h += [f'<figure><img src="{uri}" alt="{html.escape(caption)}" data-file="{html.escape(name)}"/>'
              f"<figcaption>{html.escape(caption)} (<a href=\"{html.escape(name)}\">{html.escape(name)}</a>)"
              "</figcaption></figure>"]
    h += ["<h2>Metrics</h2>"]
    if identical:
        h += [f'<p id="identical-seeds">{html.escape(_IDENTICAL)}</p>']
    for stitle, path, header, rows in sections:
        h += [f"<h3>{html.escape(stitle)}</h3>",
              _html_table(header, rows, table_id="metrics-" + slug("-".join(path)), css="metrics")]
    if extra_markdown:
        h += [f'<h2 id="extra">{html.escape(extra_title)}</h2>', markdown_to_html(extra_markdown)]
    h += ["<h2>Notes</h2><ul>"] + [f"<li>{html.escape(n)}</li>" for n in NOTES] + ["</ul>"]

    html_path, md_path = out_dir / "report.html", out_dir / "report.md"
    write_atomic(html_path, html_page(title, "\n".join(h)))
    write_atomic(md_path, "\n".join(md).rstrip("\n") + "\n")
    return html_path, md_path


_IDENTICAL = ("Every seed gave the same metrics (the model has no random input at this fidelity): "
              "the seed-to-seed spread is zero.")


def _strip_seed(run: Mapping) -> dict:
    return {k: v for k, v in run.items() if k != "seed"}


def write_index(out_dir: Path, *, title: str, entries: Sequence[Mapping[str, str]],
                details: Mapping[str, str] | None = None) -> tuple[Path, Path]:
    """Write ``index.html`` and ``index.md`` linking each entry's report.

    Each entry has ``name``, ``description``, ``html`` and ``md`` (paths relative to ``out_dir``), ``runs``
    (e.g. "4/4 completed") and ``differences`` (verdict summary); returns (html, md) paths.
    """
    out_dir = Path(out_dir)
    header = ["scenario", "description", "runs", "differences larger than seed spread", "report"]
    md_rows, html_rows = [], []
    for e in entries:
        md_rows.append([e["name"], e.get("description", ""), e.get("runs", ""), e.get("differences", ""),
                        f"[report.md]({e['md']}) · [report.html]({e['html']})"])
        cls = ' class="bad"' if "FAILED" in e.get("runs", "") else ""
        html_rows.append(
            f"<tr><td>{html.escape(e['name'])}</td><td>{html.escape(e.get('description', ''))}</td>"
            f"<td{cls}>{html.escape(e.get('runs', ''))}</td><td>{html.escape(e.get('differences', ''))}</td>"
            f'<td><a href="{html.escape(e["html"])}">report</a> (<a href="{html.escape(e["md"])}">md</a>)</td></tr>')
    meta = dict(details or {})
    md = [f"# {title}", ""] + [f"- **{k}:** {v}" for k, v in meta.items()] + ["", markdown_table(header, md_rows), ""]
    body = [f"<h1>{html.escape(title)}</h1>", '<dl class="meta">']
    body += [f"<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>" for k, v in meta.items()] + ["</dl>"]
    body += ['<table id="index"><thead><tr>' + "".join(f"<th>{html.escape(c)}</th>" for c in header)
             + "</tr></thead><tbody>" + "".join(html_rows) + "</tbody></table>"]
    html_path, md_path = out_dir / "index.html", out_dir / "index.md"
    write_atomic(html_path, html_page(title, "\n".join(body)))
    write_atomic(md_path, "\n".join(md).rstrip("\n") + "\n")
    return html_path, md_path
