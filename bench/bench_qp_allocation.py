"""Time per call of the constrained 12-input allocator (daqp QP) next to the pseudo-inverse one (issue 12 item 3).

Run: `.venv/bin/python bench/bench_qp_allocation.py [--calls N] [--batch N] [--rounds N]`. Workload: the wrenches
of a slow pitch flip (force direction once round y_B) and of hover with noise, each allocated from the joints the
previous call commanded, so the joint-rate and joint-limit rows are active on part of the calls. Two solve paths
of the same allocator are timed, alternating in the same process: daqp's C solver called from compiled code (the
default, ``kernels.daqp_quadprog_rows``) and ``daqp.solve`` called once per row from Python (the fallback, and
the code before; ``kernels.daqp_from_python``). Prints, for one vehicle, the median and p99 wall time of a call
(and daqp's own setup + solve time), and for a batch of ``--batch`` vehicles the time per row and allocations per
second (the workload's rows, and steady hover rows), each with the pseudo-inverse beside it and the ratio of the
two paths. Aims (issue 12): ≤ 50 µs a call, ≥ 100,000 a second batched. The 2-core development machine is
shared: read the figures as ratios.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np

from twisttilt import kernels, load_vehicle
from twisttilt.control.allocation import allocate_12
from twisttilt.control.qp_allocation import allocate_12_qp, qp_allocation_model

PATHS = {"compiled": contextlib.nullcontext, "python": kernels.daqp_from_python}
"""The two solve paths: daqp's C entry point from compiled code, and daqp.solve from Python (before)."""


def _workload(mg: float, calls: int, rng: np.random.Generator) -> np.ndarray:
    half = calls // 2
    th = np.linspace(0.0, 2 * np.pi, half)
    flip = np.stack([-mg * np.sin(th), 0 * th, mg * np.cos(th), 0 * th, 0 * th, 0 * th], -1)
    hover = np.array([0, 0, mg, 0, 0, 0.0]) + rng.normal(size=(calls - half, 6)) * [1, 1, 3, 0.1, 0.1, 0.1]
    return np.concatenate([flip, hover])


def _single(alloc, U_seq: np.ndarray) -> tuple[np.ndarray, list]:
    """Each call from the joints (and the transits, as the controller memory) the previous one commanded."""
    prev, transit = np.zeros((4, 2)), None
    times, results = np.empty(len(U_seq)), []
    for k, U in enumerate(U_seq):
        t0 = time.perf_counter()
        r = alloc(U, prev, transit)
        times[k] = time.perf_counter() - t0
        prev, transit = r.joint_rad, getattr(r, "transit_rad", None)
        results.append(r)
    return times, results


