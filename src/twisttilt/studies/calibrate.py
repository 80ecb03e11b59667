"""Calibrate the uncertain hardware-effect parameters to chapter 6's flights (issue 17, part 2).

A seeded Optuna study (TPE) over the parameters the dissertation does not measure (:data:`SPACE`: arm-root
stiffness, gearhead backlash, the joint-zero spreads, the Wi-Fi latency and jitter, the tether's pull and twist
stiffness, the rotor and ESC spreads, the rotors' in-plane drag, the sensors' mount tilt), each trial flown on the
multibody model with every hardware effect on and the controller the hardware flew (Table 5.1;
:func:`calibration_run`, one task per scheme), its cost the squared log-ratios of the model's oscillations to the
hardware's (:data:`TARGETS`, section 6.4). By default it fits the single-axis flights only (hover, roll, pitch,
yaw) and then predicts the superimposed rpy flight's oscillations with the best parameters, without refitting: the
held-out check (:func:`check_table`). Trials run on Dask like the tuner's
(:func:`~twisttilt.studies.engine.run_tasks`); the best parameters are written as a hardware file whose fitted
values say so in their source.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from twisttilt.files import write_atomic
from twisttilt.models import hardware as hwm
from twisttilt.models.effects import Effects
from twisttilt.studies.engine import dask_client, run_tasks

TARGETS = {"xy_alone_cm": 5.0, "xy_rpy_cm": 10.0, "rp_alone_deg": 1.75, "rp_rpy_deg": 5.0, "yaw_alone_deg": 5.0,
           "yaw_rpy_deg": 10.0}
"""Chapter 6's hardware oscillations (half peak-to-peak, section 6.4.4) the fit aims at: X/Y ±5 cm alone and about
±10 cm with roll/pitch/yaw superimposed, roll/pitch 3–4° of range alone (±1.75°) and over 10° of range superimposed
(±5°), yaw ±5° alone and ±10° superimposed; the same figures for both schemes (the text gives one per row)."""
SINGLE_AXIS = ("xy_alone_cm", "rp_alone_deg", "yaw_alone_deg")
"""The targets of the single-axis flights (hover, roll, pitch, yaw)."""
HELD_OUT = ("xy_rpy_cm", "rp_rpy_deg", "yaw_rpy_deg")
"""The targets of the superimposed flight (rpy): predicted, not fitted, in the ``single-axis`` mode."""
FIT_MODES = {"single-axis": SINGLE_AXIS, "all": SINGLE_AXIS + HELD_OUT}
"""What a study fits: ``single-axis`` (the default: hover, roll, pitch, yaw; rpy is the held-out check) or
``all`` (every target)."""
_NEEDS = {"xy_alone_cm": ("hover",), "rp_alone_deg": ("roll", "pitch"), "yaw_alone_deg": ("yaw",),
          "xy_rpy_cm": ("rpy",), "rp_rpy_deg": ("rpy",), "yaw_rpy_deg": ("rpy",)}


def scenarios_for(targets) -> tuple[str, ...]:
    """Return the scenarios to fly for the rows ``targets``, in :data:`~twisttilt.studies.realism.SCENARIOS`
    order."""
    from twisttilt.studies.realism import SCENARIOS as ALL

    need = {s for k in targets for s in _NEEDS[k]}
    return tuple(s for s in ALL if s in need)


@dataclass(frozen=True, slots=True)
class Parameter:
    """One fitted parameter: its name, range (log-uniform when ``log``) and where it goes in the hardware file."""

    name: str
    low: float
    high: float
    log: bool
    section: str
    key: str
    also: tuple[str, ...] = ()  # more keys of the section that take the same value (backlash: β as α)


SPACE = (
    Parameter("stiffness_N_m_rad", 20.0, 400.0, True, "frame_flex", "stiffness_N_m_rad"),
    Parameter("backlash_deg", 0.2, 4.0, True, "backlash", "alpha_deg", ("beta_deg",)),
    Parameter("alpha_offset_std_deg", 0.1, 2.0, True, "zero_offsets", "alpha_std_deg"),
    Parameter("beta_offset_std_deg", 0.5, 6.0, True, "zero_offsets", "beta_std_deg"),
    Parameter("wifi_latency_ms", 2.0, 40.0, True, "pose_transport", "wifi_latency_ms"),
    Parameter("wifi_jitter_ms", 1.0, 40.0, True, "pose_transport", "wifi_jitter_ms"),
    Parameter("tether_pull_N", 0.05, 2.0, True, "tether", "pull_N"),
    Parameter("tether_twist_N_m_rad", 0.02, 3.0, True, "tether", "twist_stiffness_N_m_rad"),
    Parameter("thrust_coefficient_std", 0.005, 0.1, True, "rotor_spread", "thrust_coefficient_std"),
    Parameter("esc_gain_std", 0.005, 0.1, True, "rotor_spread", "esc_gain_std"),
    Parameter("rotor_drag_ratio", 0.2, 5.0, True, "rotor_drag", "drag_ratio"),
    Parameter("mount_tilt_std_deg", 0.05, 2.0, True, "sensor_mount", "roll_std_deg", ("pitch_std_deg",)),
)
"""The fitted parameters and their ranges: the few the dissertation does not measure and the flights depend on."""


def apply_params(base: hwm.HardwareParams, params: dict[str, float]) -> hwm.HardwareParams:
    """Return ``base`` with the :data:`SPACE` parameters ``params`` (units as their names; backlash on α and β);
    a name missing from ``params`` keeps ``base``'s value."""
    p = params
    d = math.radians
    out = base
    change = {
        "stiffness_N_m_rad": lambda v: {"flex_stiffness_N_m_rad": v},
        "backlash_deg": lambda v: {"backlash_rad": (d(v),) * 2},
        "alpha_offset_std_deg": lambda v: {"zero_offset_std_rad": (d(v), out.zero_offset_std_rad[1])},
        "beta_offset_std_deg": lambda v: {"zero_offset_std_rad": (out.zero_offset_std_rad[0], d(v))},
        "wifi_latency_ms": lambda v: {"wifi_latency_s": 1e-3 * v},
        "wifi_jitter_ms": lambda v: {"wifi_jitter_s": 1e-3 * v},
        "tether_pull_N": lambda v: {"tether_pull_N": v},
        "tether_twist_N_m_rad": lambda v: {"tether_twist_N_m_rad": v},
        "thrust_coefficient_std": lambda v: {"thrust_coefficient_std": v},
        "esc_gain_std": lambda v: {"esc_gain_std": v},
        "rotor_drag_ratio": lambda v: {"rotor_drag_ratio": v},
        "mount_tilt_std_deg": lambda v: {"mount_std_rad": (d(v), d(v), out.mount_std_rad[2])},
    }
    for par in SPACE:
        if par.name in p:
            out = replace(out, **change[par.name](p[par.name]))
    return out


