"""The figures show what they promise: each is rendered to PNG, read back with matplotlib.image.imread, and the
pixels are checked where a trace must be visible; axis ranges are checked in the function that computes them."""

from __future__ import annotations

import io

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgb

from twisttilt.analysis import plots
from twisttilt.analysis.plots import actuator_figure, bench_figure, flight_limits, held_mask, tracking_figure
from twisttilt.sim.logschema import LogSchema

BLUE, RED, ORANGE, PURPLE = (to_rgb(c) for c in ("tab:blue", "tab:red", "tab:orange", "tab:purple"))


def on_white(colour, alpha: float) -> tuple[float, float, float]:
    """Return ``colour`` drawn with opacity ``alpha`` on white."""
    return tuple(alpha * c + (1.0 - alpha) for c in colour)


def png(fig) -> np.ndarray:
    """Render ``fig`` as PNG at its own dpi (so that display coordinates are pixels) and read it back (RGB)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    buf.seek(0)
    img = mpimg.imread(buf)[..., :3]
    plt.close(fig)
    return img


def pixel(fig, ax, x: float, y: float) -> tuple[int, int]:
    """Return the (row, column) of data point (x, y) of ``ax`` in the PNG of ``fig``."""
    cx, cy = ax.transData.transform((x, y))
    return round(float(fig.bbox.height - cy)), round(float(cx))


def near(img, rc, colour, *, radius: int = 3, tol: float = 0.25) -> bool:
    """Whether a pixel within ``radius`` of ``rc`` has ``colour`` (Euclidean RGB distance below ``tol``: a thin
    anti-aliased line is paler than its colour)."""
    r, c = rc
    win = img[max(r - radius, 0):r + radius + 1, max(c - radius, 0):c + radius + 1]
    return bool(np.any(np.linalg.norm(win - np.asarray(colour), axis=-1) < tol))


def column_extent(img, ax, fig, colour, x0: float, x1: float, *, tol: float = 0.15) -> float:
    """Return the fraction of ``ax``'s height covered by pixels of ``colour`` between data x0 and x1."""
    bb = ax.get_window_extent()
    top, bottom = int(fig.bbox.height - bb.y1) + 2, int(fig.bbox.height - bb.y0) - 2
    c0, c1 = pixel(fig, ax, x0, 0.0)[1], pixel(fig, ax, x1, 0.0)[1]
    win = img[top:bottom, c0:c1]
    rows = np.flatnonzero(np.any(np.linalg.norm(win - np.asarray(colour), axis=-1) < tol, axis=1))
    return float(rows.max() - rows.min()) / (bottom - top) if rows.size else 0.0


# ---------------------------------------------------------------------------------------------- synthetic logs

T = np.arange(0.0, 12.0, 0.01)
ARMS = (("alpha", "beta"),) * 4


def flight_frame() -> pd.DataFrame:
    """A 12 s flight: the rotors spin up 0 → 410 rad/s in the first 0.5 s, lift off at 1 s, then fly with ±40 rad/s
    differences between the arms; joint commands step at 4 s and the joints follow 0.3 s late."""
    schema = LogSchema(arm_joints=ARMS)
    cols = {"time_s": T}
    z = np.where(T < 1.0, 0.0, np.minimum(T - 1.0, 1.0))
    for c, v in (("x", 0.0 * T), ("y", 0.0 * T), ("z", z)):
        cols[f"{c}_m"] = v
        cols[f"{c}_ref_m"] = v
    for a in ("roll", "pitch", "yaw"):
        cols[f"{a}_rad"] = 0.0 * T
        cols[f"{a}_ref_rad"] = 0.0 * T
    spin = 410.0 * np.clip(T / 0.5, 0.0, 1.0)
    for i in schema.arms:
        cmd = np.where(T < 4.0, 0.0, np.radians(20.0))
        act = np.where(T < 4.3, 0.0, np.radians(20.0))
        for j in ARMS[i - 1]:
            cols[schema.joint_column(i, j, cmd=True)] = cmd
            cols[schema.joint_column(i, j)] = act
        w = spin + np.where(T > 1.0, 40.0 * np.sin(T + i), 0.0)
        cols[schema.omega_column(i, cmd=True)] = w
        cols[schema.omega_column(i)] = w - np.where((T > 6.0) & (T < 7.0), 15.0, 0.0)  # the rotor lags for 1 s
    return pd.DataFrame(cols)


