"""Make your own vehicle file from the built-in one (a heavier body) and fly it.

    python examples/custom_vehicle.py [OUT_DIR]

Every number of a vehicle file is ``{ value = …, source = "…" }``; the loader checks each one and names the
file and key of anything it cannot accept. Here the body mass is raised by 0.5 kg; the controller models the
vehicle it is given, so it hovers the heavier body with higher rotor speeds.
"""

import sys
from pathlib import Path

import twisttilt
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly
from twisttilt.vehicle import lumped_mass_properties
from twisttilt.vehicle.loader import vehicle_path

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/example-vehicle")
out.mkdir(parents=True, exist_ok=True)

text = vehicle_path("twist-tilt-quad").read_text(encoding="utf-8")
old = 'mass_kg = { value = 3.459, source = "dissertation Table 2.1 (body)" }'
new = 'mass_kg = { value = 3.959, source = "assumed: the dissertation body with a 0.5 kg camera" }'
assert old in text, "the built-in vehicle file changed: update this example"
path = out / "heavy-quad.toml"
path.write_text(text.replace(old, new).replace('name = "twist-tilt-quad"', 'name = "heavy-quad"'))

scenario = load_scenario("hover")
for name in ("twist-tilt-quad", path):
    vehicle = twisttilt.load_vehicle(name)
    frame = fly(vehicle, scenario, RunConfig(fidelity="design")).log.to_frame()
    omega = frame[[c for c in frame.columns if c.startswith("omega_rad_s_")]].iloc[-1].mean()
    print(f"{vehicle.name}: total mass {lumped_mass_properties(vehicle).mass_kg:.3f} kg, "
          f"hover speed {omega:.1f} rad/s, final z {frame['z_m'].iloc[-1]:.4f} m")
