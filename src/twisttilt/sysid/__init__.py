"""System identification from bench data (dissertation section 4.2), written back into the vehicle file."""

from twisttilt.sysid.csvio import (
    BenchTable,
    read_bench_constants,
    read_bench_csv,
    read_bench_table,
    write_bench_csv,
)
from twisttilt.sysid.result import BenchDataError, FittedParameter, IllConditionedFit

__all__ = [
    "BenchDataError",
    "BenchTable",
    "FittedParameter",
    "IllConditionedFit",
    "read_bench_constants",
    "read_bench_csv",
    "read_bench_table",
    "write_bench_csv",
]