def bench_frame() -> pd.DataFrame:
    """A bench run: alpha steps 0 → 30° at 2 s; beta is held at 0 and the step couples a 0.2° bump into it."""
    schema = LogSchema(arm_joints=(("alpha", "beta"),))
    a_ref = np.where(T < 2.0, 0.0, np.radians(30.0))
    a = np.where(T < 2.15, 0.0, np.radians(30.0))
    bump = np.radians(0.2) * np.exp(-(((T - 2.5) / 0.15) ** 2))
    return pd.DataFrame({
        "time_s": T, schema.joint_column(1, "alpha", ref=True): a_ref, schema.joint_column(1, "alpha"): a,
        schema.joint_column(1, "beta", ref=True): 0.0 * T, schema.joint_column(1, "beta"): bump,
        schema.omega_column(1, cmd=True): 300.0 + 0.0 * T, schema.omega_column(1): 300.0 + 0.0 * T,
    })


# ---------------------------------------------------------------------------------------------- tests


def test_flight_limits_cover_the_flight_not_the_spin_up():
    t = np.linspace(0.0, 10.0, 1001)
    w = np.where(t < 1.0, 410.0 * t, 410.0 + 40.0 * np.sin(t))
    lo, hi = flight_limits(t, w, t_from_s=1.0)
    assert lo < 370.0 and hi > 450.0  # the flight's whole spread is inside
    assert lo > 350.0 and hi - lo < 120.0  # and the 0 → 410 spin-up is not
    assert flight_limits(t, w) == pytest.approx((-36.0, 486.0), abs=0.5)  # all samples: 0 … 450, padded 8 %
    assert flight_limits(t, np.full_like(t, 5.0), min_span=1.0) == pytest.approx((4.42, 5.58))
    assert flight_limits(t, w, t_from_s=99.0) == flight_limits(t, w)  # no sample that late: all of them


def test_actuators_show_both_traces_and_scale_the_speed_panels_to_the_flight():
    fig = actuator_figure(flight_frame(), "test")
    axes = np.array(fig.axes[:12]).reshape(3, 4)
    w_ax, a_ax = axes[2, 0], axes[0, 0]
    lo, hi = w_ax.get_ylim()
    assert 300.0 < lo < 370.0 and 450.0 < hi < 520.0, (lo, hi)  # not 0–420: the ±40 rad/s spread is readable
    img = png(fig)
    # joints: the command (thin, red, dashed) lies on top of the thick blue actual trace where they agree …
    on = pixel(fig, a_ax, 2.0, 0.0)
    assert near(img, on, RED, radius=2) and near(img, on, BLUE, radius=3)
    # … and where they differ (4.0–4.3 s) the actual one is visible on its own, at 0° while the command is at 20°
    assert near(img, pixel(fig, a_ax, 4.15, 0.0), BLUE, radius=2)
    assert near(img, pixel(fig, a_ax, 4.15, 20.0), RED, radius=2)
    # ω: the rotor lags 15 rad/s for 1 s; the actual (blue) trace is visible there, apart from the command
    f = flight_frame()
    t_k = 6.5
    w_cmd = float(np.interp(t_k, f["time_s"], f["omega_cmd_rad_s_1"]))
    assert near(img, pixel(fig, w_ax, t_k, w_cmd - 15.0), BLUE, radius=2)
    assert near(img, pixel(fig, w_ax, t_k, w_cmd), RED, radius=2)
    # the flight's ±40 rad/s fills most of the panel height (it would be ~20 % on a 0–450 axis)
    fig = actuator_figure(flight_frame(), "test")
    w_ax = fig.axes[8]
    assert column_extent(png(fig), w_ax, fig, BLUE, 2.0, 11.5) > 0.5


