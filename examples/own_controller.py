"""Fly your own controller: a PD law on position and attitude, the vehicle's 12-input allocator, composite-40s.

A controller is any object with two methods (twisttilt.control.Controller):

    initial_memory(batch_shape)                 -> memory
    step(measurement, reference, memory)        -> (Command, memory)

called every 1 / control_hz s with the vehicle axis first, (n, ...): n = 1 for fly(). The memory is yours
(here: the last joint command, which the allocator's inverse kinematics stays near). Run:

    python examples/own_controller.py [design|multibody]
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from twisttilt import load_vehicle
from twisttilt.control import Command, HighLevelGains, controller_model
from twisttilt.control.allocation import AllocationModel, allocate_12, allocation_model
from twisttilt.control.laws import ControllerModel, attitude_error
from twisttilt.scenarios import load_scenario
from twisttilt.sim.loop import RunConfig, fly


@dataclass(frozen=True)
class PDController:
    """u_F = m Rᵀ (g ẑ − k_p e_p − k_d e_v), u_τ = −k_R e_R − k_Ω e_Ω, then the 12-input allocation (eq. 5.7–5.11)."""

    model: ControllerModel
    allocation: AllocationModel
    kp: np.ndarray  # (3,) 1/s², position
    kd: np.ndarray  # (3,) 1/s
    kR: np.ndarray  # (3,) N·m/rad, attitude
    kW: np.ndarray  # (3,) N·m·s/rad

    @classmethod
    def for_vehicle(cls, vehicle) -> PDController:
        g = HighLevelGains.table_5_1()  # the dissertation's proportional and derivative gains, no integrators
        return cls(controller_model(vehicle), allocation_model(vehicle), g.position.kp, g.position.kd,
                   g.attitude.kp, g.attitude.kd)

    def initial_memory(self, batch_shape):
        n_joints = len(self.allocation.arms.joint_axes)
        return np.zeros((*batch_shape, self.allocation.n_arms, n_joints))  # last joint command (rad)

    def step(self, measurement, reference, memory):
        m, R = measurement, measurement.R_WB
        a_W = -self.kp * (m.p_WB_m - reference.p_W_m) - self.kd * (m.v_WB_m_s - reference.v_W_m_s)
        a_W[..., 2] += self.model.gravity_m_s2
        u_F = self.model.mass_kg * np.einsum("...ji,...j->...i", R, a_W)  # Rᵀ a, in B
        e_R = attitude_error(R, reference.R_WB)
        e_W = m.w_WB_B_rad_s - np.einsum("...ji,...jk,...k->...i", R, reference.R_WB, reference.w_B_rad_s)
        u_tau = -self.kR * e_R - self.kW * e_W
        U = np.concatenate([u_F, u_tau], axis=-1)
        res = allocate_12(U, memory, model=self.allocation, thrust_vectors=False)
        cmd = Command(joint_rad=res.joint_rad, omega_rad_s=res.omega_rad_s, wrench_B=U, saturated=res.saturated,
                      singular=res.singular)
        return cmd, res.joint_rad


def main(fidelity: str = "design") -> None:
    vehicle = load_vehicle("twist-tilt-quad")
    scenario = load_scenario("composite-40s")
    result = fly(vehicle, scenario, RunConfig(fidelity=fidelity), controller=PDController.for_vehicle(vehicle))
    frame = result.log.to_frame()
    err_cm = 100 * np.linalg.norm(frame[["x_m", "y_m", "z_m"]].to_numpy() - frame[["x_ref_m", "y_ref_m", "z_ref_m"]]
                                  .to_numpy(), axis=1)
    print(f"{fidelity}: completed={result.completed} ({result.failure_message or 'no failure'}), "
          f"{len(frame)} rows, RMS position error {np.sqrt(np.mean(err_cm**2)):.2f} cm, max {err_cm.max():.2f} cm")


if __name__ == "__main__":
    main(*sys.argv[1:2])
