"""RotorPy flying its own quadrotor, timed, for the side-by-side table of bench_all.py (runs in bench/.venv-rotorpy).

Run by `bench/bench_all.py` in a subprocess with the interpreter of the benchmark's own environment
(`bench/setup_rotorpy.sh` creates it: RotorPy 3.0.0 from the package index). Prints one JSON object:
``{"rotorpy": version, "single": {...}, "batched": {...} | {"skipped": reason}}``.

- single: ``rotorpy.environments.Environment`` with RotorPy's Crazyflie (``Multirotor``, its default
  RK45 ``solve_ivp`` step), its ``SE3Control`` and a ``HoverTraj`` at 100 Hz, for ``--duration`` simulated s
  (no early exit); the wall time of ``Environment.run``.
- batched: ``rotorpy.simulate.simulate_batch`` with ``BatchedMultirotor`` (torch, CPU, float64, ``rk4``),
  ``BatchedSE3Control`` and ``BatchedHoverTraj`` for N vehicles, when torch is importable; vehicle-s per wall-s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from importlib.metadata import version


def _single(duration_s: float, repeats: int) -> dict:
    import numpy as np
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.environments import Environment
    from rotorpy.trajectories.hover_traj import HoverTraj
    from rotorpy.vehicles.crazyflie_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    walls = []
    for _ in range(repeats):
        env = Environment(vehicle=Multirotor(quad_params), controller=SE3Control(quad_params),
                          trajectory=HoverTraj(x0=np.array([0.0, 0.0, 0.3])), sim_rate=100)
        t0 = time.perf_counter()
        env.run(t_final=duration_s, terminate=False, plot=False, animate_bool=False, verbose=False)
        walls.append(time.perf_counter() - t0)
        simulated = float(env.result["time"][-1])
    wall = statistics.median(walls)
    return {"what": "Environment.run, Crazyflie, SE3Control, HoverTraj, 100 Hz, RK45 step",
            "simulated_s": simulated, "wall_s": wall, "real_time_factor": simulated / wall}


def _batched(duration_s: float, n: int) -> dict:
    import numpy as np
    import torch
    from rotorpy.controllers.quadrotor_control import BatchedSE3Control
    from rotorpy.sensors.imu import BatchedImu
    from rotorpy.simulate import simulate_batch
    from rotorpy.trajectories.hover_traj import BatchedHoverTraj
    from rotorpy.vehicles.crazyflie_params import quad_params
    from rotorpy.vehicles.multirotor import BatchedMultirotor, BatchedMultirotorParams
    from rotorpy.wind.default_winds import BatchedNoWind
    from rotorpy.world import World

    torch.set_num_threads(2)
    device = torch.device("cpu")
    params = BatchedMultirotorParams([quad_params] * n, n, device)
    x0 = {"x": torch.zeros(n, 3, dtype=torch.double), "v": torch.zeros(n, 3, dtype=torch.double),
          "q": torch.tensor([0, 0, 0, 1.0], dtype=torch.double).repeat(n, 1),
          "w": torch.zeros(n, 3, dtype=torch.double), "wind": torch.zeros(n, 3, dtype=torch.double),
          "rotor_speeds": torch.full((n, 4), 1788.53, dtype=torch.double)}
    vehicles = BatchedMultirotor(params, n, x0, device, integrator="rk4")
    controller = BatchedSE3Control(params, n, device)
    trajectory = BatchedHoverTraj(n, x0=np.tile([0.0, 0.0, 0.3], (n, 1)))
    world = World.empty((-3, 3, -3, 3, -3, 3))
    t0 = time.perf_counter()
    simulate_batch(world, x0, vehicles, controller, trajectory, BatchedNoWind(n), BatchedImu(n, device=device),
                   np.full(n, duration_s), 0.01, 0.25, terminate=False, check_collisions=False)
    wall = time.perf_counter() - t0
    return {"n": n, "simulated_s": duration_s, "wall_s": wall, "vehicle_s_per_wall_s": n * duration_s / wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--batch", type=int, nargs="*", default=[64, 1024])
    ap.add_argument("--batch-duration", type=float, default=10.0)
    args = ap.parse_args()
    out: dict = {"rotorpy": version("rotorpy"), "python": sys.version.split()[0]}
    out["single"] = _single(args.duration, args.repeats)
    try:
        import torch  # noqa: F401
    except ImportError as e:
        out["batched"] = {"skipped": f"RotorPy's batched mode needs torch, not installed here ({e})"}
    else:
        out["batched"] = []
        for n in args.batch:
            try:
                out["batched"].append(_batched(args.batch_duration, n))
            except Exception as e:  # report RotorPy's own failure in the table instead of losing the single run
                out["batched"] = {"skipped": f"simulate_batch failed at N = {n}: {type(e).__name__}: {e}"}
                break
    print(json.dumps(out))


if __name__ == "__main__":
    main()
