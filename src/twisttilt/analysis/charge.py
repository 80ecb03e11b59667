"""Charge and energy of a run (section 6.6, Table 6.1): per-arm propeller charge, spread, supply energy.

Only the multibody fidelity logs currents. Per arm i it logs both sides of the ESC:

- the **supply side** ``esc_supply_current_A_i`` (what the ESC draws from the 24 V supply: duty × motor current,
  the ESC conserving power) and its running integral ``esc_supply_charge_As_i``;
- the **motor side** ``prop_current_A_i`` (the BLDC model's winding current) and ``prop_charge_As_i``;

both summed at the 500 Hz low-level rate, and ``esc_duty_i``. For the whole vehicle it logs ``supply_V``
(terminal voltage) and ``supply_charge_As`` (the running integral of the supply current, the sum of the arms'
supply-side currents). The design model has none of these columns; :func:`charge_table` then raises a ValueError
naming the column it needs.

Table 6.1's charges are the **supply side**: they came from a current sensor measuring the current consumed at
each propeller speed, i.e. on the supply wires of an ESC. The table's per-arm charge is that side, and the motor
side is kept next to it. The two behave differently: in steady state the motor current is C_τ ω²/k_t + I_0, so the
motor-side Σ charge is the same for any two speed sets with the same Σω²; the supply-side current is
duty·I_motor = (k_e ω + R I_motor) I_motor / V_supply, which grows like ω³ and so punishes an uneven spread of the
same Σω² (the 6-input scheme's yaw by differential speeds).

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
    """Charge drawn over one run: per arm on the ESC's supply side and its motor side (A·s), supply energy (Wh).

    ``charge_As`` is the supply side per arm (Table 6.1's quantity) and ``motor_charge_As`` the motor side (None
    when not known). ``source`` says where the supply-side charge came from: ``"cumulative"`` (the last minus the
    first value of ``esc_supply_charge_As_i``), ``"integrated"`` (trapezoid rule over ``esc_supply_current_A_i``
    at the log rate) or ``"duty x motor current"`` (trapezoid rule over ``esc_duty_i · prop_current_A_i``, for
    logs written before the supply-side columns existed). ``supply_charge_As`` / ``supply_energy_Wh`` (the
    whole vehicle's supply) are None when the log has no supply columns.
    """

    arm_names: tuple[str, ...]
    charge_As: tuple[float, ...]
    duration_s: float
    supply_charge_As: float | None = None
    supply_energy_Wh: float | None = None
    source: str = "cumulative"
    motor_charge_As: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if len(self.charge_As) != len(self.arm_names):
            raise ValueError(f"ChargeTable: {len(self.arm_names)} arm names but {len(self.charge_As)} charges")
        if self.motor_charge_As is not None and len(self.motor_charge_As) != len(self.arm_names):
            raise ValueError(f"ChargeTable: {len(self.arm_names)} arm names but {len(self.motor_charge_As)} "
                             "motor-side charges")

    @property
    def total_As(self) -> float:
        """Sum of the arms' supply-side charge, A·s (Table 6.1's Total)."""
        return float(sum(self.charge_As))

    @property
    def mean_As(self) -> float:
        return self.total_As / len(self.charge_As)

    @property
    def spread_As(self) -> float:
        """Spread between arms: highest minus lowest arm charge (≈8.5 A·s for 12-input, ≈48.6 A·s for 6-input)."""
        return float(max(self.charge_As) - min(self.charge_As))

    @property
    def spread_rel(self) -> float:
        """Spread relative to the mean arm charge (NaN when the mean is 0)."""
        return self.spread_As / self.mean_As if self.mean_As != 0 else float("nan")

    @property
    def motor_total_As(self) -> float | None:
        """Sum of the arms' motor-side charge, A·s (None when not known)."""
        return None if self.motor_charge_As is None else float(sum(self.motor_charge_As))

    @property
    def motor_spread_As(self) -> float | None:
        """Highest minus lowest motor-side arm charge, A·s (None when not known)."""
        m = self.motor_charge_As
        return None if m is None else float(max(m) - min(m))

    @property
    def mean_current_A(self) -> tuple[float, ...]:
        """Mean supply-side current per arm over the run (charge / duration)."""
        return tuple(q / self.duration_s if self.duration_s > 0 else float("nan") for q in self.charge_As)

    def to_dict(self) -> dict:
        """Return a JSON-safe dict (None for NaN); ``arms``/``total_As``/``spread_As`` are the supply side."""

        def safe(v):
            return None if v is None or not math.isfinite(v) else float(v)

        motor = None if self.motor_charge_As is None else {
            n: safe(q) for n, q in zip(self.arm_names, self.motor_charge_As, strict=True)}
        return {
            "arms": {n: safe(q) for n, q in zip(self.arm_names, self.charge_As, strict=True)},
            "total_As": safe(self.total_As), "mean_As": safe(self.mean_As), "spread_As": safe(self.spread_As),
            "spread_rel": safe(self.spread_rel), "duration_s": safe(self.duration_s),
            "motor_arms": motor, "motor_total_As": safe(self.motor_total_As),
            "motor_spread_As": safe(self.motor_spread_As),
            "supply_charge_As": safe(self.supply_charge_As), "supply_energy_Wh": safe(self.supply_energy_Wh),
            "source": self.source,
        }

    def to_markdown(self, label: str = "Charge") -> str:
        """Return the table in the layout of Table 6.1 (one column headed ``label``)."""
        return compare_charge_tables({label: self})


