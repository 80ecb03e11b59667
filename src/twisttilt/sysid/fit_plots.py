"""Figures of the individual bench fits (section 4.2): each bench file's data with the fitted model drawn over it.

One figure per experiment the pipeline fitted (:func:`twisttilt.sysid.pipeline.fit_bench` writes them beside the
vehicle file, ``<stem>-fit-<name>.png``):

- ``thrust``: force on the fulcrum against ω² with the line F = C_p ω² + tare (eq. 4.1);
- ``drag``: the α-motor moment K (I − I_bias) against ω² with the line C_τ ω² (eq. 4.19);
- ``gearmotor``: V − R i (or V) against the output-shaft speed with the slope N k_e;
- ``inductance``: the voltage across R1 after the square-wave edges with the first-order response of the fitted
  τ = L / (R1 + R_m) (eq. 4.20);
- ``encoder``: counts against turns with the fitted counts per revolution;
- ``esc-steps``: the ESC duty steps of every supply voltage, measured speed against the fitted BLDC model
  simulated over the same duty (Fig. 4.6), and ``esc-map``: the steady PWM → speed map.

The data are drawn thick and light, the model thin, dark and on top, so that both stay visible where they agree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from twisttilt.analysis.plots import save_figure
from twisttilt.sysid import fits
from twisttilt.sysid.formats import DRAG, ENCODER, ESC, GEARMOTOR, INDUCTANCE, THRUST
from twisttilt.sysid.result import FittedParameter
from twisttilt.vehicle.params import Vehicle

DATA = {"color": "tab:orange", "lw": 3.0, "alpha": 0.75, "zorder": 2}
DATA_POINTS = {"color": "tab:orange", "s": 28, "alpha": 0.85, "zorder": 2}
MODEL = {"color": "tab:blue", "lw": 1.2, "zorder": 3}


def _param(params: Sequence[FittedParameter], suffix: str) -> FittedParameter | None:
    return next((p for p in params if p.name.endswith(suffix)), None)


def _plt():
    import matplotlib.pyplot as plt

    return plt


def _points_and_line(x, y, *, points: str, line_x, line_y, fit: str, xlabel: str, ylabel: str, title: str):
    """Return a figure of the bench points ``(x, y)`` (labelled ``points``) with the fitted model's line through
    ``(line_x, line_y)`` (labelled ``fit``) drawn over them: the layout of every straight-line fit."""
    fig, ax = _plt().subplots(figsize=(7, 4.2), constrained_layout=True)
    ax.scatter(x, y, label=points, **DATA_POINTS)
    ax.plot(line_x, line_y, label=fit, **MODEL)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return fig


def thrust_figure(path: Path, c_p: FittedParameter):
    """Return the thrust fit: force (N) against ω² (rad²/s²) with F = C_p ω² + tare; the tare is the median of
    F − C_p ω² over the points (the fit's own intercept up to its outlier rejection)."""
    t = THRUST.read(path)
    w = t.columns["omega"]
    g, ls, lp = t.constants["gravity"], t.constants["lever_arm_scale"], t.constants["lever_arm_propeller"]
    force = t.columns["scale"] * g * ls / lp
    tare = float(np.median(force - c_p.value * w**2))
    x = np.linspace(0.0, float(np.max(w**2)) * 1.05, 50)
    return _points_and_line(w**2, force, points=f"{path.name} ({len(w)} points)", line_x=x, line_y=c_p.value * x + tare,
                            fit=f"fit: C_p = {c_p.value:.4g} N·s² ± {100 * c_p.relative_stderr:.2g} %",
                            xlabel="ω² (rad²/s²)", ylabel="thrust F (N)",
                            title="Thrust on the fulcrum (eq. 4.1): F = C_p ω² + tare")


def drag_figure(path: Path, c_tau: FittedParameter):
    """Return the drag fit: the α-motor moment K (I − I_bias) (mN·m) against ω² with the line C_τ ω²."""
    t = DRAG.read(path)
    w = t.columns["omega"]
    torque = t.constants["motor_constant"] * (t.columns["current"] - t.constants["bias_current"])
    x = np.linspace(0.0, float(np.max(w**2)) * 1.05, 50)
    return _points_and_line(w**2, 1e3 * torque, points=f"{path.name} ({len(w)} points)", line_x=x,
                            line_y=1e3 * c_tau.value * x,
                            fit=f"fit: C_τ = {c_tau.value:.4g} N·m·s² ± {100 * c_tau.relative_stderr:.2g} %",
                            xlabel="ω² (rad²/s²)", ylabel="drag moment K (I − I_bias) (mN·m)",
                            title="Propeller drag from the α-motor current (eq. 4.19)")


def gearmotor_figure(path: Path, k_t: FittedParameter):
    """Return the gearmotor fit: V − R i (or V, without a current column) against the output-shaft speed, with the
    slope N k_e (k_e = k_t in SI); without the current, the friction volts are the median offset per direction."""
    t = GEARMOTOR.read(path)
    w, v = t.columns["omega"], t.columns["voltage"]
    n = t.constants["gear_ratio"]
    slope = n * k_t.value
    if "current" in t.columns:
        y = v - t.constants["resistance"] * t.columns["current"]
        ylabel, offset = "V − R·i (V)", 0.0
    else:
        y = v
        ylabel = "V (V)"
        offset = float(np.median(np.abs(y - slope * w)))
    x = np.linspace(float(np.min(w)), float(np.max(w)), 101)
    return _points_and_line(w, y, points=f"{path.name} ({len(w)} points)", line_x=x,
                            line_y=slope * x + offset * np.sign(x),
                            fit=f"fit: N·k_e = {slope:.4g} V·s/rad (k_t = {k_t.value:.4g} N·m/A)",
                            xlabel="output-shaft speed (rad/s)", ylabel=ylabel,
                            title="Gearmotor constant from steady unloaded speeds")


def inductance_figure(path: Path, inductance: FittedParameter):
    """Return the inductance fit: v_R1 (V) against time (ms) with the first-order response of τ = L / (R1 + R_m)
    at the nominal gain R1 / (R1 + R_m), over the first edges of the square wave."""
    t = INDUCTANCE.read(path)
    time, u, y = t.columns["time"], t.columns["v_in"], t.columns["v_r1"]
    r1, rm = t.constants["r1"], t.constants["motor_resistance"]
    tau = inductance.value / (r1 + rm)
    dt = float(np.median(np.diff(time)))
    model = fits.first_order_response(u, dt_s=dt, tau_s=tau, gain=r1 / (r1 + rm), y0=float(y[0]))
    edges = np.flatnonzero(np.abs(np.diff(u)) > 0.5 * np.ptp(u))
    stop = int(edges[min(3, edges.size - 1)] + max(10, int(5 * tau / dt))) if edges.size else len(time)
    sel = slice(0, min(len(time), stop))
    fig, ax = _plt().subplots(figsize=(8, 4.2), constrained_layout=True)
    ax.plot(1e3 * time[sel], y[sel], label=f"{path.name}: v_R1", **DATA)
    ax.plot(1e3 * time[sel], model[sel], label=f"model: τ = {1e6 * tau:.3g} µs (L = {1e3 * inductance.value:.3g} mH)",
            **MODEL)
    ax.plot(1e3 * time[sel], u[sel] * r1 / (r1 + rm), color="k", lw=0.7, ls=":", label="v_in · R1/(R1 + R_m)",
            zorder=1)
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("voltage (V)")
    ax.set_title("Winding inductance from the square-wave response (eq. 4.20)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def encoder_figure(path: Path, cpr: FittedParameter):
    """Return the encoder fit: counts against whole turns with the line of the fitted counts per revolution."""
    t = ENCODER.read(path)
    turns, counts = t.columns["turns"], t.columns["counts"]
    x = np.linspace(min(0.0, float(np.min(turns))), float(np.max(turns)), 20)
    return _points_and_line(turns, counts, points=f"{path.name} ({len(turns)} readings)", line_x=x,
                            line_y=cpr.value * x, fit=f"fit: {cpr.value:.0f} counts/rev",
                            xlabel="turns of the output shaft (rev)", ylabel="counts",
                            title="Encoder counts per revolution")


def esc_records_simulated(paths: Sequence[Path], vehicle: Vehicle, esc: fits.EscResult):
    """Return ``[(record, ω_model (n,) rad/s)]``: each ESC file and the fitted BLDC model (``esc.motor``, spin inertia
    ``esc.inertia_kg_m2`` and the vehicle's drag coefficient) simulated over its duty from its first speed."""
    out = []
    c_tau = vehicle.arms[0].rotor.drag_coefficient_N_m_s2
    for p in paths:
        rec = fits.EscRecord.read(p)
        sim = fits.simulate_esc(rec.duty[:, None], rec.time_s, supply_V=np.array([rec.supply_V]), motor=esc.motor,
                                drag_coefficient=c_tau, inertia_kg_m2=esc.inertia_kg_m2,
                                omega0_rad_s=np.array([max(rec.omega_rad_s[0], 0.0)]),
                                substep_s=fits.ESC_SIMULATION_SUBSTEP_S)
        out.append((rec, sim[:, 0]))
    return sorted(out, key=lambda r: r[0].supply_V)


def esc_steps_figure(records) -> object:
    """Return Fig. 4.6: per supply voltage, the measured propeller speed of the duty steps (thick) and the fitted
    model simulated over the same duty (thin, on top), with the duty on a second axis; ``records`` from
    :func:`esc_records_simulated`."""
    plt = _plt()
    fig, axes = plt.subplots(len(records), 1, figsize=(10, 2.6 * len(records) + 0.6), sharex=True, squeeze=False)
    for ax, (rec, model) in zip(axes[:, 0], records, strict=True):
        rms = math.sqrt(float(np.mean((model - rec.omega_rad_s) ** 2)))
        ax.plot(rec.time_s, rec.omega_rad_s, label=f"measured ({rec.path.name})", **DATA)
        ax.plot(rec.time_s, model, label=f"fitted model (RMS difference {rms:.3g} rad/s)", **MODEL)
        ax.set_ylabel(f"ω at {rec.supply_V:g} V (rad/s)")
        ax.grid(alpha=0.3)
        duty = ax.twinx()
        duty.step(rec.time_s, 100 * rec.duty, where="post", color="0.4", lw=0.8, ls="--")
        duty.set_ylabel("duty (%)", color="0.4")
        duty.set_ylim(0, 105)
        ax.legend(loc="upper left", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle("ESC duty steps: measured speed and the fitted BLDC model (Fig. 4.6)")
    fig.tight_layout()
    return fig


def esc_map_figure(esc: fits.EscResult):
    """Return the steady PWM → speed map: every settled plateau (measured) and the fitted steady speed, per supply."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.4), constrained_layout=True)
    supplies = sorted({r["supply_V"] for r in esc.map_rows})
    for k, vs in enumerate(supplies):
        rows = sorted((r for r in esc.map_rows if r["supply_V"] == vs), key=lambda r: r["duty"])
        d = np.array([100 * r["duty"] for r in rows])
        c = f"C{k}"
        ax.scatter(d, [r["omega_measured_rad_s"] for r in rows], color=c, s=36, alpha=0.5, zorder=2,
                   label=f"{vs:g} V measured")
        ax.plot(d, [r["omega_fitted_rad_s"] for r in rows], color=c, lw=1.2, zorder=3, label=f"{vs:g} V fitted")
    ax.set_xlabel("duty (%)")
    ax.set_ylabel("steady speed ω (rad/s)")
    ax.set_title(f"PWM → speed map (fit RMSE over the records {esc.rmse_rad_s:.3g} rad/s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return fig


def write_fit_plots(bench_dir: str | Path, params: Sequence[FittedParameter], *, vehicle: Vehicle,
                    esc: fits.EscResult | None, out_dir: str | Path, stem: str) -> tuple[Path, ...]:
    """Write ``out_dir/<stem>-fit-<name>.png`` for every fit the parameters hold (see the module notes); return
    the paths written, in the order of section 4.2."""
    bench_dir, out_dir = Path(bench_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def put(name: str, fig) -> None:
        path = out_dir / f"{stem}-fit-{name}.png"
        save_figure(fig, path)
        written.append(path)

    for name, fmt, suffix, figure in (
        ("thrust", THRUST, "thrust_coefficient_N_s2", thrust_figure),
        ("drag", DRAG, "drag_coefficient_N_m_s2", drag_figure),
    ):
        p = _param(params, suffix)
        files = fmt.files(bench_dir)
        if p is not None and files:
            put(name, figure(files[0], p))
    # The gearmotor experiments once per joint motor (α and β are two motors): <stem>-fit-gearmotor-alpha.png …,
    # or <stem>-fit-gearmotor.png where the joints share one.
    motors: dict[str, list[str]] = {}
    for joint in vehicle.arms[0].joints:
        if joint.motor is not None:
            motors.setdefault(joint.motor.name, []).append(joint.name)
    by_name = {q.name: q for q in params}
    for name, fmt, suffix, figure in (
        ("gearmotor", GEARMOTOR, "torque_constant_N_m_A", gearmotor_figure),
        ("inductance", INDUCTANCE, "inductance_H", inductance_figure),
        ("encoder", ENCODER, "encoder_counts_per_rev", encoder_figure),
    ):
        for motor, joints in motors.items():
            p = by_name.get(f"motors.{motor}.{suffix}")
            path, _ = fmt.motor_file(bench_dir, tuple(joints))
            if p is not None and path is not None:
                put(name if len(motors) == 1 else f"{name}-{'-'.join(joints)}", figure(path, p))
    esc_files = ESC.files(bench_dir)
    if esc is not None and esc_files:
        put("esc-steps", esc_steps_figure(esc_records_simulated(esc_files, vehicle, esc)))
        put("esc-map", esc_map_figure(esc))
    return tuple(written)
