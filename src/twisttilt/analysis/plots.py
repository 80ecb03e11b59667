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


def tracking_figure(frames: dict[str, pd.DataFrame], title: str = ""):
    """Return a figure: x, y, z (m) on the left, roll, pitch, yaw (deg) on the right; reference dashed.

    ``frames`` maps a label (e.g. the scheme) to a log frame; several runs overlay on the same axes.
    """
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
    first = next(iter(frames.values()))
    specs = [("x", "m", 1.0), ("y", "m", 1.0), ("z", "m", 1.0)]
    att = [("roll", "rad", np.degrees(1.0)), ("pitch", "rad", np.degrees(1.0)), ("yaw", "rad", np.degrees(1.0))]
    for col, group, ylab in ((0, specs, "m"), (1, att, "deg")):
        for row, (name, unit, scale) in enumerate(group):
            ax = axes[row, col]
            t = first["time_s"]
            ax.plot(t, first[f"{name}_ref_{unit}"] * scale, "k--", lw=1.2, label="reference")
            for label, f in frames.items():
                ax.plot(f["time_s"], f[f"{name}_{unit}"] * scale, lw=1.2, label=label)
            ax.set_ylabel(f"{name} ({ylab})")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(title or "Position and attitude tracking")
    fig.tight_layout()
    return fig


def actuator_figure(frame: pd.DataFrame, title: str = ""):
    """Return a figure with one column per arm and one row per joint plus the rotor speed (Fig. 6.4)."""
    schema = LogSchema.from_columns(frame.columns)
    arms = schema.arms
    joints = schema.joints(1)  # every arm has the vehicle's joints, in its order
    rows = [*joints, "omega"]
    fig, axes = plt.subplots(len(rows), len(arms), figsize=(3.2 * len(arms), 2.4 * len(rows)), sharex=True,
                             squeeze=False)
    t = frame["time_s"]
    for c, i in enumerate(arms):
        for r, name in enumerate(rows):
            ax = axes[r, c]
            if name == "omega":
                ax.plot(t, frame[schema.omega_column(i)], lw=1.2, label="actual")
                ax.plot(t, frame[schema.omega_column(i, cmd=True)], "k--", lw=0.9, label="command")
                ax.set_ylabel(f"ω{i} (rad/s)")
            else:
                ax.plot(t, np.degrees(frame[schema.joint_column(i, name)]), lw=1.2, label="actual")
                ax.plot(t, np.degrees(frame[schema.joint_column(i, name, cmd=True)]), "k--", lw=0.9, label="command")
                ax.set_ylabel(f"{name} {i} (deg)")
            ax.grid(alpha=0.3)
        axes[-1, c].set_xlabel("time (s)")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(title or "Actuators")
    fig.tight_layout()
    return fig


def bench_figure(frame: pd.DataFrame, title: str = ""):
    """Return a figure of a single-arm bench run: each joint against its reference (deg), and ω (Fig. 4.8/4.9)."""
    schema = LogSchema.from_columns(frame.columns)
    joints = schema.joints(1)
    fig, axes = plt.subplots(len(joints) + 1, 1, figsize=(10, 2.6 * (len(joints) + 1)), sharex=True, squeeze=False)
    t = frame["time_s"]
    for r, name in enumerate(joints):
        ax = axes[r, 0]
        ax.plot(t, np.degrees(frame[schema.joint_column(1, name, ref=True)]), "k--", lw=1.2, label="reference")
        ax.plot(t, np.degrees(frame[schema.joint_column(1, name)]), lw=1.2, label="simulation")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
    ax = axes[-1, 0]
    ax.plot(t, frame[schema.omega_column(1)], lw=1.2, label="actual")
    ax.plot(t, frame[schema.omega_column(1, cmd=True)], "k--", lw=0.9, label="command")
    ax.set_ylabel("ω (rad/s)")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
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
