"""Design model (the dissertation's "old simulation"): one rigid body, ideal actuators, fixed-step RK4.

The body moves under the wrench of eq. 4.7–4.9 computed from the rotor states, with constant lumped inertia
(eq. 4.5–4.6). The state ``x`` ``(..., 13)`` is (p_WC, v_WC, q_WB_wxyz, w_WB_B), integrated at the centre
of mass C, so that an offset centre of mass (the MyRIO) produces the gravity torque τ_g of eq. 4.6 by
itself; the regulated point is the body origin B.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twisttilt.kinematics import thrust_vectors_B
from twisttilt.rotations import cross, quat_wxyz2mat, skew
from twisttilt.vehicle.params import ArmArrays, Vehicle, lumped_mass_properties


@dataclass(frozen=True, slots=True)
class DesignPlant:
    """Constants of the design model, computed once from a Vehicle (or stacked from n vehicles).

    For one vehicle the fields have the shapes noted; for a batch of n vehicles that share a geometry
    (:func:`design_plant_batch`) every mass-property and wrench field gains a leading ``(n,)`` axis
    (``mass_kg`` becomes ``(n, 1)``), so that the same functions step per-vehicle plants.
    """

    arms: ArmArrays
    mass_kg: float | np.ndarray  # scalar, or (n, 1)
    com_B_m: np.ndarray  # (3,)
    inertia_com_B_kg_m2: np.ndarray  # (3, 3)
    inverse_inertia_com_B: np.ndarray  # (3, 3)
    gravity_W_m_s2: np.ndarray  # (3,)
    wrench_matrix: np.ndarray  # (6, 3n_arms), eq. 5.8 about the B origin
    com_skew_T: np.ndarray  # (3, 3) transpose of [c]×, so that u @ com_skew_T = c × u


def design_plant(vehicle: Vehicle, *, offset_masses: bool = False) -> DesignPlant:
    """Return the design-model constants; ``offset_masses`` keeps the MyRIO off centre (default: Gerber's
    model, which has the centre of mass at B)."""
    from twisttilt.allocation import wrench_matrix

    mp = lumped_mass_properties(vehicle, include_offset_masses=offset_masses)
    return DesignPlant(
        arms=vehicle.arrays(),
        mass_kg=mp.mass_kg,
        com_B_m=mp.com_B_m,
        inertia_com_B_kg_m2=mp.inertia_com_B_kg_m2,
        inverse_inertia_com_B=np.linalg.inv(mp.inertia_com_B_kg_m2),
        gravity_W_m_s2=np.array([0.0, 0.0, -vehicle.gravity_m_s2]),
        wrench_matrix=wrench_matrix(vehicle),
        com_skew_T=skew(mp.com_B_m).T,
    )


def design_plant_batch(vehicles, *, offset_masses: bool = False) -> DesignPlant:
    """Return one :class:`DesignPlant` whose mass properties and wrench maps are stacked over ``vehicles``.

    The vehicles may differ in masses, inertias, centre of mass and rotor coefficients (domain randomisation);
    they must share the arm geometry and joint chain, which the kinematics take as one set of arrays.
    """
    plants = [design_plant(v, offset_masses=offset_masses) for v in vehicles]
    if not plants:
        raise ValueError("design_plant_batch needs at least one vehicle")
    ref = plants[0].arms
    for k, pl in enumerate(plants[1:], start=1):
        if pl.arms.joint_axes != ref.joint_axes or not (
            np.allclose(pl.arms.R_BA, ref.R_BA) and np.allclose(pl.arms.p_BA_m, ref.p_BA_m)
        ):
            raise ValueError(f"vehicle {k} of the batch has another arm geometry than vehicle 0")
    return DesignPlant(
        arms=ref,
        mass_kg=np.array([[pl.mass_kg] for pl in plants]),
        com_B_m=np.stack([pl.com_B_m for pl in plants]),
        inertia_com_B_kg_m2=np.stack([pl.inertia_com_B_kg_m2 for pl in plants]),
        inverse_inertia_com_B=np.stack([pl.inverse_inertia_com_B for pl in plants]),
        gravity_W_m_s2=plants[0].gravity_W_m_s2,
        wrench_matrix=np.stack([pl.wrench_matrix for pl in plants]),
        com_skew_T=np.stack([pl.com_skew_T for pl in plants]),
    )


def _apply(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return ``M v`` over the last axis for M ``(k, m)`` shared or ``(..., k, m)`` per batch element."""
    return (M @ v[..., None])[..., 0]


