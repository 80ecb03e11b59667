"""Vehicle variations for robustness studies and domain randomisation (issue 6).

Two ways to get a vehicle that differs from the nominal one:

- :func:`scaled_vehicle`: fixed scale factors on the body mass and the rotor coefficients;
- ``--vary`` specs (:func:`parse_variation`, :func:`draw_variations`, :func:`varied_vehicle`): random
  draws of the parameters in :data:`PARAMETERS`, e.g. ``"mass=±5%"``, ``"cp=±3%"``, ``"com_x=±5mm"``,
  ``"supply_V=±1V"``, ``"sensor_noise=±50%"``.

A spec ``NAME=±X%`` draws a factor uniformly in [1 − X/100, 1 + X/100]; ``NAME=±X UNIT`` draws an offset
uniformly in [−X, +X] (converted to SI). Every draw uses one uniform number per *known* parameter, in the
fixed order of :data:`PARAMETERS`, whatever specs are given: the mass drawn for a seed is the same whether or
not C_p varies too, and the order of the ``--vary`` options does not matter.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from twisttilt.errors import InputError
from twisttilt.vehicle.params import GearMotor, Vehicle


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


# ---------------------------------------------------------------------------------------------- --vary specs


class VariationError(InputError):
    """A ``--vary`` spec is invalid: names the spec, what was expected and the known parameter names."""


_LENGTH_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


@dataclass(frozen=True, slots=True)
class Parameter:
    """A parameter a ``--vary`` spec may name: what it changes and which spec forms it takes."""

    description: str
    relative: bool  # accepts ``±X%`` (a factor on the nominal value)
    units: Mapping[str, float] = field(default_factory=dict)  # absolute forms ``±X UNIT`` → SI factor
    si_unit: str = ""  # unit of an absolute offset in SI (column names)


PARAMETERS: dict[str, Parameter] = {
    "mass": Parameter("body mass and inertia (same shape; the arms are unchanged)", relative=True),
    "com_x": Parameter("body centre-of-mass offset along x_B", relative=False, units=_LENGTH_UNITS, si_unit="m"),
    "com_y": Parameter("body centre-of-mass offset along y_B", relative=False, units=_LENGTH_UNITS, si_unit="m"),
    "com_z": Parameter("body centre-of-mass offset along z_B", relative=False, units=_LENGTH_UNITS, si_unit="m"),
    "cp": Parameter("thrust coefficient C_p of every rotor", relative=True),
    "ctau": Parameter("drag coefficient C_τ of every rotor", relative=True),
    "joint_kt": Parameter("torque constant k_t of every joint gearmotor", relative=True),
    "joint_resistance": Parameter("winding resistance of every joint gearmotor", relative=True),
    "joint_friction": Parameter("viscous, Coulomb and Stribeck friction of every joint gearmotor", relative=True),
    "joint_inertia": Parameter("rotor inertia J_in of every joint gearmotor", relative=True),
    "prop_kv": Parameter("Kv of every propeller motor", relative=True),
    "prop_resistance": Parameter("winding resistance of every propeller motor", relative=True),
    "sensor_noise": Parameter("scale on every pose-sensor noise standard deviation (multibody)", relative=True),
    "supply_V": Parameter("propeller supply voltage (multibody; the ESC map keeps the nominal)", relative=True,
                          units={"V": 1.0}, si_unit="V"),
}
"""Every parameter ``--vary`` knows, in the order in which a draw consumes its uniform numbers (never reorder;
append new parameters at the end, so that old seeds keep their draws)."""

_SPEC = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*(?:±|\+-|\+/-)\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)"
                   r"\s*(%|[A-Za-z]+)\s*$")


@dataclass(frozen=True, slots=True)
class Variation:
    """One parsed ``--vary`` spec: parameter ``name`` varies by ± ``half_width`` (a fraction, or SI units)."""

    name: str
    half_width: float
    relative: bool
    spec: str = ""

    def __post_init__(self) -> None:
        if self.name not in PARAMETERS:
            raise VariationError(f"unknown parameter {self.name!r}; known: {', '.join(PARAMETERS)}")
        p = PARAMETERS[self.name]
        if (self.relative and not p.relative) or (not self.relative and not p.units):
            raise VariationError(f"parameter {self.name!r} takes {_forms(self.name)}")
        if not (math.isfinite(self.half_width) and self.half_width >= 0):
            raise VariationError(f"half width of {self.name!r} must be a finite number ≥ 0, got {self.half_width}")
        if self.relative and self.half_width >= 1.0:
            raise VariationError(f"relative variation of {self.name!r} must be below ±100 % (a factor > 0), "
                                 f"got ±{100 * self.half_width:g} %")

    @property
    def column(self) -> str:
        """Return the name of this draw's column in a sweep table: ``mass_factor``, ``com_x_offset_m`` …"""
        return f"{self.name}_factor" if self.relative else f"{self.name}_offset_{PARAMETERS[self.name].si_unit}"


