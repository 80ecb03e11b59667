"""Bench folder in, vehicle file and report out: every section 4.2 fit in order, then validation (4.3).

The gearmotor experiments are fitted once per joint gearmotor of the base vehicle (``gearmotor_alpha.csv`` …
for a motor per joint, ``gearmotor.csv`` for one shared by the joints; see
:meth:`twisttilt.sysid.formats.BenchFormat.motor_file`), and the joint-friction files of a motor's joints fit
that motor. Order matters where one fit uses another: the ESC fit needs C_τ (drag.csv) to separate R from the
PWM→speed map, and the friction grey box (:mod:`twisttilt.sysid.friction`) simulates the joint with the
fitted k_t, L and encoder. An experiment whose file is absent keeps the base vehicle's value and is listed
in :attr:`FitOutcome.skipped`; a bad file or an ill-conditioned fit stops the whole fit with its error.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

from twisttilt.errors import InputError
from twisttilt.files import read_toml, write_atomic
from twisttilt.sysid import fits
from twisttilt.sysid.formats import FORMATS
from twisttilt.sysid.result import BenchDataError, FittedParameter
from twisttilt.sysid.writer import SysidTargets, base_text, replace_values, write_fitted_vehicle, write_vehicle_text
from twisttilt.vehicle.params import Vehicle

REPORT_JSON = "sysid.json"
REPORT_MD = "sysid.md"


@dataclass(frozen=True, slots=True)
class FitOutcome:
    """What :func:`fit_bench` fitted and wrote (``truth`` maps parameter name → true value if truth.toml exists)."""

    vehicle_path: Path
    vehicle: Vehicle
    parameters: tuple[FittedParameter, ...]
    esc: fits.EscResult | None
    skipped: tuple[str, ...]
    truth: dict[str, float] | None
    report_paths: tuple[Path, ...]
    plot_paths: tuple[Path, ...] = ()  # the fit figures beside the vehicle file (sysid.fit_plots)


def _lookup(doc: dict, name: str) -> float | None:
    node: object = doc
    for part in name.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    if isinstance(node, dict) and "value" in node and isinstance(node["value"], int | float):
        return float(node["value"])
    return None


def truth_of(bench_dir: str | Path, names: list[str]) -> dict[str, float] | None:
    """Return the true values of ``names`` from ``bench_dir/truth.toml`` (None if there is no such file)."""
    path = Path(bench_dir) / "truth.toml"
    if not path.is_file():
        return None
    doc = read_toml(path, kind="truth", error=InputError)
    return {n: v for n in names if (v := _lookup(doc, n)) is not None}


def _one(bench_dir: Path, key: str) -> Path | None:
    files = FORMATS[key].files(bench_dir)
    return files[0] if files else None


def fit_bench(
    bench_dir: str | Path,
    *,
    out: str | Path,
    base: str | Path = "twist-tilt-quad",
    report_dir: str | Path | None = None,
    friction: bool = True,
    validation: bool = True,
    progress: bool = False,
    plots: bool = True,
) -> FitOutcome:
    """Fit every bench file in ``bench_dir``, write the fitted vehicle to ``out``; return the outcome.

    With ``report_dir``: ``sysid.json`` (every parameter with stderr, fit quality, provenance and, when
    ``truth.toml`` is present, its error; the PWM→speed map and the spin-up/spin-down time constants per
    supply voltage) and ``sysid.md``, then the single-arm validation report of
    :func:`twisttilt.sysid.validation.write_validation_report`. With ``plots``, the figure of every fit (its bench
    data with the fitted model, :func:`twisttilt.sysid.fit_plots.write_fit_plots`) is written beside ``out`` as
    ``<out stem>-fit-<name>.png``. ``progress`` draws a bar of the fitting steps on stderr
    (:func:`~twisttilt.studies.engine.progress_bar`).
    """
    from twisttilt.studies.engine import progress_bar
    from twisttilt.vehicle import load_vehicle

    # Bad input (no such folder, an unknown or broken base vehicle) is refused before the bar is drawn: its error
    # stays the one line on stderr.
    bench_dir = Path(bench_dir)
    if not bench_dir.is_dir():
        raise BenchDataError(bench_dir, "no such bench data folder")
    text, base_path = base_text(base)
    targets = SysidTargets.from_text(text, where=str(base_path))
    base_vehicle = load_vehicle(base_path)
    with progress_bar(_STEPS, desc="sysid fit", unit="step", enabled=progress) as bar:
        return _fit_bench(bench_dir, out=out, text=text, base_path=base_path, targets=targets,
                          base_vehicle=base_vehicle, report_dir=report_dir, friction=friction, validation=validation,
                          plots=plots, step=lambda name: (bar.set_postfix_str(name), bar.update(1)))


_STEPS = 9
"""The steps :func:`fit_bench` reports: thrust, drag, gearmotor, inductance, encoder, ESC, friction, the vehicle file
and the validation report."""


def _fit_bench(bench_dir: Path, *, out, text: str, base_path: Path, targets: SysidTargets, base_vehicle: Vehicle,
               report_dir, friction: bool, validation: bool, plots: bool, step) -> FitOutcome:
    """:func:`fit_bench`'s work on a checked folder and base vehicle; ``step(name)`` is called after each of the
    :data:`_STEPS` steps."""
    params: list[FittedParameter] = []
    skipped: list[str] = []

    def run(key: str, fn, **kw) -> list[FittedParameter]:
        path = _one(bench_dir, key)
        if path is None:
            skipped.append(f"{FORMATS[key].pattern}: not in {bench_dir}, base value kept")
            return []
        got = fn(path, **kw)
        params.extend(got)
        return got

    run("thrust", fits.fit_thrust, arm_type=targets.arm_type)
    step("thrust")
    drag = run("drag", fits.fit_drag, arm_type=targets.arm_type)
    step("drag")
    # The gearmotor experiments once per joint motor (section 4.2: α and β are two motors, each identified).
    for motor, joints in targets.joint_motors:
        for key, fn in (("gearmotor", fits.fit_gearmotor), ("inductance", fits.fit_inductance),
                        ("encoder", fits.fit_encoder)):
            fmt = FORMATS[key]
            path, note = fmt.motor_file(bench_dir, joints)
            if note is not None:
                skipped.append(note)
            if path is None:
                names = [*(fmt.joint_file_name(j) for j in joints), fmt.pattern]
                skipped.append(f"{' / '.join(names)}: not in {bench_dir}, base {motor} value kept")
                continue
            params.extend(fn(path, motor=motor))
    for key in ("gearmotor", "inductance", "encoder"):
        step(key)

    rotor = base_vehicle.arms[0].rotor
    esc = None
    esc_files = FORMATS["esc"].files(bench_dir)
    if not esc_files:
        skipped.append(f"{FORMATS['esc'].pattern}: not in {bench_dir}, base propeller motor kept")
    else:
        cd, cd_se = (drag[0].value, drag[0].stderr) if drag else (rotor.drag_coefficient_N_m_s2, 0.0)
        if not drag:
            skipped.append("ESC fit uses the base vehicle's drag coefficient (no drag.csv)")
        esc = fits.fit_esc(
            esc_files,
            motor_name=targets.rotor_motor,
            drag_coefficient=cd,
            drag_stderr=cd_se,
            propeller_inertia_kg_m2=rotor.link.inertia_about_origin_axis("z"),
        )
        params.extend(esc.parameters)
    step("ESC")

    if friction:
        from twisttilt.sysid import friction as fr

        if not fr.JOINT_FRICTION.files(bench_dir):
            skipped.append(f"{fr.JOINT_FRICTION.pattern}: not in {bench_dir}, base friction kept")
        else:
            # The grey box simulates the joint with everything else already identified.
            interim = replace_values(text, {p.name: (p.value, p.provenance()) for p in params}, where=str(base_path))
            with tempfile.TemporaryDirectory() as tmp:
                interim_vehicle = write_vehicle_text(interim, Path(tmp) / "interim.toml")
            fr.check_friction_joints(bench_dir, interim_vehicle)
            for motor, joints in targets.joint_motors:  # each motor from the files of the joints it drives
                if not any(fr.friction_file(bench_dir, j).is_file() for j in joints):
                    skipped.append(f"joint_friction_{'/'.join(joints)}.csv: not in {bench_dir}, base {motor} "
                                   "friction kept")
                    continue
                params.extend(fr.fit_friction(bench_dir, base_vehicle=interim_vehicle, motor_name=motor,
                                              joints=joints))
    step("friction")

    out = Path(out)
    truth = truth_of(bench_dir, [p.name for p in params])  # before writing: a broken truth.toml leaves nothing
    vehicle = write_fitted_vehicle(base_path, params, out, name=f"{base_vehicle.name}-fitted")
    step("vehicle file")

    plot_paths: tuple[Path, ...] = ()
    if plots:
        from twisttilt.sysid.fit_plots import write_fit_plots

        plot_paths = write_fit_plots(bench_dir, params, vehicle=vehicle, esc=esc, out_dir=out.parent, stem=out.stem)

    reports: list[Path] = []
    if report_dir is not None:
        report_dir = Path(report_dir)
        report_dir.mkdir(parents=True, exist_ok=True)
        doc = report_document(params, truth=truth, esc=esc, skipped=skipped, bench_dir=bench_dir, vehicle_path=out)
        write_atomic(report_dir / REPORT_JSON, json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
        write_atomic(report_dir / REPORT_MD, report_markdown(params, truth=truth, esc=esc, skipped=skipped) + "\n")
        reports += [report_dir / REPORT_JSON, report_dir / REPORT_MD]
        if validation:
            try:
                from twisttilt.sysid import validation as val
            except ImportError:
                skipped.append("validation report: twisttilt.sysid.validation is not installed")
            else:
                if not val.SINGLE_ARM.files(bench_dir):
                    skipped.append(f"validation report: no {val.SINGLE_ARM.pattern} in {bench_dir}")
                else:
                    reports.append(Path(val.write_validation_report(vehicle, bench_dir, report_dir)))
    step("validation")
    return FitOutcome(
        vehicle_path=out,
        vehicle=vehicle,
        parameters=tuple(params),
        esc=esc,
        skipped=tuple(skipped),
        truth=truth,
        report_paths=tuple(reports),
        plot_paths=plot_paths,
    )


def _error(p: FittedParameter, truth: dict[str, float] | None) -> tuple[float | None, float | None]:
    """Return (relative error, error in standard errors) against truth, or (None, None)."""
    if not truth or p.name not in truth or truth[p.name] == 0:
        return None, None
    t = truth[p.name]
    return (p.value - t) / t, ((p.value - t) / p.stderr if p.stderr > 0 else None)


def report_document(params, *, truth, esc, skipped, bench_dir: Path, vehicle_path: Path) -> dict:
    """Return the ``sysid.json`` document (JSON-safe: no NaN)."""

    def clean(x):
        return None if isinstance(x, float) and not math.isfinite(x) else x

    rows = []
    for p in params:
        rel, nsig = _error(p, truth)
        rows.append(
            {
                "name": p.name,
                "value": p.value,
                "stderr": p.stderr,
                "unit": p.unit,
                "source_file": p.source_file,
                "n_points": p.n_points,
                "rmse": p.rmse,
                "r2": p.r2,
                "note": p.note,
                "provenance": p.provenance(),
                "truth": (truth or {}).get(p.name),
                "relative_error": rel,
                "error_in_stderr": nsig,
            }
        )
    doc = {"bench_dir": str(bench_dir), "vehicle": str(vehicle_path), "parameters": rows, "skipped": list(skipped)}
    if esc is not None:
        doc["esc"] = {
            "pwm_to_speed_map": esc.map_rows,
            "time_constants": [{k: clean(v) for k, v in r.items()} for r in esc.time_constants],
            "spin_inertia_kg_m2": esc.inertia_kg_m2,
            "simulation_rmse_rad_s": esc.rmse_rad_s,
        }
    return doc


def parameter_table(params, *, truth: dict[str, float] | None = None) -> str:
    """Return a plain-text table: parameter, value ± 1σ, R², n and (with truth) the error against truth."""
    head = f"{'parameter':<54}{'value':>13} {'± 1σ':>9} {'unit':<10}{'R²':>8}{'n':>6}"
    if truth:
        head += f"{'truth':>13}{'error':>9}{'/σ':>7}"
    lines = [head]
    for p in params:
        r2 = f"{p.r2:.4f}" if p.r2 is not None else "—"
        line = f"{p.name:<54}{p.value:>13.5g} {100 * p.relative_stderr:>8.2g}% {p.unit:<10}{r2:>8}{p.n_points:>6}"
        rel, nsig = _error(p, truth)
        if truth:
            t = truth.get(p.name)
            line += f"{t:>13.5g}" if t is not None else f"{'—':>13}"
            line += f"{100 * rel:>+8.2f}%" if rel is not None else f"{'—':>9}"
            line += f"{nsig:>+7.1f}" if nsig is not None else f"{'—':>7}"
        lines.append(line)
    return "\n".join(lines)


def report_markdown(params, *, truth, esc, skipped) -> str:
    """Return ``sysid.md``: the parameter table, the ESC map and time constants, and what was skipped."""
    out = ["# System identification", "", "```", parameter_table(params, truth=truth), "```", ""]
    if esc is not None:
        out += [
            "## ESC: spin-up / spin-down 63 % times per supply voltage (Fig. 4.6)",
            "",
            "| supply [V] | direction | τ₆₃ measured [ms] | ± [ms] | fitted model [ms] | steps |",
            "|---|---|---|---|---|---|",
        ]
        for r in esc.time_constants:
            se = "—" if not math.isfinite(r["stderr_s"]) else f"{1e3 * r['stderr_s']:.1f}"
            out.append(
                f"| {r['supply_V']:.1f} | {r['direction']} | {1e3 * r['tau_63_s']:.1f} | {se} | "
                f"{1e3 * r['tau_63_model_s']:.1f} | {r['n_steps']} |"
            )
        out += [
            "",
            f"Whole-record simulation RMSE of the fitted ESC model: {esc.rmse_rad_s:.3g} rad/s.",
            "",
            "## ESC: PWM→speed map (plateaus)",
            "",
            "| file | supply [V] | duty | measured [rad/s] | model [rad/s] |",
            "|---|---|---|---|---|",
        ]
        for r in esc.map_rows:
            out.append(
                f"| {r['file']} | {r['supply_V']:.1f} | {r['duty']:.3f} | {r['omega_measured_rad_s']:.1f} | "
                f"{r['omega_fitted_rad_s']:.1f} |"
            )
    if skipped:
        out += ["", "## Skipped", ""] + [f"- {s}" for s in skipped]
    return "\n".join(out)
