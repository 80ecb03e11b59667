"""The wrench map of chapter 5: per-arm thrust vectors → body force and torque (eq. 5.7–5.9).

It belongs to the model (the plants use it to report the applied wrench); the allocators of
:mod:`twisttilt.control.allocation` invert it.
"""

from __future__ import annotations

import numpy as np

from twisttilt.rotations import skew
from twisttilt.vehicle.params import ArmArrays, Vehicle


def torque_blocks(arms: ArmArrays) -> np.ndarray:
    """Return the ``(n, 3, 3)`` blocks ``J_i = C_p,i [d_i]× − spin_i C_τ,i I`` in N·m·s² (eq. 5.9)."""
    cp = arms.thrust_coefficient_N_s2[:, None, None]
    ct = (arms.spin * arms.drag_coefficient_N_m_s2)[:, None, None]
    return cp * skew(arms.p_BA_m) - ct * np.eye(3)


def wrench_matrix(vehicle: Vehicle | ArmArrays) -> np.ndarray:
    """Return the ``(6, 3n)`` wrench map W with ``U = W q`` (eq. 5.7–5.9), rows in N and N·m per rad²/s².

    ``W = [[C_p,1 I … C_p,n I], [J_1 … J_n]]``, ``J_i = C_p,i [d_i]× − spin_i C_τ,i I`` with ``d_i`` the
    rotor centre in B (eq. 4.7–4.8); ``q`` stacks the body-frame ``q_i = ω_i² R_BA,i t_i`` arm by arm.
    """
    arms = vehicle if isinstance(vehicle, ArmArrays) else vehicle.arrays()
    n = arms.R_BA.shape[0]
    top = arms.thrust_coefficient_N_s2[:, None, None] * np.eye(3)  # (n, 3, 3)
    blocks = np.concatenate([top, torque_blocks(arms)], axis=1)  # (n, 6, 3)
    return blocks.transpose(1, 0, 2).reshape(6, 3 * n)
