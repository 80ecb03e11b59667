"""The functions behind ``twisttilt compare`` and ``twisttilt experiments`` (the CLI only parses and prints).

``run_compare`` flies one scenario with every scheme on the same reference and the same seeds and writes::

    OUT/report.html            self-contained (figures embedded as data: URIs)
    OUT/report.md              references the PNG files beside it
    OUT/tracking.png           tracking of all schemes overlaid (Fig. 6.3)
    OUT/actuators-<scheme>.png the 12 actuators of each scheme (Fig. 6.4)
    OUT/compare.json           every run's metrics, by scheme, one entry per seed
    OUT/runs/<scheme>/seed-<s>/{log.parquet, metrics.json, run.json}

A single-arm bench scenario (multibody only) has no high-level control, so the scheme does not matter:
it is flown once per seed under the label ``bench`` and the report shows the bench figure instead.

``run_experiments`` does that for every built-in flight scenario (the chapter 6 set) into
``OUT/<scenario>/`` and writes ``OUT/index.html`` and ``OUT/index.md`` linking each report.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from twisttilt.analysis.report import (
    headline_numbers,
    larger_than_spread_count,
    relative_path,
    slug,
    write_index,
    write_report,
)
from twisttilt.app.commands import metrics_document
from twisttilt.control.gains import GainFile, gains_for
from twisttilt.control.schemes import Scheme
from twisttilt.errors import InputError
from twisttilt.files import atomic_folder, write_atomic
from twisttilt.models import Fidelity
from twisttilt.scenarios import Scenario, builtin_scenarios, load_scenario
from twisttilt.sim.loop import ALLOCATORS, RunConfig, RunResult, fly
from twisttilt.studies.engine import progress_bar
from twisttilt.vehicle import Vehicle, load_vehicle

if TYPE_CHECKING:
    from tqdm import tqdm

DEFAULT_SCHEMES = ("12-input", "6-input")
DEFAULT_COMPARE_SEEDS = 3
"""Seeds the ``compare`` command flies per scheme by default: enough for a mean ± std and a Δ-against-spread verdict
(the library's :func:`run_compare` flies what it is given, one seed by default)."""
BENCH_LABEL = "bench"
COMPARE_FILES = ("report.html", "report.md", "tracking.png", "compare.json")
RUN_FILES = ("log.parquet", "metrics.json", "run.json")

# A charge section: called with the seed-0 log of every scheme, returns Markdown (or None for no section).
ChargeSection = Callable[[Mapping[str, pd.DataFrame]], str | None]


# ---------------------------------------------------------------------------------------------- progress


def _progress(progress: bool | tqdm | None, total: int, desc: str) -> tuple[tqdm | None, bool]:
    """Return (bar, owned): a new stderr bar (:func:`~twisttilt.studies.engine.progress_bar`) for True, the
    caller's bar as is, or None for False/None."""
    if progress is None or progress is False:
        return None, False
    if progress is True:
        return progress_bar(total, desc=desc), True
    return progress, False


# ---------------------------------------------------------------------------------------------- compare


@dataclass(frozen=True, slots=True)
class CompareOutcome:
    """Where ``run_compare`` wrote its report and runs, and every run's metrics (by scheme, one per seed)."""

    out_dir: Path
    html_path: Path
    md_path: Path
    scenario: str
    description: str
    metrics: dict[str, list[dict]]
    run_dirs: dict[str, list[Path]] = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def n_runs(self) -> int:
        return sum(len(v) for v in self.metrics.values())

    @property
    def failures(self) -> int:
        return sum(not m["completed"] for v in self.metrics.values() for m in v)

    @property
    def completed(self) -> bool:
        """Whether every run completed."""
        return self.failures == 0


def _check_choice(kind: str, value: str, enum) -> str:
    try:
        return str(enum(value))
    except ValueError:
        raise InputError(f"unknown {kind} {value!r}; expected one of {[e.value for e in enum]}") from None


def _check_seeds(seeds) -> int:
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise InputError(f"seeds must be a positive integer, got {seeds!r}")
    return seeds


def _check_schemes(schemes: Sequence[str]) -> tuple[str, ...]:
    if isinstance(schemes, str):
        schemes = (schemes,)
    out = tuple(_check_choice("scheme", s, Scheme) for s in schemes)
    if not out:
        raise InputError("schemes must name at least one scheme")
    if len(set(out)) != len(out):
        raise InputError(f"schemes must not repeat, got {list(out)}")
    return out


def _check_allocators(allocators: Sequence[str]) -> tuple[str, ...]:
    if isinstance(allocators, str):
        allocators = tuple(a for a in allocators.split(",") if a)
    out = tuple(str(a) for a in allocators)
    bad = [a for a in out if a not in ALLOCATORS]
    if bad or not out:
        raise InputError(f"unknown allocator {bad[0] if bad else ''!r}; expected some of {list(ALLOCATORS)}")
    if len(set(out)) != len(out):
        raise InputError(f"allocators must not repeat, got {list(out)}")
    return out


def flown(schemes: Sequence[str], allocators: Sequence[str] = ("pinv",)) -> tuple[tuple[str, str, str], ...]:
    """Return ``(label, scheme, allocator)`` of every controller a comparison flies: each scheme once per allocator
    (labelled ``"12-input qp"`` … unless the pseudo-inverse alone is asked for; the 6-input scheme's "qp" is its
    hand-over to the constrained allocator past φ = 65°)."""
    alone = tuple(allocators) == ("pinv",)
    return tuple((s if alone else f"{s} {a}", s, a) for s in schemes for a in allocators)


def _labels(scen: Scenario, fidelity: str, entries) -> tuple[str, ...]:
    if scen.kind == "single-arm":
        if fidelity != Fidelity.MULTIBODY:
            raise InputError(f"single-arm scenario {scen.name!r} needs --fidelity multibody, got --fidelity {fidelity}")
        return (BENCH_LABEL,)
    return tuple(label for label, _, _ in entries)


def runs_in(scen: Scenario, *, seeds: int, schemes: Sequence[str] = DEFAULT_SCHEMES,
            allocators: Sequence[str] = ("pinv",)) -> int:
    """Return how many runs ``run_compare`` flies for ``scen`` (1 per seed for a bench scenario)."""
    return seeds * (1 if scen.kind == "single-arm" else len(flown(schemes, allocators)))


def run_compare(
    *, scenario: str | Path | Scenario, seeds: int = 1, out: Path, fidelity: str = "design",
    vehicle: str | Path | Vehicle = "twist-tilt-quad", schemes: Sequence[str] = DEFAULT_SCHEMES,
    progress: bool | tqdm | None = None, charge: ChargeSection | str | None = None,
    metrics_fn: Callable[[RunResult], dict] = metrics_document, physics_hz: int | None = None,
    gains: Mapping[str, GainFile] | None = None, allocators: Sequence[str] = ("pinv",), overwrite: bool = False,
) -> CompareOutcome:
    """Fly ``scenario`` with every scheme for seeds 0 … seeds−1 and write the comparison report into ``out``.

    Every scheme flies the same reference with the same seed (sensor noise, dropouts: multibody only; the
    design model is deterministic, so its seeds agree). Input errors raise :class:`~twisttilt.errors.InputError`
    before anything is written. ``progress``: True draws a bar on stderr, a tqdm bar (e.g.
    :func:`~twisttilt.studies.engine.progress_bar`) is advanced and left open, None/False is silent.
    ``charge``: Markdown, or a callable given the seed-0 log of every scheme that returns Markdown (or None),
    added to the report as the "Charge consumption" section. ``metrics_fn`` makes each run's ``metrics.json``
    (default: :func:`twisttilt.app.commands.metrics_document`); the report tabulates whatever sections of
    numbers it holds. ``gains`` maps a scheme to its gain file (e.g. from
    :func:`twisttilt.control.gains.load_tuned`, or :meth:`GainFile.preset`); a scheme without one flies its default
    preset, and the report says which gains each scheme flew. ``allocators`` (``"pinv"``, ``"qp"`` or both) are
    the 12-input wrench mappers to fly side by side (:class:`~twisttilt.sim.loop.RunConfig` ``allocator``): each
    is its own column of the report.

    The files are written into a temporary folder that becomes ``out`` only when the report is complete
    (:func:`~twisttilt.files.atomic_folder`): ``out`` must be new or empty, or is replaced whole with ``overwrite``;
    an interrupted or failed comparison leaves ``out`` as it was.
    """
    seeds = _check_seeds(seeds)
    fidelity = _check_choice("fidelity", fidelity, Fidelity)
    schemes = _check_schemes(schemes)
    allocators = _check_allocators(allocators)
    veh = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
    scen = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    entries = flown(schemes, allocators)
    labels = _labels(scen, fidelity, entries)
    allocator_of = {label: a for label, _, a in entries}
    scheme_of = {label: s for label, s, _ in entries}
    gains = dict(gains or {})
    unknown = sorted(set(gains) - set(schemes))
    if unknown:
        raise InputError(f"gains given for scheme {unknown[0]!r}, which this comparison does not fly ({list(schemes)})")
    high_level = {s: gains_for(s, gains.get(s), flag=f"gains for {s}") for s in schemes}
    final_dir = Path(out)
    gains_note = {s: _describe(gains[s], final_dir) if s in gains else "default preset" for s in schemes}
    RunConfig(fidelity=fidelity, physics_hz=physics_hz).rates  # noqa: B018 - validates the rates up front
    bench = scen.kind == "single-arm"

    t_start = time.perf_counter()
    metrics: dict[str, list[dict]] = {label: [] for label in labels}
    run_dirs: dict[str, list[Path]] = {label: [] for label in labels}
    frames: dict[str, pd.DataFrame] = {}
    with atomic_folder(final_dir, error=InputError, overwrite=overwrite) as out_dir:
        # The bar after the folder's checks: a refused --out stays the one line on stderr.
        bar, owned = _progress(progress, runs_in(scen, seeds=seeds, schemes=schemes, allocators=allocators),
                               desc=f"compare {scen.name}")
        try:
            for seed in range(seeds):
                for label in labels:
                    scheme = schemes[0] if bench else scheme_of[label]
                    config = RunConfig(scheme=scheme, fidelity=fidelity, seed=seed, physics_hz=physics_hz,
                                       gains=high_level[scheme], allocator="pinv" if bench else allocator_of[label])
                    run_dir = out_dir / "runs" / slug(label) / f"seed-{seed}"
                    doc, frame = _fly_one(veh, scen, config, run_dir, label=label, bench=bench,
                                          metrics_fn=metrics_fn)
                    metrics[label].append(doc)
                    run_dirs[label].append(run_dir)
                    if seed == 0:
                        frames[label] = frame
                    if bar is not None:
                        status = "" if doc["completed"] else " FAILED"
                        bar.set_postfix_str(f"{scen.name} {label} seed {seed}{status}", refresh=False)
                        bar.update(1)
        finally:
            if owned and bar is not None:
                bar.close()

        extra = charge(frames) if callable(charge) else charge
        what = " vs ".join(labels) if not bench else "single-arm bench"
        presets = {gains[s].provenance.get("preset") for s in schemes if s in gains}
        if bench or not gains:
            own = ""
        elif len(presets) == 1 and None not in presets and set(gains) == set(schemes):
            own = f", gains preset {presets.pop()}"
        else:
            own = (", each at its own tuned gains" if set(gains) == set(schemes)
                   else ", tuned gains for " + ", ".join(sorted(gains)))
        details = {"fidelity": fidelity, "vehicle": veh.name, "scenario file": relative_path(scen.source, out_dir),
                   "simulated": f"{scen.duration_s:g} s per run"}
        if not bench:
            details |= {f"gains ({s})": gains_note[s] for s in schemes}
        html_path, md_path = write_report(
            out_dir, title=f"{scen.name}: {what} ({fidelity} model{own})", scenario=scen.name, frames=frames,
            metrics=metrics, extra_markdown=extra, description=scen.description, details=details,
        )
        wall = time.perf_counter() - t_start
        summary = {"scenario": scen.name, "description": scen.description, "fidelity": fidelity, "vehicle": veh.name,
                   "seeds": seeds, "schemes": list(labels), "wall_time_s": wall, "metrics": metrics,
                   "gains": {s: dict(gains[s].provenance) | {"file": gains[s].path} if s in gains
                             else {"preset": "default"} for s in schemes},
                   "runs": {k: [str(p.relative_to(out_dir)) for p in v] for k, v in run_dirs.items()}}
        write_atomic(out_dir / "compare.json", json.dumps(summary, indent=2) + "\n")
    # The paths of the finished folder (the temporary one, beside it, had the same relative layout).
    html_path, md_path = final_dir / html_path.name, final_dir / md_path.name
    run_dirs = {k: [final_dir / p.relative_to(out_dir) for p in v] for k, v in run_dirs.items()}
    out_dir = final_dir
    return CompareOutcome(out_dir=out_dir, html_path=html_path, md_path=md_path, scenario=scen.name,
                          description=scen.description, metrics=metrics, run_dirs=run_dirs, wall_s=wall)


def _describe(gain_file: GainFile, out_dir: Path) -> str:
    """Return :meth:`GainFile.describe` with its file named relative to the report (no absolute local path)."""
    text = gain_file.describe()
    if gain_file.path != "<memory>":
        text = text.replace(f"({gain_file.path})", f"({relative_path(gain_file.path, out_dir)})")
    return text


def _fly_one(veh: Vehicle, scen: Scenario, config: RunConfig, run_dir: Path, *, label: str, bench: bool,
             metrics_fn: Callable[[RunResult], dict]) -> tuple[dict, pd.DataFrame]:
    """Fly one run, write its folder, return (metrics document, log frame)."""
    from twisttilt import __version__

    t0 = time.perf_counter()
    if bench:
        from twisttilt.sim.bench import fly_bench

        result = fly_bench(veh, scen, config)
    else:
        result = fly(veh, scen, config)
    wall = time.perf_counter() - t0
    frame = result.log.to_frame()
    result.log.write_parquet(run_dir / "log.parquet")
    doc = {**metrics_fn(result), "seed": config.seed}
    if bench:
        doc["controller"] = "none (single-arm bench)"
    doc.setdefault("completed", result.completed)
    doc.setdefault("failure", result.failure_message)
    write_atomic(run_dir / "metrics.json", json.dumps(doc, indent=2) + "\n")
    run_doc = {
        "vehicle": {"name": veh.name, "source": veh.source},
        "scenario": {"name": scen.name, "source": scen.source},
        "controller": label, "allocator": config.allocator, "fidelity": str(config.fidelity), "seed": config.seed,
        "rates_hz": {"physics": config.rates.physics_hz, "control": config.rates.control_hz},
        "package_version": __version__, "wall_time_s": wall,
        "simulated_s": float(frame["time_s"].iloc[-1]) if len(frame) else 0.0,
        "completed": result.completed, "failure": result.failure_message,
    }
    write_atomic(run_dir / "run.json", json.dumps(run_doc, indent=2) + "\n")
    return doc, frame


# ---------------------------------------------------------------------------------------------- experiments


@dataclass(frozen=True, slots=True)
class ExperimentsOutcome:
    """Where ``run_experiments`` wrote its index, each scenario's outcome, and the scenarios it skipped."""

    out_dir: Path
    index_html: Path
    index_md: Path
    reports: dict[str, CompareOutcome]
    skipped: dict[str, str]

    @property
    def completed(self) -> bool:
        return all(r.completed for r in self.reports.values())


def experiment_scenarios(fidelity: str = "design") -> tuple[list[str], dict[str, str]]:
    """Return the built-in scenarios ``run_experiments`` flies by default and those it skips (with why)."""
    names, skipped = [], {}
    for name in builtin_scenarios():
        scen = load_scenario(name)
        if scen.kind == "single-arm" and fidelity != Fidelity.MULTIBODY:
            skipped[name] = "single-arm bench: needs the multibody fidelity"
        elif scen.attitude_on_so3:
            skipped[name] = "all-attitude manoeuvre, not a chapter 6 experiment: fly it with compare"
        else:
            names.append(name)
    return names, skipped


def run_experiments(
    *, out: Path, scenarios: Sequence[str | Path] | None = None, fidelity: str = "design", seeds: int = 1,
    progress: bool | tqdm | None = True, vehicle: str | Path | Vehicle = "twist-tilt-quad",
    schemes: Sequence[str] = DEFAULT_SCHEMES, charge: ChargeSection | str | None = None,
    physics_hz: int | None = None, gains: str = "dissertation", overwrite: bool = False,
) -> ExperimentsOutcome:
    """Run :func:`run_compare` for every scenario into ``out/<scenario>/`` and write ``out/index.{html,md}``.

    ``gains``: the gain preset both schemes fly (``dissertation``, Table 5.1, by default: the chapter 6 set).

    ``scenarios`` defaults to every built-in scenario, less the single-arm bench ones unless ``fidelity`` is
    multibody (listed as skipped in the index); an explicit single-arm scenario at design fidelity is an error.
    Every scenario is loaded and checked before the first run. One progress bar counts all runs. As
    :func:`run_compare`, the folder becomes ``out`` only when the index is written (``overwrite`` replaces an
    existing one whole).
    """
    seeds = _check_seeds(seeds)
    fidelity = _check_choice("fidelity", fidelity, Fidelity)
    schemes = _check_schemes(schemes)
    skipped: dict[str, str] = {}
    if scenarios is None:
        scenarios, skipped = experiment_scenarios(fidelity)
    loaded = [load_scenario(s) for s in scenarios]
    if not loaded:
        raise InputError("no scenario to run")
    for scen in loaded:
        _labels(scen, fidelity, flown(schemes))
    veh = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
    preset = {s: GainFile.preset(gains, s) for s in schemes}
    out_dir = Path(out)
    total = sum(runs_in(s, seeds=seeds, schemes=schemes) for s in loaded)

    final_dir = out_dir
    with atomic_folder(final_dir, error=InputError, overwrite=overwrite) as out_dir:
        bar, owned = _progress(progress, total, desc="experiments")  # after the folder's checks
        reports: dict[str, CompareOutcome] = {}
        folders: dict[str, str] = {}
        try:
            for scen in loaded:
                folder, n = slug(scen.name), 1
                while folder in folders.values():
                    n += 1
                    folder = f"{slug(scen.name)}-{n}"
                key = scen.name if scen.name not in reports else folder
                folders[key] = folder
                reports[key] = run_compare(scenario=scen, seeds=seeds, out=out_dir / folder, fidelity=fidelity,
                                           vehicle=veh, schemes=schemes, progress=bar, charge=charge,
                                           physics_hz=physics_hz, gains=preset)
        finally:
            if owned and bar is not None:
                bar.close()

        entries = []
        for key, r in reports.items():
            failed = r.failures
            runs = f"{r.n_runs - failed}/{r.n_runs} completed" + (f" — {failed} FAILED" if failed else "")
            yes, decided = larger_than_spread_count(r.metrics)
            diff = ("n/a (one scheme)" if len(r.metrics) < 2 else "n/a (1 seed)" if seeds < 2
                    else f"{yes} of {decided} metrics")
            entries.append({"name": key, "description": r.description, "runs": runs, "differences": diff,
                            "headline": headline_numbers(r.metrics),
                            "html": f"{folders[key]}/{r.html_path.name}", "md": f"{folders[key]}/{r.md_path.name}"})
        details = {"fidelity": fidelity, "seeds": str(seeds), "schemes": ", ".join(schemes), "vehicle": veh.name}
        if skipped:
            details["skipped"] = "; ".join(f"{k} ({v})" for k, v in skipped.items())
        index_html, index_md = write_index(out_dir, title=f"twisttilt experiments ({fidelity} model)", entries=entries,
                                           details=details)
    index_html, index_md = final_dir / index_html.name, final_dir / index_md.name
    reports = {k: replace(r, out_dir=final_dir / r.out_dir.relative_to(out_dir),
                          html_path=final_dir / r.html_path.relative_to(out_dir),
                          md_path=final_dir / r.md_path.relative_to(out_dir),
                          run_dirs={lab: [final_dir / p.relative_to(out_dir) for p in ps]
                                    for lab, ps in r.run_dirs.items()}) for k, r in reports.items()}
    out_dir = final_dir
    return ExperimentsOutcome(out_dir=out_dir, index_html=index_html, index_md=index_md, reports=reports,
                              skipped=skipped)
