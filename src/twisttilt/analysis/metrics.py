"""Tracking metrics of a run log: per degree of freedom, over the whole run and per scenario phase.

Attitude is judged on SO(3): the geodesic error e = log(R_refᵀ R) (a rotation vector in the body axes of the
reference), whose length |e| is the angle between the two attitudes and whose components say about which body
axis the vehicle is off (:func:`attitude_errors`); unlike differences of Euler angles it does not fold past 90°
of pitch. The Euler differences stay for the chapter 6 tables.

Whole run: RMS and maximum error (:func:`tracking_metrics`). Per phase (:func:`scenario_phases`,
:func:`phase_metrics`): RMS, maximum, mean offset, settling time and oscillation range; :func:`run_metrics`
puts both into the ``metrics.json`` layout; :func:`first_contact` reads an enclosure contact from a failure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from twisttilt.models.signals import Failure, FailureKind
from twisttilt.rotations import euler_zyx2mat, mat2quat_wxyz, quat_wxyz2mat, so3_log, wrap_angle
from twisttilt.sim.logschema import LogSchema, quaternion_columns

POSITION_AXES = ("x", "y", "z")
ATTITUDE_AXES = ("roll", "pitch", "yaw")
METRIC_KEYS = ("x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg")
GEODESIC_KEYS = ("position_m", "attitude_deg", "attitude_x_deg", "attitude_y_deg", "attitude_z_deg")
"""Whole-run keys beside :data:`METRIC_KEYS`: |p − p_ref| (m), the geodesic angle |log(R_refᵀR)| and its body-axis
components (degrees)."""
LIFTOFF_RISE_M = 0.05  # assumed: lift-off is the first sample 5 cm above the start height (a platform takeoff)


@dataclass(frozen=True, slots=True)
class Shown:
    """How a report shows one metric: ``label`` and ``unit`` in the table, ``scale`` × the stored value.

    ``si_unit`` is the unit the value is stored in (metrics.json); ``missing`` is what a cell says where the value
    is None (undefined for that run, e.g. a channel that never settled)."""

    label: str
    unit: str
    scale: float
    si_unit: str
    missing: str = "n/a"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"Shown {self.label!r}: scale must be finite and > 0, got {self.scale!r}")


_CM = 100.0  # m → cm
KEY_UNITS: dict[str, Shown] = {
    **{f"{a}_m": Shown(a, "cm", _CM, "m") for a in POSITION_AXES},
    **{f"{a}_deg": Shown(a, "deg", 1.0, "deg") for a in ATTITUDE_AXES},
    "position_m": Shown("|p − p_ref|", "cm", _CM, "m"),
    "attitude_deg": Shown("attitude |e| (geodesic)", "deg", 1.0, "deg"),
    **{f"attitude_{a}_deg": Shown(f"attitude e_{a} (body)", "deg", 1.0, "deg") for a in POSITION_AXES},
    "alpha_deg": Shown("alpha", "deg", 1.0, "deg"),
    "beta_deg": Shown("beta", "deg", 1.0, "deg"),
}
"""Metric key → how it is shown, for the blocks keyed by degree of freedom (``rms_error``, ``max_error``,
``mean_offset``, ``oscillation_range``; :data:`METRIC_KEYS`, :data:`GEODESIC_KEYS` and the bench joints)."""


@dataclass(frozen=True, slots=True)
class Block:
    """A metric block of metrics.json: its title and, where every key of it has the same unit (a time), that unit;
    otherwise (None) each key's own unit from :data:`KEY_UNITS`."""

    title: str
    unit: Shown | None = None


METRIC_BLOCKS: dict[str, Block] = {
    "rms_error": Block("RMS error"),
    "max_error": Block("Maximum error"),
    "mean_offset": Block("Mean offset (actual − reference)"),
    "oscillation_range": Block("Oscillation range (peak-to-peak over the steady window)"),
    "settling_time_s": Block("Settling time", Shown("", "s", 1.0, "s", "did not settle")),
    "steady_from_s": Block("Steady window starts (after the phase start)", Shown("", "s", 1.0, "s", "never steady")),
}
"""Block name → how a report shows it; the blocks of :func:`run_metrics` and :func:`phase_metrics` that are
results (their other entries — ``settle_band``, ``tracking.bounds``, a phase's ``band`` and times — are the
configuration the results were judged with)."""
CONFIG_BLOCKS = ("settle_band", "band", "bounds")
"""Names of the number blocks of metrics.json that are configuration, not results (the settling band, a phase's
band half-widths, the tracking bounds)."""


