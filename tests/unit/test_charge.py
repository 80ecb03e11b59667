"""Charge and energy tables (section 6.6, Table 6.1) on synthetic current logs with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from twisttilt.analysis.charge import ChargeTable, charge_table, compare_charge_tables

T_END, DT = 40.0, 0.01


def current_log(currents, *, supply_V=24.0, duty=0.6, cumulative=True, t=None) -> pd.DataFrame:
    """A multibody-like log: per-arm motor currents ``currents[i](t)`` (or constants), a constant duty, the ESC
    supply side duty × motor current, exact cumulative charge columns of both sides."""
    t = np.arange(0.0, T_END + DT / 2, DT) if t is None else t
    cols = {"time_s": t}
    supply_I = np.zeros_like(t)
    for i, c in enumerate(currents, start=1):
        current, charge = (c(t) if callable(c) else (np.full_like(t, c), c * t))
        cols[f"prop_current_A_{i}"] = current
        cols[f"esc_supply_current_A_{i}"] = duty * current
        if cumulative:
            cols[f"prop_charge_As_{i}"] = charge
            cols[f"esc_supply_charge_As_{i}"] = duty * charge
        cols[f"esc_duty_{i}"] = np.full_like(t, duty)
        supply_I = supply_I + duty * current
    cols["supply_V"] = np.broadcast_to(supply_V(t) if callable(supply_V) else supply_V, t.shape).astype(float)
    cols["supply_charge_As"] = duty * sum((c * t if not callable(c) else c(t)[1]) for c in currents)
    return pd.DataFrame(cols)


def test_constant_currents_give_duty_times_I_times_T_per_arm():
    """The per-arm charge is the ESC's supply side (duty · I · T); the motor side (I · T) is kept beside it."""
    currents = (14.0, 14.5, 15.5, 15.0)
    fr = current_log(currents)
    tab = charge_table(fr)
    assert tab.source == "cumulative"
    assert tab.arm_names == ("Omega 1", "Omega 2", "Omega 3", "Omega 4")
    assert tab.duration_s == pytest.approx(T_END, rel=1e-12)
    assert tab.charge_As == pytest.approx([0.6 * i * T_END for i in currents], rel=1e-12)
    assert tab.motor_charge_As == pytest.approx([i * T_END for i in currents], rel=1e-12)
    assert tab.total_As == pytest.approx(0.6 * sum(currents) * T_END, rel=1e-12)
    assert tab.motor_total_As == pytest.approx(sum(currents) * T_END, rel=1e-12)
    assert tab.mean_As == pytest.approx(0.6 * np.mean(currents) * T_END, rel=1e-12)
    assert tab.spread_As == pytest.approx(0.6 * 1.5 * T_END, rel=1e-12)
    assert tab.motor_spread_As == pytest.approx(1.5 * T_END, rel=1e-12)
    assert tab.spread_rel == pytest.approx(1.5 / np.mean(currents), rel=1e-12)
    assert tab.mean_current_A == pytest.approx([0.6 * i for i in currents], rel=1e-12)
    supply_I = 0.6 * sum(currents)
    assert tab.supply_charge_As == pytest.approx(supply_I * T_END, rel=1e-12)
    assert tab.supply_charge_As == pytest.approx(tab.total_As, rel=1e-12)  # the arms' supply sides sum to it
    assert tab.supply_energy_Wh == pytest.approx(24.0 * supply_I * T_END / 3600.0, rel=1e-12)

    integrated = charge_table(fr.drop(columns=[c for c in fr.columns if "_charge_As_" in c]))
    assert integrated.source == "integrated"
    assert integrated.charge_As == pytest.approx(tab.charge_As, rel=1e-12)
    assert integrated.motor_charge_As == pytest.approx(tab.motor_charge_As, rel=1e-12)
    # a log written before the supply-side columns existed: duty × motor current, integrated
    old = charge_table(fr.drop(columns=[c for c in fr.columns if c.startswith("esc_supply_")]))
    assert old.source == "duty x motor current"
    assert old.charge_As == pytest.approx(tab.charge_As, rel=1e-12)
    with pytest.raises(ValueError, match="esc_supply_charge_As_1"):
        charge_table(fr.drop(columns=[c for c in fr.columns if c.startswith("esc_")]))


