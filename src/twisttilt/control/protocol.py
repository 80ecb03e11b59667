"""The controller protocol: what :func:`twisttilt.sim.loop.fly` calls once per high-level tick, batch-native.

A controller is a pure step with explicit memory, so that one object flies one vehicle or ``n`` at once, and
a run can be replayed from any tick::

    memory = controller.initial_memory((n,))
    command, memory = controller.step(measurement, reference, memory)   # every control_dt_s

``measurement`` (:class:`~twisttilt.models.signals.Measurement`) and ``reference``
(:class:`~twisttilt.control.schemes.Reference`, with ``R_WB`` and ``w_B_rad_s`` filled in) carry the vehicle axis
first, ``(n, …)``; the :class:`~twisttilt.models.signals.Command` returned must too: joint angles
``(n, n_arms, n_joints)`` rad, rotor speeds ``(n, n_arms)`` rad/s, the wrench asked for ``(n, 6)`` (logged as
``uF_*``, ``utau_*``) and the allocator's ``saturated`` and ``singular`` flags ``(n,)``. The memory is whatever the
controller needs to carry (integrators, the last joint command); the loop only hands it back.

:class:`~twisttilt.control.schemes.SchemeController` is the dissertation's two schemes (Fig. 5.1 and 5.5) as
one; a user passes their own object with these two methods as ``fly(..., controller=obj)``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from twisttilt.control.schemes import Reference
from twisttilt.models.signals import Command, Measurement


@runtime_checkable
class Controller(Protocol):
    """A high-level controller: ``step(measurement, reference, memory) -> (command, memory)`` on ``(n, …)``."""

    def initial_memory(self, batch_shape: tuple[int, ...]) -> Any:
        """Return the memory at the start of a run of ``batch_shape`` vehicles (``(n,)``)."""
        ...

    def step(self, measurement: Measurement, reference: Reference, memory: Any) -> tuple[Command, Any]:
        """Return (the actuator commands, the new memory) of one high-level tick."""
        ...
