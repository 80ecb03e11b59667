"""Write your own scenario file and fly it: a 0.4 m hover, a 30° yaw and a sideways step.

    python examples/custom_scenario.py [OUT_DIR]

A scenario is a TOML file (the built-in ones are in ``src/twisttilt/scenarios/data/``); copy one and edit it.
"""

import sys
from pathlib import Path

import twisttilt
from twisttilt.analysis.metrics import tracking_metrics
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly

SCENARIO = """
schema = 1
name = "my-hover-yaw-step"
description = "Climb to 0.4 m, yaw 30°, step 0.2 m in y, come back"
duration_s = 20.0

[initial]
position_m = [0.0, 0.0, 0.0]
rpy_deg = [0.0, 0.0, 0.0]

[slew]
position_m_s = 0.2
roll_rad_s = 0.1
pitch_rad_s = 0.1
yaw_rad_s = 0.15

[[setpoints]]
t_s = 1.0
z_m = 0.4

[[setpoints]]
t_s = 5.0
yaw_deg = 30.0

[[setpoints]]
t_s = 10.0
y_m = 0.2

[[setpoints]]
t_s = 15.0
y_m = 0.0
yaw_deg = 0.0
"""

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/example-scenario")
out.mkdir(parents=True, exist_ok=True)
path = out / "my-scenario.toml"
path.write_text(SCENARIO)

scenario = load_scenario(path)  # a bad file raises an error naming the file and the key
vehicle = twisttilt.load_vehicle("twist-tilt-quad")
for scheme in ("12-input", "6-input"):
    result = fly(vehicle, scenario, RunConfig(scheme=scheme, fidelity="design"))
    rms = tracking_metrics(result.log.to_frame())["rms_error"]
    print(f"{scheme}: completed {result.completed}, RMS y {100 * rms['y_m']:.2f} cm, yaw {rms['yaw_deg']:.2f}°")
