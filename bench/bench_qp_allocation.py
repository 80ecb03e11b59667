"""Time per call of the constrained 12-input allocator (daqp QP) next to the pseudo-inverse one (issue 12 item 3).

Run: `.venv/bin/python bench/bench_qp_allocation.py [--calls N] [--batch N]`. Workload: the wrenches of a slow
pitch flip (force direction once round y_B) and of hover with noise, each allocated from the joints the previous
call commanded, so the joint-rate and joint-limit rows are active on part of the calls. Prints, for one vehicle,
the median and p99 wall time of a call (and daqp's own setup + solve time), and for a batch of ``--batch``
vehicles the time per row and allocations per second (the workload's rows, and steady hover rows). Aims
(issue 12): ≤ 50 µs a call, ≥ 100,000 a second batched. The 2-core development machine is shared: read the
figures as ratios.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from twisttilt import load_vehicle
from twisttilt.control.allocation import allocate_12
from twisttilt.control.qp_allocation import allocate_12_qp, qp_allocation_model


def _workload(mg: float, calls: int, rng: np.random.Generator) -> np.ndarray:
    half = calls // 2
    th = np.linspace(0.0, 2 * np.pi, half)
    flip = np.stack([-mg * np.sin(th), 0 * th, mg * np.cos(th), 0 * th, 0 * th, 0 * th], -1)
    hover = np.array([0, 0, mg, 0, 0, 0.0]) + rng.normal(size=(calls - half, 6)) * [1, 1, 3, 0.1, 0.1, 0.1]
    return np.concatenate([flip, hover])


def _single(alloc, U_seq: np.ndarray) -> tuple[np.ndarray, list]:
    prev = np.zeros((4, 2))
    times, results = np.empty(len(U_seq)), []
    for k, U in enumerate(U_seq):
        t0 = time.perf_counter()
        r = alloc(U, prev)
        times[k] = time.perf_counter() - t0
        prev = r.joint_rad
        results.append(r)
    return times, results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=4000)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    vehicle = load_vehicle()
    qm = qp_allocation_model(vehicle, dt_s=0.01)
    mg = vehicle.mass_kg * vehicle.gravity_m_s2
    rng = np.random.default_rng(0)
    U_seq = _workload(mg, args.calls, rng)

    def qp(U, p):
        return allocate_12_qp(U, p, model=qm, thrust_vectors=False)

    def pinv(U, p):
        return allocate_12(U, p, model=qm.base, thrust_vectors=False)

    for f in (qp, pinv):  # compile and warm up
        _single(f, U_seq[:50])
    t_qp, res = _single(qp, U_seq)
    t_pinv, _ = _single(pinv, U_seq)
    solver = np.array([float(r.solve_time_s) for r in res])
    iters = np.array([int(r.iterations) for r in res])
    sat = np.mean([bool(r.saturated) for r in res])
    deg = np.mean([bool(r.degraded) for r in res])

    # Batch: n vehicles at once, each from its own previous joints (taken from the single-call sequence).
    n = args.batch
    idx = rng.integers(0, len(U_seq) - 1, size=n)
    prev_all = np.stack([np.zeros((4, 2))] + [r.joint_rad for r in res])[idx]
    U_b = U_seq[idx]
    best = {}
    for name, f in (("qp", lambda: qp(U_b, prev_all)), ("pinv", lambda: pinv(U_b, prev_all))):
        f()
        walls = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            f()
            walls.append(time.perf_counter() - t0)
        best[name] = float(np.median(walls))

    # The same batch size in steady state: hover wrenches from the joints W⁺U gives them (no limit active, one
    # daqp iteration): the solver-bound floor.
    U_h = U_seq[rng.integers(len(U_seq) // 2, len(U_seq) - 1, size=n)]
    prev_h = pinv(U_h, np.zeros((n, 4, 2))).joint_rad
    qp(U_h, prev_h)
    walls = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        qp(U_h, prev_h)
        walls.append(time.perf_counter() - t0)
    best["qp steady"] = float(np.median(walls))

    us = 1e6
    print(f"workload: {args.calls} calls (slow pitch flip + noisy hover); saturated {sat:.1%}, degraded {deg:.1%}")
    print("| allocator | median µs/call | p99 µs/call | batch n | µs/row | allocations/s |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, t in (("qp (daqp)", t_qp), ("pinv (eq. 5.11)", t_pinv)):
        key = "qp" if name.startswith("qp") else "pinv"
        print(f"| {name} | {np.median(t) * us:.1f} | {np.percentile(t, 99) * us:.1f} | {n} | "
              f"{best[key] / n * us:.2f} | {n / best[key]:,.0f} |")
    print(f"| qp (daqp), steady hover | | | {n} | {best['qp steady'] / n * us:.2f} | {n / best['qp steady']:,.0f} |")
    print(f"daqp's own setup + solve time: median {np.median(solver) * us:.2f} µs, p99 "
          f"{np.percentile(solver, 99) * us:.2f} µs; iterations median {np.median(iters):.0f}, max {iters.max()}")
    print("aims: ≤ 50 µs per call, ≥ 100,000 allocations/s batched")


if __name__ == "__main__":
    main()
