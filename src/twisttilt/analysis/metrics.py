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
