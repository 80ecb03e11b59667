"""Vehicle-seconds simulated per wall-second on the design model, for batches of N = 1, 64, 1024 vehicles.

Run: `.venv/bin/python bench/bench_batch.py [--duration S]`. Same controller and plant functions as a single
run (batch = single), `composite-40s` cut to --duration seconds, 12-input scheme. The baseline row is the
single-vehicle `fly` loop in the same process. Issue 6 aims at ≥ 5,000 vehicle-s per wall-s at N = 1024.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from twisttilt import load_vehicle
from twisttilt.scenarios import load_scenario
from twisttilt.sim.batch import fly_design_batch
from twisttilt.sim.loop import RunConfig, fly


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    vehicle = load_vehicle()
    scenario = dataclasses.replace(load_scenario("composite-40s"), duration_s=args.duration)

    t0 = time.perf_counter()
    fly(vehicle, scenario, RunConfig())
    single = args.duration / (time.perf_counter() - t0)
    rows = [("single fly loop (baseline)", 1, single)]
    for n in (1, 64, 1024):
        t0 = time.perf_counter()
        fly_design_batch(vehicle, scenario, RunConfig(), n=n)
        rows.append((f"fly_design_batch, N = {n}", n, n * args.duration / (time.perf_counter() - t0)))

    print(f"# design model, composite-40s cut to {args.duration:.0f} s, 12-input, one process")
    print()
    print("| what | N | vehicle-s per wall-s | ratio to baseline |")
    print("|---|---:|---:|---:|")
    for name, n, rate in rows:
        print(f"| {name} | {n} | {rate:,.0f} | {rate / single:.1f} |")


if __name__ == "__main__":
    main()
