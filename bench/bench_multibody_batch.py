"""Vehicle-seconds per wall-second of multibody batches (N = 1, 64, 1024) next to MuJoCo's bare batched stepping.

Run: `.venv/bin/python bench/bench_multibody_batch.py [--sim-s S] [--repeats R] [--threads T] [--sizes 1,64,1024]`.
`composite-40s` cut to --sim-s seconds, 12-input scheme, every effect on, one noise seed per vehicle.
The baseline of each row is `mujoco.batch.Batch.step(nstep=…)` on the same compiled model, the same N and
threads, hover thrust and spinning propellers, no Python in the loop: what MuJoCo alone reaches on this
machine *now*. The machine is shared, so compare the ratio (closed loop / bare), not the absolute rates.
Issue 6 aims at ≥ 70 vehicle-s per wall-s at N = 1024 on two threads (bare stepping reached ~81 when idle).

`measure(n, sim_s)` is the function other benchmark tables import.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import mujoco
import mujoco.batch
import numpy as np

from twisttilt import load_vehicle
from twisttilt.models.multibody.builder import MultibodyOptions, build_model
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig
from twisttilt.sim.multibody_batch import fly_multibody_batch


def bare_rate(n: int, sim_s: float, *, threads: int = 2, vehicle=None, integrator: str = "RK4") -> tuple[float, float]:
    """Return MuJoCo's bare batched stepping of the multibody model: (vehicle-s per wall-s, per CPU-s)."""
    vehicle = vehicle or load_vehicle()
    model, ix = build_model(vehicle, MultibodyOptions(platform=True, integrator=integrator))
    batch = mujoco.batch.Batch(model, nsim=n, nthread=1 if n == 1 else threads)
    batch.bind("qvel")[:, ix.prop_qvel] = 410.0
    batch.bind("ctrl")[:, ix.thrust_actuator] = vehicle.mass_kg * vehicle.gravity_m_s2 / vehicle.n_arms
    steps = round(sim_s / model.opt.timestep)
    t0, c0 = time.perf_counter(), time.process_time()
    batch.step(nstep=steps)
    return n * sim_s / (time.perf_counter() - t0), n * sim_s / (time.process_time() - c0)


def measure(
    n: int, sim_s: float, *, threads: int = 2, repeats: int = 1, scheme: str = "12-input", integrator: str = "RK4"
) -> dict:
    """Return the multibody batch's rate and the bare rate for ``n`` vehicles over ``sim_s`` simulated seconds.

    Keys: ``n``, ``sim_s``, ``threads``, ``wall_s`` (median), ``vehicle_s_per_wall_s``, ``bare_vehicle_s_per_wall_s``
    (median, measured in between, same process), ``ratio_to_bare``, ``completed`` (vehicles that finished), and
    the same per CPU-second of the process (all threads): ``vehicle_s_per_cpu_s``, ``bare_vehicle_s_per_cpu_s``,
    ``cpu_ratio_to_bare`` — on a shared machine the CPU ratio is the steadier of the two.
    """
    vehicle = load_vehicle()
    scenario = dataclasses.replace(load_scenario("composite-40s"), duration_s=sim_s)
    config = RunConfig(fidelity="multibody", scheme=scheme, integrator=integrator)
    walls, cpus, bares, bare_cpus, completed = [], [], [], [], 0
    for _ in range(repeats):
        wall_rate, cpu_rate = bare_rate(n, sim_s, threads=threads, vehicle=vehicle, integrator=integrator)
        bares.append(wall_rate)
        bare_cpus.append(cpu_rate)
        t0, c0 = time.perf_counter(), time.process_time()
        result = fly_multibody_batch(vehicle, scenario, config, n=n, threads=threads)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        completed = int(np.sum(result.completed))
    wall, bare = statistics.median(walls), statistics.median(bares)
    cpu, bare_cpu = statistics.median(cpus), statistics.median(bare_cpus)
    rate = n * sim_s / wall
    return {"n": n, "sim_s": sim_s, "threads": threads, "integrator": integrator, "wall_s": wall,
            "vehicle_s_per_wall_s": rate,
            "bare_vehicle_s_per_wall_s": bare, "ratio_to_bare": rate / bare, "completed": completed,
            "vehicle_s_per_cpu_s": n * sim_s / cpu, "bare_vehicle_s_per_cpu_s": bare_cpu,
            "cpu_ratio_to_bare": n * sim_s / cpu / bare_cpu}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sizes", default="1,64,1024")
    ap.add_argument("--integrator", default="RK4", help="RK4 (default) or implicitfast (RunConfig.integrator)")
    args = ap.parse_args()
    rows = [measure(int(n), args.sim_s, threads=args.threads, repeats=args.repeats, integrator=args.integrator)
            for n in args.sizes.split(",")]
    print(f"# multibody batches, composite-40s cut to {args.sim_s:g} s, 12-input, every effect on, "
          f"{args.integrator} 1 ms, {args.threads} threads, median of {args.repeats}")
    print()
    print("| N | vehicle-s per wall-s | bare Batch.step, same N | ratio to bare | per CPU-s: closed loop / bare "
          "| completed |")
    print("|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['n']} | {r['vehicle_s_per_wall_s']:.1f} | {r['bare_vehicle_s_per_wall_s']:.1f} | "
              f"{r['ratio_to_bare']:.2f} | {r['vehicle_s_per_cpu_s']:.1f} / {r['bare_vehicle_s_per_cpu_s']:.1f} = "
              f"{r['cpu_ratio_to_bare']:.2f} | {r['completed']}/{r['n']} |")


if __name__ == "__main__":
    main()
