"""Switches for the multibody plant's effects, so a user can ablate them one by one (Fig. 6.14)."""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True, slots=True)
class Effects:
    """Which plant effects are on (all True but the battery by default); every one can be switched off."""

    sensor_noise: bool = True
    latency: bool = True
    dropouts: bool = True
    friction: bool = True  # viscous + Coulomb (MuJoCo) and the Stribeck excess (Python side)
    inductance: bool = True
    encoder_quantization: bool = True
    esc_asymmetry: bool = True  # False: the ESC may brake, spin-down is as fast as spin-up
    battery: bool = False  # False: ideal tether at the nominal voltage; True: the battery sags
    offset_masses: bool = True  # the MyRIO off centre
    gyroscopic: bool = True  # False: propellers welded to the beta arm, ω a separate state
    ideal_actuators: bool = False  # joints track commands through stiff servos and ω = command (no gyroscopics)

    @classmethod
    def ideal(cls) -> Effects:
        """Return the effects of the design model: everything off, ideal actuators."""
        return cls(**{f.name: False for f in fields(cls)} | {"ideal_actuators": True})

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))
