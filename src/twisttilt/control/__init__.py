"""Control: high-level laws (chapter 5) and the 12-input / 6-input schemes."""

from twisttilt.control.laws import PID3, HighLevelGains, controller_model
from twisttilt.control.protocol import Controller
from twisttilt.control.schemes import (
    ControllerMemory,
    ControllerParams,
    Reference,
    Scheme,
    SchemeController,
    controller_params,
    controller_step,
    initial_memory,
)
from twisttilt.models.signals import Command, Measurement

__all__ = [
    "PID3", "Command", "Controller", "ControllerMemory", "ControllerParams", "HighLevelGains", "Measurement",
    "Reference", "Scheme", "SchemeController", "controller_model", "controller_params", "controller_step",
    "initial_memory",
]
