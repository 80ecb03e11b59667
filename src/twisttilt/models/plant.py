"""The plant protocol: what the simulation loop (and, later, a link to the real vehicle) drives, batch-native.

A plant holds ``n`` vehicles; every array crossing this interface has the vehicle axis first, ``(n, …)`` (one
vehicle is n = 1). One control tick of :func:`twisttilt.sim.loop.fly` is, in this order::

    measurement = plant.observe()                  # what the controller may see (sensors, fusion)
    command, memory = controller.step(measurement, reference, memory)
    plant.actuate(command)                         # new references for the actuators (joint loops, ESCs)
    truth = plant.true_state()                     # for the log and the loop's divergence bounds only
    joint_rad, omega_rad_s = plant.actuator_state()
    extras = plant.log_arrays()                    # the plant's own signals (currents, supply …)
    plant.failure()                                # why each vehicle cannot go on, or None
    plant.freeze(alive)                            # vehicles that failed stop moving; the others go on
    plant.advance(n_ticks, force_W_N)              # the physics to the next control tick

Two plants implement it: :class:`~twisttilt.models.design.plant.RigidBodyPlant` (the design model: a rigid body
with ideal actuators, chapter 4) and :class:`~twisttilt.models.multibody.plant.MultibodyPlant` (MuJoCo, the
500 Hz actuator models and the pose sensors, chapter 6). Importing this module imports neither.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np

from twisttilt.models.signals import Command, Failure, Measurement


@runtime_checkable
class Plant(Protocol):
    """``n`` vehicles the loop observes, actuates and advances; ``(n, …)`` arrays, SI units."""

    n: int  # vehicles

    def observe(self) -> Measurement:
        """Return what the controller may see of every vehicle this tick, ``(n, …)`` (pose and twist of B).

        Called once per control tick, before :meth:`actuate`; a plant with sensors draws their noise here.
        """
        ...

    def actuate(self, command: Command) -> None:
        """Hand every vehicle's latest commands, ``(n, n_arms, n_joints)`` rad and ``(n, n_arms)`` rad/s, to its
        actuators; they hold until the next call."""
        ...

    def advance(self, n_ticks: int, force_W_N: np.ndarray) -> None:
        """Step the vehicles not frozen ``n_ticks`` physics ticks under external forces ``(n, 3)`` N in W."""
        ...

    def true_state(self) -> Measurement:
        """Return the true pose and twist of every vehicle's B, ``(n, …)`` (the log's and the bounds' truth)."""
        ...

    def actuator_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (joint angles ``(n, n_arms, n_joints)`` rad, rotor speeds ``(n, n_arms)`` rad/s) reached."""
        ...

    def applied_wrench_B(self, joint_rad: np.ndarray, omega_rad_s: np.ndarray) -> np.ndarray:
        """Return the rotors' wrench about B in B ``(..., n, 6)`` (eq. 4.7–4.9) at logged actuator states
        ``(..., n, n_arms, n_joints)``, ``(..., n, n_arms)``: a whole log at once."""
        ...

    def log_arrays(self) -> Mapping[str, np.ndarray]:
        """Return the plant's extra signals this tick, ``(n,)``, ``(n, n_arms)`` or ``(n, n_arms, n_joints)``
        arrays by signal name with its unit (``"supply_V"``); :class:`twisttilt.sim.logschema.LogSchema` names
        their columns. Empty for a plant without any."""
        ...

    def failure(self) -> tuple[Failure | None, ...]:
        """Return why each vehicle cannot go on (``n`` entries; None: it can), e.g. an enclosure contact."""
        ...

    def freeze(self, alive: np.ndarray) -> None:
        """Stop stepping the vehicles where ``alive`` ``(n,)`` is False (they failed); the others go on."""
        ...