def test_cumulative_and_integrated_agree_on_a_varying_current():
    """I = 14 + 3 sin(2t): the exact integral in the cumulative column, the trapezoid rule at 100 Hz close to it."""

    def arm(k):
        def f(t):
            current = 14.0 + 3.0 * np.sin(2.0 * t + k)
            charge = 14.0 * t - 1.5 * (np.cos(2.0 * t + k) - math.cos(k))
            return current, charge

        return f

    fr = current_log([arm(k) for k in range(4)])
    exact = charge_table(fr)
    integrated = charge_table(fr.drop(columns=[c for c in fr.columns if "_charge_As_" in c]))
    assert integrated.charge_As == pytest.approx(exact.charge_As, rel=1e-6)
    assert integrated.motor_charge_As == pytest.approx(exact.motor_charge_As, rel=1e-6)
    assert exact.motor_charge_As[0] == pytest.approx(14.0 * T_END - 1.5 * (math.cos(2 * T_END) - 1.0), rel=1e-12)


def test_supply_energy_with_a_sagging_supply():
    """Constant current, supply falling linearly 25 → 23 V: E = I·∫V dt = I·T·24 V (the trapezoid rule is exact)."""
    fr = current_log((10.0,) * 4, supply_V=lambda t: 25.0 - 2.0 * t / T_END, duty=0.5)
    tab = charge_table(fr)
    assert tab.supply_energy_Wh == pytest.approx(20.0 * T_END * 24.0 / 3600.0, rel=1e-12)


def test_a_log_cut_from_the_middle_counts_only_its_own_charge():
    fr = current_log((10.0, 11.0, 12.0, 13.0)).iloc[1000:3001].reset_index(drop=True)  # 10 s … 30 s
    tab = charge_table(fr)
    assert tab.motor_charge_As == pytest.approx([10.0 * 20, 11.0 * 20, 12.0 * 20, 13.0 * 20], rel=1e-9)
    assert tab.charge_As == pytest.approx([0.6 * q for q in tab.motor_charge_As], rel=1e-9)
    assert tab.supply_charge_As == pytest.approx(0.6 * 46.0 * 20, rel=1e-9)


def test_design_model_log_raises_naming_the_column():
    t = np.arange(0.0, 1.0, DT)
    design = pd.DataFrame({"time_s": t, "z_m": t, **{f"omega_rad_s_{i}": np.full_like(t, 400.0) for i in range(1, 5)}})
    with pytest.raises(ValueError, match=r"prop_charge_As_1.*prop_current_A_1"):
        charge_table(design)
    with pytest.raises(ValueError, match="time_s"):
        charge_table(design.drop(columns=["time_s"]))


def test_no_supply_columns_and_arm_names():
    fr = current_log((1.0, 2.0)).drop(columns=["supply_V", "supply_charge_As"])
    tab = charge_table(fr, arm_names=["left", "right"])
    assert tab.arm_names == ("left", "right")
    assert tab.supply_charge_As is None and tab.supply_energy_Wh is None
    md = tab.to_markdown()
    assert "| Supply energy | — |" in md
    assert "| left, motor side | 40.00 A·s |" in md and "| Total, motor side | 120.00 A·s |" in md
    with pytest.raises(ValueError, match="3 names but the log has 2 arms"):
        charge_table(fr, arm_names=["a", "b", "c"])


TABLE_6_1 = {  # A·s per arm over the 40 s run
    "12-Input System": (575.12, 574.66, 583.12, 582.92),
    "6-Input System": (593.17, 566.99, 615.55, 588.30),
}


