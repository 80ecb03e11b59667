"""Figures of a run in the layout of chapter 6: tracking (Fig. 6.3) and the 12 actuators (Fig. 6.4)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: figures are files

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from twisttilt.files import write_atomic
from twisttilt.sim.logschema import LogSchema


def save_figure(fig, path: Path) -> None:
    """Write matplotlib figure ``fig`` as a 110 dpi PNG to ``path`` (atomically) and close it."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(Path(path), buf.getvalue())


# Colours and line styles shared by every figure: the measured / simulated trace solid and thick, what it is
# asked to follow thin and dashed on top of it in a contrasting colour, so that both stay visible where they agree.
ACTUAL = {"color": "tab:blue", "lw": 2.2, "zorder": 2}
COMMAND = {"color": "tab:red", "lw": 0.9, "ls": "--", "zorder": 3}
REFERENCE = {"color": "k", "lw": 0.9, "ls": "--", "zorder": 4}
# A noisy command (the rotor speeds, computed from noisy feedback) would bury the actual trace under its dashes: it
# is drawn thin and solid *under* the actual one, so that its noise sticks out on both sides of it.
NOISY_COMMAND = {"color": "tab:red", "lw": 0.7, "alpha": 0.9, "zorder": 1}
NOISY_ACTUAL = {"color": "tab:blue", "lw": 1.4, "zorder": 2}
SPIN_UP_SHADE = {"color": "0.85", "zorder": 0}


def tracking_figure(frames: dict[str, pd.DataFrame], title: str = ""):
    """Return a figure: x, y, z (cm, the unit of the terminal summary and the reports) on the left, roll, pitch, yaw
    (deg) on the right; the reference thin, dashed, black and on top; and a last row of errors that do not fold:
    |p − p_ref| (cm) and the geodesic attitude error |log(R_refᵀR)| (deg).

    ``frames`` maps a label (e.g. the scheme) to a log frame; several runs overlay on the same axes. The Euler
    angles are a display only, unwrapped along time (a 360° flip climbs to 360° instead of jumping at ±180°); with
    one run the error panel also shows the body-axis components of the geodesic error.
    """
    from twisttilt.analysis.metrics import attitude_errors

    fig, axes = plt.subplots(4, 2, figsize=(12, 10), sharex=True)
    first = next(iter(frames.values()))
    widths = np.linspace(2.4, 1.2, max(2, len(frames)))
    for row, name in enumerate(("x", "y", "z")):
        ax = axes[row, 0]
        ax.plot(first["time_s"], 100.0 * first[f"{name}_ref_m"], label="reference", **REFERENCE)
        for k, (label, f) in enumerate(frames.items()):
            ax.plot(f["time_s"], 100.0 * f[f"{name}_m"], lw=widths[k], label=label)
        ax.set_ylabel(f"{name} (cm)")
    for row, name in enumerate(("roll", "pitch", "yaw")):
        ax = axes[row, 1]
        ax.plot(first["time_s"], np.degrees(np.unwrap(first[f"{name}_ref_rad"].to_numpy(dtype=float))),
                label="reference", **REFERENCE)
        for k, (label, f) in enumerate(frames.items()):
            ax.plot(f["time_s"], np.degrees(np.unwrap(f[f"{name}_rad"].to_numpy(dtype=float))), lw=widths[k],
                    label=label)
        ax.set_ylabel(f"{name} (deg, unwrapped)")
    ax_p, ax_a = axes[3, 0], axes[3, 1]
    for k, (label, f) in enumerate(frames.items()):
        err = attitude_errors(f)
        ax_p.plot(f["time_s"], 100.0 * err["position_m"], lw=widths[k] * 0.7, label=label)
        ax_a.plot(f["time_s"], err["attitude_deg"], lw=widths[k] * 0.7, label=f"|e| {label}")
        if len(frames) == 1:
            for axis, style in (("x", ":"), ("y", "-."), ("z", "--")):
                ax_a.plot(f["time_s"], err[f"attitude_{axis}_deg"], style, lw=0.8, label=f"e_{axis} (body)")
    ax_p.set_ylabel("error |p − p_ref| (cm)")
    ax_a.set_ylabel("attitude error (deg)")
    ax_a.legend(loc="best", fontsize=7)
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(title or "Position and attitude tracking")
    fig.tight_layout()
    return fig


def flight_start_s(frame: pd.DataFrame) -> float | None:
    """Return when the flight proper starts (s): lift-off (:func:`~twisttilt.analysis.metrics.liftoff_time`), or
    None for a log that never rises (or starts airborne: then every sample is flight)."""
    from twisttilt.analysis.metrics import liftoff_time

    t_up = liftoff_time(frame) if "z_m" in frame.columns else None
    return None if t_up is None or t_up <= float(frame["time_s"].iloc[0]) else t_up


