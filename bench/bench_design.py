"""Real-time factor of `composite-40s` on the design model, both schemes, against bare stepping.

Run: `make bench` (or `.venv/bin/python bench/bench_design.py [--repeats N]`). Prints medians over repeats;
the baseline is the bare RK4 stepping of the same rigid body in the same process, so the ratio says what
the controller, allocation, IK and logging cost on top of the physics. Quoted peers (not run here):
RotorPy's loop ≈ 3.5× real time and crazyflow's Python loop ≈ 27× on this machine (issue 2).
"""

from __future__ import annotations

import argparse

import numpy as np

from _common import median_time, print_table
from twisttilt import load_vehicle
from twisttilt.control import Measurement, Reference, controller_params, controller_step, initial_memory
from twisttilt.models.design.dynamics import design_plant, rk4_step, state_at_rest
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    vehicle = load_vehicle()
    scenario = load_scenario("composite-40s")
    sim_s = scenario.duration_s
    config = RunConfig()
    rates = config.rates

    plant = design_plant(vehicle)
    n_steps = int(sim_s * rates.physics_hz)
    U = np.array([0, 0, plant.mass_kg * 9.81, 0, 0, 0.0])
    F = np.zeros(3)

    def bare():
        x = state_at_rest([0, 0, 0], plant=plant)
        for _ in range(n_steps):
            x = rk4_step(x, U, F, rates.physics_dt_s, plant=plant)

    bare_s = median_time(bare, args.repeats)
    rows = [("bare RK4 stepping (baseline)", bare_s)]

    for scheme in ("12-input", "6-input"):
        params = controller_params(vehicle, scheme=scheme)
        meas = Measurement(np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))
        ref = Reference(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
        mem = initial_memory(params)
        n_ctl = int(sim_s * rates.control_hz)

        def ctl(params=params, meas=meas, ref=ref, mem=mem, n=n_ctl):
            for _ in range(n):
                controller_step(meas, ref, mem, params=params)

        rows.append((f"{scheme} controller_step alone", median_time(ctl, args.repeats)))
        run_s = median_time(lambda s=scheme: fly(vehicle, scenario, RunConfig(scheme=s)), args.repeats)
        rows.append((f"{scheme} closed loop (fly)", run_s))

    print(f"# design model, composite-40s ({sim_s:.0f} s simulated, physics {rates.physics_hz} Hz, "
          f"control {rates.control_hz} Hz), median of {args.repeats}")
    print()
    print_table(rows, simulated_s=sim_s)


if __name__ == "__main__":
    main()
