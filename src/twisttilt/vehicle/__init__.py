"""Vehicle description: parameters (frozen dataclasses) and the TOML loader."""

from twisttilt.vehicle.loader import VehicleFileError, builtin_vehicles, load_vehicle
from twisttilt.vehicle.params import (
    Arm,
    ArmArrays,
    GearMotor,
    Inertial,
    Joint,
    JointLoop,
    JointLoopGains,
    MassProperties,
    PointMass,
    PropellerMotor,
    Rotor,
    Supply,
    Vehicle,
    VehicleError,
    lumped_mass_properties,
)

__all__ = [
    "Arm",
    "ArmArrays",
    "GearMotor",
    "Inertial",
    "Joint",
    "JointLoop",
    "JointLoopGains",
    "MassProperties",
    "PointMass",
    "PropellerMotor",
    "Rotor",
    "Supply",
    "Vehicle",
    "VehicleError",
    "VehicleFileError",
    "builtin_vehicles",
    "load_vehicle",
    "lumped_mass_properties",
]
