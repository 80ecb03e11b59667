"""Results and errors of the system-identification fits (dissertation section 4.2).

Every fit returns :class:`FittedParameter` values that carry their uncertainty and goodness of fit, so the
vehicle writer can record where each number came from. Bad bench data raises :class:`BenchDataError` with the
file, line and column; a fit whose data cannot determine the parameter raises :class:`IllConditionedFit`
instead of returning a number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from twisttilt.errors import InputError


class BenchDataError(InputError):
    """A bench data file is malformed; the message names the file, line, column and what was expected."""

    def __init__(self, path: object, message: str, *, line: int | None = None, column: str | None = None) -> None:
        where = str(path)
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column {column!r}"
        super().__init__(f"{where}: {message}")
        self.path = str(path)
        self.line = line
        self.column = column


class IllConditionedFit(InputError):
    """The data cannot determine a parameter (e.g. all points at one speed); no value is returned."""


@dataclass(frozen=True, slots=True)
class FittedParameter:
    """One identified parameter: value ± 1σ standard error in SI units, and how well the model fits.

    ``name`` is the vehicle-file key path, e.g. ``arm_types.twist-tilt.rotor.thrust_coefficient_N_s2`` or
    ``motors.propeller-bldc.kv_rpm_V``; ``rmse`` is the root-mean-square residual of the fit in the units of
    the fitted quantity (the measured column), ``r2`` the coefficient of determination (None where it is not
    meaningful, e.g. a count).
    """

    name: str
    value: float
    stderr: float
    unit: str
    source_file: str
    n_points: int
    rmse: float
    r2: float | None
    note: str = ""

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("FittedParameter: name must not be empty")
        if not math.isfinite(self.value):
            raise ValueError(f"FittedParameter {self.name}: value {self.value} is not finite")
        if not (math.isfinite(self.stderr) and self.stderr >= 0):
            raise ValueError(f"FittedParameter {self.name}: stderr {self.stderr} must be finite and ≥ 0")
        if self.n_points < 1:
            raise ValueError(f"FittedParameter {self.name}: n_points {self.n_points} must be ≥ 1")
        if not (math.isfinite(self.rmse) and self.rmse >= 0):
            raise ValueError(f"FittedParameter {self.name}: rmse {self.rmse} must be finite and ≥ 0")
        if self.r2 is not None and not math.isfinite(self.r2):
            raise ValueError(f"FittedParameter {self.name}: r2 {self.r2} is not finite")

    @property
    def relative_stderr(self) -> float:
        """Return stderr / |value| (dimensionless; inf for a zero value with nonzero stderr)."""
        if self.value == 0:
            return 0.0 if self.stderr == 0 else math.inf
        return self.stderr / abs(self.value)

    @property
    def key(self) -> str:
        """Return the last component of ``name`` (the vehicle-file key, e.g. ``kv_rpm_V``)."""
        return self.name.rsplit(".", 1)[-1]

    def provenance(self) -> str:
        """Return the source text for the vehicle file, e.g. ``fitted from thrust.csv: 8.31e-05 ± 0.6 % (1σ), …``."""
        rel = self.relative_stderr
        unc = f"{rel * 100:.2g} %" if math.isfinite(rel) else f"{self.stderr:.3g} {self.unit}"
        text = f"fitted from {self.source_file}: {self.value:.4g} ± {unc} (1σ)"
        if self.r2 is not None:
            text += f", R² {self.r2:.4f}"
        text += f", n = {self.n_points}"
        if self.note:
            text += f"; {self.note}"
        return text