def _arm_columns(frame: pd.DataFrame, schema: LogSchema, signal: str) -> list[tuple[int, str]]:
    """Return ``(arm, column)`` of the per-arm extra signal ``signal`` for every arm the log has it for."""
    return [(i, c) for i in schema.arms if (c := schema.extra_column(signal, i)) in frame.columns]


def _per_arm_charge(frame: pd.DataFrame, t: np.ndarray, cumulative: list[tuple[int, str]],
                    current: list[tuple[int, str]]) -> tuple[list[int], list[float], str] | None:
    """Return (arms, charge A·s, source) from a cumulative column (exact) or a current column (trapezoid rule)."""
    if cumulative:
        return ([i for i, _ in cumulative], [float(frame[c].iloc[-1] - frame[c].iloc[0]) for _, c in cumulative],
                "cumulative")
    if current:
        return ([i for i, _ in current],
                [float(np.trapezoid(frame[c].to_numpy(dtype=float), t)) for _, c in current], "integrated")
    return None


def charge_table(frame: pd.DataFrame, *, arm_names: Sequence[str] | None = None) -> ChargeTable:
    """Return the :class:`ChargeTable` of a multibody run log.

    Per arm i, each side's charge is its cumulative column's last minus first value (``esc_supply_charge_As_i``,
    ``prop_charge_As_i``: exact at the 500 Hz rate at which the plant sums them); without it, the trapezoid rule
    over its current (``esc_supply_current_A_i``, ``prop_current_A_i``) and ``time_s`` (the log rate, so close to,
    not equal to, the cumulative value for a fast-changing current: the first log row holds 0 A from before the
    ESC's first step, and the 500 Hz current is only sampled at 100 Hz; on multibody runs the two differ by about
    0.15–0.5 A·s per arm, ~0.1 % of a 30 s run). A log with neither supply-side column (written before they
    existed) gets the supply side as the trapezoid rule over ``esc_duty_i · prop_current_A_i``.
    Whole supply: charge ``ΔQ = supply_charge_As[-1] − supply_charge_As[0]`` and energy
    ``E = ∫ V·I dt = ∫ V dQ`` with the supply current ``I = dQ/dt``: summed as ``Σ ½(V_k + V_k+1)(Q_k+1 − Q_k)``
    from ``supply_V`` and ``supply_charge_As``, divided by 3600 for Wh.

    ``arm_names`` default to ``"Omega 1" …`` as in Table 6.1. Raises ValueError naming the missing column
    when the log has no per-arm current (a design-model log), no supply-side column nor duty, or no ``time_s``.
    """
    if "time_s" not in frame.columns:
        raise ValueError("charge_table needs the column 'time_s'")
    t = frame["time_s"].to_numpy(dtype=float)
    if len(t) < 2:
        raise ValueError(f"charge_table needs at least 2 log rows, got {len(t)}")
    schema = LogSchema.from_columns(frame.columns)
    motor = _per_arm_charge(frame, t, _arm_columns(frame, schema, "prop_charge_As"),
                            _arm_columns(frame, schema, "prop_current_A"))
    if motor is None:
        raise ValueError(f"charge_table needs the column 'prop_charge_As_1' or 'prop_current_A_1' (per-arm "
                         f"propeller current), which this log lacks: {_DESIGN_HINT}")
    idx, motor_charge, _ = motor
    supply_side = _per_arm_charge(frame, t, _arm_columns(frame, schema, "esc_supply_charge_As"),
                                  _arm_columns(frame, schema, "esc_supply_current_A"))
    if supply_side is None:
        duty = dict(_arm_columns(frame, schema, "esc_duty"))
        current = dict(_arm_columns(frame, schema, "prop_current_A"))
        if not all(i in duty and i in current for i in idx):
            raise ValueError("charge_table needs the per-arm supply side: 'esc_supply_charge_As_1', "
                             "'esc_supply_current_A_1', or 'esc_duty_1' with 'prop_current_A_1' on every arm, "
                             "which this log lacks")
        charge = [float(np.trapezoid(np.clip(frame[duty[i]].to_numpy(dtype=float), 0.0, 1.0)
                                     * frame[current[i]].to_numpy(dtype=float), t)) for i in idx]
        source = "duty x motor current"
    else:
        supply_idx, charge, source = supply_side
        if supply_idx != idx:
            raise ValueError(f"charge_table: the log has the supply side for arms {supply_idx} but the motor side "
                             f"for arms {idx}")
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
        supply_energy_Wh=supply_energy, source=source, motor_charge_As=tuple(motor_charge),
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

    Rows: one per arm (supply side), ``Total``, then ``Spread (max − min)``, ``Spread / mean``; where every table
    has the motor side, one row per arm of it, its ``Total`` and ``Spread``; then ``Supply charge`` and
    ``Supply energy`` (the whole vehicle's supply). With two or more tables, a column ``<scheme> − <first>`` per
    later scheme gives the difference to the first one (in its unit and, in parentheses, relative to the first).
    All tables must have the same arms.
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
    ]
    if all(t.motor_charge_As is not None for t in tables.values()):
        rows += [(f"{arm}, motor side", "A·s", (lambda t, a=a: t.motor_charge_As[a]), 2)
                 for a, arm in enumerate(first.arm_names)]
        rows += [("Total, motor side", "A·s", lambda t: t.motor_total_As, 2),
                 ("Spread, motor side", "A·s", lambda t: t.motor_spread_As, 2)]
    rows += [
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
