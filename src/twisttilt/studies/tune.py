"""Gain tuning with Optuna: each scheme's high-level gains at its own best (issue 6, section 6.5's question).

Search space (:data:`SEARCH_SPACE`): the position PID (x and y share gains, z its own) and the attitude PD
(roll and pitch share gains, yaw its own) of eq. 5.1–5.2, log-uniform (they are scale parameters) around
Table 5.1: ¼× to 4× for the position gains and the roll/pitch gains; the yaw damping K_Ω,z from 0.05 to 10
N·m·s/rad, since Table 5.1's 0.1 gives ζ ≈ 0.02 and critical damping needs ≈ 4.7. The attitude integral gains
stay 0 and the integral limits stay at Table 5.1's (they are safety limits, not tuning knobs).

``run_tune(gains=…)`` (``twisttilt tune --gains NAME|FILE``) centres the same search on another base gain set
(:func:`search_space`): its attitude integral gains, integral limits and rate filters are kept, and trial 0 is the
base. Without it the base is Table 5.1, as above.

Objective of a trial: the mean over ``seeds`` noise seeds of :func:`~twisttilt.studies.engine.tracking_cost`
(RMS position-error norm in cm + RMS attitude-error norm in degrees; a failed run costs 1000). Default: the
multibody model with every effect on (the seeds change the sensor noise and dropouts) on the first 20 s of
``composite-40s`` (translation, yaw and pitch; roll follows at 19 s), 3 seeds. The noise seeds come from
``SeedSequence(root_seed)``, not 0, 1, 2, so ``compare --seeds K`` (seeds 0 … K−1) judges the tuned gains on
noise they were not tuned on.

Trials run in batches through the same engine as sweeps: ``batch`` trials are asked from a seeded TPE sampler
(constant liar, so a batch spreads out), their ``batch × seeds`` flights run on the Dask workers, and the
trials are told in order. With a fixed batch size the study does not depend on the number of workers.
Trial 0 is always Table 5.1, so the best gains are never worse than the dissertation's on the objective.

Output (``OUT/<controller>…``, so that both schemes can share one folder for ``compare --tuned OUT``)::

    <controller>.toml           the best gains, with provenance (a gain file, twisttilt.control.gains)
    <controller>-study.parquet  one row per trial: number, parameters, objective, per-seed costs, state
    <controller>-history.png    objective per trial and the best so far (Table 5.1 marked)
    <controller>-tune.json      what ran: scenario, fidelity, seeds, trials, batch, wall time, best, baseline
    <controller>-trials.sqlite  the durable store (twisttilt.studies.store): each trial's row as it is told, and
                                the tune's definition
    <controller>-study.journal  Optuna's append-only journal of the study (JournalStorage), which the sampler
                                resumes from

Interrupted (SIGINT/SIGTERM: exit 130), ``twisttilt tune --controller C --resume OUT`` keeps every told trial,
marks the ones in flight failed in the study, and asks new ones until there are ``trials``; the resumed sampler
is seeded with ``root_seed`` + the trials done, so a resumed study is reproducible but not the uninterrupted one.
"""

from __future__ import annotations

import io
import json
import math
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from twisttilt.control.gains import GainFile, gains_for, write_gains
from twisttilt.control.laws import PID3, HighLevelGains
from twisttilt.control.schemes import Scheme
from twisttilt.errors import InputError, Interrupted
from twisttilt.files import write_atomic
from twisttilt.models import Fidelity
from twisttilt.scenarios import Scenario, load_scenario
from twisttilt.sim.loop import RunConfig
from twisttilt.studies import DEFAULT_TUNE_DURATION_S, DEFAULT_TUNE_SCENARIO, DEFAULT_TUNE_SEEDS
from twisttilt.studies.engine import (
    FAILURE_COST,
    METRIC_COLUMNS,
    dask_client,
    flight_row,
    progress_bar,
    run_tasks,
    tracking_cost,
)
from twisttilt.studies.store import RunStore
from twisttilt.studies.sweep import interrupts_deferred, shortened, sigterm_as_interrupt
from twisttilt.vehicle import Vehicle, load_vehicle


@dataclass(frozen=True, slots=True)
class GainRange:
    """One tuned gain: its Table 5.1 value and log-uniform bounds."""

    name: str
    nominal: float
    low: float
    high: float

    def __post_init__(self) -> None:
        if not 0 < self.low <= self.nominal <= self.high:
            raise ValueError(f"gain {self.name}: need 0 < low ≤ nominal ≤ high, got {self.low}, {self.nominal}, "
                             f"{self.high}")


