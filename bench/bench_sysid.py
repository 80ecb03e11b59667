"""Wall time of the section 4.2 fits on a synthetic bench set, against reading the same files.

Run: `.venv/bin/python bench/bench_sysid.py [--repeats N]`. Prints medians over repeats; the baseline is
parsing every bench file (twisttilt.sysid.csvio) in the same process, so the ratio says what each fit costs on
top of its I/O. The ESC row is also compared with one forward simulation of its records (the simulator's ODE),
which the fit runs once for its whole-record RMSE. Friction and validation are the friction/validation modules'.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from _common import median_time
from twisttilt.sysid import fits
from twisttilt.sysid.formats import FORMATS
from twisttilt.sysid.synth import synth_bench


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        synth_wall = median_time(lambda: synth_bench(d, seed=0, friction=False, single_arm=False), 1)
        truth = synth_bench(d, seed=0, friction=False, single_arm=False).truth
        rotor = truth.arms[0].rotor
        files = {k: f.files(d) for k, f in FORMATS.items()}
        drag = fits.fit_drag(d / "drag.csv", arm_type="twist-tilt")[0]
        esc_files = files["esc"]
        records = [fits.EscRecord.read(p) for p in esc_files]
        j_spin = rotor.link.inertia_about_origin_axis("z") + rotor.motor.rotor_inertia_kg_m2

        def read_all() -> None:
            for k, paths in files.items():
                for p in paths:
                    FORMATS[k].read(p)

        def forward() -> None:
            fits.simulate_esc(np.column_stack([r.duty for r in records]), records[0].time_s,
                              supply_V=np.array([r.supply_V for r in records]), motor=rotor.motor,
                              drag_coefficient=rotor.drag_coefficient_N_m_s2, inertia_kg_m2=j_spin,
                              omega0_rad_s=np.zeros(len(records)), substep_s=2.5e-3)

        rows = [
            ("read every bench file (baseline)", median_time(read_all, args.repeats)),
            ("fit_thrust", median_time(lambda: fits.fit_thrust(d / "thrust.csv", arm_type="twist-tilt"), args.repeats)),
            ("fit_drag", median_time(lambda: fits.fit_drag(d / "drag.csv", arm_type="twist-tilt"), args.repeats)),
            ("fit_gearmotor", median_time(lambda: fits.fit_gearmotor(d / "gearmotor.csv", motor="m"), args.repeats)),
            ("fit_inductance", median_time(lambda: fits.fit_inductance(d / "inductance.csv", motor="m"), args.repeats)),
            ("fit_encoder", median_time(lambda: fits.fit_encoder(d / "encoder.csv", motor="m"), args.repeats)),
            ("ESC forward simulation of the 3 records", median_time(forward, args.repeats)),
            ("fit_esc (3 supply voltages)", median_time(
                lambda: fits.fit_esc(esc_files, motor_name="propeller-bldc", drag_coefficient=drag.value,
                                     drag_stderr=drag.stderr,
                                     propeller_inertia_kg_m2=rotor.link.inertia_about_origin_axis("z")),
                args.repeats)),
        ]
    base = rows[0][1]
    print(f"synth_bench (section 4.2 files, no friction/single-arm): {synth_wall:.2f} s (1 run)")
    print("| what | median wall s | wall / baseline |")
    print("|---|---:|---:|")
    for name, wall in rows:
        print(f"| {name} | {wall:.4f} | {wall / base:.1f} |")


if __name__ == "__main__":
    main()
