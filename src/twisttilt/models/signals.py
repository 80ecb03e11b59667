"""The signals that cross between a plant and a controller: what is measured and what is commanded.

Both sides import them from here, so neither depends on the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the controller sees of the vehicle: pose and twist of the body origin B."""

    p_WB_m: np.ndarray  # (..., 3)
    v_WB_m_s: np.ndarray  # (..., 3)
    R_WB: np.ndarray  # (..., 3, 3)
    w_WB_B_rad_s: np.ndarray  # (..., 3)



@dataclass(frozen=True, slots=True)
class Command:
    """Actuator commands and what the high level asked for."""

    joint_rad: np.ndarray  # (..., n_arms, n_joints)
    omega_rad_s: np.ndarray  # (..., n_arms)
    wrench_B: np.ndarray  # (..., 6) u_F (N) and u_τ (N·m) in B, as requested by the laws
    saturated: np.ndarray  # (...,) bool
    singular: np.ndarray  # (...,) bool
