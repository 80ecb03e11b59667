"""The design model as a :class:`~twisttilt.models.plant.Plant`: ``n`` rigid bodies with ideal actuators, RK4.

The joints and rotor speeds reach their commands at once (chapter 4's design model), so the rotor wrench is
constant between control ticks and RK4 at the control rate is exact to ~3e-11 m (see
:data:`twisttilt.models.DEFAULT_PHYSICS_HZ`). There are no sensors: the controller sees the true state, and the
plant itself never fails (the loop's divergence bounds still apply).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from twisttilt.clock import Rates
from twisttilt.models.design.dynamics import (
    body_origin_kinematics,
    design_plant,
    design_plant_batch,
    rk4_step,
    rotor_wrench_B,
)
from twisttilt.models.signals import Command, Failure, Measurement
from twisttilt.rotations import euler_zyx2mat, mat2quat_wxyz
from twisttilt.vehicle.params import Vehicle


class RigidBodyPlant:
    """``n`` design-model vehicles stepped together on ``(n, 13)`` states (position of C, velocity, q_WB, Ω_B).

    ``vehicles`` is one :class:`Vehicle` whose constants all ``n`` share, or ``n`` vehicles of one arm geometry
    (domain randomisation: mass properties and rotor coefficients per vehicle, stacked by
    :func:`~twisttilt.models.design.dynamics.design_plant_batch`). ``initial_poses`` ``(n, 6)``: position of B (m)
    and Z-Y-X Euler angles (rad), at rest.

    The batch's matrix products go through BLAS on ``(n, …)`` stacks, whose last bits can depend on n: a vehicle
    of a batch equals its single run (n = 1) to ~1e-12 m, and n = 1 is the single run bit for bit.
    """

    def __init__(self, vehicles: Vehicle | Sequence[Vehicle], *, n: int, rates: Rates, initial_poses: np.ndarray,
                 offset_masses: bool = False) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be an integer ≥ 1, got {n!r}")
        if isinstance(vehicles, Vehicle):
            self.plant = design_plant(vehicles, offset_masses=offset_masses)
        else:
            if len(vehicles) != n:
                raise ValueError(f"expected {n} plant vehicles, got {len(vehicles)}")
            self.plant = design_plant_batch(vehicles, offset_masses=offset_masses)
        self.n = n
        self.dt_s = rates.physics_dt_s
        poses = np.asarray(initial_poses, dtype=float).reshape(n, 6)
        self.x = np.zeros((n, 13))
        self.x[:, 0:3] = poses[:, :3] + self.plant.com_B_m
        self.x[:, 6:10] = mat2quat_wxyz(euler_zyx2mat(poses[:, 3:]))
        arms = self.plant.arms
        self.joint_rad = np.zeros((n, arms.R_BA.shape[0], len(arms.joint_axes)))
        self.omega_rad_s = np.zeros((n, arms.R_BA.shape[0]))
        self.wrench_B = np.zeros((n, 6))
        self.alive = np.ones(n, dtype=bool)
        self._all_alive = True
        self._no_failures: tuple[None, ...] = (None,) * n  # the design model itself never fails
        self._measured: Measurement | None = None  # observe() of this tick, until advance() moves on

    def observe(self) -> Measurement:
        """Return the true state: the design model has no sensors."""
        if self._measured is None:
            p, v, R = body_origin_kinematics(self.x, plant=self.plant)
            self._measured = Measurement(p_WB_m=p, v_WB_m_s=v, R_WB=R, w_WB_B_rad_s=self.x[:, 10:13])
        return self._measured

    def true_state(self) -> Measurement:
        return self.observe()

    def actuate(self, command: Command) -> None:
        """Ideal actuators: the commands are reached at once, and the wrench they give holds until the next call."""
        self.joint_rad = command.joint_rad
        self.omega_rad_s = command.omega_rad_s
        self.wrench_B = rotor_wrench_B(self.joint_rad, self.omega_rad_s, plant=self.plant)

    def advance(self, n_ticks: int, force_W_N: np.ndarray) -> None:
        self._measured = None
        for _ in range(n_ticks):
            x_next = rk4_step(self.x, self.wrench_B, force_W_N, self.dt_s, plant=self.plant)
            self.x = x_next if self._all_alive else np.where(self.alive[:, None], x_next, self.x)

    def actuator_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.joint_rad, self.omega_rad_s

    def applied_wrench_B(self, joint_rad: np.ndarray, omega_rad_s: np.ndarray) -> np.ndarray:
        """Return the ``(..., n, 6)`` rotor wrench at actuator states ``(..., n, n_arms, n_joints)``, ``(..., n,
        n_arms)``: per vehicle and tick a stacked ``(1, 3 n_arms) @ (3 n_arms, 6)`` product, the bits of
        :meth:`actuate`'s own."""
        return rotor_wrench_B(joint_rad, omega_rad_s, plant=self.plant)

    def log_arrays(self) -> dict[str, np.ndarray]:
        return {}

    def failure(self) -> tuple[Failure | None, ...]:
        return self._no_failures

    def freeze(self, alive: np.ndarray) -> None:
        self.alive = np.array(alive, dtype=bool).reshape(self.n)
        self._all_alive = bool(self.alive.all())
