"""Vehicle variations for robustness studies and domain randomisation: scaled copies of a Vehicle."""

from __future__ import annotations

import dataclasses

from twisttilt.vehicle.params import Vehicle


def scaled_vehicle(
    vehicle: Vehicle, *, body_mass: float = 1.0, thrust_coefficient: float = 1.0, drag_coefficient: float = 1.0
) -> Vehicle:
    """Return a copy of ``vehicle`` with the body's mass and inertia, and every rotor's C_p and C_τ, scaled.

    Scaling the body's mass scales its inertia by the same factor (same shape, denser material); the arms,
    offset masses and geometry are unchanged. The provenance of a scaled value is marked as such.
    """
    for name, k in (("body_mass", body_mass), ("thrust_coefficient", thrust_coefficient),
                    ("drag_coefficient", drag_coefficient)):
        if not k > 0:
            raise ValueError(f"{name} scale must be > 0, got {k}")
    body = dataclasses.replace(
        vehicle.body, mass_kg=vehicle.body.mass_kg * body_mass,
        inertia_kg_m2=tuple(i * body_mass for i in vehicle.body.inertia_kg_m2),
    )
    arms = tuple(
        dataclasses.replace(a, rotor=dataclasses.replace(
            a.rotor, thrust_coefficient_N_s2=a.rotor.thrust_coefficient_N_s2 * thrust_coefficient,
            drag_coefficient_N_m_s2=a.rotor.drag_coefficient_N_m_s2 * drag_coefficient))
        for a in vehicle.arms
    )
    note = f"scaled copy (body mass ×{body_mass}, C_p ×{thrust_coefficient}, C_τ ×{drag_coefficient})"
    provenance = {k: f"{v}; {note}" for k, v in vehicle.provenance.items()}
    return dataclasses.replace(vehicle, body=body, arms=arms, provenance=provenance)