def test_tracking_has_an_error_row_in_cm_and_degrees():
    f = flight_frame()
    f.loc[f["time_s"] > 5.0, "x_m"] += 0.03  # 3 cm off from 5 s on
    fig = tracking_figure({"12-input": f}, "test")
    ax_p = fig.axes[6]
    assert ax_p.get_ylabel() == "error |p − p_ref| (cm)" and fig.axes[7].get_ylabel() == "attitude error (deg)"
    img = png(fig)
    assert near(img, pixel(fig, ax_p, 8.0, 3.0), to_rgb("C0"), radius=2)  # the 3 cm error, drawn in cm
    assert not near(img, pixel(fig, ax_p, 3.0, 3.0), to_rgb("C0"), radius=2)


def test_held_mask_leaves_out_a_joints_own_steps():
    t = np.arange(0.0, 3.0, 0.1)
    ref = np.where(t < 1.0, 0.0, 1.0)
    held = held_mask(t, ref, after_s=0.5)
    assert held[t < 1.0].all() and not held[(t >= 1.0) & (t <= 1.5)].any() and held[t > 1.6].all()


def test_bench_zooms_on_the_coupling_of_the_held_joint():
    fig = bench_figure(bench_frame(), "test")
    zoom = fig.axes[3]  # beta's error, right column
    lo, hi = zoom.get_ylim()
    assert hi > 0.2 and hi - lo < 0.5, (lo, hi)  # a 0.2° bump fills the panel (the left one spans 30°)
    img = png(fig)
    peak, zero = pixel(fig, zoom, 2.5, 0.2), pixel(fig, zoom, 2.5, 0.0)
    assert near(img, peak, PURPLE, radius=2) and zero[0] - peak[0] > 40  # visible, and well above zero
    assert "0.2" in zoom.get_title()
    # alpha's own 30° step is shaded and runs off its zoomed scale instead of flattening it
    a_zoom = fig.axes[1]
    assert a_zoom.get_ylim()[1] - a_zoom.get_ylim()[0] < 1.0


def _capture(monkeypatch):
    figs = {}
    original = plots.save_figure

    def keep(fig, path):
        figs[path.name] = fig
        original(fig, path)

    monkeypatch.setattr(plots, "save_figure", keep)
    return figs


def test_sweep_histograms_count_in_integers_the_ecdf_starts_at_0_and_offsets_are_in_the_specs_unit(
        tmp_path, monkeypatch):
    from twisttilt.analysis.metrics import METRIC_KEYS
    from twisttilt.studies.sweep import save_sweep_plots
    from twisttilt.vehicle.variations import parse_variations

    rng = np.random.default_rng(1)
    n = 4
    d = {"completed": [True] * n}
    for k in METRIC_KEYS:
        d[f"rms_{k}"] = rng.uniform(0.005, 0.02, n) if k.endswith("_m") else rng.uniform(0.2, 1.0, n)
    for w in ("rms", "max"):
        d[f"{w}_position_cm"] = np.array([1.0, 2.0, 3.0, 4.0]) * (1 if w == "rms" else 2)
        d[f"{w}_attitude_deg"] = rng.uniform(0.5, 2.0, n)
    d["com_x_offset_m"] = np.array([-0.004, -0.001, 0.002, 0.0045])
    figs = _capture(monkeypatch)
    paths = save_sweep_plots(pd.DataFrame(d), parse_variations(["com_x=±5mm"]), tmp_path, title="t")
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in paths)
    for ax in figs["metrics.png"].axes:
        ticks = [v for v in ax.get_yticks() if ax.get_ylim()[0] <= v <= ax.get_ylim()[1]]
        assert ticks and all(float(v).is_integer() for v in ticks), ticks
    ecdf = figs["ecdf.png"]
    ax = ecdf.axes[0]
    assert ax.lines[0].get_ydata()[0] == 0.0 and ax.lines[0].get_xdata()[0] == 1.0  # from 0, not from 1/n = 0.25
    img = mpimg.imread(tmp_path / "ecdf.png")[..., :3]
    scale = 110 / ecdf.dpi  # save_figure writes 110 dpi
    r, c = pixel(ecdf, ax, 1.0, 0.0)
    r, c = int(r * scale), int(c * scale)
    assert near(img, (r, c), to_rgb("C0"), radius=3)
    sc = figs["scatter.png"].axes[0]
    assert sc.get_xlabel().startswith("com_x offset (mm)")
    xs = sc.collections[0].get_offsets()[:, 0]
    assert np.allclose(sorted(xs), [-4.0, -1.0, 2.0, 4.5])  # mm, as the spec was given


