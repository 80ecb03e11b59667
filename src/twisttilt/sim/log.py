"""Run log: one row per logged (high-level) tick, SI columns with units in their names."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from twisttilt.files import readable as _readable


@dataclass(frozen=True, slots=True)
class Log:
    """Logged signals: ``columns`` maps a column name to a ``(K,)`` array; all columns have K rows."""

    columns: Mapping[str, np.ndarray]

    def __post_init__(self) -> None:
        lengths = {len(v) for v in self.columns.values()}
        if len(lengths) > 1:
            raise ValueError(f"log columns differ in length: {sorted(lengths)}")
        if "time_s" not in self.columns:
            raise ValueError("a log needs a time_s column")

    def __len__(self) -> int:
        return len(self.columns["time_s"])

    def to_frame(self) -> pd.DataFrame:
        """Return the log as a DataFrame (one row per tick)."""
        return pd.DataFrame(dict(self.columns))

    def write_parquet(self, path: Path) -> None:
        """Write the log as Parquet, atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        try:
            self.to_frame().to_parquet(tmp, index=False)
            _readable(tmp)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