def flight_limits(t_s: np.ndarray, *signals: np.ndarray, t_from_s: float | None = None, pad: float = 0.08,
                  min_span: float = 1.0) -> tuple[float, float]:
    """Return y-limits ``(lo, hi)`` that cover ``signals`` (arrays ``(K,)`` or ``(K, n)`` on the time grid ``t_s``)
    from ``t_from_s`` on (all samples when None, or when none is that late), padded by ``pad`` of the span on
    each side, at least ``min_span`` wide: the range of the flight, not of the spin-up before it (0 → hover ω)."""
    t = np.asarray(t_s, dtype=float)
    keep = t >= t_from_s if t_from_s is not None and np.any(t >= t_from_s) else np.ones(t.shape, dtype=bool)
    vals = np.concatenate([np.asarray(s, dtype=float)[keep].ravel() for s in signals]) if signals else np.array([])
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return 0.0, 1.0
    lo, hi = float(vals.min()), float(vals.max())
    span = max(hi - lo, min_span)
    mid = 0.5 * (lo + hi)
    half = 0.5 * span * (1.0 + 2.0 * pad)
    return mid - half, mid + half


def actuator_figure(frame: pd.DataFrame, title: str = ""):
    """Return a figure with one column per arm and one row per joint plus the rotor speed (Fig. 6.4).

    Joints: the actual value is solid and thick (:data:`ACTUAL`), the command thin, dashed, red and on top
    (:data:`COMMAND`). Rotor speeds, whose commands carry the feedback noise: the command thin and red under the
    actual value (:data:`NOISY_COMMAND`, :data:`NOISY_ACTUAL`). The ω rows share one y-range, that of the flight
    from lift-off on (:func:`flight_limits`): the spin-up from rest before it is shaded and runs off the bottom of
    the axis, so that differences of a few rad/s between the arms (the 6-input scheme yaws with them) stay readable."""
    schema = LogSchema.from_columns(frame.columns)
    arms = schema.arms
    joints = schema.joints(1)  # every arm has the vehicle's joints, in its order
    rows = [*joints, "omega"]
    fig, axes = plt.subplots(len(rows), len(arms), figsize=(3.2 * len(arms), 2.4 * len(rows)), sharex=True,
                             squeeze=False)
    t = frame["time_s"].to_numpy(dtype=float)
    t_up = flight_start_s(frame)
    omegas = [frame[schema.omega_column(i)].to_numpy(dtype=float) for i in arms]
    omegas += [frame[schema.omega_column(i, cmd=True)].to_numpy(dtype=float) for i in arms]
    w_lim = flight_limits(t, *omegas, t_from_s=t_up, min_span=10.0)
    for c, i in enumerate(arms):
        for r, name in enumerate(rows):
            ax = axes[r, c]
            if name == "omega":
                ax.plot(t, frame[schema.omega_column(i)], label="actual ω", **NOISY_ACTUAL)
                ax.plot(t, frame[schema.omega_column(i, cmd=True)], label="command ω (under)", **NOISY_COMMAND)
                ax.set_ylim(*w_lim)
                if t_up is not None:
                    ax.axvspan(t[0], t_up, label="before lift-off (spin-up off scale)", **SPIN_UP_SHADE)
                ax.set_ylabel(f"ω{i} (rad/s)")
            else:
                ax.plot(t, np.degrees(frame[schema.joint_column(i, name)]), label="actual", **ACTUAL)
                ax.plot(t, np.degrees(frame[schema.joint_column(i, name, cmd=True)]), label="command", **COMMAND)
                ax.set_ylabel(f"{name} {i} (deg)")
            ax.grid(alpha=0.3)
        axes[-1, c].set_xlabel("time (s)")
    handles = [*axes[0, 0].get_legend_handles_labels()[0], *axes[-1, 0].get_legend_handles_labels()[0]]
    # The title on the first line, the legend on its own line under it: side by side, a long title ran into it.
    fig.suptitle(title or "Actuators", x=0.02, y=0.995, ha="left")
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.965), ncol=len(handles), fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.935))
    return fig


OWN_STEP_S = 0.6
"""Assumed: a bench joint reaches a new set-point within this time after its reference steps (the 30° steps of the
bench scenarios take ~0.15 s); the zoomed error panels leave these stretches off their scale."""