def shown(block: str, key: str) -> Shown:
    """Return how metric ``key`` of ``block`` is shown: the block's unit (a time), else the key's; a key in neither
    table is shown as stored, labelled with its key and the unit "as stored"."""
    b = METRIC_BLOCKS.get(block)
    if b is not None and b.unit is not None:
        base = KEY_UNITS.get(key)
        return Shown(base.label if base else key, b.unit.unit, b.unit.scale, b.unit.si_unit, b.unit.missing)
    return KEY_UNITS.get(key) or Shown(key, "as stored", 1.0, "")


def attitude_matrices(frame: pd.DataFrame, *, ref: bool = False) -> np.ndarray:
    """Return the true (or reference) attitudes R_WB ``(K, 3, 3)`` of a flight log: from its quaternion columns,
    or from its Z-Y-X Euler columns in a log written before it had them."""
    cols = quaternion_columns(ref=ref)
    if all(c in frame.columns for c in cols):
        q = frame[list(cols)].to_numpy(dtype=float)
        return quat_wxyz2mat(q / np.linalg.norm(q, axis=-1, keepdims=True))
    tail = "_ref_rad" if ref else "_rad"
    return euler_zyx2mat(frame[[f"{a}{tail}" for a in ATTITUDE_AXES]].to_numpy(dtype=float))


def attitude_errors(frame: pd.DataFrame) -> pd.DataFrame:
    """Return per-tick geodesic attitude errors in degrees: ``attitude_deg`` = |e| ∈ [0, 180] and
    ``attitude_x_deg, attitude_y_deg, attitude_z_deg``, the components of e = log(R_refᵀR) in the reference's
    body axes (so that R = R_ref exp([e]×)); plus ``position_m`` = |p − p_ref| in m."""
    e = np.degrees(so3_log(np.swapaxes(attitude_matrices(frame, ref=True), -1, -2) @ attitude_matrices(frame)))
    d = np.stack([frame[f"{a}_m"].to_numpy(dtype=float) - frame[f"{a}_ref_m"].to_numpy(dtype=float)
                  for a in POSITION_AXES], -1)
    return pd.DataFrame({"position_m": np.sqrt((d * d).sum(-1)), "attitude_deg": np.sqrt((e * e).sum(-1)),
                         "attitude_x_deg": e[:, 0], "attitude_y_deg": e[:, 1], "attitude_z_deg": e[:, 2]},
                        index=frame.index)


def liftoff_time(frame: pd.DataFrame) -> float | None:
    """Return the first time (s) the true height is :data:`LIFTOFF_RISE_M` above its first sample, or None."""
    z = frame["z_m"].to_numpy(dtype=float)
    if len(z) == 0:
        return None
    up = np.flatnonzero(z >= z[0] + LIFTOFF_RISE_M)
    return float(frame["time_s"].to_numpy()[up[0]]) if up.size else None


