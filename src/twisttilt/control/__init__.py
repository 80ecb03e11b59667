"""Control: high-level laws (chapter 5) and the 12-input / 6-input schemes."""

from twisttilt.control.laws import PID3, HighLevelGains, controller_model
from twisttilt.control.schemes import (
    ControllerMemory,
    ControllerParams,
    Reference,
    Scheme,
    controller_params,
    controller_step,
    initial_memory,
)
from twisttilt.models.signals import Command, Measurement

__all__ = [
    "PID3", "Command", "ControllerMemory", "ControllerParams", "HighLevelGains", "Measurement", "Reference",
    "Scheme", "controller_model", "controller_params", "controller_step", "initial_memory",
]
