"""``twisttilt realism``: how closely the multibody model's flights look like chapter 6's hardware (issue 17).

Flies the chapter 6 scenarios (hover, roll, pitch, yaw, rpy) on the multibody model with both schemes, for the
``ideal`` hardware and the ``dissertation-2022`` hardware effects (:mod:`twisttilt.models.hardware`), several seeds
at once on the batch plant (:func:`~twisttilt.sim.multibody_batch.fly_multibody_batch`), and tabulates the
quantities chapter 6 reports next to the hardware's figures (:data:`HARDWARE_FIGURES`). Optionally an ablation:
the dissertation-2022 hardware with one effect off at a time.

Every oscillation is half the peak-to-peak of the tracking error (actual − reference) after ``settle_s``; the mean
shifts are the change of the mean x (y) error between the level window before a roll (pitch) step and its hold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from twisttilt.models.effects import HARDWARE_EFFECTS, Effects
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig
from twisttilt.sim.multibody_batch import fly_multibody_batch
from twisttilt.vehicle import load_vehicle

SCENARIOS = ("hover", "roll", "pitch", "yaw", "rpy")
SCHEMES = ("6-input", "12-input")
SETTLE_S = 6.0
"""Oscillations are measured from here on: every chapter 6 scenario has climbed to its hover by then."""
# (level window, hold window) in s of the roll and pitch scenarios: level before the 8 s step, hold after its slew
_SHIFT_WINDOWS = ((6.0, 8.0), (10.0, 16.0))

ROWS = (
    ("xy_alone_cm", "X/Y oscillation alone (hover), ± cm"),
    ("xy_rpy_cm", "X/Y oscillation, roll/pitch/yaw superimposed (rpy), ± cm"),
    ("rp_alone_deg", "roll/pitch oscillation alone (roll, pitch), ± deg"),
    ("rp_rpy_deg", "roll/pitch oscillation superimposed (rpy), ± deg"),
    ("yaw_alone_deg", "yaw oscillation alone (yaw), ± deg"),
    ("yaw_rpy_deg", "yaw oscillation superimposed (rpy), ± deg"),
    ("x_shift_roll_cm", "shift of mean X while holding roll, cm"),
    ("y_shift_pitch_cm", "shift of mean Y while holding pitch, cm"),
)
HARDWARE_FIGURES = {
    "xy_alone_cm": "±5", "xy_rpy_cm": "about ±10", "rp_alone_deg": "3–4° range (±1.5–2)",
    "rp_rpy_deg": "over 10° range", "yaw_alone_deg": "±5", "yaw_rpy_deg": "±10 (12-input damps better)",
    "x_shift_roll_cm": "visible", "y_shift_pitch_cm": "visible",
}
"""What chapter 6 (sections 6.4.x) reports for the hardware, per row."""


def half_p2p(err: np.ndarray, axis: int = 0) -> np.ndarray:
    """Return half the peak-to-peak of ``err`` along ``axis`` (NaN samples ignored), same unit."""
    return 0.5 * (np.nanmax(err, axis=axis) - np.nanmin(err, axis=axis))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True, slots=True)
class ScenarioErrors:
    """The errors of one batch: ``t_s`` (K,), position error (K, n, 3) m, attitude error (K, n, 3) rad (wrapped)."""

    t_s: np.ndarray
    p_err_m: np.ndarray
    rpy_err_rad: np.ndarray
    completed: np.ndarray


GAINS = ("dissertation", "default")
"""The controllers the table can fly: ``dissertation`` (Table 5.1 with the ESC map at its nominal voltage: what the
hardware of chapter 6 flew, so the default) or ``default`` (the gains of issue 13 with supply compensation)."""


def run_config(scheme: str, effects: Effects, *, integrator: str = "RK4", hardware=None, first_seed: int = 0,
               gains: str = "dissertation") -> RunConfig:
    """Return the :class:`RunConfig` of a realism flight: multibody, ``gains`` one of :data:`GAINS`."""
    if gains not in GAINS:
        raise ValueError(f"gains must be one of {GAINS}, got {gains!r}")
    from twisttilt.control.laws import HighLevelGains

    hardware_controller = gains == "dissertation"
    return RunConfig(scheme=scheme, fidelity="multibody", effects=effects, integrator=integrator, hardware=hardware,
                     seed=first_seed, gains=HighLevelGains.table_5_1() if hardware_controller else None,
                     supply_compensation=not hardware_controller)


def fly_errors(scenario: str, scheme: str, effects: Effects, *, seeds: int, integrator: str = "RK4",
               threads: int = 0, hardware=None, first_seed: int = 0, gains: str = "dissertation") -> ScenarioErrors:
    """Fly ``seeds`` vehicles (seeds ``first_seed`` …) of ``scenario`` and return their tracking errors;
    ``hardware``: the hardware effects' parameters (None: the shipped set); ``gains``: one of :data:`GAINS`."""
    veh, scen = load_vehicle(), load_scenario(scenario)
    cfg = run_config(scheme, effects, integrator=integrator, hardware=hardware, first_seed=first_seed, gains=gains)
    r = fly_multibody_batch(veh, scen, cfg, n=seeds, threads=threads)
    ref = r.reference
    return ScenarioErrors(t_s=r.t_s, p_err_m=r.p_WB_m - ref.p_W_m[:, None],
                          rpy_err_rad=_wrap(r.rpy_rad - ref.rpy_rad[:, None]), completed=r.completed)


