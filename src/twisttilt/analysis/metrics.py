"""Tracking metrics of a run log: RMS and maximum error per degree of freedom."""

from __future__ import annotations

import numpy as np
import pandas as pd

from twisttilt.rotations import wrap_angle

POSITION_AXES = ("x", "y", "z")
ATTITUDE_AXES = ("roll", "pitch", "yaw")
METRIC_KEYS = ("x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg")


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
    """Return ``{"rms_error": {key: value}, "max_error": {key: value}}`` over the whole log."""
    err = tracking_errors(frame)
    if len(err) == 0:
        nan = dict.fromkeys(METRIC_KEYS, float("nan"))
        return {"rms_error": nan, "max_error": dict(nan)}
    return {
        "rms_error": {k: float(np.sqrt(np.mean(err[k].to_numpy() ** 2))) for k in METRIC_KEYS},
        "max_error": {k: float(np.max(np.abs(err[k].to_numpy()))) for k in METRIC_KEYS},
    }


def joint_tracking_metrics(frame: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Return RMS and maximum joint tracking errors in degrees of a bench log (``<joint>_ref_rad_1`` columns)."""
    joints = [c.removesuffix("_ref_rad_1") for c in frame.columns if c.endswith("_ref_rad_1")]
    err = {j: np.degrees(frame[f"{j}_rad_1"].to_numpy() - frame[f"{j}_ref_rad_1"].to_numpy()) for j in joints}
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
