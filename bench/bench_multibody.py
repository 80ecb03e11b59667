"""Real-time factor of `composite-40s` on the multibody model, next to MuJoCo's bare stepping of the same model.

Run: `.venv/bin/python bench/bench_multibody.py [--repeats N]`. Medians over repeats, for both integrators a run
may use (``RunConfig.integrator``: RK4, the validated default, and implicitfast, the throughput option). Per
integrator the baseline is `mujoco.mj_step` on the same compiled model (1 ms, with hover thrust and no Python in
the loop), in the same process; the ratio says what the 500 Hz Python side (joint loops, ESC, thrust update),
the 100 Hz sensors and controller and the logging cost on top of the physics. The second row steps the same
model as the plant does (a one-simulation `mujoco.batch.Batch`, two substeps per 500 Hz call), which is the
physics floor of the closed loop. The machine is shared: read the ratios, not the absolute factors.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics

import mujoco
import mujoco.batch

from _common import median_time, print_table
from twisttilt import load_vehicle
from twisttilt.models.multibody.builder import MultibodyOptions, build_model
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly

INTEGRATORS = ("RK4", "implicitfast")
RESTART_S = 2.0  # the bare runs restart from hover this often (simulated s)


def measure(
    repeats: int, sim_s: float | None = None, integrators: tuple[str, ...] = INTEGRATORS
) -> tuple[list[tuple[str, float]], float, dict]:
    """Return (rows of (what, median wall s), simulated s, model facts) of `composite-40s` on the multibody model.

    Per integrator: bare ``mj_step`` of the same compiled model (its baseline), the same model stepped as the plant
    steps it, then both schemes' closed loop; each row names its integrator. Repeats interleave the cases.
    """
    vehicle = load_vehicle()
    scenario = load_scenario("composite-40s")
    if sim_s is not None:
        scenario = dataclasses.replace(scenario, duration_s=sim_s)
    sim_s = scenario.duration_s
    hover_N = vehicle.mass_kg * vehicle.gravity_m_s2 / vehicle.n_arms
    cases = []
    facts: dict = {}
    for integrator in integrators:
        model, ix = build_model(vehicle, MultibodyOptions(platform=True, integrator=integrator))
        n_steps = round(sim_s / model.opt.timestep)
        facts = {"physics_hz": 1 / model.opt.timestep, "nv": model.nv}

        # Uncontrolled, the vehicle drifts off hover and, after ~10 s with implicitfast, diverges (MuJoCo's
        # QACC warning and reset): the bare runs restart from hover every RESTART_S of simulated time.
        chunk = round(RESTART_S / model.opt.timestep)
        chunks = [chunk] * (n_steps // chunk) + ([n_steps % chunk] if n_steps % chunk else [])

        def bare(model=model, ix=ix, chunks=chunks):
            data = mujoco.MjData(model)
            for nstep in chunks:
                mujoco.mj_resetData(model, data)
                data.qvel[ix.prop_qvel] = 410.0
                data.ctrl[ix.thrust_actuator] = hover_N
                mujoco.mj_step(model, data, nstep=nstep)
                assert data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0  # (reset clears the counters)

        def bare_batch(model=model, ix=ix, chunks=chunks):
            batch = mujoco.batch.Batch(model, nsim=1, nthread=1)
            for nstep in chunks:
                batch.reset()
                batch.bind("qvel")[:, ix.prop_qvel] = 410.0
                batch.bind("ctrl")[:, ix.thrust_actuator] = hover_N
                for _ in range(nstep // 2):
                    batch.step(nstep=2)

        cases += [(f"{integrator}: bare mj_step, same model (baseline)", bare),
                  (f"{integrator}: bare mujoco.batch, n = 1, 2 substeps a call (the plant's stepping)", bare_batch)]
        for scheme in ("6-input", "12-input"):
            config = RunConfig(fidelity="multibody", scheme=scheme, integrator=integrator)
            cases.append((f"{integrator}: {scheme} closed loop, every effect on",
                          lambda c=config: fly(vehicle, scenario, c)))
    fly(vehicle, dataclasses.replace(scenario, duration_s=0.05), RunConfig(fidelity="multibody"))  # load the kernels
    # Repeats interleave the cases, so that every case samples the same load of the shared machine.
    times: dict[str, list[float]] = {name: [] for name, _ in cases}
    for _ in range(repeats):
        for name, fn in cases:
            times[name].append(median_time(fn, 1))
    rows = [(name, statistics.median(times[name])) for name, _ in cases]
    return rows, sim_s, facts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rows, sim_s, facts = measure(args.repeats)
    print(f"# multibody model, composite-40s ({sim_s:.0f} s simulated, {facts['physics_hz']:.0f} Hz physics, "
          f"nv = {facts['nv']}), median of {args.repeats}")
    for integrator in INTEGRATORS:
        print()
        print_table([r for r in rows if r[0].startswith(f"{integrator}:")], simulated_s=sim_s)


if __name__ == "__main__":
    main()
