"""Figure of the loop analysis (:mod:`twisttilt.control.margins`): Bode magnitude and phase, and Nyquist, of each
axis' open loop, one row per scheme."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from twisttilt.analysis.plots import save_figure
from twisttilt.control.margins import AxisMargins, frequency_grid

AXIS_COLOURS = {"x": "C0", "y": "C1", "z": "C2", "roll": "C3", "pitch": "C4", "yaw": "C5"}
# x and y (roll and pitch) have the same loop on a symmetric vehicle: the first is drawn thick, the second thin and
# dashed on top of it, so that both stay visible where they coincide.
AXIS_STYLES = {"x": ("-", 2.8), "y": ("--", 1.1), "z": ("-", 1.5), "roll": ("-", 2.8), "pitch": ("--", 1.1),
               "yaw": ("-", 1.5)}


def open_loop_response(row: AxisMargins, *, n: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    """Return (frequencies ``(n,)`` rad/s, L(e^{jωT}) ``(n,)`` complex) of ``row``'s open loop up to Nyquist."""
    L = row.loop.open_loop
    w = frequency_grid(L, n=n)
    z = np.exp(1j * w * L.dt) if L.isdtime(strict=True) else 1j * w
    return w, np.asarray(L(z), dtype=complex).reshape(-1)


def loop_figure(rows: tuple[AxisMargins, ...], title: str = ""):
    """Return a figure: per scheme, |L| (dB) and ∠L (deg) against ω (rad/s) with each axis' crossover marked, and
    the Nyquist plot near −1 (unit circle dashed); axes with the same loop stay apart by :data:`AXIS_STYLES`."""
    import matplotlib.pyplot as plt

    schemes = list(dict.fromkeys(str(r.scheme) for r in rows))
    fig, axes = plt.subplots(len(schemes), 3, figsize=(15, 4.2 * len(schemes)), squeeze=False)
    for k, scheme in enumerate(schemes):
        mag_ax, ph_ax, ny_ax = axes[k]
        for r in (r for r in rows if str(r.scheme) == scheme):
            w, L = open_loop_response(r)
            c = AXIS_COLOURS.get(r.axis, "k")
            ls, lw = AXIS_STYLES.get(r.axis, ("-", 1.2))
            m = r.margins
            label = f"{r.axis}: PM {m.phase_margin_deg:.1f}°, σ {m.growth_rate_1_s:+.3f}/s"
            mag_ax.semilogx(w, 20 * np.log10(np.abs(L)), color=c, ls=ls, lw=lw, label=label)
            phase = np.degrees(np.unwrap(np.angle(L)))
            # the branch that puts the phase near −180° at crossover (so a margin reads off the plot)
            if np.isfinite(m.crossover_rad_s):
                p_c = np.interp(np.log(m.crossover_rad_s), np.log(w), phase)
                phase = phase - 360.0 * np.round((p_c + 180.0 - m.phase_margin_deg) / 360.0)
                mag_ax.axvline(m.crossover_rad_s, color=c, lw=0.6, ls=":")
                ph_ax.axvline(m.crossover_rad_s, color=c, lw=0.6, ls=":")
            ph_ax.semilogx(w, phase, color=c, ls=ls, lw=lw)
            ny_ax.plot(L.real, L.imag, color=c, ls=ls, lw=lw)
            ny_ax.plot(L.real, -L.imag, color=c, lw=0.6, alpha=0.4)
        mag_ax.axhline(0, color="k", lw=0.8)
        ph_ax.axhline(-180, color="k", lw=0.8)
        mag_ax.set_ylim(-60, 60)
        ph_ax.set_ylim(-450, 0)
        for ax in (mag_ax, ph_ax):
            ax.set_xlabel("ω (rad/s)")
            ax.grid(alpha=0.3, which="both")
        mag_ax.set_ylabel(f"{scheme}: |L| (dB)")
        ph_ax.set_ylabel("∠L (deg)")
        mag_ax.legend(loc="lower left", fontsize=7)
        t = np.linspace(0, 2 * np.pi, 200)
        ny_ax.plot(np.cos(t), np.sin(t), "k--", lw=0.6)
        ny_ax.plot([-1], [0], "k+", ms=10)
        ny_ax.set_xlim(-3, 1)
        ny_ax.set_ylim(-2, 2)
        ny_ax.set_aspect("equal")
        ny_ax.set_xlabel("Re L")
        ny_ax.set_ylabel("Im L")
        ny_ax.grid(alpha=0.3)
        mag_ax.set_title(f"{scheme}: open loop broken at the commanded wrench", fontsize=9)
        ny_ax.set_title("Nyquist near −1", fontsize=9)
    fig.suptitle(title or "Loop analysis about hover")
    fig.tight_layout()
    return fig


def save_loop_figure(rows: tuple[AxisMargins, ...], path: Path, title: str = "") -> Path:
    """Write :func:`loop_figure` of ``rows`` as a PNG to ``path``; return ``path``."""
    save_figure(loop_figure(rows, title), Path(path))
    return Path(path)
