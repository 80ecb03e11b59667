"""Real-time factor of `composite-40s` on the multibody model, next to MuJoCo's bare stepping of the same model.

Run: `.venv/bin/python bench/bench_multibody.py [--repeats N]`. Medians over repeats. The baseline is
`mujoco.mj_step` on the same compiled model (RK4, 1 ms, with hover thrust and no Python in the loop), in
the same process; the ratio says what the 500 Hz Python side (joint loops, ESC, thrust update), the
100 Hz sensors and controller and the logging cost on top of the physics.
"""

from __future__ import annotations

import argparse
import dataclasses

import mujoco

from _common import median_time, print_table
from twisttilt import load_vehicle
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly
from twisttilt.vehicle.builder import MultibodyOptions, build_model


def measure(repeats: int, sim_s: float | None = None) -> tuple[list[tuple[str, float]], float, dict]:
    """Return (rows of (what, median wall s), simulated s, model facts) of `composite-40s` on the multibody model.

    The first row is bare ``mj_step`` of the same compiled model (the baseline); then both schemes' closed loop.
    """
    vehicle = load_vehicle()
    scenario = load_scenario("composite-40s")
    if sim_s is not None:
        scenario = dataclasses.replace(scenario, duration_s=sim_s)
    sim_s = scenario.duration_s
    model, ix = build_model(vehicle, MultibodyOptions(platform=True))
    n_steps = round(sim_s / model.opt.timestep)

    def bare():
        data = mujoco.MjData(model)
        data.qvel[ix.prop_qvel] = 410.0
        data.ctrl[ix.thrust_actuator] = vehicle.mass_kg * vehicle.gravity_m_s2 / vehicle.n_arms
        mujoco.mj_step(model, data, nstep=n_steps)

    rows = [("bare mj_step, same model (baseline)", median_time(bare, repeats))]
    for scheme in ("6-input", "12-input"):
        wall = median_time(lambda s=scheme: fly(vehicle, scenario, RunConfig(fidelity="multibody", scheme=s)),
                           repeats)
        rows.append((f"{scheme} closed loop, every effect on", wall))
    return rows, sim_s, {"rk4_hz": 1 / model.opt.timestep, "nv": model.nv}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rows, sim_s, facts = measure(args.repeats)
    print(f"# multibody model, composite-40s ({sim_s:.0f} s simulated, RK4 {facts['rk4_hz']:.0f} Hz, "
          f"nv = {facts['nv']}), median of {args.repeats}")
    print()
    print_table(rows, simulated_s=sim_s)


if __name__ == "__main__":
    main()