def shipped_params(hw: hwm.HardwareParams | None = None) -> dict[str, float]:
    """Return the :data:`SPACE` values of ``hw`` (default: the shipped dissertation-2022 set), held within each
    range."""
    hw = hw if hw is not None else hwm.load_hardware()
    d = math.degrees
    now = {"stiffness_N_m_rad": hw.flex_stiffness_N_m_rad, "backlash_deg": d(hw.backlash_rad[0]),
           "alpha_offset_std_deg": d(hw.zero_offset_std_rad[0]), "beta_offset_std_deg": d(hw.zero_offset_std_rad[1]),
           "wifi_latency_ms": 1e3 * hw.wifi_latency_s, "wifi_jitter_ms": 1e3 * hw.wifi_jitter_s,
           "tether_pull_N": hw.tether_pull_N, "tether_twist_N_m_rad": hw.tether_twist_N_m_rad,
           "thrust_coefficient_std": hw.thrust_coefficient_std,
           "esc_gain_std": hw.esc_gain_std, "rotor_drag_ratio": hw.rotor_drag_ratio,
           "mount_tilt_std_deg": d(hw.mount_std_rad[0])}
    return {p.name: min(max(now[p.name], p.low), p.high) for p in SPACE}


def cost(values: dict[str, float], targets=None) -> float:
    """Return Σ log(value / target)² over ``targets`` (keys of :data:`TARGETS`; default all of them); a value ≤ 0
    or NaN counts as a failed run: 100."""
    total = 0.0
    for k in (TARGETS if targets is None else targets):
        v = values.get(k, math.nan)
        total += 100.0 if not (v > 0) else math.log(v / TARGETS[k]) ** 2
    return total


def calibration_run(params: dict[str, float], scheme: str, seed: int, integrator: str,
                    targets: tuple[str, ...] = SINGLE_AXIS, gains: str = "dissertation") -> dict[str, Any]:
    """Fly the scenarios of ``targets`` with every hardware effect on at ``params`` (one seed, one scheme) and
    return the rows of :data:`TARGETS` flown, ``completed`` and ``cost`` (over ``targets``)."""
    from twisttilt.studies.realism import fly_errors, table_values

    hw = apply_params(hwm.load_hardware(), params)
    errors = {s: fly_errors(s, scheme, Effects.for_hardware("dissertation-2022"), seeds=1, integrator=integrator,
                            hardware=hw, first_seed=seed, gains=gains) for s in scenarios_for(targets)}
    done = all(bool(e.completed.all()) for e in errors.values())
    values = {k: float(v[0]) for k, v in table_values(errors).items() if k in TARGETS}
    return {**values, "completed": done, "cost": cost(values, targets) if done else 1000.0}