def _forms(name: str) -> str:
    p = PARAMETERS[name]
    forms = ["±X%"] if p.relative else []
    forms += [f"±X{u}" for u in p.units]
    return " or ".join(forms)


def parse_variation(spec: str) -> Variation:
    """Return the :class:`Variation` of a spec such as ``"mass=±5%"``, ``"com_x=±5mm"`` or ``"supply_V=+-1V"``.

    ``+-`` and ``+/-`` may stand for ``±``. Raises :class:`VariationError` naming the spec, what was expected
    and the known parameter names.
    """
    m = _SPEC.match(spec) if isinstance(spec, str) else None
    if m is None:
        raise VariationError(f"--vary {spec!r}: expected NAME=±X% or NAME=±X UNIT (e.g. 'mass=±5%', "
                             f"'com_x=±5mm'); known names: {', '.join(PARAMETERS)}")
    name, number, unit = m.group(1), float(m.group(2)), m.group(3)
    if name not in PARAMETERS:
        raise VariationError(f"--vary {spec!r}: unknown parameter {name!r}; known: {', '.join(PARAMETERS)}")
    p = PARAMETERS[name]
    if unit == "%":
        if not p.relative:
            raise VariationError(f"--vary {spec!r}: {name} takes {_forms(name)} (its nominal may be 0)")
        try:
            return Variation(name, number / 100.0, True, spec)
        except VariationError as e:
            raise VariationError(f"--vary {spec!r}: {e}") from None
    if unit not in p.units:
        raise VariationError(f"--vary {spec!r}: unit {unit!r} is not one {name} takes; expected {_forms(name)}")
    return Variation(name, number * p.units[unit], False, spec)


def parse_variations(specs: Sequence[str]) -> tuple[Variation, ...]:
    """Return the parsed specs, each parameter at most once (else :class:`VariationError` naming both specs)."""
    if isinstance(specs, str):
        specs = (specs,)
    out: dict[str, Variation] = {}
    for spec in specs:
        v = parse_variation(spec)
        if v.name in out:
            raise VariationError(f"--vary {spec!r}: {v.name} is already varied by {out[v.name].spec!r}")
        out[v.name] = v
    return tuple(out.values())


def draw_variations(variations: Sequence[Variation], rng: np.random.Generator) -> dict[str, float]:
    """Return one draw ``{column: value}``: a factor for a relative spec, an SI offset for an absolute one.

    Consumes exactly ``len(PARAMETERS)`` uniform numbers in [−1, 1) from ``rng``, one per known parameter in
    the order of :data:`PARAMETERS`, so a parameter's draw does not depend on which others vary.
    """
    u = rng.uniform(-1.0, 1.0, size=len(PARAMETERS))
    index = {name: i for i, name in enumerate(PARAMETERS)}
    return {v.column: (1.0 + v.half_width * float(u[index[v.name]])) if v.relative
            else v.half_width * float(u[index[v.name]]) for v in variations}


def _value(variations: Sequence[Variation], drawn: Mapping[str, float], name: str,
           nominal: float) -> float:
    """Return the varied value of parameter ``name`` (``nominal`` when it does not vary)."""
    for v in variations:
        if v.name == name:
            return nominal * drawn[v.column] if v.relative else nominal + drawn[v.column]
    return nominal


def sensor_noise_scale(variations: Sequence[Variation], drawn: Mapping[str, float]) -> float:
    """Return the factor on every sensor-noise standard deviation of a draw (1 when it does not vary)."""
    return _value(variations, drawn, "sensor_noise", 1.0)


