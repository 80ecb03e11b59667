"""Fly 64 design-model vehicles at once from scattered starts: one call, ``(n, …)`` arrays throughout.

    python examples/batch.py

The batch uses the same controller and plant functions as a single run (one vehicle is the n = 1 case).
"""

import numpy as np

import twisttilt
from twisttilt.scenarios import load_scenario
from twisttilt.sim.batch import fly_design_batch
from twisttilt.sim.loop import RunConfig

n = 64
rng = np.random.default_rng(0)
offsets_m = rng.uniform(-0.1, 0.1, size=(n, 3)) * np.array([1.0, 1.0, 0.0])  # start up to 10 cm off in x, y
vehicle = twisttilt.load_vehicle("twist-tilt-quad")
result = fly_design_batch(vehicle, load_scenario("hover"), RunConfig(scheme="6-input", fidelity="design"), n=n,
                          initial_offset_m=offsets_m)
final_m = result.p_WB_m[-1]  # (n, 3): every vehicle's last position
spread_cm = 100 * final_m.std(axis=0)
print(f"{int(result.completed.sum())}/{n} completed; final position spread (std) "
      f"x {spread_cm[0]:.3f} cm, y {spread_cm[1]:.3f} cm, z {spread_cm[2]:.3f} cm")
