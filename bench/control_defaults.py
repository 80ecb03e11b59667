"""Measure the default gains against Table 5.1 on the multibody model (issue 13); prints JSON lines.

    python bench/control_defaults.py hover600 [--seconds 600]   # long hover: oscillation first vs last 60 s
    python bench/control_defaults.py tracking                  # composite-40s and rpy RMS errors, both presets
    python bench/control_defaults.py rejection                 # steady offsets under model errors

Every run: both schemes, every default multibody effect on, seeds 0, 1, 2 (one multibody batch per scheme and
preset). Not a test: the numbers go into the README's Loop analysis section.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

import twisttilt
from twisttilt.analysis.growth import envelope_growth
from twisttilt.analysis.metrics import LIFTOFF_RISE_M
from twisttilt.control.laws import HighLevelGains
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig
from twisttilt.sim.multibody_batch import fly_multibody_batch
from twisttilt.vehicle.variations import scaled_vehicle

SEEDS = (0, 1, 2)
SCHEMES = ("12-input", "6-input")
PRESETS = ("default", "dissertation")


def _batch(vehicle, scenario, scheme, preset, *, plants=None, supply_compensation=True):
    config = RunConfig(scheme=scheme, fidelity="multibody", seed=SEEDS[0], gains=HighLevelGains.preset(preset, scheme),
                       supply_compensation=supply_compensation)
    res = fly_multibody_batch(vehicle, scenario, config, n=len(SEEDS), seeds=SEEDS, threads=1,
                              plant_vehicles=plants)
    return res.flight


def _window_stats(t: np.ndarray, rpy: np.ndarray, rows: np.ndarray) -> dict:
    """Half peak-to-peak and standard deviation (deg) per seed and axis of the attitude over ``rows``."""
    x = np.degrees(rpy[rows])
    return {"half_p2p_deg": (0.5 * (x.max(axis=0) - x.min(axis=0))).round(4).tolist(),
            "std_deg": x.std(axis=0).round(4).tolist()}


def _liftoff_s(t: np.ndarray, z_m: np.ndarray) -> float:
    """Return the first time ``z`` is :data:`~twisttilt.analysis.metrics.LIFTOFF_RISE_M` above its start (the
    lift-off of metrics.json's ``after_liftoff``)."""
    up = np.flatnonzero(z_m >= z_m[0] + LIFTOFF_RISE_M)
    return float(t[up[0]]) if len(up) else float("nan")


def hover600(seconds: float, save: str | None = None) -> None:
    """The issue 13 criterion: each axis's half peak-to-peak attitude in the last 60 s against the first 60 s after
    lift-off (and, stricter, against 5–65 s, once the hover height is reached), per seed; the envelope growth rate
    over the whole hover; one verdict line per scheme."""
    v = twisttilt.load_vehicle("twist-tilt-quad")
    scen = dataclasses.replace(load_scenario("hover"), duration_s=seconds, name=f"hover-{seconds:g}s")
    for scheme in SCHEMES:
        f = _batch(v, scen, scheme, "default")
        t = f.t_s
        last = t >= t[-1] - 60.0
        first_after_liftoff = []
        for i in range(len(SEEDS)):
            t_up = _liftoff_s(t, f.p_WB_m[:, i, 2])
            first_after_liftoff.append(_window_stats(t, f.rpy_rad[:, i:i + 1], (t >= t_up) & (t < t_up + 60.0)))
        lift = {k: [row[k][0] for row in first_after_liftoff] for k in ("half_p2p_deg", "std_deg")}
        hovering = (t >= 5.0) & (t < 65.0)  # the hover is reached at 4 s (0.3 m at 0.1 m/s from 1 s)
        last_stats, hover_stats = _window_stats(t, f.rpy_rad, last), _window_stats(t, f.rpy_rad, hovering)
        minutes = {f"{int(a)}-{int(a + 60)}s": _window_stats(t, f.rpy_rad, (t >= a) & (t < a + 60.0))
                   for a in np.arange(5.0, t[-1] - 59.0, 60.0)}
        growth = [[envelope_growth(t, f.rpy_rad[:, i, j], start_s=5.0, window_s=20.0).rate_1_s for j in range(3)]
                  for i in range(len(SEEDS))]  # 1/s per seed and axis: the envelope's e^{σt} over the whole hover
        last_p2p = np.array(last_stats["half_p2p_deg"])
        verdict = {"last_le_first_after_liftoff": bool(np.all(last_p2p <= np.array(lift["half_p2p_deg"]))),
                   "last_le_5_to_65s": bool(np.all(last_p2p <= np.array(hover_stats["half_p2p_deg"]))),
                   "worst_last_over_first_after_liftoff": float(np.max(last_p2p / np.array(lift["half_p2p_deg"]))),
                   "worst_last_over_5_to_65s": float(np.max(last_p2p / np.array(hover_stats["half_p2p_deg"]))),
                   "max_abs_growth_1_s": float(np.max(np.abs(growth)))}
        print(json.dumps({"what": "hover", "seconds": seconds, "scheme": scheme, "completed": f.completed.tolist(),
                          "first60_after_liftoff": lift, "first60_5s": hover_stats, "last60": last_stats,
                          "envelope_growth_1_s": growth, "verdict": verdict, "windows": minutes}), flush=True)
        if save:
            np.savez_compressed(f"{save}-{scheme}.npz", t_s=t, rpy_rad=f.rpy_rad, p_WB_m=f.p_WB_m)


def tracking() -> None:
    v = twisttilt.load_vehicle("twist-tilt-quad")
    for name in ("composite-40s", "rpy"):
        scen = load_scenario(name)
        for scheme in SCHEMES:
            for preset in PRESETS:
                f = _batch(v, scen, scheme, preset)
                e_p = f.p_WB_m - f.reference.p_W_m[:, None]
                d = f.rpy_rad - f.reference.rpy_rad[:, None]
                e_a = np.degrees(np.arctan2(np.sin(d), np.cos(d)))
                rms = lambda e: np.sqrt(np.nanmean(e**2, axis=0)).mean(axis=0)  # noqa: E731 - mean over seeds
                print(json.dumps({"what": "tracking", "scenario": name, "scheme": scheme, "preset": preset,
                                  "completed": f.completed.tolist(), "rms_xyz_mm": (1e3 * rms(e_p)).round(2).tolist(),
                                  "rms_rpy_deg": rms(e_a).round(3).tolist()}), flush=True)


def with_payload(vehicle, *, mass_kg: float = 0.5, position_m=(0.25, 0.15, -0.10)):
    """Return ``vehicle`` carrying a point mass fixed to the body (a payload from the start; the controller's model
    does not know it). Issue 13's payload; the scenario event that adds one at a time is another issue's."""
    from twisttilt.vehicle.params import PointMass

    return dataclasses.replace(vehicle, offset_masses=(*vehicle.offset_masses,
                                                       PointMass("payload", mass_kg, tuple(position_m))))


def rejection(only: str | None = None) -> None:
    v = twisttilt.load_vehicle("twist-tilt-quad")
    scen = dataclasses.replace(load_scenario("hover"), duration_s=24.0)
    supply = dataclasses.replace(v.supply, nominal_V=20.4, empty_V=v.supply.empty_V * 20.4 / v.supply.nominal_V)
    body = v.body
    cases = {
        "nominal (MyRIO off centre)": v,
        "C_p -20 %": scaled_vehicle(v, thrust_coefficient=0.8),
        "C_p +20 %": scaled_vehicle(v, thrust_coefficient=1.2),
        "mass -20 %": scaled_vehicle(v, body_mass=0.8),
        "mass +20 %": scaled_vehicle(v, body_mass=1.2),
        "CoM (+2, -2, 0) cm": dataclasses.replace(v, body=dataclasses.replace(
            body, com_m=(body.com_m[0] + 0.02, body.com_m[1] - 0.02, body.com_m[2]))),
        "supply 20.4 V": dataclasses.replace(v, supply=supply),
        "payload 0.5 kg at (0.25, 0.15, -0.10) m": with_payload(v),
    }
    for case, plant in cases.items():
        if only and only not in case:
            continue
        for scheme in SCHEMES:
            for preset in PRESETS:
                f = _batch(v, scen, scheme, preset, plants=[plant] * len(SEEDS),
                           supply_compensation=preset == "default")
                rows = (f.t_s >= 14.0) & (f.t_s <= 24.0)  # 10–20 s after the hover is reached (4 s)
                e_p = (f.p_WB_m - f.reference.p_W_m[:, None])[rows].mean(axis=0)  # (n, 3) mean offset
                e_a = np.degrees(f.rpy_rad - f.reference.rpy_rad[:, None])[rows].mean(axis=0)
                print(json.dumps({"what": "rejection", "case": case, "scheme": scheme, "preset": preset,
                                  "completed": f.completed.tolist(),
                                  "max_abs_offset_xyz_mm": (1e3 * np.abs(e_p).max(axis=0)).round(2).tolist(),
                                  "max_abs_offset_rpy_deg": np.abs(e_a).max(axis=0).round(3).tolist()}), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("hover600", "tracking", "rejection"))
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--only", default=None, metavar="TEXT", help="rejection: only the cases whose name holds TEXT")
    ap.add_argument("--save", default=None, metavar="PREFIX", help="hover600: write PREFIX-<scheme>.npz (poses)")
    a = ap.parse_args()
    if a.what == "hover600":
        hover600(a.seconds, a.save)
    elif a.what == "tracking":
        tracking()
    else:
        rejection(a.only)


if __name__ == "__main__":
    main()