def check_variations(vehicle: Vehicle, variations: Sequence[Variation]) -> None:
    """Raise :class:`VariationError` when some draw of ``variations`` would leave what the vehicle file may hold
    (issue 14: ``--vary com_x=±1e9m`` flew 870 km off centre): a body centre of mass beyond the loader's ±2 m
    (:data:`~twisttilt.vehicle.loader.COM_LIMIT_M`), a supply voltage at or below 0 V. Checked before any run."""
    from twisttilt.vehicle.loader import COM_LIMIT_M

    for v in variations:
        if v.name.startswith("com_") and not v.relative:
            axis = "xyz".index(v.name[-1])
            nominal = vehicle.body.com_m[axis]
            worst = abs(nominal) + v.half_width
            if worst > COM_LIMIT_M:
                raise VariationError(f"--vary {v.spec or v.name}: draws reach a body centre of mass of {worst:g} m "
                                     f"along {v.name[-1]}; the vehicle file allows ±{COM_LIMIT_M:g} m")
        if v.name == "supply_V" and vehicle.supply is not None:
            low = (vehicle.supply.nominal_V - v.half_width if not v.relative
                   else vehicle.supply.nominal_V * (1 - v.half_width))
            if low <= 0:
                raise VariationError(f"--vary {v.spec or v.name}: draws reach a supply of {low:g} V; expected a half "
                                     f"width that keeps it > 0 V (nominal {vehicle.supply.nominal_V:g} V)")


def varied_vehicle(vehicle: Vehicle, variations: Sequence[Variation], drawn: Mapping[str, float]) -> Vehicle:
    """Return the plant vehicle of one draw: ``vehicle`` with every varied parameter changed.

    Body mass scales the body's inertia by the same factor (same shape); the CoM offsets add to the body's
    centre of mass; C_p, C_τ and the motor parameters change on every arm alike; the supply's nominal and empty
    voltages scale together (the battery curve keeps its shape). ``sensor_noise`` is not a vehicle parameter
    (see :func:`sensor_noise_scale`). The provenance of the copy says it is randomised and how.
    """
    missing = [v.column for v in variations if v.column not in drawn]
    if missing:
        raise VariationError(f"draw has no value for {missing}; it has {sorted(drawn)}")

    def val(name: str, nominal: float) -> float:
        return _value(variations, drawn, name, nominal)

    b = vehicle.body
    body = dataclasses.replace(
        b, mass_kg=val("mass", b.mass_kg), inertia_kg_m2=tuple(val("mass", i) for i in b.inertia_kg_m2),
        com_m=(val("com_x", b.com_m[0]), val("com_y", b.com_m[1]), val("com_z", b.com_m[2])),
    )

    def joint_motor(mo):
        if mo is None:
            return None
        return dataclasses.replace(
            mo, torque_constant_N_m_A=val("joint_kt", mo.torque_constant_N_m_A),
            resistance_ohm=val("joint_resistance", mo.resistance_ohm),
            viscous_N_m_s_rad=val("joint_friction", mo.viscous_N_m_s_rad),
            coulomb_N_m=val("joint_friction", mo.coulomb_N_m), stribeck_N_m=val("joint_friction", mo.stribeck_N_m),
            rotor_inertia_kg_m2=val("joint_inertia", mo.rotor_inertia_kg_m2),
        )

    def prop_motor(mo):
        if mo is None:
            return None
        return dataclasses.replace(mo, kv_rpm_V=val("prop_kv", mo.kv_rpm_V),
                                   resistance_ohm=val("prop_resistance", mo.resistance_ohm))

    arms = tuple(
        dataclasses.replace(
            a, joints=tuple(dataclasses.replace(j, motor=joint_motor(j.motor)) for j in a.joints),
            rotor=dataclasses.replace(
                a.rotor, thrust_coefficient_N_s2=val("cp", a.rotor.thrust_coefficient_N_s2),
                drag_coefficient_N_m_s2=val("ctau", a.rotor.drag_coefficient_N_m_s2), motor=prop_motor(a.rotor.motor)),
        )
        for a in vehicle.arms
    )
    supply = vehicle.supply
    if any(v.name == "supply_V" for v in variations):
        if supply is None:
            raise VariationError(f"vehicle {vehicle.name!r} has no [supply] table, so supply_V cannot vary")
        nominal = val("supply_V", supply.nominal_V)
        if not nominal > 0:
            raise VariationError(f"supply_V drew {nominal} V, which is not > 0; use a smaller half width")
        supply = dataclasses.replace(supply, nominal_V=nominal, empty_V=supply.empty_V * nominal / supply.nominal_V)
    note = "randomised copy (" + ", ".join(f"{v.column} = {drawn[v.column]:.6g}" for v in variations) + ")"
    provenance = {k: f"{p}; {note}" for k, p in vehicle.provenance.items()}
    return dataclasses.replace(vehicle, body=body, arms=arms, supply=supply, provenance=provenance)


