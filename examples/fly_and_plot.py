"""Fly composite-40s with the 12-input scheme and plot it: the smallest useful twisttilt script.

    python examples/fly_and_plot.py [OUT_DIR] [--fidelity design|multibody]

Writes ``tracking.png`` and ``actuators.png`` into OUT_DIR (default ``runs/example-fly``) and prints the RMS
tracking error per degree of freedom.
"""

import argparse
from pathlib import Path

import twisttilt
from twisttilt.analysis.metrics import tracking_metrics
from twisttilt.analysis.plots import save_actuators, save_tracking
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly

parser = argparse.ArgumentParser()
parser.add_argument("out", nargs="?", type=Path, default=Path("runs/example-fly"))
parser.add_argument("--fidelity", default="design", choices=("design", "multibody"))
args = parser.parse_args()

vehicle = twisttilt.load_vehicle("twist-tilt-quad")
scenario = load_scenario("composite-40s")
result = fly(vehicle, scenario, RunConfig(scheme="12-input", fidelity=args.fidelity))
frame = result.log.to_frame()  # one row per 100 Hz tick; SI columns with units in their names

save_tracking({"12-input": frame}, args.out / "tracking.png", title=f"composite-40s, {args.fidelity} model")
save_actuators(frame, args.out / "actuators.png", title="12-input")
rms = tracking_metrics(frame)["rms_error"]
print(f"completed: {result.completed}; RMS error: "
      + ", ".join(f"{k} {v:.3g}" for k, v in rms.items()) + f"; plots in {args.out}")