def warm_up(schemes: tuple[str, ...], integrator: str, gains: str = "dissertation") -> None:
    """Fly 0.1 s of hover per scheme with every hardware effect on, in this process: it compiles the numba kernels
    the trials use into their on-disk cache (``cache=True``), so the Dask workers load them instead of each
    compiling them at once (minutes on a busy two-core machine, which looked like a hung study)."""
    from dataclasses import replace as _replace

    from twisttilt.scenarios import load_scenario
    from twisttilt.sim.multibody_batch import fly_multibody_batch
    from twisttilt.studies.realism import run_config
    from twisttilt.vehicle import load_vehicle

    scenario = _replace(load_scenario("hover"), duration_s=0.1)
    for scheme in schemes:
        cfg = run_config(scheme, Effects.for_hardware("dissertation-2022"), integrator=integrator,
                         hardware=hwm.load_hardware(), gains=gains)
        fly_multibody_batch(load_vehicle(), scenario, cfg, n=1)


@dataclass(frozen=True, slots=True)
class CalibrationOutcome:
    """The study's trials (one dict each: params, values, cost), the best trial and the hardware file written."""

    trials: list[dict[str, Any]]
    best: dict[str, Any]
    path: Path


def run_calibration(out: Path, *, trials: int = 8, seed: int = 0, schemes: tuple[str, ...] = ("6-input", "12-input"),
                    workers: int = 2, scheduler: str | None = None, integrator: str = "implicitfast",
                    fit: str = "single-axis", gains: str = "dissertation", progress=None,
                    start: tuple[dict[str, float], ...] = ()) -> CalibrationOutcome:
    """Run the study and write the best parameters as ``out/hardware-fitted.toml``; return the outcome.

    Each trial flies the targets of ``fit`` (:data:`FIT_MODES`) for every scheme of ``schemes`` (one Dask task per
    scheme; ``trials`` trials asked in batches of ``max(workers, 1)``, the TPE sampler seeded with ``seed``) and
    costs the mean over the schemes of :func:`cost`. Then the best parameters fly the held-out rows (those of
    :data:`TARGETS` not fitted: the rpy flight in the ``single-axis`` mode) once per scheme, without refitting:
    ``best["held_out"][scheme]`` holds those predictions and ``best["fitted"][scheme]`` the fitted rows. The first
    trials fly the shipped values and then each of ``start`` (a warm start: :data:`SPACE` values, e.g. an earlier
    study's best, :func:`shipped_params` of its file).
    """
    import contextlib

    import optuna

    from twisttilt.errors import InputError
    from twisttilt.files import check_output_path

    if fit not in FIT_MODES:
        raise ValueError(f"fit must be one of {list(FIT_MODES)}, got {fit!r}")
    targets = FIT_MODES[fit]
    held_out = tuple(k for k in TARGETS if k not in targets)
    check_output_path(out, error=InputError, option="--out", folder=True)  # before the trials, not after them
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    dists = {p.name: optuna.distributions.FloatDistribution(p.low, p.high, log=p.log) for p in SPACE}
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=seed))
    # the first trial flies the shipped (assumed) values, so the best is never worse than what the file held
    study.enqueue_trial(shipped_params())
    for params in start:
        study.enqueue_trial({p.name: min(max(params[p.name], p.low), p.high) for p in SPACE if p.name in params})
    rows: list[dict[str, Any]] = []
    batch = max(workers, 1)
    say = progress or (lambda line: None)

    def lost(args: tuple, exc: BaseException) -> dict:
        return {"completed": False, "cost": 1000.0, "failure": f"{type(exc).__name__}: {exc}"}

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "trials.jsonl"  # each trial as it is told: a study cut short still leaves what it flew
    log.write_text("")
    if scheduler or workers > 0:
        say("compiling the kernels once, before the workers start")
        warm_up(schemes, integrator, gains)
    ctx = dask_client(scheduler, workers=workers) if (scheduler or workers > 0) else contextlib.nullcontext(None)
    with ctx as client:
        while len(rows) < trials:
            asked = [study.ask(dists) for _ in range(min(batch, trials - len(rows)))]
            tasks = [(dict(t.params), sc, seed, integrator, targets, gains) for t in asked for sc in schemes]
            results = run_tasks(calibration_run, tasks, client=client, on_error=lost)
            for k, t in enumerate(asked):
                per = dict(zip(schemes, results[k * len(schemes):(k + 1) * len(schemes)], strict=True))
                c = float(np.mean([r["cost"] for r in per.values()]))
                study.tell(t, c)
                rows.append({"number": t.number, **t.params, "cost": c,
                             "completed": all(r["completed"] for r in per.values()),
                             **{f"{key} {sc}": r.get(key, math.nan) for sc, r in per.items() for key in targets}})
                with log.open("a") as f:
                    f.write(json.dumps(rows[-1], default=float) + "\n")
                say(f"trial {t.number}: cost {c:.3g}")
        best = min(rows, key=lambda r: r["cost"])
        params = {p.name: best[p.name] for p in SPACE}
        best["fitted"] = {sc: {k: best[f"{k} {sc}"] for k in targets} for sc in schemes}
        best["held_out"] = {}
        if held_out:
            say("flying the held-out check (rpy) with the best parameters")
            checks = run_tasks(calibration_run, [(params, sc, seed, integrator, held_out, gains) for sc in schemes],
                               client=client, on_error=lost)
            best["held_out"] = {sc: {k: r.get(k, math.nan) for k in held_out} for sc, r in zip(schemes, checks,
                                                                                             strict=True)}
    path = out / "hardware-fitted.toml"
    fitted = ", ".join(f"{k} {TARGETS[k]:g}" for k in targets)
    write_hardware(path, params, note=(
        f"fitted to section 6.4's oscillations ({'/'.join(schemes)} flights, {fit}: {fitted}; Table 5.1 gains "
        f"as flown) by twisttilt calibrate, best of {trials} trials (seed {seed}), cost {best['cost']:.3g}"
        if gains == "dissertation" else
        f"fitted to section 6.4's oscillations ({'/'.join(schemes)} flights, {fit}: {fitted}; {gains} gains) by "
        f"twisttilt calibrate, best of {trials} trials (seed {seed}), cost {best['cost']:.3g}"))
    return CalibrationOutcome(trials=rows, best=best, path=path)


