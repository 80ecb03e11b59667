"""Switches for the multibody plant's effects, so a user can ablate them one by one (Fig. 6.14)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

IDEAL_SERVO_BANDWIDTH_RAD_S = 600.0
"""Default bandwidth of the ideal-actuator servos (critically damped); 1 kHz physics serves it."""


@dataclass(frozen=True, slots=True)
class Effects:
    """Which plant effects are on: by default every model effect but the battery, and none of the hardware effects
    (:data:`HARDWARE_EFFECTS`, the "ideal" hardware); every one can be switched."""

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
    # The hardware's flaws (section 6.7; twisttilt.models.hardware, parameters in models/data/hardware-*.toml):
    # off by default (the "ideal" hardware), all on with Effects.for_hardware("dissertation-2022").
    frame_flex: bool = False  # compliant hinges at the arm roots: the sensors' frame turns against the arms
    tether: bool = False  # four power cables hang from the frame to the floor: weight and tug
    zero_offsets: bool = False  # each joint's hand-set zero is off by a seeded draw per run
    backlash: bool = False  # a dead band between each gearhead's motor side (encoder) and its output
    joint_wires: bool = False  # wires limit each joint's range and now and then snag (not with slip rings)
    pose_transport: bool = False  # LabVIEW + Wi-Fi: extra latency with jitter, loss bursts
    rotor_spread: bool = False  # per-arm thrust-coefficient and ESC-gain spread, seeded
    ground_effect: bool = False  # thrust gain near the floor, 1/(1 - (R/4z)^2)
    rotor_drag: bool = False  # each rotor's in-plane drag (H-force) against its hub's edgewise velocity
    sensor_mount: bool = False  # the pose sensors sit tilted on the frame: a fixed attitude error per run, seeded
    ideal_actuators: bool = False  # joints track commands through stiff servos and ω = command (no gyroscopics)
    # Ideal actuators only: the servos are critically damped at this bandwidth (an explicit servo of bandwidth ω_s
    # needs physics steps well under 2/ω_s: 1 kHz serves the default, faster servos need faster physics).
    ideal_servo_bandwidth_rad_s: float = IDEAL_SERVO_BANDWIDTH_RAD_S

    def __post_init__(self) -> None:
        b = self.ideal_servo_bandwidth_rad_s
        if isinstance(b, bool) or not isinstance(b, int | float) or not (math.isfinite(b) and b > 0):
            raise ValueError(f"ideal_servo_bandwidth_rad_s must be a finite number > 0, got {b!r}")

    @classmethod
    def ideal(cls, *, servo_bandwidth_rad_s: float = IDEAL_SERVO_BANDWIDTH_RAD_S) -> Effects:
        """Return the effects of the design model: every switch off, ideal actuators at the given bandwidth."""
        return cls(**{n: False for n in cls.names()} | {"ideal_actuators": True},
                   ideal_servo_bandwidth_rad_s=servo_bandwidth_rad_s)

    @classmethod
    def for_hardware(cls, name: str, base: Effects | None = None) -> Effects:
        """Return ``base`` (default ``Effects()``) with the hardware effects on for a hardware set's name
        (``"dissertation-2022"``) and off for ``"ideal"``."""
        from dataclasses import replace

        from twisttilt.models.hardware import HARDWARE_NAMES

        if name not in HARDWARE_NAMES:
            raise ValueError(f"unknown hardware {name!r}: expected one of {list(HARDWARE_NAMES)}")
        return replace(base or cls(), **dict.fromkeys(HARDWARE_EFFECTS, name != "ideal"))

    @property
    def hardware(self) -> bool:
        """Return whether any hardware effect (:data:`HARDWARE_EFFECTS`) is on."""
        return any(getattr(self, n) for n in HARDWARE_EFFECTS)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Return the names of the on/off switches (every field but the servo bandwidth)."""
        return tuple(f.name for f in fields(cls) if f.type in ("bool", bool))


HARDWARE_EFFECTS = ("frame_flex", "tether", "zero_offsets", "backlash", "joint_wires", "pose_transport",
                    "rotor_spread", "ground_effect", "rotor_drag", "sensor_mount")
"""The switches of the hardware's flaws (:mod:`twisttilt.models.hardware`), which a vehicle's ``hardware`` sets."""
