"""Charge and energy of a run (section 6.6, Table 6.1): per-arm propeller charge, spread, supply energy.

Only the multibody fidelity logs currents: per arm ``prop_current_A_i`` (the propeller motor current of the
BLDC model, motor side) and ``prop_charge_As_i`` (its running integral, summed at the 500 Hz low-level rate),
and for the whole vehicle ``supply_V`` (terminal voltage) and ``supply_charge_As`` (running integral of the
supply current, ESC supply side: duty × motor current). The design model has none of these columns;
:func:`charge_table` then raises a ValueError naming the column it needs.

As in section 6.6, only the propellers count (the α/β gearmotors, controller and sensors draw under 5 %).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from twisttilt.sim.logschema import LogSchema

_DESIGN_HINT = "design-model logs have no currents; fly the scenario with the multibody fidelity"


@dataclass(frozen=True, slots=True)
class ChargeTable:
    """Charge drawn over one run: per arm (motor side, A·s), supply side (A·s) and supply energy (Wh).

    ``source`` says where the per-arm charge came from: ``"cumulative"`` (the last minus the first value of
    ``prop_charge_As_i``) or ``"integrated"`` (trapezoid rule over ``prop_current_A_i`` at the log rate).
    ``supply_charge_As`` / ``supply_energy_Wh`` are None when the log has no supply columns.
    """

    arm_names: tuple[str, ...]
    charge_As: tuple[float, ...]
    duration_s: float
    supply_charge_As: float | None = None
    supply_energy_Wh: float | None = None
    source: str = "cumulative"

    @property
    def total_As(self) -> float:
        return float(sum(self.charge_As))

    @property
    def mean_As(self) -> float:
        return self.total_As / len(self.charge_As)

    @property
    def spread_As(self) -> float:
        """Spread between arms: highest minus lowest arm charge (≈9 A·s for 12-input, ≈48 A·s for 6-input)."""
        return float(max(self.charge_As) - min(self.charge_As))

    @property
    def spread_rel(self) -> float:
        """Spread relative to the mean arm charge (NaN when the mean is 0)."""
        return self.spread_As / self.mean_As if self.mean_As != 0 else float("nan")

    @property
    def mean_current_A(self) -> tuple[float, ...]:
        """Mean motor current per arm over the run (charge / duration)."""
        return tuple(q / self.duration_s if self.duration_s > 0 else float("nan") for q in self.charge_As)

    def to_dict(self) -> dict:
        """Return a JSON-safe dict (None for NaN)."""

        def safe(v):
            return None if v is None or not math.isfinite(v) else float(v)

        return {
            "arms": {n: safe(q) for n, q in zip(self.arm_names, self.charge_As, strict=True)},
            "total_As": safe(self.total_As), "mean_As": safe(self.mean_As), "spread_As": safe(self.spread_As),
            "spread_rel": safe(self.spread_rel), "duration_s": safe(self.duration_s),
            "supply_charge_As": safe(self.supply_charge_As), "supply_energy_Wh": safe(self.supply_energy_Wh),
            "source": self.source,
        }

    def to_markdown(self, label: str = "Charge") -> str:
        """Return the table in the layout of Table 6.1 (one column headed ``label``)."""
        return compare_charge_tables({label: self})


def _arm_columns(frame: pd.DataFrame, schema: LogSchema, signal: str) -> list[tuple[int, str]]:
    """Return ``(arm, column)`` of the per-arm extra signal ``signal`` for every arm the log has it for."""
    return [(i, c) for i in schema.arms if (c := schema.extra_column(signal, i)) in frame.columns]


def charge_table(frame: pd.DataFrame, *, arm_names: Sequence[str] | None = None) -> ChargeTable:
    """Return the :class:`ChargeTable` of a multibody run log.

    Per arm i the charge is ``prop_charge_As_i[-1] − prop_charge_As_i[0]`` (exact at the 500 Hz rate at which
    the plant sums it); without that column it is ``∫ prop_current_A_i dt`` by the trapezoid rule over
    ``time_s`` (the log rate, so close to, not equal to, the cumulative value for a fast-changing current: the
    first log row holds 0 A from before the ESC's first step, and the 500 Hz current is only sampled at 100 Hz;
    on multibody runs the two differ by about 0.15–0.5 A·s per arm, ~0.1 % of a 30 s run).
    Supply side: charge ``ΔQ = supply_charge_As[-1] − supply_charge_As[0]`` and energy
    ``E = ∫ V·I dt = ∫ V dQ`` with the supply current ``I = dQ/dt``: summed as ``Σ ½(V_k + V_k+1)(Q_k+1 − Q_k)``
    from ``supply_V`` and ``supply_charge_As``, divided by 3600 for Wh.

    ``arm_names`` default to ``"Omega 1" …`` as in Table 6.1. Raises ValueError naming the missing column
    when the log has no per-arm current (a design-model log) or no ``time_s``.
    """
    if "time_s" not in frame.columns:
        raise ValueError("charge_table needs the column 'time_s'")
    t = frame["time_s"].to_numpy(dtype=float)
    if len(t) < 2:
        raise ValueError(f"charge_table needs at least 2 log rows, got {len(t)}")
    schema = LogSchema.from_columns(frame.columns)
    charge_cols = _arm_columns(frame, schema, "prop_charge_As")
    current_cols = _arm_columns(frame, schema, "prop_current_A")
    if charge_cols:
        source = "cumulative"
        idx = [i for i, _ in charge_cols]
        charge = [float(frame[c].iloc[-1] - frame[c].iloc[0]) for _, c in charge_cols]
    elif current_cols:
        source = "integrated"
        idx = [i for i, _ in current_cols]
        charge = [float(np.trapezoid(frame[c].to_numpy(dtype=float), t)) for _, c in current_cols]
    else:
        raise ValueError(f"charge_table needs the column 'prop_charge_As_1' or 'prop_current_A_1' (per-arm "
                         f"propeller current), which this log lacks: {_DESIGN_HINT}")
    if arm_names is None:
        names = tuple(f"Omega {i}" for i in idx)
    else:
        names = tuple(arm_names)
        if len(names) != len(charge):
            raise ValueError(f"arm_names has {len(names)} names but the log has {len(charge)} arms")

    supply_charge = supply_energy = None
    if "supply_charge_As" in frame.columns:
        q = frame["supply_charge_As"].to_numpy(dtype=float)
        supply_charge = float(q[-1] - q[0])
        if "supply_V" in frame.columns:
            v = frame["supply_V"].to_numpy(dtype=float)
            supply_energy = float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(q)) / 3600.0)
    return ChargeTable(
        arm_names=names, charge_As=tuple(charge), duration_s=float(t[-1] - t[0]), supply_charge_As=supply_charge,
        supply_energy_Wh=supply_energy, source=source,
    )


def _cell(v: float | None, unit: str, digits: int = 2) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    return f"{v:.{digits}f} {unit}".rstrip()


def _signed(v: float | None, unit: str, digits: int = 2, ref: float | None = None) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    relative = ref is not None and math.isfinite(ref) and ref != 0
    return f"{v:+.{digits}f} {unit}" + (f" ({100.0 * v / ref:+.1f} %)" if relative else "")


def compare_charge_tables(tables: Mapping[str, ChargeTable]) -> str:
    """Return a Markdown table in the layout of Table 6.1, one column per scheme, plus differences.

    Rows: one per arm, ``Total``, then ``Spread (max − min)``, ``Spread / mean``, ``Supply charge`` and
    ``Supply energy``. With two or more tables, a column ``<scheme> − <first>`` per later scheme gives the
    difference to the first one (in its unit and, in parentheses, relative to the first). All tables must
    have the same arms.
    """
    if not tables:
        raise ValueError("compare_charge_tables needs at least one table")
    labels = list(tables)
    first = tables[labels[0]]
    for name, tab in tables.items():
        if tab.arm_names != first.arm_names:
            raise ValueError(f"table {name!r} has arms {list(tab.arm_names)}, {labels[0]!r} has "
                             f"{list(first.arm_names)}")

    rows: list[tuple[str, str, Callable[[ChargeTable], float | None], int]] = [
        (arm, "A·s", (lambda t, a=a: t.charge_As[a]), 2) for a, arm in enumerate(first.arm_names)
    ]
    rows += [
        ("Total", "A·s", lambda t: t.total_As, 2),
        ("Spread (max − min)", "A·s", lambda t: t.spread_As, 2),
        ("Spread / mean", "%", lambda t: 100.0 * t.spread_rel, 2),
        ("Supply charge", "A·s", lambda t: t.supply_charge_As, 2),
        ("Supply energy", "Wh", lambda t: t.supply_energy_Wh, 3),
    ]
    diffs = labels[1:]
    header = ["", *labels, *(f"{d} − {labels[0]}" for d in diffs)]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for row_name, unit, get, digits in rows:
        cells = [row_name] + [_cell(get(tables[lab]), unit, digits) for lab in labels]
        base = get(first)
        for d in diffs:
            other = get(tables[d])
            diff = None if other is None or base is None else other - base
            # a difference of percentages is in percentage points, and not made relative again
            cells.append(_signed(diff, "pp", digits) if unit == "%" else _signed(diff, unit, digits, base))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