def table_values(errors: dict[str, ScenarioErrors]) -> dict[str, np.ndarray]:
    """Return each row's value per seed ``(n,)`` from the errors of the scenarios flown (keys among
    :data:`SCENARIOS`): every row whose scenarios are there."""
    def after(e: ScenarioErrors) -> slice:
        return slice(int(np.searchsorted(e.t_s, SETTLE_S)), None)

    def window(e: ScenarioErrors, w) -> slice:
        return slice(int(np.searchsorted(e.t_s, w[0])), int(np.searchsorted(e.t_s, w[1])))

    def shift(e: ScenarioErrors, axis: int) -> np.ndarray:
        level, hold = (np.nanmean(e.p_err_m[window(e, w), :, axis], axis=0) for w in _SHIFT_WINDOWS)
        return np.abs(hold - level) * 100

    deg = np.degrees
    rows = {
        "xy_alone_cm": (("hover",), lambda h: half_p2p(h.p_err_m[after(h), :, :2]).max(-1) * 100),
        "xy_rpy_cm": (("rpy",), lambda r: half_p2p(r.p_err_m[after(r), :, :2]).max(-1) * 100),
        "rp_alone_deg": (("roll", "pitch"), lambda ro, pi: np.maximum(
            deg(half_p2p(ro.rpy_err_rad[after(ro), :, 0])), deg(half_p2p(pi.rpy_err_rad[after(pi), :, 1])))),
        "rp_rpy_deg": (("rpy",), lambda r: deg(half_p2p(r.rpy_err_rad[after(r), :, :2])).max(-1)),
        "yaw_alone_deg": (("yaw",), lambda y: deg(half_p2p(y.rpy_err_rad[after(y), :, 2]))),
        "yaw_rpy_deg": (("rpy",), lambda r: deg(half_p2p(r.rpy_err_rad[after(r), :, 2]))),
        "x_shift_roll_cm": (("roll",), lambda ro: shift(ro, 0)),
        "y_shift_pitch_cm": (("pitch",), lambda pi: shift(pi, 1)),
    }
    # the rows whose scenarios were flown
    return {k: f(*(errors[s] for s in need)) for k, (need, f) in rows.items() if all(s in errors for s in need)}


def measure(effects: Effects, scheme: str, *, seeds: int, integrator: str = "RK4", scenarios=SCENARIOS,
            threads: int = 0, hardware=None, gains: str = "dissertation",
            ) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Return (each row's per-seed values, each scenario's count of completed runs) for one effects set and scheme."""
    errors = {s: fly_errors(s, scheme, effects, seeds=seeds, integrator=integrator, threads=threads,
                            hardware=hardware, gains=gains) for s in scenarios}
    return table_values(errors), {s: int(e.completed.sum()) for s, e in errors.items()}


def columns(*, seeds: int = 1, schemes: Sequence[str] = SCHEMES, ablate: bool = False, integrator: str = "RK4",
            threads: int = 0, progress=None, hardware=None, label: str = "dissertation-2022",
            gains: str = "dissertation") -> dict[str, tuple[dict[str, np.ndarray], dict[str, int]]]:
    """Return the table's columns, keyed ``"<hardware or ablation> <scheme>"``: ideal, dissertation-2022 and, with
    ``ablate``, dissertation-2022 without each hardware effect in turn; ``hardware``: the hardware parameters
    (None: the shipped dissertation-2022 set), whose columns are headed ``label``."""
    on = Effects.for_hardware("dissertation-2022")
    sets = {"ideal": Effects.for_hardware("ideal"), label: on}
    if ablate:
        for name in HARDWARE_EFFECTS:
            sets[f"-{name}"] = replace(on, **{name: False})
    out = {}
    for label, eff in sets.items():
        for scheme in schemes:
            if progress:
                progress(f"{label} {scheme}")
            out[f"{label} {scheme}"] = measure(eff, scheme, seeds=seeds, integrator=integrator, threads=threads,
                                               hardware=hardware, gains=gains)
    return out


def format_table(cols: dict[str, tuple[dict[str, np.ndarray], dict[str, int]]]) -> str:
    """Return the realism table as Markdown: one row per quantity, the hardware's figure, then a column per run set
    (mean over seeds, and the range when there are several)."""
    head = ["quantity", "chapter 6 (hardware)", *cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, label in ROWS:
        cells = [label, HARDWARE_FIGURES[key]]
        for values, _ in cols.values():
            v = values[key]
            cells.append(f"{np.nanmean(v):.2f}" + (f" ({np.nanmin(v):.2f}–{np.nanmax(v):.2f})" if v.size > 1 else ""))
        lines.append("| " + " | ".join(cells) + " |")
    done = ["completed runs", ""] + [", ".join(f"{s} {c}" for s, c in counts.items()) for _, counts in cols.values()]
    lines.append("| " + " | ".join(done) + " |")
    return "\n".join(lines)