def rotor_wrench_B(joint_rad: np.ndarray, omega_rad_s: np.ndarray, *, plant: DesignPlant) -> np.ndarray:
    """Return the ``(..., 6)`` wrench (u_F in N, u_τ in N·m about B, both in B) of the rotors (eq. 4.7–4.9)."""
    q_B = thrust_vectors_B(joint_rad, omega_rad_s, arms=plant.arms)
    flat = q_B.reshape(*q_B.shape[:-2], -1)
    return _apply(plant.wrench_matrix, flat)


def _quat_rate_form() -> np.ndarray:
    """Return T ``(12, 4)`` with ``q̇ = (q wᵀ).ravel() @ T`` = ½ q ⊗ (0, w) for a body rate w (w first)."""
    T = np.zeros((4, 3, 4))
    qw, qx, qy, qz = range(4)
    wx, wy, wz = range(3)
    for out, terms in {
        0: [(qx, wx, -1), (qy, wy, -1), (qz, wz, -1)],
        1: [(qw, wx, 1), (qy, wz, 1), (qz, wy, -1)],
        2: [(qw, wy, 1), (qz, wx, 1), (qx, wz, -1)],
        3: [(qw, wz, 1), (qx, wy, 1), (qy, wx, -1)],
    }.items():
        for k, m, c in terms:
            T[k, m, out] = 0.5 * c
    return T.reshape(12, 4)


_QUAT_RATE = _quat_rate_form()


def state_derivative(
    x: np.ndarray, U_B: np.ndarray, F_ext_W: np.ndarray, *, plant: DesignPlant
) -> np.ndarray:
    """Return ``dx/dt`` ``(..., 13)`` of the rigid body (eq. 4.5–4.6) under a body wrench about B.

    ``U_B`` ``(..., 6)`` is (u_F, u_τ) in B about the B origin; ``F_ext_W`` ``(..., 3)`` is an external
    force in W through the centre of mass. Gyroscopic term h = Ω × IΩ; τ_g arises from integrating at C.
    This is the hot path of the design model: it is written with few, whole-array numpy calls.
    """
    q = x[..., 6:10]
    w = x[..., 10:13]
    R = quat_wxyz2mat(q)
    u_F = U_B[..., :3]
    out = np.empty(x.shape)
    out[..., 0:3] = x[..., 3:6]
    out[..., 3:6] = (R @ u_F[..., None])[..., 0] * (1.0 / plant.mass_kg) + (
        plant.gravity_W_m_s2 + F_ext_W * (1.0 / plant.mass_kg)
    )
    # Moment about C of a wrench given about B: τ_C = τ_B + (B − C) × F = τ_B − [c]× F.
    tau_C = U_B[..., 3:] - (u_F[..., None, :] @ plant.com_skew_T)[..., 0, :]
    out[..., 10:13] = _apply(plant.inverse_inertia_com_B, tau_C - cross(w, _apply(plant.inertia_com_B_kg_m2, w)))
    out[..., 6:10] = (q[..., :, None] * w[..., None, :]).reshape(*q.shape[:-1], 12) @ _QUAT_RATE
    return out


def rk4_step(
    x: np.ndarray, U_B: np.ndarray, F_ext_W: np.ndarray, dt_s: float, *, plant: DesignPlant
) -> np.ndarray:
    """Return the ``(..., 13)`` state after one RK4 step of ``dt_s`` with the wrench held constant."""
    h = 0.5 * dt_s
    k1 = state_derivative(x, U_B, F_ext_W, plant=plant)
    k2 = state_derivative(x + h * k1, U_B, F_ext_W, plant=plant)
    k3 = state_derivative(x + h * k2, U_B, F_ext_W, plant=plant)
    k4 = state_derivative(x + dt_s * k3, U_B, F_ext_W, plant=plant)
    x_next = x + (dt_s / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    q = x_next[..., 6:10]
    x_next[..., 6:10] = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return x_next


def body_origin_kinematics(x: np.ndarray, *, plant: DesignPlant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (p_WB (..., 3) m, v_WB (..., 3) m/s, R_WB (..., 3, 3)) of the body origin B from the C state."""
    R = quat_wxyz2mat(x[..., 6:10])
    w = x[..., 10:13]
    c = np.broadcast_to(plant.com_B_m, w.shape)
    p_WB = x[..., 0:3] - (R @ c[..., None])[..., 0]
    v_WB = x[..., 3:6] - (R @ cross(w, c)[..., None])[..., 0]
    return p_WB, v_WB, R


def state_at_rest(p_WB_m: np.ndarray, *, plant: DesignPlant, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
    """Return the ``(*batch_shape, 13)`` state at rest, level, with the body origin at ``p_WB_m``."""
    x = np.zeros((*batch_shape, 13))
    x[..., 0:3] = np.asarray(p_WB_m) + plant.com_B_m
    x[..., 6] = 1.0
    return x
