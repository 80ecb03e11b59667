"""Plant backends the simulation loop drives. Each holds the plant state and exposes the same calls.

- ``observe()`` → what the controller may see (a :class:`~twisttilt.control.Measurement`);
- ``actuate(command)`` → hand the latest actuator commands to the plant;
- ``advance(n_ticks, force_W_N)`` → step the physics ``n_ticks`` times under an external force;
- ``actuator_state()`` → (joint angles, rotor speeds) actually reached, for the log;
- ``applied_wrench_B(joint_rad, omega_rad_s)`` → the rotors' wrench at logged actuator states, all ticks at once;
- ``log_names()`` → the names of the backend's extra per-tick signals, which ``log_values(out)`` writes into
  a row (``log_signals()``: the same as a dict).
"""

from __future__ import annotations

import numpy as np

from twisttilt.clock import Rates
from twisttilt.models.design.dynamics import (
    body_origin_kinematics,
    design_plant,
    rk4_step,
    rotor_wrench_B,
    state_at_rest,
)
from twisttilt.models.signals import Command, Failure, Measurement
from twisttilt.rotations import euler_zyx2mat, mat2quat_wxyz
from twisttilt.vehicle.params import Vehicle


class DesignBackend:
    """Rigid body with ideal actuators (joints and rotor speeds reach their commands at once), RK4."""

    def __init__(
        self, vehicle: Vehicle, *, rates: Rates, initial_pose: np.ndarray, offset_masses: bool = False
    ) -> None:
        self.plant = design_plant(vehicle, offset_masses=offset_masses)
        self.dt_s = rates.physics_dt_s
        self.x = state_at_rest(initial_pose[:3], plant=self.plant)
        self.x[6:10] = mat2quat_wxyz(euler_zyx2mat(initial_pose[3:]))
        arms = self.plant.arms
        self.joint_rad = np.zeros((arms.R_BA.shape[0], len(arms.joint_axes)))
        self.omega_rad_s = np.zeros(arms.R_BA.shape[0])
        self.wrench_B = np.zeros(6)
        self._measured: Measurement | None = None  # observe() of this tick, until advance() moves on

    def observe(self) -> Measurement:
        if self._measured is None:
            p, v, R = body_origin_kinematics(self.x, plant=self.plant)
            self._measured = Measurement(p_WB_m=p, v_WB_m_s=v, R_WB=R, w_WB_B_rad_s=self.x[10:13].copy())
        return self._measured

    def actuate(self, command: Command) -> None:
        self.joint_rad = command.joint_rad
        self.omega_rad_s = command.omega_rad_s
        self.wrench_B = rotor_wrench_B(self.joint_rad, self.omega_rad_s, plant=self.plant)

    def advance(self, n_ticks: int, force_W_N: np.ndarray) -> None:
        self._measured = None
        for _ in range(n_ticks):
            self.x = rk4_step(self.x, self.wrench_B, force_W_N, self.dt_s, plant=self.plant)

    def actuator_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.joint_rad, self.omega_rad_s

    def true_state(self) -> Measurement:
        return self.observe()

    def failure(self) -> Failure | None:
        return None

    def log_names(self) -> tuple[str, ...]:
        return ()

    def log_values(self, out: np.ndarray) -> None:
        pass

    def log_signals(self) -> dict[str, float]:
        return {}

    def applied_wrench_B(self, joint_rad: np.ndarray | None = None, omega_rad_s: np.ndarray | None = None
                         ) -> np.ndarray:
        """Return the ``(..., 6)`` rotor wrench at the actuator states ``(..., n_arms, n_joints)``, ``(..., n_arms)``
        (a whole log at once), by default the current one, which the plant flies with."""
        if joint_rad is None or omega_rad_s is None:
            return self.wrench_B
        # A stacked (1, 3n) @ (3n, 6) product per tick has the bits of the (3n,) one that actuate() computed.
        return rotor_wrench_B(np.asarray(joint_rad)[..., None, :, :], np.asarray(omega_rad_s)[..., None, :],
                              plant=self.plant)[..., 0, :]