def test_table_6_1_layout_and_the_dissertation_numbers():
    """Typed-in Table 6.1: totals, the ~9 vs ~48 A·s spreads and the ~2 % difference of section 6.6."""
    names = ("Omega 1", "Omega 2", "Omega 3", "Omega 4")
    t12, t6 = (ChargeTable(names, TABLE_6_1[k], 40.0) for k in TABLE_6_1)
    assert t12.total_As == pytest.approx(2316.28 - 0.46, abs=0.005)  # the printed total is 0.46 A·s off its rows
    assert t6.total_As == pytest.approx(2364.01, abs=0.005)
    assert t12.spread_As == pytest.approx(8.46, abs=0.005)  # "roughly 9 A·s"
    assert t6.spread_As == pytest.approx(48.56, abs=0.005)  # "roughly 48 A·s"

    md = compare_charge_tables({"12-input": t12, "6-input": t6})
    lines = md.splitlines()
    assert lines[0] == "|  | 12-input | 6-input | 6-input − 12-input |"
    assert lines[2] == "| Omega 1 | 575.12 A·s | 593.17 A·s | +18.05 A·s (+3.1 %) |"
    assert lines[6] == "| Total | 2315.82 A·s | 2364.01 A·s | +48.19 A·s (+2.1 %) |"
    assert lines[7].startswith("| Spread (max − min) | 8.46 A·s | 48.56 A·s |")
    assert lines[9] == "| Supply charge | — | — | — |"

    single = t12.to_markdown("12-Input System").splitlines()
    assert single[0] == "|  | 12-Input System |"
    assert [row.split(" | ")[0] for row in single[2:7]] == ["| Omega 1", "| Omega 2", "| Omega 3", "| Omega 4",
                                                             "| Total"]


def test_compare_needs_matching_arms_and_to_dict_is_json():
    a = ChargeTable(("Omega 1", "Omega 2"), (1.0, 2.0), 1.0, 1.8, 0.012)
    b = ChargeTable(("Omega 1",), (1.0,), 1.0)
    with pytest.raises(ValueError, match="arms"):
        compare_charge_tables({"a": a, "b": b})
    with pytest.raises(ValueError, match="at least one"):
        compare_charge_tables({})
    zero = ChargeTable(("Omega 1",), (0.0,), 0.0)
    d = zero.to_dict()
    assert d["spread_rel"] is None and d["duration_s"] == 0.0
    assert json.loads(json.dumps(a.to_dict(), allow_nan=False))["arms"] == {"Omega 1": 1.0, "Omega 2": 2.0}
    assert a.to_dict()["supply_energy_Wh"] == 0.012


def test_on_flown_logs(vehicle):
    """A 2 s multibody hover: both charge paths agree (the 500 Hz sum vs the trapezoid rule on the 100 Hz log),
    the supply energy lies between V_min·Q and V_max·Q; a design-model log has no currents."""
    import dataclasses as dc

    from twisttilt.scenarios import load_scenario
    from twisttilt.sim.loop import RunConfig, fly

    sc = dc.replace(load_scenario("hover"), duration_s=2.0)
    fr = fly(vehicle, sc, RunConfig(fidelity="multibody")).log.to_frame()
    tab = charge_table(fr)
    integrated = charge_table(fr.drop(columns=[c for c in fr.columns if "_charge_As_" in c]))
    assert len(tab.charge_As) == len(vehicle.arms)
    assert integrated.charge_As == pytest.approx(tab.charge_As, rel=0.01)  # the spin-up transient: ~0.3 % here
    assert integrated.motor_charge_As == pytest.approx(tab.motor_charge_As, rel=0.01)
    assert all(q > 0 for q in tab.charge_As)
    assert all(0 < s < m for s, m in zip(tab.charge_As, tab.motor_charge_As, strict=True))  # duty < 1
    v, q = fr["supply_V"], tab.supply_charge_As
    assert q == pytest.approx(tab.total_As, rel=1e-12)  # the supply current is the sum of the ESCs' draws
    assert 0 < q < tab.motor_total_As  # supply current = duty × motor current, duty < 1
    assert v.min() * q / 3600 - 1e-12 <= tab.supply_energy_Wh <= v.max() * q / 3600 + 1e-12
    with pytest.raises(ValueError, match="prop_current_A_1"):
        charge_table(fly(vehicle, sc, RunConfig(fidelity="design")).log.to_frame())