def _around(name: str, nominal: float, factor: float = 4.0) -> GainRange:
    return GainRange(name, nominal, nominal / factor, nominal * factor)


_T51 = HighLevelGains.table_5_1()


def search_space(base: HighLevelGains) -> tuple[GainRange, ...]:
    """Return the tuned gains (x = y and roll = pitch share gains) around ``base``: ¼× to 4× each, the yaw damping
    from min(0.05, ¼×) to max(10, 4×) N·m·s/rad; log-uniform."""
    p, a = base.position, base.attitude
    yaw_kd = float(a.kd[2])
    return (
        _around("pos_kp_xy", float(p.kp[0])), _around("pos_kp_z", float(p.kp[2])),
        _around("pos_ki_xy", float(p.ki[0])), _around("pos_ki_z", float(p.ki[2])),
        _around("pos_kd_xy", float(p.kd[0])), _around("pos_kd_z", float(p.kd[2])),
        _around("att_kp_rp", float(a.kp[0])), _around("att_kp_yaw", float(a.kp[2])),
        _around("att_kd_rp", float(a.kd[0])),
        GainRange("att_kd_yaw", yaw_kd, min(0.05, yaw_kd / 4), max(10.0, yaw_kd * 4)),
    )


SEARCH_SPACE: tuple[GainRange, ...] = search_space(_T51)
"""The tuned gains (x = y and roll = pitch share gains), Table 5.1 values and log-uniform bounds."""


def gains_from_params(params: dict[str, float], base: HighLevelGains | None = None) -> HighLevelGains:
    """Return the :class:`HighLevelGains` of a trial's parameters; the untuned terms (integral limits, ``att_ki``,
    rate filters) are ``base``'s (Table 5.1's when None)."""
    base = base or _T51
    missing = [g.name for g in SEARCH_SPACE if g.name not in params]
    if missing:
        raise ValueError(f"trial parameters lack {missing}")
    p = params

    def xyz(a: str, b: str) -> np.ndarray:
        return np.array([p[a], p[a], p[b]], dtype=float)

    return HighLevelGains(
        position=PID3(kp=xyz("pos_kp_xy", "pos_kp_z"), ki=xyz("pos_ki_xy", "pos_ki_z"),
                      kd=xyz("pos_kd_xy", "pos_kd_z"), integral_limit=base.position.integral_limit),
        attitude=PID3(kp=xyz("att_kp_rp", "att_kp_yaw"), ki=base.attitude.ki,
                      kd=xyz("att_kd_rp", "att_kd_yaw"), integral_limit=base.attitude.integral_limit,
                      rate_filter_s=base.attitude.rate_filter_s),
    )


def base_params(base: HighLevelGains) -> dict[str, float]:
    """Return the trial parameters that reproduce ``base`` (its tuned gains; x, roll stand for y, pitch)."""
    return {g.name: g.nominal for g in search_space(base)}


def table_5_1_params() -> dict[str, float]:
    """Return the trial parameters that reproduce Table 5.1."""
    return base_params(_T51)


def tune_seeds(root_seed: int, n: int) -> list[int]:
    """Return the ``n`` noise seeds of a study: ``SeedSequence(root_seed).spawn(n)[j].generate_state(1)``."""
    return [int(np.random.SeedSequence(root_seed, spawn_key=(j,)).generate_state(1, np.uint32)[0]) for j in range(n)]


def objective_run(vehicle: Vehicle, scenario: Scenario, config: RunConfig, params: dict[str, float],
                  seed: int, base: HighLevelGains | None = None) -> dict[str, Any]:
    """Return the flight row (:func:`~twisttilt.studies.engine.flight_row`) of one trial's gains on one seed
    (untuned terms from ``base``, Table 5.1 when None)."""
    import dataclasses

    row = flight_row(vehicle, scenario, dataclasses.replace(config, gains=gains_from_params(params, base), seed=seed))
    return row | {"seed": seed, "cost": tracking_cost(row)}


@dataclass(frozen=True, slots=True)
class TuneOutcome:
    """What a tuning study found and wrote."""

    gain_file: GainFile
    gains_path: Path
    trials: pd.DataFrame
    best_value: float
    baseline_value: float
    wall_s: float
    files: tuple[Path, ...]


