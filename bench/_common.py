"""Shared helpers of the benchmark scripts: median timing and the Markdown table."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Return the median wall time in s of ``repeats`` calls of ``fn``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def print_table(rows: list[tuple[str, float]], *, simulated_s: float) -> None:
    """Print rows of (what, wall s) as a Markdown table with real-time factors and ratios to the first row."""
    baseline = rows[0][1]
    print("| what | wall s | real-time factor | wall / baseline |")
    print("|---|---:|---:|---:|")
    for name, wall in rows:
        print(f"| {name} | {wall:.3f} | {simulated_s / wall:.1f}× | {wall / baseline:.2f} |")
