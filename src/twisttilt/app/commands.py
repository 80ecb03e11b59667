"""What the CLI commands do, as Python functions (the CLI only parses arguments and prints)."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

from twisttilt.analysis.charge import charge_table, compare_charge_tables
from twisttilt.analysis.metrics import joint_tracking_metrics, json_safe, run_metrics
from twisttilt.analysis.plots import save_actuators, save_bench, save_tracking
from twisttilt.app import DEFAULT_SCENARIO
from twisttilt.control.gains import GainFile, load_gains, resolve_gains
from twisttilt.control.laws import DEFAULT_PRESET, PRESETS
from twisttilt.control.schemes import Scheme
from twisttilt.errors import InputError
from twisttilt.files import atomic_folder, check_output_path, write_atomic
from twisttilt.models.effects import Effects
from twisttilt.scenarios import builtin_scenarios, load_scenario
from twisttilt.sim.bench import fly_bench
from twisttilt.sim.logschema import LogSchema
from twisttilt.sim.loop import RunConfig, RunResult, fly
from twisttilt.vehicle import load_vehicle
from twisttilt.vehicle.params import require_multibody

OUTPUT_FILES = ("log.parquet", "metrics.json", "tracking.png", "actuators.png", "run.json")
BENCH_OUTPUT_FILES = ("log.parquet", "metrics.json", "bench.png", "run.json")


@dataclass(frozen=True, slots=True)
class FlyOutcome:
    """Where a ``fly`` run wrote its files, its metrics and its result."""

    out_dir: Path
    metrics: dict
    result: RunResult
    wall_s: float


def new_run_dir(root: Path, scenario: str, scheme: str) -> Path:
    """Return a fresh folder ``root/<UTC time>-<scenario>-<scheme>`` (suffixed if it already exists)."""
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{stamp}-{Path(scenario).stem}-{scheme}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def metrics_document(result: RunResult) -> dict:
    """Return the ``metrics.json`` document of a run.

    Always ``scenario, controller, fidelity, completed, failure, rms_error, max_error`` (issue 2 layout); a
    flight run adds ``mean_offset, oscillation_range, settling_time_s, settle_band, first_contact, phases``
    (:func:`~twisttilt.analysis.metrics.run_metrics`) and, on the multibody model, the ``charge`` table.
    A bench run has joint errors instead.
    """
    frame = result.log.to_frame()
    head = {
        "scenario": result.scenario.name,
        "controller": str(result.config.scheme),
        "allocator": result.config.allocator,
        "fidelity": str(result.config.fidelity),
        "completed": result.completed,
        "failure": result.failure_message,
        "failure_kind": None if result.failure is None else str(result.failure.kind),
    }
    if result.scenario.kind == "single-arm":
        return head | joint_tracking_metrics(frame)
    doc = head | run_metrics(frame, result.scenario, failure=result.failure)
    if LogSchema.extra_column("prop_charge_As", 1) in frame.columns:
        doc["charge"] = charge_table(frame).to_dict()
    return json_safe(doc)


def run_fly(
    *, scenario: str = DEFAULT_SCENARIO, controller: str = "12-input", fidelity: str = "multibody", seed: int = 0,
    out: Path | None = None, vehicle: str = "twist-tilt-quad", runs_root: Path = Path("runs"),
    physics_hz: int | None = None, effects_off: tuple[str, ...] = (), effects_on: tuple[str, ...] = (),
    gains: str | Path | None = None, integrator: str = "RK4", allocator: str = "pinv", overwrite: bool = False,
    supply_compensation: bool = True, progress: bool = False, hardware: str | None = None,
) -> FlyOutcome:
    """Fly a scenario and write log.parquet, metrics.json, tracking.png, actuators.png and run.json.

    ``gains``: a preset name (``default``, ``dissertation`` = Table 5.1) or a gain file
    (:mod:`twisttilt.control.gains`, e.g. written by ``twisttilt tune``) for the controller; None flies the
    scheme's default preset. ``allocator``: the 12-input wrench mapper, ``"pinv"`` or ``"qp"``.
    ``supply_compensation``: the multibody ESC map divided by the measured supply voltage (False: at its nominal
    voltage, the dissertation's vehicle). ``hardware``: ``"ideal"`` or ``"dissertation-2022"`` switches the
    hardware effects (section 6.7) off or on before ``effects_off`` / ``effects_on``; None takes the vehicle's
    ``hardware`` key. Input errors (unknown scenario, bad vehicle or gain file, invalid
    option) raise :class:`~twisttilt.errors.InputError` before anything is written. A run that diverges still
    writes everything it logged. The files are written into a temporary folder beside ``out`` that becomes ``out``
    only when all are written (:func:`~twisttilt.files.atomic_folder`): ``out`` must be new or empty, or is
    replaced whole with ``overwrite``; it is checked before the flight. ``progress`` draws a bar of the simulated
    seconds on stderr (:func:`~twisttilt.studies.engine.progress_bar`).
    """
    veh = load_vehicle(vehicle)
    scen = load_scenario(scenario)
    gain_file = resolve_gains(gains, controller) if controller in {s.value for s in Scheme} else None
    high_level = gain_file.gains if gain_file is not None else None
    for flag, names in (("--off", effects_off), ("--on", effects_on)):
        unknown = sorted(set(names) - set(Effects.names()))
        if unknown:
            raise InputError(f"unknown effect {unknown[0]!r} in {flag}; expected some of {list(Effects.names())}")
    both = sorted(set(effects_off) & set(effects_on))
    if both:
        raise InputError(f"effect {both[0]!r} is both in --on and --off")
    try:
        base = Effects.for_hardware(veh.hardware if hardware is None else hardware)
    except ValueError as exc:
        raise InputError(f"--hardware: {exc}") from None
    effects = replace(base, **dict.fromkeys(effects_off, False), **dict.fromkeys(effects_on, True))
    try:
        config = RunConfig(scheme=controller, fidelity=fidelity, seed=seed, physics_hz=physics_hz, effects=effects,
                           gains=high_level, integrator=integrator, allocator=allocator,
                           supply_compensation=supply_compensation)
    except ValueError as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(str(exc)) from None
    config.rates  # noqa: B018 - validates the rates before the run starts
    if scen.kind == "single-arm" and config.fidelity != "multibody":
        raise InputError(f"single-arm scenario {scen.name!r} needs --fidelity multibody, got --fidelity {fidelity}")
    if config.fidelity == "multibody":
        require_multibody(veh)  # a clear error naming the file before any work (the design model needs none of it)
    final_dir = Path(out) if out is not None else new_run_dir(runs_root, scen.name, controller)
    with atomic_folder(final_dir, error=InputError, overwrite=overwrite) as out_dir:
        outcome = _fly_into(out_dir, veh=veh, scen=scen, config=config, gain_file=gain_file, controller=controller,
                            fidelity=fidelity, progress=progress)
    return replace(outcome, out_dir=final_dir)


def _fly_into(out_dir: Path, *, veh, scen, config: RunConfig, gain_file, controller: str, fidelity: str,
              progress: bool = False) -> FlyOutcome:
    """Fly ``scen`` and write its files into ``out_dir`` (see :func:`run_fly`)."""
    from twisttilt.studies.engine import progress_bar

    started = datetime.now(UTC)
    t0 = time.perf_counter()
    bench = scen.kind == "single-arm"
    if bench:
        result = fly_bench(veh, scen, config)
    else:
        duration = round(float(scen.duration_s), 1)
        with progress_bar(duration, desc=f"fly {scen.name}", unit="sim s", enabled=progress,
                          bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}]") as bar:
            def advance(t_s: float) -> None:
                bar.update(min(t_s, duration) - bar.n)

            result = fly(veh, scen, config, progress=advance)
    wall = time.perf_counter() - t0

    frame = result.log.to_frame()
    result.log.write_parquet(out_dir / "log.parquet")
    metrics = metrics_document(result)
    write_atomic(out_dir / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    if bench:
        save_bench(frame, out_dir / "bench.png", f"{scen.name} — single-arm bench, {fidelity} model")
    else:
        title = f"{scen.name} — {controller} scheme, {fidelity} model"
        save_tracking({controller: frame}, out_dir / "tracking.png", title)
        save_actuators(frame, out_dir / "actuators.png", title)

    from twisttilt import __version__

    run_doc = {
        "vehicle": {"name": veh.name, "source": veh.source},
        "scenario": {"name": scen.name, "source": scen.source},
        "controller": str(config.scheme),
        "allocator": config.allocator,
        "fidelity": str(config.fidelity),
        "seed": config.seed,
        "gains": dict(gain_file.provenance) | {"file": gain_file.path} if gain_file else {},
        "supply_compensation": config.supply_compensation,
        "effects": {n: getattr(config.effects, n) for n in Effects.names()}
        | ({"ideal_servo_bandwidth_rad_s": config.effects.ideal_servo_bandwidth_rad_s}
           if config.effects.ideal_actuators else {}),
        "rates_hz": {"physics": config.rates.physics_hz, "control": config.rates.control_hz},
        "integrator": config.integrator if config.fidelity == "multibody" else "RK4 (design model)",
        "package_version": __version__,
        "started_utc": started.isoformat(),
        "wall_time_s": wall,
        "simulated_s": float(frame["time_s"].iloc[-1]) if len(frame) else 0.0,
        "completed": result.completed,
        "failure": result.failure_message,
    }
    write_atomic(out_dir / "run.json", json.dumps(run_doc, indent=2) + "\n")
    return FlyOutcome(out_dir=out_dir, metrics=metrics, result=result, wall_s=wall)


def summary_table(metrics: dict) -> str:
    """Return a short plain-text table of RMS and maximum errors per degree of freedom, positions in cm and angles in
    degrees (the units of the compare and sweep reports), the unit beside every number."""
    lines = [f"{'error':<14}{'RMS':>13}{'max':>13}"]
    for k in metrics["rms_error"]:
        name, unit = k.rsplit("_", 1)
        scale, shown = (100.0, "cm") if unit == "m" else (1.0, "deg")
        rms, peak = (scale * metrics[t][k] for t in ("rms_error", "max_error"))
        lines.append(f"{name:<14}{rms:>9.3f} {shown:<3}{peak:>9.3f} {shown}")
    return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class MarginsOutcome:
    """What ``twisttilt margins`` computed: the rows (:class:`twisttilt.control.margins.AxisMargins`), the printed
    table and the files written (margins.json, loops.png; none without ``out``)."""

    rows: tuple
    table: str
    files: tuple[Path, ...]


def run_margins(*, controller: str = "both", gains: str | Path | None = None, out: Path | None = None,
                vehicle: str = "twist-tilt-quad") -> MarginsOutcome:
    """Linearise every axis of ``controller`` (12-input, 6-input or both) about hover with ``gains`` (a preset name,
    each scheme its own gains, or a gain file, whose gains every scheme is analysed with; None: the default preset)
    on ``vehicle``'s actuators and sensor latency; with ``out`` write ``margins.json`` and the Bode/Nyquist figure
    ``loops.png`` there."""
    from twisttilt.control.margins import format_table, margins_table

    if controller not in ("both", *(s.value for s in Scheme)):
        raise InputError(f"--controller must be 12-input, 6-input or both, got {controller!r}")
    schemes = tuple(Scheme) if controller == "both" else (Scheme(controller),)
    if out is not None:
        check_output_path(out, error=InputError, option="--out", folder=True)
    v = load_vehicle(vehicle)
    name = DEFAULT_PRESET if gains is None else gains
    if isinstance(name, str) and name in PRESETS:
        per_scheme = {str(s): GainFile.preset(name, s).gains for s in schemes}
        label = f"preset {name}"
    else:
        per_scheme = {str(s): load_gains(gains).gains for s in schemes}
        label = Path(gains).name
    rows = margins_table(v, schemes=schemes, gains=per_scheme)
    table = format_table(rows)
    files: tuple[Path, ...] = ()
    if out is not None:
        from twisttilt.analysis.loop_plots import save_loop_figure

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        doc = {
            "vehicle": v.name, "gains": label,
            "latency_ticks": rows[0].loop.latency_ticks, "control_dt_s": rows[0].loop.dt_s,
            "axes": [r.as_dict() for r in rows],
        }
        json_path = out / "margins.json"
        write_atomic(json_path, (json.dumps(json_safe(doc), indent=2) + "\n").encode())
        png = save_loop_figure(rows, out / "loops.png", title=f"Loop analysis about hover ({v.name}, {label})")
        files = (json_path, png)
    return MarginsOutcome(rows=rows, table=table, files=files)


def list_scenarios() -> list[tuple[str, str]]:
    """Return (name, description) of every built-in scenario."""
    return [(n, load_scenario(n).description) for n in builtin_scenarios()]


def charge_section(frames) -> str | None:
    """Return the Table 6.1-style charge comparison of the schemes' logs (Markdown), or None on the design model."""
    if not all(LogSchema.extra_column("prop_charge_As", 1) in f.columns for f in frames.values()):
        return None
    return compare_charge_tables({label: charge_table(f) for label, f in frames.items()})


def sysid_synth(*, out: Path, seed: int = 0, noise_scale: float = 1.0, vehicle: str = "twist-tilt-quad"):
    """Write a synthetic bench set (truth.toml + every section 4.2 file) to ``out``; return the SynthResult."""
    from twisttilt.sysid.synth import synth_bench

    # Atomic: the folder appears complete or not at all (a used one is refused before anything is made).
    final = Path(out)
    with atomic_folder(final, error=InputError) as tmp:
        r = synth_bench(tmp, vehicle=vehicle, seed=seed, noise_scale=noise_scale)
    return replace(r, out_dir=final, truth_path=final / r.truth_path.name,
                   files=tuple(final / p.relative_to(tmp) for p in r.files))


def sysid_fit(*, bench_dir: Path, out: Path, base: str = "twist-tilt-quad", report: Path | None = None,
              progress: bool = False):
    """Fit every bench file in ``bench_dir`` and write the fitted vehicle to ``out``; return the FitOutcome."""
    from twisttilt.sysid.pipeline import fit_bench

    check_output_path(out, error=InputError, option="--out")
    if report is not None:
        check_output_path(report, error=InputError, option="--report", folder=True)
    return fit_bench(bench_dir, out=out, base=base, report_dir=report, progress=progress)


def sysid_fit_summary(outcome) -> str:
    """Return the text the CLI prints after a fit: the parameter table, skipped steps and the files written."""
    from twisttilt.sysid.pipeline import parameter_table

    lines = [parameter_table(outcome.parameters, truth=outcome.truth)]
    lines += [f"skipped: {s}" for s in outcome.skipped]
    lines.append(f"wrote {outcome.vehicle_path}")
    lines += [f"wrote {p}" for p in outcome.report_paths]
    lines += [f"wrote {p}" for p in outcome.plot_paths]
    return "\n".join(lines)