def run_tune(
    *, controller: str, out: Path, trials: int = 30, scenario: str | Path | Scenario = DEFAULT_TUNE_SCENARIO,
    duration_s: float | None = DEFAULT_TUNE_DURATION_S, seeds: int = DEFAULT_TUNE_SEEDS,
    fidelity: str = "multibody", vehicle: str | Path | Vehicle = "twist-tilt-quad", root_seed: int = 0,
    batch: int = 4, scheduler: str | None = None, workers: int = 2, progress: bool = False, command: str = "",
    gains: GainFile | None = None,
) -> TuneOutcome:
    """Tune ``controller``'s gains on ``scenario`` and write the gain file, the study table and its plot.

    ``gains``: the base the search is centred on and trial 0 flies (:func:`search_space`); Table 5.1 when None.

    ``scheduler``/``workers`` as for :func:`twisttilt.studies.sweep.run_sweep` (0 workers: serially). Input
    errors raise :class:`~twisttilt.errors.InputError` before anything runs.
    """
    if controller not in {s.value for s in Scheme}:
        raise InputError(f"unknown controller {controller!r}; expected one of {[s.value for s in Scheme]}")
    if fidelity not in {f.value for f in Fidelity}:
        raise InputError(f"unknown fidelity {fidelity!r}; expected one of {[f.value for f in Fidelity]}")
    for name, v, lo in (("trials", trials, 1), ("seeds", seeds, 1), ("batch", batch, 1), ("workers", workers, 0),
                        ("root seed", root_seed, 0)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise InputError(f"{name} must be an integer ≥ {lo}, got {v!r}")
    veh = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
    scen = shortened(scenario if isinstance(scenario, Scenario) else load_scenario(scenario), duration_s)
    if scen.kind != "flight":
        raise InputError(f"scenario {scen.name!r} is a {scen.kind} scenario; tuning flies flight scenarios")
    base = gains_for(controller, gains) if gains is not None else _T51
    base_name = gains.describe() if gains is not None else "dissertation Table 5.1"
    config = RunConfig(scheme=controller, fidelity=fidelity)
    noise_seeds = tune_seeds(root_seed, seeds)
    from twisttilt import __version__

    definition = TuneDefinition(vehicle=veh, scenario=scen, config=config, controller=controller, trials=trials,
                                seeds=noise_seeds, root_seed=root_seed, batch=batch, base=base, base_name=base_name,
                                base_is_table_5_1=gains is None,
                                study_name=f"{controller}-{scen.name}-{datetime.now(UTC).strftime('%Y%m%d-%H%M%S')}")
    meta = {"command": command, "created_utc": datetime.now(UTC).isoformat(), "package_version": __version__}
    # The folder is claimed (or refused) and the store written before the first trial flies.
    store = RunStore.create(Path(out), kind="tune", definition=definition, runs=trials, meta=meta,
                            file_name=tune_files(controller)["store"], claims=tuple(tune_files(controller).values()))
    with store:
        study = _study(definition, store.out_dir, create=True)
        study.enqueue_trial(base_params(base), user_attrs={"baseline": True})
        return _tune_and_write(store, study, definition, scheduler=scheduler, workers=workers, progress=progress)


@dataclass(frozen=True, slots=True)
class TuneDefinition:
    """Everything a tune needs to run or resume; stored pickled in its ``<controller>-trials.sqlite``."""

    vehicle: Vehicle
    scenario: Scenario
    config: RunConfig
    controller: str
    trials: int
    seeds: list[int]
    root_seed: int
    batch: int
    study_name: str
    base: HighLevelGains  # the gains the search is centred on (trial 0), and its untuned terms
    base_name: str
    base_is_table_5_1: bool


def tune_files(controller: str) -> dict[str, str]:
    """Return the names of the files a tune of ``controller`` writes in its folder, by role."""
    return {"gains": f"{controller}.toml", "table": f"{controller}-study.parquet",
            "history": f"{controller}-history.png", "record": f"{controller}-tune.json",
            "store": f"{controller}-trials.sqlite", "journal": f"{controller}-study.journal"}


def _study(d: TuneDefinition, out_dir: Path, *, create: bool, resumed: int = 0):
    """Return the Optuna study of ``d`` in its append-only journal (``<controller>-study.journal``): new, or
    loaded to resume. A resumed study's TPE sampler is seeded with ``root_seed + resumed`` (trials done)."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = JournalStorage(JournalFileBackend(str(out_dir / tune_files(d.controller)["journal"])))
    sampler = optuna.samplers.TPESampler(seed=d.root_seed + resumed, n_startup_trials=min(10, max(1, d.trials // 3)),
                                         constant_liar=True)
    if create:
        return optuna.create_study(direction="minimize", sampler=sampler, study_name=d.study_name, storage=storage)
    return optuna.load_study(study_name=d.study_name, storage=storage, sampler=sampler)


def resume_tune(out: Path, *, controller: str, scheduler: str | None = None, workers: int = 2,
                progress: bool = False) -> TuneOutcome:
    """Finish the interrupted tune of ``controller`` in ``out``: its stored trials are kept, trials that were in
    flight are marked failed in the study (and not counted), and new trials are asked until there are
    ``trials``; Table 5.1 is asked first again if its trial had not finished."""
    import optuna

    if controller not in {s.value for s in Scheme}:
        raise InputError(f"unknown controller {controller!r}; expected one of {[s.value for s in Scheme]}")
    with RunStore.open(Path(out), kind="tune", file_name=tune_files(controller)["store"]) as store:
        d = store.definition()
        if not isinstance(d, TuneDefinition):
            raise InputError(f"--resume {out}: its store does not hold a tune definition")
        done = {row["number"]: row for _, row in store.rows()}
        study = _study(d, store.out_dir, create=False, resumed=len(done))
        for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
            study.tell(t.number, state=optuna.trial.TrialState.FAIL)
        if not any(r.get("baseline") for r in done.values()) and not study.get_trials(
                deepcopy=False, states=(optuna.trial.TrialState.WAITING,)):
            study.enqueue_trial(base_params(d.base), user_attrs={"baseline": True})
        return _tune_and_write(store, study, d, scheduler=scheduler, workers=workers, progress=progress)


def _tune_and_write(store: RunStore, study, d: TuneDefinition, *, scheduler: str | None, workers: int,
                    progress: bool) -> TuneOutcome:
    """Ask, fly and tell trials until the store holds ``d.trials`` of them (each stored as it is told), then write
    the gain file, the study table, its plot and the record. SIGINT/SIGTERM stop it with
    :class:`~twisttilt.errors.Interrupted`; every told trial stays stored."""
    import optuna

    space = search_space(d.base)
    dists = {g.name: optuna.distributions.FloatDistribution(g.low, g.high, log=True) for g in space}
    seeds, controller, scen = d.seeds, d.controller, d.scenario

    def lost(args: tuple, exc: BaseException) -> dict:
        return {"completed": False, "failure": f"task failed: {type(exc).__name__}: {exc}",
                **dict.fromkeys(METRIC_COLUMNS, math.nan), "wall_s": math.nan, "seed": args[-2],
                "cost": FAILURE_COST}

    t0 = time.perf_counter()
    stored = len(store.done())
    try:
        with sigterm_as_interrupt(), _client(scheduler, workers, announce=progress) as client:
            with progress_bar(d.trials, desc=f"tune {controller}", unit="trial", enabled=progress,
                              initial=stored) as bar:
                while stored < d.trials:
                    with interrupts_deferred():  # the journal's lock and our store: never half-done
                        asked = [study.ask(dists) for _ in range(min(d.batch, d.trials - stored))]
                    args = [(d.vehicle, scen, d.config, dict(t.params), s, d.base) for t in asked for s in seeds]
                    rows = run_tasks(objective_run, args, client=client, on_error=lost)
                    for j, trial in enumerate(asked):
                        mine = rows[j * len(seeds):(j + 1) * len(seeds)]
                        value = float(np.mean([r["cost"] for r in mine]))
                        with interrupts_deferred():
                            study.tell(trial, value)
                            store.add(trial.number, {
                                "number": trial.number, **{f"param_{k}": v for k, v in trial.params.items()},
                                "value": value, "failed_runs": sum(not r["completed"] for r in mine),
                                **{f"cost_seed_{s}": r["cost"] for s, r in zip(seeds, mine, strict=True)},
                                "rms_position_cm": float(np.mean([r["rms_position_cm"] for r in mine])),
                                "rms_attitude_deg": float(np.mean([r["rms_attitude_deg"] for r in mine])),
                                "failures": "; ".join(r["failure"] for r in mine if r["failure"]) or None,
                                "baseline": bool(trial.user_attrs.get("baseline", False)),
                            })
                            stored += 1
                        bar.update(1)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted after {stored} of {d.trials} trials; every finished trial is in "
                          f"{store.path} (twisttilt tune --controller {controller} --resume {store.out_dir} flies "
                          "the rest)") from None
    wall = time.perf_counter() - t0
    table = pd.DataFrame([row for _, row in store.rows()])
    best_row = table.loc[table["value"].idxmin()]
    best_params = {g.name: float(best_row[f"param_{g.name}"]) for g in space}
    baseline = float(table.loc[table["baseline"], "value"].iloc[0])
    table = table.drop(columns=["baseline"])
    out_dir = store.out_dir
    files = tune_files(controller)

    from twisttilt import __version__

    provenance = {
        "source": "twisttilt tune", "study": d.study_name, "controller": controller, "scenario": scen.name,
        "scenario_source": scen.source, "duration_s": scen.duration_s, "fidelity": str(d.config.fidelity),
        "objective": float(best_row["value"]), "baseline_gains": d.base_name, "objective_baseline": baseline,
        **({"objective_table_5_1": baseline} if d.base_is_table_5_1 else {}),
        "objective_definition": "mean over seeds of RMS position-error norm (cm) + RMS attitude-error norm (deg); "
                                f"failed run = {FAILURE_COST:g}",
        "trials": d.trials, "best_trial": int(best_row["number"]), "seeds": seeds, "root_seed": d.root_seed,
        "sampler": f"TPESampler(seed={d.root_seed}, constant_liar=True), batch {d.batch}",
        "created_utc": store.meta["created_utc"], "package_version": __version__,
    }
    gain_file = GainFile(controller, gains_from_params(best_params, d.base), provenance)
    gains_path = write_gains(out_dir / files["gains"], gain_file)
    gain_file = GainFile(controller, gain_file.gains, provenance, str(gains_path))
    buf = io.BytesIO()
    table.to_parquet(buf, index=False)
    study_path = out_dir / files["table"]
    write_atomic(study_path, buf.getvalue())
    history_path = save_history(table, out_dir / files["history"],
                                title=f"tune {controller} on {scen.name} (first {scen.duration_s:g} s, "
                                      f"{d.config.fidelity}, {len(seeds)} seed{'s' if len(seeds) != 1 else ''})",
                                baseline="Table 5.1" if d.base_is_table_5_1 else "base gains")
    doc = {"command": store.meta["command"], **provenance, "batch": d.batch, "wall_time_s": wall,
           "scheduler": scheduler or (f"LocalCluster({workers} worker processes)" if workers else "serial"),
           "best_params": best_params, "table_5_1_params": table_5_1_params(), "base_params": base_params(d.base),
           "search_space": [{"name": g.name, "base": g.nominal, "low": g.low, "high": g.high, "log": True}
                            for g in space]}
    json_path = out_dir / files["record"]
    write_atomic(json_path, json.dumps(doc, indent=2) + "\n")
    return TuneOutcome(gain_file=gain_file, gains_path=gains_path, trials=table, best_value=float(best_row["value"]),
                       baseline_value=baseline, wall_s=wall,
                       files=(gains_path, study_path, history_path, json_path, store.path,
                              out_dir / files["journal"]))


def _client(scheduler: str | None, workers: int, *, announce: bool = False):
    """Return a context giving a Dask client, or None (serial) for 0 local workers and no scheduler."""
    import contextlib

    if scheduler or workers > 0:
        return dask_client(scheduler, workers=workers, announce=announce)
    return contextlib.nullcontext(None)


def save_history(table: pd.DataFrame, path: Path, *, title: str = "", baseline: str = "Table 5.1") -> Path:
    """Write the optimisation history (objective per trial, best so far, trial 0 = ``baseline``) to ``path``;
    return it."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from twisttilt.analysis.plots import save_figure

    fig, ax = plt.subplots(figsize=(8, 4.2), constrained_layout=True)
    v = table["value"].to_numpy(dtype=float)
    n = table["number"].to_numpy()
    failed = v >= FAILURE_COST
    base = v[n == 0][0]
    # The axis ends at 3× Table 5.1's cost, so that the good trials stay readable; trials above it (and trials
    # with a failed seed) are drawn on the top edge with their own markers.
    good = v[~failed]
    top = min(good.max(), 3 * base) * 1.05 if len(good) else 2 * base
    shown = ~failed & (v <= top)
    ax.scatter(n[shown], v[shown], s=14, color="C0", label="trial")
    above = ~failed & (v > top)
    if above.any():
        ax.scatter(n[above], np.full(above.sum(), top), marker="^", color="C0", label="trial above the axis")
    if failed.any():
        ax.scatter(n[failed], np.full(failed.sum(), top), marker="x", color="C3", label="a seed failed")
    ax.step(n, np.minimum.accumulate(v), where="post", color="C1", label="best so far")
    ax.axhline(base, color="k", ls="--", lw=1, label=f"{baseline} ({base:.3g})")
    ax.set_xlabel("trial")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # trials are numbered: no fractional ticks
    ax.set_ylabel("cost: RMS position (cm) + RMS attitude (°)")
    if len(good):
        ax.set_ylim(0.9 * good.min(), top * 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title)
    save_figure(fig, path)
    return path