def _wall(f, repeats: int) -> list[float]:
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        walls.append(time.perf_counter() - t0)
    return walls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=4000)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=5, help="batch calls per path and round")
    ap.add_argument("--rounds", type=int, default=3, help="alternations of the two paths (and the pseudo-inverse)")
    args = ap.parse_args()

    vehicle = load_vehicle()
    qm = qp_allocation_model(vehicle, dt_s=0.01)
    mg = vehicle.mass_kg * vehicle.gravity_m_s2
    rng = np.random.default_rng(0)
    U_seq = _workload(mg, args.calls, rng)

    def qp(U, p, t=None):
        return allocate_12_qp(U, p, model=qm, thrust_vectors=False, transit_rad=t)

    def pinv(U, p, t=None):
        return allocate_12(U, p, model=qm.base, thrust_vectors=False)

    if kernels.daqp_entry() is None:
        raise SystemExit("daqp's C entry point is not available here: nothing to compare")
    for path in PATHS.values():  # compile and warm up
        with path():
            _single(qp, U_seq[:50])
    _single(pinv, U_seq[:50])

    # Batch rows: n vehicles at once, each from its own previous joints (taken from the single-call sequence);
    # and the same batch size in steady state: hover wrenches from the joints W⁺U gives them (no limit active,
    # one daqp iteration).
    n = args.batch
    _, res = _single(qp, U_seq)
    idx = rng.integers(0, len(U_seq) - 1, size=n)
    prev_all = np.stack([np.zeros((4, 2))] + [r.joint_rad for r in res])[idx]
    transit_all = np.stack([np.full((4, 2), np.nan)] + [r.transit_rad for r in res])[idx]
    U_b = U_seq[idx]
    U_h = U_seq[rng.integers(len(U_seq) // 2, len(U_seq) - 1, size=n)]
    prev_h = pinv(U_h, np.zeros((n, 4, 2))).joint_rad
    b_deg = qp(U_b, prev_all, transit_all)

    single: dict[str, list[np.ndarray]] = {"compiled": [], "python": [], "pinv": []}
    batch: dict[str, list[float]] = {k: [] for k in ("compiled", "python", "pinv", "compiled hover", "python hover",
                                                     "pinv hover")}
    for _ in range(args.rounds):  # alternate: the machine's load drifts
        for name, path in PATHS.items():
            with path():
                t, res_path = _single(qp, U_seq)
                single[name].append(t)
                if name == "compiled":
                    res = res_path
                qp(U_b, prev_all, transit_all)
                batch[name] += _wall(lambda: qp(U_b, prev_all, transit_all), args.repeats)
                qp(U_h, prev_h)
                batch[f"{name} hover"] += _wall(lambda: qp(U_h, prev_h), args.repeats)
        t, _ = _single(pinv, U_seq)
        single["pinv"].append(t)
        batch["pinv"] += _wall(lambda: pinv(U_b, prev_all), args.repeats)
        batch["pinv hover"] += _wall(lambda: pinv(U_h, prev_h), args.repeats)

    solver = np.array([float(r.solve_time_s) for r in res])
    iters = np.array([int(r.iterations) for r in res])
    sat = np.mean([bool(r.saturated) for r in res])
    deg = np.mean([bool(r.degraded) for r in res])
    us = 1e6
    med = {k: float(np.median(np.concatenate(v))) for k, v in single.items()}
    p99 = {k: float(np.percentile(np.concatenate(v), 99)) for k, v in single.items()}
    row = {k: float(np.median(v)) / n for k, v in batch.items()}
    print(f"workload: {args.calls} calls (slow pitch flip + noisy hover); saturated {sat:.1%}, degraded {deg:.1%}; "
          f"batch of {n}: degraded {np.mean(b_deg.degraded):.1%}, rewinding {np.mean(b_deg.rewinding.any(-1)):.1%}; "
          f"{args.rounds} alternating rounds, medians")
    print("| allocator | median µs/call | p99 µs/call | batch n | µs/row | allocations/s | hover batch µs/row | "
          "hover allocations/s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for key, label in (("compiled", "qp, daqp's C solver from compiled code"),
                       ("python", "qp, daqp.solve from Python (the fallback)"), ("pinv", "pseudo-inverse (eq. 5.11)")):
        print(f"| {label} | {med[key] * us:.1f} | {p99[key] * us:.1f} | {n} | {row[key] * us:.2f} | "
              f"{1 / row[key]:,.0f} | {row[key + ' hover'] * us:.2f} | {1 / row[key + ' hover']:,.0f} |")
    print(f"python / compiled: one vehicle {med['python'] / med['compiled']:.2f}× (p99 "
          f"{p99['python'] / p99['compiled']:.2f}×), batch {row['python'] / row['compiled']:.2f}×, hover batch "
          f"{row['python hover'] / row['compiled hover']:.2f}×; compiled / pinv: one vehicle "
          f"{med['compiled'] / med['pinv']:.2f}×, batch {row['compiled'] / row['pinv']:.1f}×")
    print(f"daqp's own setup + solve time: median {np.median(solver) * us:.2f} µs, p99 "
          f"{np.percentile(solver, 99) * us:.2f} µs; iterations median {np.median(iters):.0f}, max {iters.max()}")
    print("aims: ≤ 50 µs per call, ≥ 100,000 allocations/s batched")


if __name__ == "__main__":
    main()
