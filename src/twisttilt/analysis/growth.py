"""Growth or decay rate of an oscillation from a logged signal: the slope of its log envelope over windows.

The loop analysis (:mod:`twisttilt.control.margins`) predicts the dominant closed-loop pole σ ± jω of an axis;
a flight shows it as an oscillation whose envelope grows (σ > 0) or decays (σ < 0) as e^{σt}. This measures σ
from a log, so a test can hold the prediction against the simulation (issue 13).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class EnvelopeGrowth:
    """The measured envelope: window centres ``(W,)`` s, half peak-to-peak amplitudes ``(W,)`` (the signal's
    unit) and the least-squares slope of their logarithm, ``rate_1_s`` (1/s; > 0 grows), with the doubling
    (or halving) time ``ln 2 / |rate|`` in s."""

    centres_s: np.ndarray
    amplitudes: np.ndarray
    rate_1_s: float

    @property
    def doubling_time_s(self) -> float:
        return float(np.log(2.0) / abs(self.rate_1_s)) if self.rate_1_s != 0 else float("inf")


def envelope_growth(t_s: np.ndarray, x: np.ndarray, *, start_s: float, stop_s: float | None = None,
                    window_s: float = 10.0) -> EnvelopeGrowth:
    """Return the :class:`EnvelopeGrowth` of ``x`` ``(K,)`` sampled at ``t_s`` ``(K,)`` s between ``start_s`` and
    ``stop_s`` (the end of the log when None) in successive windows of ``window_s``.

    Each window's amplitude is half its peak-to-peak range after removing the window's mean (a window should
    hold a few periods of the oscillation); the rate is the slope of ``ln amplitude`` against the window centres
    (least squares), i.e. σ of an envelope ``A e^{σt}``.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise ValueError(f"t_s and x must be 1-D of one length, got {t.shape} and {x.shape}")
    stop = float(t[-1]) if stop_s is None else float(stop_s)
    if not window_s > 0 or stop - start_s < 2 * window_s:
        raise ValueError(f"need at least two windows of {window_s} s between {start_s} and {stop} s")
    edges = np.arange(start_s, stop - window_s + 1e-9, window_s)
    centres, amps = [], []
    for a in edges:
        m = (t >= a) & (t < a + window_s)
        seg = x[m] - x[m].mean()
        centres.append(a + window_s / 2)
        amps.append(0.5 * np.ptp(seg))
    c, A = np.array(centres), np.array(amps)
    if np.any(A <= 0):
        raise ValueError("a window holds no oscillation (zero amplitude)")
    rate = float(np.polyfit(c, np.log(A), 1)[0])
    return EnvelopeGrowth(centres_s=c, amplitudes=A, rate_1_s=rate)
