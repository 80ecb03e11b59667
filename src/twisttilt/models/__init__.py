"""Plant models: the design model (rigid body, ideal actuators) and the multibody model (MuJoCo), with the
actuators, sensors and compiled kernels the multibody plant runs, and the signals a plant exchanges with a
controller. Importing this package imports neither MuJoCo nor numba.
"""

from __future__ import annotations

from enum import StrEnum


class Fidelity(StrEnum):
    """Which plant model a run uses."""

    DESIGN = "design"
    MULTIBODY = "multibody"


# Ideal actuators hold the wrench constant between control ticks, so RK4 at the control rate is exact to
# ~3e-11 m against 1 kHz on composite-40s (tests/physics/test_sim.py checks the step-halving bound).
# The multibody model runs RK4 at 1 ms (tests/physics/test_multibody_physics.py compares it with 0.1 ms).
DEFAULT_PHYSICS_HZ = {Fidelity.DESIGN: 100, Fidelity.MULTIBODY: 1000}

INTEGRATORS = ("Euler", "RK4", "implicit", "implicitfast")
"""MuJoCo integrators a multibody run may use (``RunConfig.integrator``), by name; the multibody builder maps
each to its MuJoCo enum. Named here so that the command line can offer them without importing MuJoCo."""