# ------------------------------------------------------------------------------------------------------------
# A joint's own gearmotor (α and β are two motors, each with its own N, k_t, R, J_in, L and friction)
# ------------------------------------------------------------------------------------------------------------

BETA_GEARMOTOR_50_TO_1: dict[str, tuple[float, str]] = {
    "gear_ratio": (50.0, "assumed alternative: a 50:1 gearhead on beta (100:1 on alpha), so that the bench shows "
                   "beta deflected more than alpha by precession while beta turns faster (docs/joint-motors.md)"),
    "encoder_counts_per_rev": (3200, "assumed alternative: the same 64-count motor-shaft encoder × 50:1"),
}
"""A documented alternative β gearmotor (not the built-in vehicle's): the built-in one with a 50:1 instead of a
100:1 gearhead, everything else (motor k_t, R, J_in, L, friction) alike. Its reflected rotor inertia N² J_in is a
quarter (0.005 kg·m²), so the held β joint yields to α's precession torque more than the held α (0.029 kg·m² in
all) yields to β's, and its no-load speed V/(N k_e) doubles. See docs/joint-motors.md for what it changes."""


def with_joint_motor(
    vehicle: Vehicle, joint: str, changes: Mapping[str, float | tuple[float, str]], *, motor_name: str | None = None
) -> Vehicle:
    """Return a copy of ``vehicle`` whose joint ``joint`` has, on every arm, its own gearmotor with ``changes``.

    ``changes`` maps :class:`~twisttilt.vehicle.params.GearMotor` fields to values, or to ``(value, source)``
    pairs whose source becomes the provenance of ``motors.<motor_name>.<field>``. The new motor is named
    ``motor_name`` (default: ``<joint>-gearmotor``); the other joints keep theirs, even where they shared one.
    The vehicle is renamed ``<name>-<motor_name>``. Raises InputError for a joint that no arm has or that has no
    gearmotor, or an unknown field.
    """
    name = motor_name or f"{joint}-gearmotor"
    values = {k: (v[0] if isinstance(v, tuple) else v) for k, v in changes.items()}
    sources = {k: v[1] for k, v in changes.items() if isinstance(v, tuple)}
    fields = {f.name for f in dataclasses.fields(GearMotor)} - {"name"}
    unknown = sorted(set(values) - fields)
    if unknown:
        raise InputError(f"with_joint_motor: unknown gearmotor fields {unknown}; expected some of {sorted(fields)}")
    if "encoder_counts_per_rev" in values:
        values["encoder_counts_per_rev"] = int(values["encoder_counts_per_rev"])
    found = False

    def joint_of(j):
        nonlocal found
        if j.name != joint:
            return j
        if j.motor is None:
            raise InputError(f"vehicle {vehicle.name!r}: joint {joint!r} has no gearmotor")
        found = True
        return dataclasses.replace(j, motor=dataclasses.replace(j.motor, name=name, **values))

    arms = tuple(dataclasses.replace(a, joints=tuple(joint_of(j) for j in a.joints)) for a in vehicle.arms)
    if not found:
        raise InputError(f"vehicle {vehicle.name!r} has no joint {joint!r}")
    old = next(j.motor.name for a in vehicle.arms for j in a.joints if j.name == joint)
    prov = dict(vehicle.provenance)
    for k in fields:
        if f"motors.{old}.{k}" in prov:
            prov[f"motors.{name}.{k}"] = prov[f"motors.{old}.{k}"]
    prov.update({f"motors.{name}.{k}": s for k, s in sources.items()})
    return dataclasses.replace(vehicle, name=f"{vehicle.name}-{name}", arms=arms, provenance=prov)
