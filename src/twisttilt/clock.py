"""Integer-tick clock: every rate is a whole divisor of the physics rate (docs/conventions.md)."""

from __future__ import annotations

from dataclasses import dataclass

LOW_LEVEL_HZ = 500
"""Rate of the vehicle's low level, below the plant/controller interface: the MyRIO's joint position loops
(Table 5.2, on the encoder angles) and the ESC commands (docs/conventions.md). Written once; a bench file is sampled
at it."""


@dataclass(frozen=True, slots=True)
class Rates:
    """Physics and control rates in Hz; ``control_hz`` must divide ``physics_hz``."""

    physics_hz: int
    control_hz: int = 100

    def __post_init__(self) -> None:
        for name in ("physics_hz", "control_hz"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.physics_hz % self.control_hz:
            raise ValueError(
                f"control rate {self.control_hz} Hz does not divide the physics rate {self.physics_hz} Hz"
            )

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def control_dt_s(self) -> float:
        return 1.0 / self.control_hz

    @property
    def physics_per_control(self) -> int:
        """Return how many physics ticks make one control tick."""
        return self.physics_hz // self.control_hz
