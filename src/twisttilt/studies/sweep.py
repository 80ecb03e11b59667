"""Monte Carlo sweeps: K runs of one scenario, each with a randomised plant and its own noise seed (issue 6).

Seeding: run ``i`` takes ``SeedSequence(root_seed).spawn(runs)[i]`` (built directly as
``SeedSequence(root_seed, spawn_key=(i,))``, which is the same sequence) and spawns two children from it: the
first draws the ``--vary`` parameters (:func:`twisttilt.vehicle.variations.draw_variations`), the second gives
the run's noise seed (sensor noise and dropouts on the multibody model). Run i therefore depends only on
(root seed, i): serial ≡ Dask ≡ any number of workers, and a sweep of 200 runs starts with the 20 runs of a
sweep of 20. The controller keeps the nominal vehicle (that is the point of a robustness sweep); only the plant
varies.

Output folder::

    runs.parquet   one row per run: index, noise_seed, the drawn values (``mass_factor``, ``com_x_offset_m`` …),
                   completed, failure, RMS/max error per DOF and of the position/attitude error norms,
                   charge (multibody), sim_s, wall_s
    sweep.json     command, scenario, controller, fidelity, runs, root seed, the specs, gains, scheduler,
                   package version, counts and wall time
    runs.sqlite    the durable store (:mod:`twisttilt.studies.store`): each run's row committed as it finishes,
                   and the sweep's definition, so an interrupted sweep resumes (``--resume DIR``)
    metrics.png    histograms of the RMS error per DOF (completed runs)
    ecdf.png       empirical CDFs of the RMS and max position and attitude error norms
    scatter.png    each varied parameter against the RMS position and attitude errors (failed runs marked)
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from twisttilt.analysis.metrics import METRIC_KEYS
from twisttilt.control.gains import GainFile, gains_for
from twisttilt.control.schemes import Scheme
from twisttilt.errors import InputError
from twisttilt.files import write_atomic
from twisttilt.models import Fidelity
from twisttilt.scenarios import Scenario, load_scenario
from twisttilt.sim.loop import RunConfig
from twisttilt.studies.engine import METRIC_COLUMNS, dask_client, flight_row, run_tasks
from twisttilt.studies.store import STORE_FILE, RunStore, interrupted
from twisttilt.vehicle import Vehicle, load_vehicle
from twisttilt.vehicle.variations import (
    PARAMETERS,
    Variation,
    check_variations,
    draw_variations,
    parse_variations,
    sensor_noise_scale,
    varied_vehicle,
)

SWEEP_FILES = ("runs.parquet", "sweep.json", STORE_FILE, "metrics.png", "ecdf.png", "scatter.png")


@dataclass(frozen=True, slots=True)
class SweepTask:
    """Everything a sweep run needs; it travels to the workers, so a worker needs no files."""

    vehicle: Vehicle
    scenario: Scenario
    config: RunConfig  # scheme, fidelity, gains; its seed is replaced per run
    variations: tuple[Variation, ...]
    root_seed: int

    def __post_init__(self) -> None:
        if isinstance(self.root_seed, bool) or not isinstance(self.root_seed, int) or self.root_seed < 0:
            raise InputError(f"root seed must be a non-negative integer, got {self.root_seed!r}")


def run_seeds(root_seed: int, index: int) -> tuple[np.random.SeedSequence, int]:
    """Return (the sequence that draws run ``index``'s variations, its noise seed) of a sweep with ``root_seed``."""
    run = np.random.SeedSequence(root_seed, spawn_key=(index,))  # ≡ SeedSequence(root_seed).spawn(K)[index]
    draw, noise = run.spawn(2)
    return draw, int(noise.generate_state(1, np.uint32)[0])


def sweep_run(task: SweepTask, index: int) -> dict[str, Any]:
    """Return the row of run ``index``: its seeds, drawn values, completion and metrics (see :mod:`engine`)."""
    draw_seq, noise_seed = run_seeds(task.root_seed, index)
    row: dict[str, Any] = {"index": index, "noise_seed": noise_seed}
    drawn = draw_variations(task.variations, np.random.default_rng(draw_seq))
    row.update(drawn)
    try:
        plant = varied_vehicle(task.vehicle, task.variations, drawn)
        config = dataclasses.replace(task.config, seed=noise_seed,
                                     sensor_noise_scale=sensor_noise_scale(task.variations, drawn))
    except Exception as e:
        return row | {"completed": False, "failure": f"error: {type(e).__name__}: {e}",
                      **dict.fromkeys(METRIC_COLUMNS, np.nan), "wall_s": 0.0}
    return row | flight_row(task.vehicle, task.scenario, config, plant_vehicle=plant)


def _lost_row(task: SweepTask, index: int, exc: BaseException) -> dict[str, Any]:
    """Return the row of a run whose task never came back (a dead worker): seeds and draw known, metrics NaN."""
    draw_seq, noise_seed = run_seeds(task.root_seed, index)
    return {"index": index, "noise_seed": noise_seed,
            **draw_variations(task.variations, np.random.default_rng(draw_seq)),
            "completed": False, "failure": f"task failed: {type(exc).__name__}: {exc}",
            **dict.fromkeys(METRIC_COLUMNS, np.nan), "wall_s": np.nan}


def sweep_table(task: SweepTask, runs: int, *, client: Any | None = None, progress: bool = False) -> pd.DataFrame:
    """Return the ``runs``-row table of a sweep (ordered by index), flown serially or on ``client``'s workers."""
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise InputError(f"runs must be a positive integer, got {runs!r}")
    rows = run_tasks(sweep_run, [(task, i) for i in range(runs)], client=client, progress=progress,
                     desc=f"sweep {task.scenario.name}", on_error=lambda a, e: _lost_row(a[0], a[1], e))
    return _frame(task, rows)


def _frame(task: SweepTask, rows: Sequence[dict[str, Any]]) -> pd.DataFrame:
    """Return the sweep table of ``rows`` (in index order), its columns in their documented order."""
    frame = pd.DataFrame(list(rows))
    columns = ["index", "noise_seed", *[v.column for v in task.variations], "completed", "failure",
               *METRIC_COLUMNS, "wall_s"]
    frame = frame[columns]
    frame["failure"] = frame["failure"].astype(object)
    return frame


# ---------------------------------------------------------------------------------------------- run_sweep


@dataclass(frozen=True, slots=True)
class SweepOutcome:
    """Where a sweep wrote its files, its table and how long it took."""

    out_dir: Path
    table: pd.DataFrame
    wall_s: float
    files: tuple[Path, ...]

    @property
    def failed(self) -> int:
        return int((~self.table["completed"]).sum())


def shortened(scen: Scenario, duration_s: float | None) -> Scenario:
    """Return ``scen`` cut to its first ``duration_s`` seconds (unchanged for None)."""
    if duration_s is None:
        return scen
    if not (0 < duration_s <= scen.duration_s):
        raise InputError(f"--duration {duration_s} s: expected a value in (0, {scen.duration_s:g}] s, the length "
                         f"of scenario {scen.name!r}")
    return dataclasses.replace(scen, duration_s=float(duration_s))


def run_sweep(
    *, scenario: str | Path | Scenario, runs: int, vary: Sequence[str] = (), out: Path,
    controller: str = "12-input", fidelity: str = "multibody", vehicle: str | Path | Vehicle = "twist-tilt-quad",
    root_seed: int = 0, gains: GainFile | None = None, duration_s: float | None = None,
    scheduler: str | None = None, workers: int = 2, progress: bool = False, command: str = "",
    integrator: str = "RK4",
) -> SweepOutcome:
    """Run a sweep and write ``runs.parquet``, ``sweep.json`` and the plots into ``out``.

    ``scheduler``: a Dask scheduler address; else ``workers`` local worker processes (0: serially in this
    process). Input errors (bad spec, scenario, option) raise :class:`~twisttilt.errors.InputError` before
    anything runs or is written.
    """
    variations = parse_variations(vary)
    scheme = str(Scheme(controller)) if controller in {s.value for s in Scheme} else None
    if scheme is None:
        raise InputError(f"unknown controller {controller!r}; expected one of {[s.value for s in Scheme]}")
    if fidelity not in {f.value for f in Fidelity}:
        raise InputError(f"unknown fidelity {fidelity!r}; expected one of {[f.value for f in Fidelity]}")
    veh = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
    scen = shortened(scenario if isinstance(scenario, Scenario) else load_scenario(scenario), duration_s)
    if scen.kind != "flight":
        raise InputError(f"scenario {scen.name!r} is a {scen.kind} scenario; a sweep flies flight scenarios")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise InputError(f"workers must be an integer ≥ 0, got {workers!r}")
    config = RunConfig(scheme=scheme, fidelity=fidelity, gains=gains_for(scheme, gains), integrator=integrator)
    check_variations(veh, variations)
    task = SweepTask(vehicle=veh, scenario=scen, config=config, variations=variations, root_seed=root_seed)
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise InputError(f"runs must be a positive integer, got {runs!r}")
    from twisttilt import __version__

    meta = {
        "command": command, "scenario": {"name": scen.name, "source": scen.source, "duration_s": scen.duration_s},
        "vehicle": {"name": veh.name, "source": veh.source}, "controller": scheme, "fidelity": fidelity,
        "integrator": integrator,
        "runs": runs, "root_seed": root_seed,
        "seeding": "run i: SeedSequence(root_seed).spawn(runs)[i].spawn(2): [0] draws the variations, "
                   "[1].generate_state(1, uint32) is the noise seed",
        "variations": [{"spec": v.spec, "name": v.name, "half_width": v.half_width, "relative": v.relative,
                        "column": v.column, "distribution": "uniform"} for v in variations],
        "gains": dict(gains.provenance) | {"file": gains.path} if gains else {"preset": "default"},
        "package_version": __version__, "started_utc": datetime.now(UTC).isoformat(),
    }
    # The output folder is made (or refused) and the store written before the first run flies.
    store = RunStore.create(Path(out), kind="sweep", definition=task, runs=runs, meta=meta)
    with store:
        return _fly_and_write(store, task, scheduler=scheduler, workers=workers, progress=progress)


def resume_sweep(out: Path, *, scheduler: str | None = None, workers: int = 2, progress: bool = False,
                 command: str = "") -> SweepOutcome:
    """Finish the sweep whose folder is ``out`` (its ``runs.sqlite``): fly only the runs not stored yet and write
    the sweep's files as an uninterrupted sweep would (the same table, bit for bit; ``wall_s`` aside)."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise InputError(f"workers must be an integer ≥ 0, got {workers!r}")
    with RunStore.open(Path(out), kind="sweep") as store:
        task = store.definition()
        if not isinstance(task, SweepTask):
            raise InputError(f"--resume {out}: its store does not hold a sweep definition")
        return _fly_and_write(store, task, scheduler=scheduler, workers=workers, progress=progress,
                              resumed_by=command)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM stops the sweep as SIGINT does (KeyboardInterrupt), in the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM are held and raised as KeyboardInterrupt when it ends (main thread).

    For the bookkeeping a study must not be stopped in the middle of: Optuna's journal takes a file lock by a
    rename, and a SIGINT landing inside it left a FileNotFoundError (an "internal error", exit 3, instead of
    exit 130), or a trial told to Optuna but not yet in the run store."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def hold(signum: int, frame: Any) -> None:
        caught.append(signum)

    previous = {s: signal.signal(s, hold) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    if caught:
        raise KeyboardInterrupt(f"signal {caught[0]}")


def _fly_and_write(store: RunStore, task: SweepTask, *, scheduler: str | None, workers: int, progress: bool,
                   resumed_by: str = "") -> SweepOutcome:
    """Fly the runs of ``store`` that are missing, each stored as it finishes; then write the sweep's files.

    SIGINT/SIGTERM stop it with :class:`~twisttilt.errors.Interrupted` (every finished run stays stored).
    """
    runs = store.runs
    missing = sorted(set(range(runs)) - store.done())
    args = [(task, i) for i in missing]
    kw = {"progress": progress, "desc": f"sweep {task.scenario.name}", "on_result": lambda j, row: store.add(
        missing[j], row), "on_error": lambda a, e: _lost_row(a[0], a[1], e)}
    t0 = time.perf_counter()
    try:
        with sigterm_as_interrupt():
            if scheduler or workers > 0:
                with dask_client(scheduler, workers=workers, announce=progress) as client:
                    where = scheduler or f"LocalCluster({workers} worker processes, 1 thread each)"
                    run_tasks(sweep_run, args, client=client, **kw)
            else:
                where = "serial (this process)"
                run_tasks(sweep_run, args, **kw)
    except KeyboardInterrupt:
        raise interrupted(store.out_dir, len(store.done()), runs) from None
    wall = time.perf_counter() - t0
    table = _frame(task, [row for _, row in store.rows()])
    out_dir = store.out_dir
    buf = io.BytesIO()
    table.to_parquet(buf, index=False)
    write_atomic(out_dir / "runs.parquet", buf.getvalue())
    doc = store.meta | {
        "scheduler": where, "wall_time_s": wall, "flown_now": len(missing), "resumed_by": resumed_by or None,
        "completed": int(table["completed"].sum()), "failed": int((~table["completed"]).sum()),
        "failures": {int(r["index"]): r["failure"] for _, r in table.iterrows() if not r["completed"]},
    }
    write_atomic(out_dir / "sweep.json", json.dumps(doc, indent=2, default=float) + "\n")
    scen, config = task.scenario, task.config
    files = save_sweep_plots(table, task.variations, out_dir,
                             title=f"{scen.name}, {config.scheme}, {config.fidelity} model, {runs} runs")
    return SweepOutcome(out_dir=out_dir, table=table, wall_s=wall,
                        files=(out_dir / "runs.parquet", out_dir / "sweep.json", out_dir / STORE_FILE, *files))


# ---------------------------------------------------------------------------------------------- plots


def ecdf_points(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (x, F) ``(n + 1,)`` of the empirical CDF of the finite ``values`` as a post-step curve that starts at
    F = 0 at the smallest value (empty arrays for no finite value)."""
    v = np.sort(np.asarray(values, dtype=float)[np.isfinite(values)])
    if not len(v):
        return v, v
    return np.concatenate([[v[0]], v]), np.arange(len(v) + 1) / len(v)


def _ecdf(ax, values: np.ndarray, label: str) -> None:
    x, f = ecdf_points(values)
    if len(x):
        ax.step(x, f, where="post", label=label)


def variation_axis(v: Variation) -> tuple[float, float, str]:
    """Return (offset, scale, label) that show a sweep column in the unit of its ``--vary`` spec: ``(x − offset) ·
    scale``; a factor as % off nominal, an absolute offset in the spec's unit (``com_x=±5mm`` → mm, not m)."""
    if v.relative:
        return 1.0, 100.0, f"{v.name}: change from nominal (%)  [{v.spec}]"
    units = PARAMETERS[v.name].units
    unit = next((u for u in sorted(units, key=len, reverse=True) if v.spec.rstrip().endswith(u)),
                PARAMETERS[v.name].si_unit)
    return 0.0, 1.0 / units.get(unit, 1.0), f"{v.name} offset ({unit})  [{v.spec}]"


def save_sweep_plots(table: pd.DataFrame, variations: Sequence[Variation], out_dir: Path, *,
                     title: str = "") -> tuple[Path, ...]:
    """Write ``metrics.png``, ``ecdf.png`` and ``scatter.png`` of a sweep table into ``out_dir``; return them."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from twisttilt.analysis.plots import save_figure

    ok = table[table["completed"]]
    failed = table[~table["completed"]]
    status = f"{len(ok)} completed, {len(failed)} failed"

    fig, axes = plt.subplots(2, 3, figsize=(11, 6), constrained_layout=True)
    for ax, k in zip(axes.ravel(), METRIC_KEYS, strict=True):
        name, unit = k.rsplit("_", 1)
        scale, shown = (100.0, "cm") if unit == "m" else (1.0, "°")
        v = scale * ok[f"rms_{k}"].to_numpy(dtype=float)
        ax.hist(v[np.isfinite(v)], bins=min(30, max(5, len(v) // 5)), color="C0", alpha=0.8)
        ax.set_xlabel(f"RMS {name} error ({shown})")
        ax.set_ylabel("runs")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # a count of runs: no fractional ticks
    fig.suptitle(f"{title}: RMS tracking error per DOF ({status})")
    paths = [out_dir / "metrics.png"]
    save_figure(fig, paths[0])

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for ax, what, unit in ((axes[0], "position", "cm"), (axes[1], "attitude", "°")):
        _ecdf(ax, ok[f"rms_{what}_{'cm' if unit == 'cm' else 'deg'}"].to_numpy(dtype=float), "RMS")
        _ecdf(ax, ok[f"max_{what}_{'cm' if unit == 'cm' else 'deg'}"].to_numpy(dtype=float), "max")
        ax.set_xlabel(f"{what} error norm ({unit})")
        ax.set_ylabel("fraction of completed runs")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"{title}: empirical CDF ({status})")
    paths.append(out_dir / "ecdf.png")
    save_figure(fig, paths[1])

    n = max(1, len(variations))
    fig, axes = plt.subplots(2, n, figsize=(3.6 * n + 1, 6), constrained_layout=True, squeeze=False)
    for j in range(n):
        for i, (col, label) in enumerate((("rms_position_cm", "RMS position error (cm)"),
                                          ("rms_attitude_deg", "RMS attitude error (°)"))):
            ax = axes[i, j]
            if not variations:
                ax.text(0.5, 0.5, "no --vary parameter", ha="center", va="center", transform=ax.transAxes)
                continue
            v = variations[j]
            off, scale, xlabel = variation_axis(v)
            ax.scatter((ok[v.column] - off) * scale, ok[col], s=10, color="C0", label="completed")
            if len(failed):
                top = np.nanmax(ok[col]) if len(ok) else 1.0
                ax.scatter((failed[v.column] - off) * scale, np.full(len(failed), top), marker="x", color="C3",
                           label="failed (drawn at the top)")
                ax.legend(fontsize=7)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    fig.suptitle(f"{title}: metrics against the varied parameters")
    paths.append(out_dir / "scatter.png")
    save_figure(fig, paths[2])
    return tuple(paths)