def held_mask(t_s: np.ndarray, ref: np.ndarray, *, after_s: float = OWN_STEP_S) -> np.ndarray:
    """Return a boolean ``(K,)``: True where reference ``ref`` ``(K,)`` has not changed within the last ``after_s``
    seconds (the joint is held, so its error is what the other joint's motion couples into it)."""
    t = np.asarray(t_s, dtype=float)
    r = np.asarray(ref, dtype=float)
    changes = t[1:][np.abs(np.diff(r)) > 1e-12]
    since = np.full(t.shape, np.inf)
    if changes.size:
        idx = np.searchsorted(changes, t, side="right") - 1
        ok = idx >= 0
        since[ok] = t[ok] - changes[idx[ok]]
    return since > after_s


def bench_figure(frame: pd.DataFrame, title: str = ""):
    """Return a figure of a single-arm bench run (Fig. 4.8/4.9): on the left each joint against its reference (deg)
    and ω against its command (rad/s); on the right each joint's tracking error (deg) zoomed to where that joint
    is held (:func:`held_mask`; its own steps are shaded and run off the scale), with the other joints' step times
    marked, so that the tenths of a degree by which moving one joint disturbs the other (the coupling the bench
    scenarios measure) are visible."""
    schema = LogSchema.from_columns(frame.columns)
    joints = schema.joints(1)
    n = len(joints) + 1
    fig, axes = plt.subplots(n, 2, figsize=(13, 2.6 * n), sharex=True, squeeze=False,
                             gridspec_kw={"width_ratios": (3, 2)})
    t = frame["time_s"].to_numpy(dtype=float)
    refs = {j: np.degrees(frame[schema.joint_column(1, j, ref=True)].to_numpy(dtype=float)) for j in joints}
    steps = {j: t[1:][np.abs(np.diff(r)) > 1e-12] for j, r in refs.items()}
    for r, name in enumerate(joints):
        ax = axes[r, 0]
        actual = np.degrees(frame[schema.joint_column(1, name)].to_numpy(dtype=float))
        ax.plot(t, actual, label="simulation", **ACTUAL)
        ax.plot(t, refs[name], label="reference", **COMMAND)
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
        zoom = axes[r, 1]
        err = actual - refs[name]
        held = held_mask(t, refs[name])
        zoom.plot(t, err, color="tab:purple", lw=1.2)
        zoom.axhline(0.0, color="k", lw=0.6)
        zoom.set_ylim(*flight_limits(t[held], err[held], min_span=0.05))
        for t0 in steps[name]:
            zoom.axvspan(t0, t0 + OWN_STEP_S, **SPIN_UP_SHADE)
        others = [j for j in joints if j != name]
        for j, style in zip(others, (":", "-.", "--"), strict=False):
            for k, t0 in enumerate(steps[j]):
                zoom.axvline(t0, color="tab:green", lw=0.8, ls=style, label=f"{j} steps" if k == 0 else None)
        peak = float(np.nanmax(np.abs(err[held]))) if np.any(held) else float("nan")
        zoom.set_ylabel(f"{name} − ref (deg)")
        zoom.set_title(f"{name} error while held: peak {peak:.3g}° (own steps shaded, off scale)", fontsize=9)
        if any(steps[j].size for j in others):
            zoom.legend(loc="upper right", fontsize=7)
        zoom.grid(alpha=0.3)
    ax = axes[-1, 0]
    ax.plot(t, frame[schema.omega_column(1)], label="actual", **NOISY_ACTUAL)
    ax.plot(t, frame[schema.omega_column(1, cmd=True)], label="command (under)", **NOISY_COMMAND)
    ax.set_ylabel("ω (rad/s)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    w_err = (frame[schema.omega_column(1)] - frame[schema.omega_column(1, cmd=True)]).to_numpy(dtype=float)
    axes[-1, 1].plot(t, w_err, color="tab:purple", lw=1.0)
    axes[-1, 1].set_ylabel("ω − command (rad/s)")
    axes[-1, 1].grid(alpha=0.3)
    for a in axes[-1]:
        a.set_xlabel("time (s)")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(title or "Single-arm bench")
    fig.tight_layout()
    return fig


def save_bench(frame: pd.DataFrame, path: Path, title: str = "") -> None:
    """Write :func:`bench_figure` as PNG to ``path`` (atomically)."""
    save_figure(bench_figure(frame, title), path)


def save_tracking(frames: dict[str, pd.DataFrame], path: Path, title: str = "") -> None:
    """Write :func:`tracking_figure` as PNG to ``path`` (atomically)."""
    save_figure(tracking_figure(frames, title), path)


def save_actuators(frame: pd.DataFrame, path: Path, title: str = "") -> None:
    """Write :func:`actuator_figure` as PNG to ``path`` (atomically)."""
    save_figure(actuator_figure(frame, title), path)
