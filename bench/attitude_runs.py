"""All-attitude manoeuvres on the multibody model: the numbers of the README's "Flying every attitude" table.

    python bench/attitude_runs.py OUT [--seeds 3] [--workers 2] [--scenarios a,b] [--controllers 12-input/pinv,...]

Flies each built-in all-attitude scenario with each controller (12-input with the pseudo-inverse and with the
constrained allocator, 6-input) and seeds 0 … seeds−1, every default multibody effect on, and writes one
``OUT/<scenario>--<controller>--<seed>.json`` (the run's metrics.json plus wall time) per run, then prints the
table: geodesic attitude error RMS / max (deg) and position error RMS / max (mm) after lift-off, mean over seeds,
and how each run ended; `--per-seed` prints one row per run in centimetres with whether it met issue 12's goal.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

SCENARIOS = ("flip-pitch-360", "flip-roll-180", "flip-roll-180-fast", "hold-pitch-90", "orientation-sweep")
CONTROLLERS = ("12-input/pinv", "12-input/qp", "6-input/pinv", "6-input/qp")


def one(args: tuple[str, str, int, str]) -> dict:
    scenario, controller, seed, out = args
    import twisttilt
    from twisttilt.app.commands import metrics_document
    from twisttilt.scenarios import load_scenario
    from twisttilt.sim.loop import RunConfig, fly

    scheme, allocator = controller.split("/")
    t0 = time.perf_counter()
    result = fly(twisttilt.load_vehicle("twist-tilt-quad"), load_scenario(scenario),
                 RunConfig(scheme=scheme, fidelity="multibody", seed=seed, allocator=allocator))
    doc = metrics_document(result) | {"seed": seed, "wall_s": time.perf_counter() - t0,
                                      "simulated_s": float(result.log.columns["time_s"][-1])}
    doc.pop("phases", None)
    path = Path(out) / f"{scenario}--{controller.replace('/', '-')}--{seed}.json"
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def table(docs: list[dict]) -> str:
    import numpy as np

    rows = ["| scenario | controller | completed | attitude RMS (°) | attitude max (°) | position RMS (mm) "
            "| position max (mm) | how the failed ones ended |", "|---|---|---|---:|---:|---:|---:|---|"]
    keys = sorted({(d["scenario"], f"{d['controller']}/{d['allocator']}") for d in docs},
                  key=lambda k: (SCENARIOS.index(k[0]) if k[0] in SCENARIOS else 99, k[1]))
    for scen, ctrl in keys:
        ds = [d for d in docs if (d["scenario"], f"{d['controller']}/{d['allocator']}") == (scen, ctrl)]
        a = [d["after_liftoff"] for d in ds]

        def mean(block, key, scale, a=a):
            vals = [x[block][key] for x in a if x[block][key] is not None]
            return f"{scale * np.mean(vals):.2f}" if vals else "–"

        fails = "; ".join(f"seed {d['seed']}: {d['failure']}" for d in ds if not d["completed"])
        rows.append(f"| {scen} | {ctrl} | {sum(d['completed'] for d in ds)}/{len(ds)} | "
                    f"{mean('rms_error', 'attitude_deg', 1)} | {mean('max_error', 'attitude_deg', 1)} | "
                    f"{mean('rms_error', 'position_m', 1e3)} | {mean('max_error', 'position_m', 1e3)} | {fails} |")
    return "\n".join(rows)


GOAL = {"attitude_rms_deg": 3.0, "attitude_max_deg": 10.0, "position_rms_m": 0.05, "position_max_m": 0.15}
"""Issue 12's accuracy goal after lift-off: geodesic attitude error RMS / max and position error RMS / max."""


def meets_goal(doc: dict) -> bool:
    """Return whether a run completed within :data:`GOAL` after lift-off."""
    a = doc["after_liftoff"]
    if not doc["completed"] or a["rms_error"]["attitude_deg"] is None:
        return False
    return (a["rms_error"]["attitude_deg"] <= GOAL["attitude_rms_deg"]
            and a["max_error"]["attitude_deg"] <= GOAL["attitude_max_deg"]
            and a["rms_error"]["position_m"] <= GOAL["position_rms_m"]
            and a["max_error"]["position_m"] <= GOAL["position_max_m"])


def seed_table(docs: list[dict]) -> str:
    """Return the Markdown table of every run: one row per scenario × controller × seed, errors after lift-off
    (attitude in degrees, position in centimetres) and whether the run met :data:`GOAL`."""
    rows = ["| scenario | controller | seed | ended | attitude RMS (°) | attitude max (°) | position RMS (cm) "
            "| position max (cm) | goal |", "|---|---|---:|---|---:|---:|---:|---:|---|"]

    def order(d):
        return (SCENARIOS.index(d["scenario"]) if d["scenario"] in SCENARIOS else 99,
                f"{d['controller']}/{d['allocator']}", d["seed"])

    for d in sorted(docs, key=order):
        a = d["after_liftoff"]

        def num(block, key, scale, a=a):
            v = a[block][key]
            return "–" if v is None else f"{scale * v:.2f}"

        ended = "completed" if d["completed"] else f"{d['failure_kind']} at {d['failure'].split('at t = ')[-1][:7]}"
        rows.append(f"| {d['scenario']} | {d['controller']}/{d['allocator']} | {d['seed']} | {ended} | "
                    f"{num('rms_error', 'attitude_deg', 1)} | {num('max_error', 'attitude_deg', 1)} | "
                    f"{num('rms_error', 'position_m', 100)} | {num('max_error', 'position_m', 100)} | "
                    f"{'met' if meets_goal(d) else 'not met'} |")
    return "\n".join(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scenarios", default=",".join(SCENARIOS))
    p.add_argument("--controllers", default=",".join(CONTROLLERS))
    p.add_argument("--table-only", action="store_true", help="print the table of the runs already in OUT")
    p.add_argument("--per-seed", action="store_true", help="print one row per run (cm) with the goal met or not")
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    if not a.table_only:
        jobs = [(s, c, seed, str(a.out)) for s in a.scenarios.split(",") for c in a.controllers.split(",")
                for seed in range(a.seeds)]
        with ProcessPoolExecutor(a.workers) as pool:
            for doc in pool.map(one, jobs):
                print(f"{doc['scenario']} {doc['controller']}/{doc['allocator']} seed {doc['seed']}: "
                      f"{'completed' if doc['completed'] else doc['failure']} ({doc['wall_s']:.0f} s wall)", flush=True)
    docs = [json.loads(f.read_text()) for f in sorted(a.out.glob("*.json"))]
    print(seed_table(docs) if a.per_seed else table(docs))


if __name__ == "__main__":
    main()
