"""Calibrate the uncertain hardware-effect parameters to chapter 6's flights (issue 17, part 2).

A seeded Optuna study (TPE) over the parameters the dissertation does not measure (:data:`SPACE`: arm-root
stiffness, gearhead backlash, the by-eye β zero spread, the Wi-Fi jitter, the tether's pull), each trial flown on the
multibody model with every hardware effect on (:func:`calibration_run`: hover, yaw and rpy, one batch per scenario),
its cost the squared log-ratios of the model's oscillations to the hardware's (:data:`TARGETS`, the 12-input
flights of section 6.4). Trials run on Dask like the tuner's (:func:`~twisttilt.studies.engine.run_tasks`); the
best parameters are written as a hardware file whose fitted values say so in their source.
"""

from __future__ import annotations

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

TARGETS = {"xy_alone_cm": 5.0, "xy_rpy_cm": 10.0, "rp_rpy_deg": 5.0, "yaw_alone_deg": 5.0, "yaw_rpy_deg": 10.0}
"""Chapter 6's hardware oscillations (half peak-to-peak) the fit aims at: X/Y ±5 cm alone and about ±10 cm with
roll/pitch/yaw superimposed, roll/pitch over 10° of range superimposed, yaw ±5° alone and ±10° superimposed
(section 6.4.4)."""
SCENARIOS = ("hover", "yaw", "rpy")
"""The flights a trial flies (the scenarios of :data:`TARGETS`)."""


@dataclass(frozen=True, slots=True)
class Parameter:
    """One fitted parameter: its name, range (log-uniform when ``log``) and where it goes in the hardware file."""

    name: str
    low: float
    high: float
    log: bool
    section: str
    key: str


SPACE = (
    Parameter("stiffness_N_m_rad", 20.0, 400.0, True, "frame_flex", "stiffness_N_m_rad"),
    Parameter("backlash_deg", 0.2, 4.0, True, "backlash", "alpha_deg"),
    Parameter("beta_offset_std_deg", 0.5, 6.0, True, "zero_offsets", "beta_std_deg"),
    Parameter("wifi_jitter_ms", 1.0, 40.0, True, "pose_transport", "wifi_jitter_ms"),
    Parameter("tether_pull_N", 0.05, 2.0, True, "tether", "pull_N"),
)


def apply_params(base: hwm.HardwareParams, params: dict[str, float]) -> hwm.HardwareParams:
    """Return ``base`` with the :data:`SPACE` parameters ``params`` (units as their names; backlash on α and β)."""
    p = params
    return replace(
        base, flex_stiffness_N_m_rad=p["stiffness_N_m_rad"],
        backlash_rad=(math.radians(p["backlash_deg"]),) * 2,
        zero_offset_std_rad=(base.zero_offset_std_rad[0], math.radians(p["beta_offset_std_deg"])),
        wifi_jitter_s=1e-3 * p["wifi_jitter_ms"], tether_pull_N=p["tether_pull_N"],
    )


def cost(values: dict[str, float]) -> float:
    """Return Σ log(value / target)² over :data:`TARGETS` (a value ≤ 0 or NaN counts as a failed run: 100)."""
    total = 0.0
    for k, target in TARGETS.items():
        v = values.get(k, math.nan)
        total += 100.0 if not (v > 0) else math.log(v / target) ** 2
    return total


def calibration_run(params: dict[str, float], scheme: str, seed: int, integrator: str) -> dict[str, Any]:
    """Fly :data:`SCENARIOS` with every hardware effect on at ``params`` (one seed) and return the oscillations of
    :data:`TARGETS`, ``completed`` and ``cost``."""
    from twisttilt.studies.realism import fly_errors, table_values

    hw = apply_params(hwm.load_hardware(), params)
    errors = {s: fly_errors(s, scheme, Effects.for_hardware("dissertation-2022"), seeds=1, integrator=integrator,
                            hardware=hw, first_seed=seed) for s in SCENARIOS}
    done = all(bool(e.completed.all()) for e in errors.values())
    values = {k: float(v[0]) for k, v in table_values(errors).items() if k in TARGETS}
    return {**values, "completed": done, "cost": cost(values) if done else 1000.0}


@dataclass(frozen=True, slots=True)
class CalibrationOutcome:
    """The study's trials (one dict each: params, values, cost), the best trial and the hardware file written."""

    trials: list[dict[str, Any]]
    best: dict[str, Any]
    path: Path


def run_calibration(out: Path, *, trials: int = 8, seed: int = 0, scheme: str = "12-input", workers: int = 2,
                    scheduler: str | None = None, integrator: str = "implicitfast") -> CalibrationOutcome:
    """Run the study (``trials`` trials, batches of ``max(workers, 1)``, sampler seeded with ``seed``), write the
    best parameters as ``out/hardware-fitted.toml`` and return the outcome."""
    import contextlib

    import optuna

    from twisttilt.errors import InputError
    from twisttilt.files import check_output_path

    check_output_path(out, error=InputError, option="--out", folder=True)  # before the trials, not after them
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    dists = {p.name: optuna.distributions.FloatDistribution(p.low, p.high, log=p.log) for p in SPACE}
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=seed))
    rows: list[dict[str, Any]] = []
    batch = max(workers, 1)

    def lost(args: tuple, exc: BaseException) -> dict:
        return {"completed": False, "cost": 1000.0, "failure": f"{type(exc).__name__}: {exc}"}

    ctx = dask_client(scheduler, workers=workers) if (scheduler or workers > 0) else contextlib.nullcontext(None)
    with ctx as client:
        while len(rows) < trials:
            asked = [study.ask(dists) for _ in range(min(batch, trials - len(rows)))]
            results = run_tasks(calibration_run, [(dict(t.params), scheme, seed, integrator) for t in asked],
                                client=client, on_error=lost)
            for t, r in zip(asked, results, strict=True):
                study.tell(t, r["cost"])
                rows.append({"number": t.number, **t.params, **r})
    best = min(rows, key=lambda r: r["cost"])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "hardware-fitted.toml"
    write_hardware(path, {p.name: best[p.name] for p in SPACE}, note=(
        f"fitted to section 6.4's oscillations ({scheme} flights: X/Y ±5 cm alone, ±10 cm superimposed, yaw ±5°/±10°) "
        f"by twisttilt calibrate, best of {trials} trials (seed {seed}), cost {best['cost']:.3g}"))
    return CalibrationOutcome(trials=rows, best=best, path=path)


def write_hardware(path: Path, params: dict[str, float], *, note: str) -> None:
    """Write the shipped hardware file with the :data:`SPACE` values ``params`` and source ``note`` in their keys
    (backlash on α and β); every other value keeps its own source."""
    text = hwm.hardware_path("dissertation-2022").read_text()
    for p in SPACE:
        keys = [p.key] + (["beta_deg"] if p.section == "backlash" else [])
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
    names = [p.name for p in SPACE] + list(TARGETS) + ["cost"]
    lines = ["| trial | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for r in rows:
        cells = [f"{r.get(n, np.nan):.3g}" if isinstance(r.get(n), float | int) else str(r.get(n)) for n in names]
        lines.append(f"| {r['number']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