def geodesic_metrics(frame: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Return ``{"rms_error": {key: value}, "max_error": {key: value}}`` of :data:`GEODESIC_KEYS` over ``frame``
    (max of the absolute value for the signed components); NaN for an empty log."""
    if len(frame) == 0:
        nan = dict.fromkeys(GEODESIC_KEYS, float("nan"))
        return {"rms_error": nan, "max_error": dict(nan)}
    err = attitude_errors(frame)
    return {
        "rms_error": {k: float(np.sqrt(np.mean(err[k].to_numpy() ** 2))) for k in GEODESIC_KEYS},
        "max_error": {k: float(np.max(np.abs(err[k].to_numpy()))) for k in GEODESIC_KEYS},
    }


def tracking_held(frame: pd.DataFrame, bounds) -> dict:
    """Return ``{"held", "longest_beyond_s", "bounds"}``: whether the log's geodesic attitude error and position
    error never stayed beyond ``bounds`` (:class:`~twisttilt.scenarios.TrackingBounds`) for ``hold_s`` or more, the
    longest stretch (s) they did, and the bounds with their sources (the loop's own check, read back from the
    log)."""
    err = attitude_errors(frame)
    beyond = ((err["attitude_deg"].to_numpy() > math.degrees(bounds.attitude_rad))
              | (err["position_m"].to_numpy() > bounds.position_m))
    t = frame["time_s"].to_numpy(dtype=float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    longest = run = 0
    for b in beyond:
        run = run + 1 if b else 0
        longest = max(longest, run)
    longest_s = longest * dt
    return {"held": bool(longest_s < bounds.hold_s - 1e-9), "longest_beyond_s": longest_s,
            "bounds": bounds.to_dict()}


def tracking_errors(frame: pd.DataFrame) -> pd.DataFrame:
    """Return per-tick errors (actual − reference): ``x_m, y_m, z_m`` in m and ``roll_deg …`` in degrees.

    Attitude errors are differences of Z-Y-X Euler angles wrapped to ±180°, the quantity plotted in
    chapter 6.
    """
    out = {f"{a}_m": frame[f"{a}_m"] - frame[f"{a}_ref_m"] for a in POSITION_AXES}
    for a in ATTITUDE_AXES:
        out[f"{a}_deg"] = np.degrees(wrap_angle(frame[f"{a}_rad"].to_numpy() - frame[f"{a}_ref_rad"].to_numpy()))
    return pd.DataFrame(out, index=frame.index)


def tracking_metrics(frame: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Return ``{"rms_error": {key: value}, "max_error": {key: value}}`` over the whole log: the Euler keys
    :data:`METRIC_KEYS`, then the geodesic ones :data:`GEODESIC_KEYS` (:func:`geodesic_metrics`)."""
    err = tracking_errors(frame)
    geo = geodesic_metrics(frame)
    if len(err) == 0:
        nan = dict.fromkeys(METRIC_KEYS, float("nan"))
        return {"rms_error": nan | geo["rms_error"], "max_error": dict(nan) | geo["max_error"]}
    return {
        "rms_error": {k: float(np.sqrt(np.mean(err[k].to_numpy() ** 2))) for k in METRIC_KEYS} | geo["rms_error"],
        "max_error": {k: float(np.max(np.abs(err[k].to_numpy()))) for k in METRIC_KEYS} | geo["max_error"],
    }


def joint_tracking_metrics(frame: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Return RMS and maximum joint tracking errors in degrees of a bench log (arm 1's joints against their
    references, :meth:`~twisttilt.sim.logschema.LogSchema.bench_columns`)."""
    schema = LogSchema.from_columns(frame.columns)
    joints = [j for j in schema.joints(1) if schema.joint_column(1, j, ref=True) in frame.columns]
    err = {j: np.degrees(frame[schema.joint_column(1, j)].to_numpy()
                         - frame[schema.joint_column(1, j, ref=True)].to_numpy()) for j in joints}
    return {
        "rms_error": {f"{j}_deg": float(np.sqrt(np.mean(e**2))) for j, e in err.items()},
        "max_error": {f"{j}_deg": float(np.max(np.abs(e))) for j, e in err.items()},
    }


def step_response(t_s: np.ndarray, y: np.ndarray, *, t_step_s: float, y0: float, y1: float,
                  t_end_s: float | None = None) -> dict[str, float]:
    """Return 10–90 % rise time (s), overshoot (% of the step) and final error of a step from y0 to y1 at t_step_s.

    Only samples in ``[t_step_s, t_end_s)`` are used; the final error is the mean over the last 10 % of them.
    """
    t_s, y = np.asarray(t_s), np.asarray(y)
    sel = (t_s >= t_step_s) & (t_s < (t_end_s if t_end_s is not None else np.inf))
    tt, yy = t_s[sel], (y[sel] - y0) / (y1 - y0)
    if len(tt) < 3:
        raise ValueError("a step response needs at least 3 samples after the step")

    def first_crossing(level: float) -> float:
        idx = np.flatnonzero(yy >= level)
        return float(tt[idx[0]]) if idx.size else float("nan")

    tail = yy[-max(1, len(yy) // 10):]
    return {
        "rise_time_s": first_crossing(0.9) - first_crossing(0.1),
        "overshoot_pct": float(max(0.0, (yy.max() - 1.0) * 100.0)),
        "final_error": float(np.mean(tail) - 1.0) * (y1 - y0),
    }


# ---------------------------------------------------------------------------------------------------------------------
# Per-phase metrics (chapter 6): phases of a scenario, settling, oscillation, offsets, first enclosure contact.
# ---------------------------------------------------------------------------------------------------------------------

_CHANNELS = ("x", "y", "z", "roll", "pitch", "yaw")  # the order of Setpoint.mask / Setpoint.target (scenarios)
_TIME_EPS_S = 1e-9  # setpoint times vs sample times: the reference generator starts a target at ceil(t/dt − 1e-9)
_REST_TOL = 1e-9  # SI: a reference closer than this to its final value in a phase is "at rest"


@dataclass(frozen=True, slots=True)
class SettleBand:
    """The band an error must stay inside to count as settled: ``max(relative·|step|, floor)`` per channel.

    ``step`` is the change of that channel's target at the start of the phase (0 for a channel that does not
    move, whose band is then the floor alone). Positions in m, attitudes in degrees.

    The error must then stay inside to the end of the phase, for at least ``min_dwell_s``: otherwise an error that
    oscillates through zero would "settle" at its last zero crossing before the phase ends. An error inside the
    band from the phase's first sample is settled at once, however short the phase.
    """

    relative: float = 0.05
    floor_m: float = 0.01
    floor_deg: float = 0.5
    min_dwell_s: float = 1.0  # a settled stretch must last this long (unless it is the whole phase)

    def width(self, key: str, step: float) -> float:
        """Return the half-width of the band of metric ``key`` (``x_m`` … ``yaw_deg``) for a step in its units."""
        floor = self.floor_m if key.endswith("_m") else self.floor_deg
        return max(self.relative * abs(step), floor)

    def to_dict(self) -> dict[str, float]:
        return {"relative": self.relative, "floor_m": self.floor_m, "floor_deg": self.floor_deg,
                "min_dwell_s": self.min_dwell_s}


@dataclass(frozen=True, slots=True)
class Phase:
    """One phase of a scenario: from one setpoint time to the next (see :func:`scenario_phases`).

    ``channels`` are the channels (``"x"`` … ``"yaw"``) whose target changes at ``t_start_s``; ``step`` is that
    change and ``target`` the targets held during the phase, both ``(6,)`` in SI (m, rad) in channel order.
    """

    index: int
    name: str
    t_start_s: float
    t_end_s: float
    channels: tuple[str, ...]
    step: tuple[float, ...]
    target: tuple[float, ...]

    def step_in_metric_units(self, key: str) -> float:
        """Return the step of metric ``key`` (``x_m`` … ``yaw_deg``) in m or degrees."""
        s = self.step[METRIC_KEYS.index(key)]
        return s if key.endswith("_m") else math.degrees(s)

    def in_metric_units(self, key: str) -> float:
        """Return the target of metric ``key`` (``x_m`` … ``yaw_deg``) held in this phase, in m or degrees."""
        v = self.target[METRIC_KEYS.index(key)]
        return v if key.endswith("_m") else math.degrees(v)


def _fmt(value: float, angle: bool) -> str:
    v = float(round(math.degrees(value) if angle else value, 6)) + 0.0  # + 0.0: no "-0.0"
    return f"{v!r}°" if angle else repr(v)


def scenario_phases(scenario) -> list[Phase]:
    """Return the phases of ``scenario``: the run split at its setpoint times.

    Rule: the boundaries are 0, every distinct setpoint time below ``duration_s`` (setpoints with the same
    ``t_s`` make one phase) and ``duration_s``; a phase runs from one boundary to the next. The phase before
    the first setpoint is ``"0: start"`` (absent when the first setpoint is at t = 0). Every other phase is named
    after what its setpoints command, ``"<index>: <channels> → (<values>)"``, positions in m and attitudes in
    degrees (e.g. ``"1: x,y,z → (0.5, 0.5, 1.0)"``, ``"2: yaw → (45.0°)"``). ``Phase.channels`` lists only the
    commanded channels whose target actually changes (re-commanding the current value moves nothing).
    """
    current = np.array(scenario.initial, dtype=float)
    groups: list[tuple[float, list]] = []
    for sp in scenario.setpoints:
        if sp.t_s >= scenario.duration_s - _TIME_EPS_S:
            continue  # a setpoint at the very end starts an empty phase
        if groups and abs(sp.t_s - groups[-1][0]) <= _TIME_EPS_S:
            groups[-1][1].append(sp)
        else:
            groups.append((float(sp.t_s), [sp]))

    phases: list[Phase] = []
    if not groups or groups[0][0] > _TIME_EPS_S:
        t_end = groups[0][0] if groups else float(scenario.duration_s)
        phases.append(Phase(0, "0: start", 0.0, t_end, (), (0.0,) * 6, tuple(float(v) for v in current)))
    for g, (t_s, sps) in enumerate(groups):
        before = current.copy()
        commanded = np.zeros(6, dtype=bool)
        for sp in sps:
            mask = np.asarray(sp.mask, dtype=bool)
            current = np.where(mask, np.asarray(sp.target, dtype=float), current)
            commanded |= mask
        step = current - before
        moving = tuple(c for i, c in enumerate(_CHANNELS) if commanded[i] and abs(step[i]) > 1e-12)
        idx = np.flatnonzero(commanded)
        values = ", ".join(_fmt(current[i], angle=i >= 3) for i in idx)
        index = len(phases)
        name = f"{index}: {','.join(_CHANNELS[i] for i in idx)} → ({values})" if idx.size else f"{index}:"
        so3 = [_so3_label(sp) for sp in sps if getattr(sp, "on_so3", False)]
        if so3:
            name = f"{name}{'; ' if idx.size else ' '}{'; '.join(so3)}"
        t_end = groups[g + 1][0] if g + 1 < len(groups) else float(scenario.duration_s)
        phases.append(Phase(index, name, t_s, t_end, moving, tuple(float(v) for v in step),
                            tuple(float(v) for v in current)))
    return phases


def _so3_label(sp) -> str:
    """Return how a phase name shows a setpoint's SO(3) attitude: ``attitude → q(w, x, y, z)`` or ``turn 360.0° about
    (0.0, 1.0, 0.0)_B``."""
    if sp.rotate_B_rad is not None:
        v = np.asarray(sp.rotate_B_rad, dtype=float)
        angle = float(np.linalg.norm(v))
        axis = ", ".join(repr(float(round(a, 6)) + 0.0) for a in v / angle)
        return f"turn {_fmt(angle, angle=True)} about ({axis})_B"
    q = mat2quat_wxyz(np.asarray(sp.R_WB, dtype=float).reshape(3, 3))
    return "attitude → q(" + ", ".join(repr(float(round(c, 6)) + 0.0) for c in q) + ")"


def _phase_rows(t: np.ndarray, phase: Phase, last: bool) -> np.ndarray:
    """Return the boolean rows of the samples in ``[t_start_s, t_end_s)`` (the last phase keeps ``t_end_s``)."""
    sel = t >= phase.t_start_s - _TIME_EPS_S
    return sel & ((t <= phase.t_end_s + _TIME_EPS_S) if last else (t < phase.t_end_s - _TIME_EPS_S))


def _reference_in_metric_units(frame: pd.DataFrame) -> dict[str, np.ndarray]:
    out = {f"{a}_m": frame[f"{a}_ref_m"].to_numpy(dtype=float) for a in POSITION_AXES}
    out |= {f"{a}_deg": np.degrees(frame[f"{a}_ref_rad"].to_numpy(dtype=float)) for a in ATTITUDE_AXES}
    return out


def _settle_index(t: np.ndarray, e: np.ndarray, band: float, min_dwell_s: float) -> int | None:
    """Return the first index from which ``|e|`` stays inside ``band`` to the end, for at least ``min_dwell_s``
    (unless from the first sample on), or None."""
    outside = np.flatnonzero(~(np.abs(e) <= band))  # NaN counts as outside
    if outside.size == 0:
        return 0
    i = int(outside[-1]) + 1
    if i == len(e) or t[-1] - t[i] < min_dwell_s - _TIME_EPS_S:
        return None
    return i


def _rest_index(ref: np.ndarray, target: float) -> int | None:
    """Return the first index from which the reference stays at the phase's target, or None if it never gets there."""
    away = np.flatnonzero(~(np.abs(ref - target) <= _REST_TOL * max(1.0, abs(target))))
    if away.size == 0:
        return 0
    i = int(away[-1]) + 1
    return None if i == len(ref) else i


def _channel_metrics(t: np.ndarray, e: np.ndarray, ref: np.ndarray, target: float, t_start_s: float, band: float,
                     min_dwell_s: float) -> dict:
    nan = float("nan")
    if e.size == 0:
        return dict.fromkeys(("rms", "max_abs", "mean_offset", "settling_time_s", "oscillation_range",
                              "steady_from_s"), nan)
    i_settle = _settle_index(t, e, band, min_dwell_s)
    i_steady = i_settle if i_settle is not None else _rest_index(ref, target)
    tail = e[i_steady:] if i_steady is not None else e[:0]
    return {
        "rms": float(np.sqrt(np.mean(e**2))),
        "max_abs": float(np.max(np.abs(e))),
        "mean_offset": float(np.mean(e)),
        "settling_time_s": float(t[i_settle] - t_start_s) if i_settle is not None else nan,
        "oscillation_range": float(np.max(tail) - np.min(tail)) if tail.size else nan,
        "steady_from_s": float(t[i_steady] - t_start_s) if tail.size else nan,
    }


_PHASE_BLOCKS = {  # metrics.json block name → per-channel metric
    "rms_error": "rms", "max_error": "max_abs", "mean_offset": "mean_offset", "settling_time_s": "settling_time_s",
    "oscillation_range": "oscillation_range", "steady_from_s": "steady_from_s",
}


def phase_metrics(frame: pd.DataFrame, phases: list[Phase], *, settle_band: SettleBand | None = None) -> dict:
    """Return ``{phase name: block}`` of per-DOF metrics of each phase, in phase order.

    Errors are actual − reference (:func:`tracking_errors`: ``x_m, y_m, z_m`` in m, ``roll_deg … yaw_deg`` in
    degrees, attitude wrapped to ±180°), over the samples with ``t_start_s ≤ time_s < t_end_s`` (the last phase
    includes its end). Each block holds ``name, index, t_start_s, t_end_s, channels, n_samples, band``
    (the band half-width per key) and, keyed ``x_m … yaw_deg``:

    - ``rms_error``, ``max_error``: RMS and maximum of |error|;
    - ``mean_offset``: the mean error (the biases of section 6.4.1);
    - ``settling_time_s``: time from ``t_start_s`` to the first sample from which |error| stays inside the band
      ``settle_band.width`` (5 % of the step in that channel, at least 1 cm / 0.5°) to the end of the phase,
      and for at least ``settle_band.min_dwell_s`` (1 s) unless from the phase's first sample; NaN otherwise;
    - ``oscillation_range``: peak-to-peak (max − min) of the error over the *steady window*, which starts at the
      settling point when the channel settles, and otherwise where the channel's reference reaches the phase's
      target for good (the end of its slew ramp). A persistent oscillation wider than the band (the ±5° of
      section 6.4.4) thus still gets a range (10° there: the range is peak-to-peak, the dissertation quotes half
      of it) instead of being capped by the band; NaN if the window is empty (no samples, or the log ends before
      the reference reaches its target);
    - ``steady_from_s``: where the steady window starts, after ``t_start_s``.

    Values are Python floats and NaN where undefined; :func:`json_safe` turns them into valid JSON.
    """
    band_spec = settle_band or SettleBand()
    t = frame["time_s"].to_numpy(dtype=float)
    err = tracking_errors(frame)
    ref = _reference_in_metric_units(frame)
    out: dict[str, dict] = {}
    for n, phase in enumerate(phases):
        rows = _phase_rows(t, phase, last=n == len(phases) - 1)
        widths = {k: band_spec.width(k, phase.step_in_metric_units(k)) for k in METRIC_KEYS}
        per_key = {
            k: _channel_metrics(t[rows], err[k].to_numpy(dtype=float)[rows], ref[k][rows], phase.in_metric_units(k),
                                phase.t_start_s, widths[k], band_spec.min_dwell_s)
            for k in METRIC_KEYS
        }
        block: dict = {
            "name": phase.name, "index": phase.index, "t_start_s": phase.t_start_s, "t_end_s": phase.t_end_s,
            "channels": list(phase.channels), "n_samples": int(np.count_nonzero(rows)), "band": widths,
        }
        for block_name, metric in _PHASE_BLOCKS.items():
            block[block_name] = {k: per_key[k][metric] for k in METRIC_KEYS}
        out[phase.name] = block
    return out


def run_metrics(frame: pd.DataFrame, scenario, *, failure: Failure | None = None,
                settle_band: SettleBand | None = None) -> dict:
    """Return the whole-run metrics block of ``metrics.json``, JSON-safe (None where a value is undefined).

    Layout (every block keyed ``x_m, y_m, z_m, roll_deg, pitch_deg, yaw_deg``; m and degrees)::

        {"rms_error": {...}, "max_error": {...},        # whole log (tracking_metrics, issue 2 layout)
         "mean_offset": {...},                          # mean error over the whole log
         "oscillation_range": {...},                    # largest steady peak-to-peak of any phase
         "settling_time_s": {...},                      # longest settling time of any phase; None if a phase
                                                        #   with samples never settled in that channel
         "settle_band": {"relative": 0.05, "floor_m": 0.01, "floor_deg": 0.5, "min_dwell_s": 1.0},
         "first_contact": {"time_s": 17.66, "axis": "x+"} | None,   # from ``failure`` (see first_contact)
         "tracking_held": true,                         # the run reached its end and its errors never stayed
                                                        #   beyond the scenario's bounds for their hold time
         "tracking": {"longest_beyond_s", "bounds": {attitude_deg, position_m, hold_s, distance_m, sources}},
         "after_liftoff": {"t_s", "rise_m", "rms_error": {...}, "max_error": {...}},  # GEODESIC_KEYS from
                                                        #   lift-off (liftoff_time) on
         "phases": [phase block, ...]}                  # phase_metrics, in phase order

    NaN (e.g. a phase the run never reached) becomes None, since ``json.dumps(nan)`` writes ``NaN``, which is
    not JSON; ``json.dumps(run_metrics(...), allow_nan=False)`` therefore always works.
    """
    band = settle_band or SettleBand()
    phases = list(phase_metrics(frame, scenario_phases(scenario), settle_band=band).values())
    err = tracking_errors(frame)
    doc: dict = dict(tracking_metrics(frame))
    doc["mean_offset"] = {k: float(np.mean(err[k].to_numpy(dtype=float))) if len(err) else float("nan")
                          for k in METRIC_KEYS}
    reached = [p for p in phases if p["n_samples"] > 0]
    osc, settle = {}, {}
    for k in METRIC_KEYS:
        ranges = [p["oscillation_range"][k] for p in reached if np.isfinite(p["oscillation_range"][k])]
        osc[k] = max(ranges) if ranges else float("nan")
        times = [p["settling_time_s"][k] for p in reached]
        settle[k] = max(times) if times and all(np.isfinite(times)) else float("nan")
    doc["oscillation_range"] = osc
    doc["settling_time_s"] = settle
    doc["settle_band"] = band.to_dict()
    doc["first_contact"] = first_contact(failure)
    held = tracking_held(frame, scenario.tracking_bounds)
    held["held"] = held["held"] and failure is None
    doc["tracking_held"] = held.pop("held")
    doc["tracking"] = held
    t_up = liftoff_time(frame)
    after = frame[frame["time_s"] >= t_up] if t_up is not None else frame.iloc[:0]
    doc["after_liftoff"] = {"t_s": t_up, "rise_m": LIFTOFF_RISE_M} | geodesic_metrics(after)
    doc["phases"] = phases
    return json_safe(doc)


def first_contact(failure: Failure | None) -> dict[str, float | str] | None:
    """Return ``{"time_s", "axis"}`` of a run's enclosure contact (axis ``x+, x-, y+, y-, z``), else None.

    Read from the :class:`~twisttilt.models.signals.Failure`'s fields; any other failure (divergence, silent
    sensors) or None gives None. The time is rounded to the 0.01 s of the failure's message, as metrics.json has
    always reported it.
    """
    if failure is None or failure.kind is not FailureKind.ENCLOSURE_CONTACT:
        return None
    return {"time_s": float(f"{failure.t_s:.2f}"), "axis": failure.detail}


def json_safe(obj):
    """Return ``obj`` with NaN/±inf floats as None, NumPy scalars and arrays as Python values, tuples as lists.

    ``json.dumps`` writes NaN as the bare token ``NaN``, which strict JSON readers reject; None becomes ``null``.
    """
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [json_safe(v) for v in obj.tolist()]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
