"""MAVLink's frames and ours: the one place where a pose changes frame on the way in or out of the MAVLink link.

The log's world frame W is z up and the body frame B is x forward, z up (the repository's convention); MAVLink's
local frame is NED (x north, y east, z down) and its body frame FRD (x forward, y right, z down). Both pairs differ
by the same half turn about x, ``P = Rx(π) = diag(1, −1, −1)`` (W's x is NED's x):

    p_NED = P p_W,   v_NED = P v_W,   ω_FRD = P ω_B,   R_NED_FRD = P R_WB P.

A vector v_B in B is ``P v_B`` in FRD, hence ``v_NED = P R_WB v_B = (P R_WB P) v_FRD``. In Z-Y-X angles this keeps
the roll and negates the pitch and the yaw (Rx(π) Ry(θ) Rx(π) = Ry(−θ), and so for z): yaw_NED = −yaw_W.

Every function takes a single pose or a batch ``(n, …)`` and returns the same leading shape.
"""

from __future__ import annotations

import numpy as np

from twisttilt.rotations import mat2quat_wxyz, quat_wxyz2mat

P_NED_W = np.diag([1.0, -1.0, -1.0])  # the half turn about x: W (z up) ↔ NED, B ↔ FRD (its own inverse)


def ned_from_w(v_W: np.ndarray) -> np.ndarray:
    """Return a W vector ``(…, 3)`` (position m, velocity m/s) in NED, ``(…, 3)``; the same map serves B → FRD."""
    return np.asarray(v_W, dtype=float) @ P_NED_W.T


def w_from_ned(v_NED: np.ndarray) -> np.ndarray:
    """Return a NED vector ``(…, 3)`` in W, ``(…, 3)`` (the map is its own inverse); the same map serves FRD → B."""
    return np.asarray(v_NED, dtype=float) @ P_NED_W.T


def R_ned_frd(R_WB: np.ndarray) -> np.ndarray:
    """Return the attitude ``R_NED_FRD = P R_WB P`` ``(…, 3, 3)`` of an attitude ``R_WB`` ``(…, 3, 3)``."""
    return P_NED_W @ np.asarray(R_WB, dtype=float) @ P_NED_W


def R_wb(R_NED_FRD: np.ndarray) -> np.ndarray:
    """Return ``R_WB`` ``(…, 3, 3)`` of a MAVLink attitude ``R_NED_FRD`` ``(…, 3, 3)`` (the same conjugation)."""
    return P_NED_W @ np.asarray(R_NED_FRD, dtype=float) @ P_NED_W


def q_ned_frd(R_WB: np.ndarray) -> np.ndarray:
    """Return the MAVLink quaternion (w, x, y, z) ``(…, 4)`` of ``R_NED_FRD`` for an attitude ``R_WB``, w ≥ 0."""
    return mat2quat_wxyz(R_ned_frd(R_WB))


def R_wb_from_q(q_wxyz: np.ndarray) -> np.ndarray:
    """Return ``R_WB`` ``(…, 3, 3)`` of a MAVLink quaternion ``q`` (w, x, y, z) ``(…, 4)`` of ``R_NED_FRD``,
    normalised first (MAVLink's floats are not exactly unit)."""
    q = np.asarray(q_wxyz, dtype=float)
    return R_wb(quat_wxyz2mat(q / np.linalg.norm(q, axis=-1, keepdims=True)))