def check_table(best: dict[str, Any]) -> str:
    """Return the best trial's fitted rows and held-out predictions next to the hardware's figures (Markdown): one
    row per target, a column per scheme with the model / hardware ratio."""
    from twisttilt.studies.realism import ROWS

    labels = dict(ROWS)
    schemes = list(best["fitted"])
    lines = ["| quantity | role | hardware | " + " | ".join(f"model {s} (ratio)" for s in schemes) + " |",
             "|---|---|---|" + "---|" * len(schemes)]
    for role, part in (("fitted", best["fitted"]), ("held out", best["held_out"])):
        keys = list(next(iter(part.values()))) if part else []
        for k in keys:
            cells = [f"{part[s][k]:.2f} ({part[s][k] / TARGETS[k]:.2f})" for s in schemes]
            lines.append(f"| {labels[k]} | {role} | ±{TARGETS[k]:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_hardware(path: Path, params: dict[str, float], *, note: str) -> None:
    """Write the shipped hardware file with the :data:`SPACE` values ``params`` and source ``note`` in their keys
    (and their ``also`` keys: backlash on α and β, the mount tilt on roll and pitch); every other value keeps its
    own source."""
    text = hwm.hardware_path("dissertation-2022").read_text()
    for p in SPACE:
        if p.name not in params:
            continue
        keys = [p.key, *p.also]
        for key in keys:
            pattern = re.compile(rf'^({re.escape(key)} = \{{ value = )[^,]+(, source = )"[^"]*"( }})', re.M)
            section = re.search(rf"^\[{p.section}\].*?(?=^\[|\Z)", text, re.M | re.S)
            body = section.group(0)
            value = params[p.name]
            new, count = pattern.subn(lambda m, v=value: f'{m.group(1)}{v:.6g}{m.group(2)}"{note}"{m.group(3)}', body)
            if count != 1:
                raise RuntimeError(f"hardware file has no single {p.section}.{key} to write")
            text = text.replace(body, new)
    write_atomic(path, text.replace('name = "dissertation-2022"', 'name = "dissertation-2022-fitted"', 1))
    hwm.load_hardware(path)  # what was written reads back


def values_table(rows: list[dict[str, Any]]) -> str:
    """Return the trials as a Markdown table (parameters, oscillations, cost)."""
    names = [p.name for p in SPACE] + [k for k in rows[0] if " " in k] + ["cost"] if rows else []
    lines = ["| trial | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for r in rows:
        cells = [f"{r.get(n, np.nan):.3g}" if isinstance(r.get(n), float | int) else str(r.get(n)) for n in names]
        lines.append(f"| {r['number']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
