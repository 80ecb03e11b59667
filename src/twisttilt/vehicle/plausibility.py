"""Plausibility of a vehicle description: in range, but physically impossible or almost surely a mistake (issue 14).

The loader checks each value against its own range; these checks look at values together, which no range can:
rotors that overlap or sit at one place, a body whose inertia needs more size than the vehicle has (a unit slip:
grams as kilograms, millimetres as metres), too little thrust to hover. Each finding names what it compared and
why it matters; the command line prints them as warnings, and ``--strict`` refuses the vehicle (exit 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from twisttilt.vehicle.params import Vehicle, lumped_mass_properties

OVERLAP_CLEARANCE = 0.0
"""Rotor discs may touch but not overlap: centre distance ≥ r_i + r_j + this (m)."""
GYRATION_FACTOR = 1.0
"""The body's radius of gyration about any principal axis must not exceed this × the vehicle's largest extent."""
MIN_THRUST_TO_WEIGHT = 1.0
"""Σ C_p ω_max² over the weight below this cannot hover (the dissertation's vehicle has about 2.8, section 2.1)."""


@dataclass(frozen=True, slots=True)
class Finding:
    """One implausibility: ``code`` (stable, for tests and scripts) and a one-sentence ``message``."""

    code: str
    message: str


def plausibility_findings(vehicle: Vehicle) -> tuple[Finding, ...]:
    """Return the :class:`Finding` s of ``vehicle`` (empty for a plausible vehicle, such as the shipped one)."""
    out: list[Finding] = []
    centres = np.array([a.p_BA_m for a in vehicle.arms])
    radii = np.array([0.5 * a.rotor.diameter_m for a in vehicle.arms])
    for i, j in combinations(range(len(vehicle.arms)), 2):
        d = float(np.linalg.norm(centres[i] - centres[j]))
        a, b = vehicle.arms[i].name, vehicle.arms[j].name
        if d < 1e-6:
            out.append(Finding("rotors-coincide", f"the rotors of arms {a} and {b} are at one place ({d * 1e3:.3g} mm "
                                                  "apart): the wrench map loses rank"))
        elif d < radii[i] + radii[j] + OVERLAP_CLEARANCE:
            out.append(Finding("rotors-overlap", f"the rotor discs of arms {a} and {b} overlap: centres {d:.3g} m "
                                                 f"apart, radii {radii[i]:.3g} + {radii[j]:.3g} m"))
    extent = float(np.max(np.linalg.norm(centres[:, :2], axis=1) + radii))
    mp = lumped_mass_properties(vehicle)
    moments = np.linalg.eigvalsh(np.asarray(mp.inertia_com_B_kg_m2, dtype=float))
    gyration = np.sqrt(np.maximum(moments, 0.0) / mp.mass_kg)
    if gyration.max() > GYRATION_FACTOR * extent:
        out.append(Finding("inertia-too-large", f"the vehicle's radius of gyration {gyration.max():.3g} m exceeds its "
                                                f"largest extent {extent:.3g} m (inertia {moments.max():.3g} kg·m² "
                                                f"for {mp.mass_kg:.3g} kg): a unit slip?"))
    thrust = sum(a.rotor.thrust_coefficient_N_s2 * a.rotor.max_speed_rad_s ** 2 for a in vehicle.arms)
    weight = mp.mass_kg * vehicle.gravity_m_s2
    if thrust < MIN_THRUST_TO_WEIGHT * weight:
        out.append(Finding("cannot-hover", f"the rotors' full thrust {thrust:.3g} N is below the weight {weight:.3g} N "
                                           f"(thrust-to-weight {thrust / weight:.2f} < {MIN_THRUST_TO_WEIGHT:g})"))
    return tuple(out)


FIT_FACTOR = 10.0
"""A fitted parameter more than this factor from the base vehicle's (either way) is reported: a unit slip (grams
under a ``[kg]`` header: 1000×; millimetres as metres) fits as well as the right units, so R² cannot tell."""


def _numbers(obj, path: str = ""):
    """Yield ``(dotted path, value)`` of every finite float field in the dataclass tree ``obj`` (arms by name)."""
    from dataclasses import fields, is_dataclass

    if is_dataclass(obj):
        for f in fields(obj):
            if f.name in ("provenance", "source", "name"):
                continue
            yield from _numbers(getattr(obj, f.name), f"{path}{f.name}.")
    elif isinstance(obj, tuple | list):
        for i, item in enumerate(obj):
            label = getattr(item, "name", None) or str(i)
            yield from _numbers(item, f"{path[:-1]}[{label}].")
    elif isinstance(obj, float) and np.isfinite(obj):
        yield path[:-1], obj


def fit_findings(fitted: Vehicle, base: Vehicle, *, factor: float = FIT_FACTOR) -> tuple[Finding, ...]:
    """Return a ``fit-far-from-base`` :class:`Finding` for each parameter of ``fitted`` more than ``factor`` times
    larger or smaller than the same parameter of ``base`` (the vehicle the fit started from); parameters the base
    has as 0, or not at all, are not compared."""
    ref = dict(_numbers(base))
    out = []
    for key, value in _numbers(fitted):
        b = ref.get(key)
        if b is None or b == 0.0 or value == b:
            continue
        ratio = value / b
        if not (1.0 / factor <= abs(ratio) <= factor) or ratio < 0:
            out.append(Finding("fit-far-from-base", f"fitted {key} = {value:.4g} is {ratio:.3g}× the base vehicle's "
                                                    f"{b:.4g}: a unit slip in a bench file (grams as kilograms, mm "
                                                    "as m)?"))
    return tuple(out)