def test_tune_history_numbers_trials_in_integers(tmp_path, monkeypatch):
    from twisttilt.studies.tune import save_history

    figs = _capture(monkeypatch)
    table = pd.DataFrame({"number": np.arange(5), "value": [5.0, 4.5, 6.0, 3.9, 4.2]})
    path = save_history(table, tmp_path / "h.png", title="t")
    assert mpimg.imread(path).shape[0] > 100
    ax = figs["h.png"].axes[0]
    ticks = [v for v in ax.get_xticks() if ax.get_xlim()[0] <= v <= ax.get_xlim()[1]]
    assert ticks and all(float(v).is_integer() for v in ticks), ticks


def test_validation_shows_the_bench_trace_beside_the_simulation():
    from twisttilt.sysid.validation import validation_figure

    t = np.arange(0.0, 4.0, 0.002)
    ref = np.where(t < 1.0, 0.0, np.radians(30.0))
    bench = np.where(t < 1.1, 0.0, np.radians(30.0))
    sim = np.where(t < 1.2, 0.0, np.radians(30.0))  # the simulation is 0.1 s later than the bench
    run = {"time_s": t, "propeller_speed_fraction": 0.0}
    for j in ("alpha", "beta"):
        run |= {f"{j}_ref_rad": ref, f"{j}_bench_rad": bench, f"{j}_sim_rad": sim}
    fig = validation_figure({"off": run}, "test")
    ax = fig.axes[0]
    img = png(fig)
    bench_colour = on_white(ORANGE, 0.7)  # the bench trace is thick and translucent
    assert near(img, pixel(fig, ax, 1.15, 30.0), bench_colour, radius=2)  # the bench is up, the simulation not yet
    assert near(img, pixel(fig, ax, 1.15, 0.0), BLUE, radius=2)
    both = pixel(fig, ax, 3.0, 30.0)  # where they agree: the dashed simulation on top of the thick bench trace
    assert near(img, both, bench_colour, radius=3) and near(img, both, BLUE, radius=3)


def test_loop_figure_shows_both_of_two_coinciding_axes():
    from twisttilt.analysis.loop_plots import loop_figure, open_loop_response
    from twisttilt.control.margins import margins_table
    from twisttilt.control.schemes import Scheme
    from twisttilt.vehicle import load_vehicle

    rows = tuple(r for r in margins_table(load_vehicle("twist-tilt-quad"), schemes=(Scheme.TWELVE_INPUT,))
                 if r.axis in ("x", "y"))
    fig = loop_figure(rows, "test")
    mag = fig.axes[0]
    w, L = open_loop_response(rows[0])
    k = int(np.argmin(np.abs(w - 1.0)))  # 1 rad/s: x and y have the same |L| there
    assert abs(np.abs(L[k]) - np.abs(open_loop_response(rows[1])[1][k])) < 1e-9 * np.abs(L[k])
    img = png(fig)
    at = pixel(fig, mag, float(w[k]), float(20 * np.log10(np.abs(L[k]))))
    assert near(img, at, to_rgb("C0"), radius=3) and near(img, at, to_rgb("C1"), radius=3)
