"""Design model (the dissertation's "old simulation"): one rigid body, ideal actuators, fixed-step RK4.

The body moves under the wrench of eq. 4.7–4.9 computed from the rotor states, with constant lumped inertia
(eq. 4.5–4.6). The state ``x`` ``(..., 13)`` is (p_WC, v_WC, q_WB_wxyz, w_WB_B), integrated at the centre
of mass C, so that an offset centre of mass (the MyRIO) produces the gravity torque τ_g of eq. 4.6 by
itself; the regulated point is the body origin B.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from twisttilt.kinematics import thrust_direction
from twisttilt.rotations import CROSS_NEXT, CROSS_PREV, QUAT_TO_MAT, skew
from twisttilt.vehicle.params import ArmArrays, Vehicle, lumped_mass_properties

COM_AT_ORIGIN_M = 1e-15
"""A centre of mass within this distance of B (m, per component) is B: the rounding of the lumped mass sum."""


@dataclass(frozen=True, slots=True)
class DesignPlant:
    """Constants of the design model, computed once from a Vehicle (or stacked from n vehicles).

    For one vehicle the fields have the shapes noted; for a batch of n vehicles that share a geometry
    (:func:`design_plant_batch`) every mass-property and wrench field gains a leading ``(n,)`` axis
    (``mass_kg`` becomes ``(n, 1)``), so that the same functions step per-vehicle plants. The fields after
    ``com_skew_T`` are derived in ``__post_init__`` (products the integrator would otherwise redo every stage).
    """

    arms: ArmArrays
    mass_kg: float | np.ndarray  # scalar, or (n, 1)
    com_B_m: np.ndarray  # (3,)
    inertia_com_B_kg_m2: np.ndarray  # (3, 3)
    inverse_inertia_com_B: np.ndarray  # (3, 3)
    gravity_W_m_s2: np.ndarray  # (3,)
    wrench_matrix: np.ndarray  # (6, 3n_arms), eq. 5.8 about the B origin
    com_skew_T: np.ndarray  # (3, 3) transpose of [c]×, so that u @ com_skew_T = c × u
    inverse_mass_kg: np.ndarray = field(init=False, repr=False, compare=False)  # (1,) or (n,): 1/m
    com_cols_m: np.ndarray = field(init=False, repr=False, compare=False)  # (3, 1) or (3, n): c as columns
    com_skew: np.ndarray = field(init=False, repr=False, compare=False)  # (3, 3) [c]×
    gyro_form: np.ndarray = field(init=False, repr=False, compare=False)  # (3, 9): I⁻¹(Ω × IΩ) = G vec(Ω Ωᵀ)
    wrench_matrix_A: np.ndarray = field(init=False, repr=False, compare=False)  # (6, 3n): W blockdiag(R_BA)
    gravity_cols: np.ndarray = field(init=False, repr=False, compare=False)  # (3, 1) gravity as a column
    com_at_origin: bool = field(init=False, repr=False, compare=False)  # |c| ≤ COM_AT_ORIGIN_M: C = B

    def __post_init__(self) -> None:
        c = np.asarray(self.com_B_m, dtype=float)
        set_ = object.__setattr__
        set_(self, "inverse_mass_kg", 1.0 / np.reshape(np.asarray(self.mass_kg, dtype=float), -1))
        set_(self, "com_cols_m", np.ascontiguousarray(np.reshape(c, (-1, 3)).T))
        set_(self, "com_skew", np.ascontiguousarray(np.swapaxes(self.com_skew_T, -1, -2)))
        # Ω × IΩ is a quadratic form in Ω: (Ω × IΩ)_i = Σ_jl (Σ_a ε_ija I_al) Ω_j Ω_l.
        G = np.einsum("ija,...al->...ijl", _LEVI_CIVITA, self.inertia_com_B_kg_m2)
        G = G.reshape(*G.shape[:-3], 3, 9)
        set_(self, "gyro_form", np.ascontiguousarray(self.inverse_inertia_com_B @ G))
        n = self.arms.R_BA.shape[0]
        W = np.asarray(self.wrench_matrix, dtype=float)
        WA = (W.reshape(*W.shape[:-1], n, 3)[..., None, :] @ self.arms.R_BA).reshape(W.shape)
        set_(self, "wrench_matrix_A", np.ascontiguousarray(WA))
        set_(self, "gravity_cols", np.asarray(self.gravity_W_m_s2, dtype=float).reshape(3, 1))
        # The lumped sum leaves |c| ≈ 1e-17 m of rounding where the model puts C at B; below COM_AT_ORIGIN_M the
        # terms in c (≤ 1e-15 m, ≤ 1e-13 N·m) are rounding noise and are skipped.
        set_(self, "com_at_origin", bool(np.all(np.abs(c) <= COM_AT_ORIGIN_M)))


def _levi_civita() -> np.ndarray:
    e = np.zeros((3, 3, 3))
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        e[i, j, k], e[i, k, j] = 1.0, -1.0
    return e


_LEVI_CIVITA = _levi_civita()


def design_plant(vehicle: Vehicle, *, offset_masses: bool = False) -> DesignPlant:
    """Return the design-model constants; ``offset_masses`` keeps the MyRIO off centre (default: Gerber's
    model, which has the centre of mass at B)."""
    from twisttilt.models.wrench import wrench_matrix

    mp = lumped_mass_properties(vehicle, offset_masses=offset_masses)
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


# The integrator works on the state as columns, xs = x.reshape(-1, 13).T of shape (13, M): every component
# is then a contiguous row of M vehicles, so each numpy call runs one long inner loop instead of M loops of
# length 3 (10× cheaper at M = 1024), and products with constant matrices are single GEMMs. One vehicle is
# M = 1; the public functions take and return (..., 13) as everywhere else.


def _lin(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return ``A v`` ``(k, M)`` for columns ``v`` ``(j, M)``: A ``(k, j)`` shared or ``(M, k, j)`` per vehicle."""
    if A.ndim == 2:
        return A @ v
    return np.einsum("mkj,jm->km", A, v)


def _cols(a: np.ndarray, batch: tuple[int, ...], k: int) -> np.ndarray:
    """Return ``a`` broadcast to ``(*batch, k)`` as columns ``(k, M)`` (a view where possible)."""
    a = np.asarray(a, dtype=float)
    if a.shape[:-1] != batch:
        a = np.broadcast_to(a, (*batch, k))
    return a.reshape(-1, k).T


def rotor_wrench_B(joint_rad: np.ndarray, omega_rad_s: np.ndarray, *, plant: DesignPlant) -> np.ndarray:
    """Return the ``(..., 6)`` wrench (u_F in N, u_τ in N·m about B, both in B) of the rotors (eq. 4.7–4.9).

    ``U = W blockdiag(R_BA) (ω_i² t_i)``: the arm rotations are folded into W once per plant, so the batch
    needs one matrix product on the arm-frame thrust vectors.
    """
    t_A = thrust_direction(joint_rad, joint_axes=plant.arms.joint_axes)
    w = np.asarray(omega_rad_s, dtype=float)
    flat = (t_A * (w * w)[..., None]).reshape(*t_A.shape[:-2], -1)
    WA = plant.wrench_matrix_A
    if WA.ndim == 2:
        return flat @ WA.T
    return np.einsum("...k,...jk->...j", flat, WA)


def _quat_rate_form() -> np.ndarray:
    """Return T ``(4, 12)`` with ``q̇ = T vec(q Ωᵀ)`` = ½ q ⊗ (0, Ω) for a body rate Ω (w first)."""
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
    return np.ascontiguousarray(T.reshape(12, 4).T)


_QUAT_RATE = _quat_rate_form()
# (R(q) f)_i = Σ_km C[k, m, i, j] q_k q_m f_j (rotations.QUAT_TO_MAT): rows (k, i), columns (m, j).
_QUAT_ROTATE = np.ascontiguousarray(QUAT_TO_MAT.reshape(4, 4, 3, 3).transpose(0, 2, 1, 3).reshape(12, 12))
_QUAT_TO_MAT_T = np.ascontiguousarray(QUAT_TO_MAT.T)  # (9, 16): vec(R) = _QUAT_TO_MAT_T vec(q qᵀ)


def _step_constants(U: np.ndarray, F: np.ndarray, plant: DesignPlant) -> tuple[np.ndarray, ...]:
    """Return (u_F/m in B, g + F/m in W, I⁻¹τ_C), each ``(3, M)``: what stays constant over an RK4 step."""
    u_F = U[:3]
    inv_m = plant.inverse_mass_kg
    # Moment about C of a wrench given about B: τ_C = τ_B + (B − C) × F = τ_B − [c]× F.
    tau_C = U[3:] if plant.com_at_origin else U[3:] - _lin(plant.com_skew, u_F)
    return u_F * inv_m, plant.gravity_cols + F * inv_m, _lin(plant.inverse_inertia_com_B, tau_C)


def _rotate_cols(q: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Return R(q) f ``(3, M)`` for quaternion columns ``q`` ``(4, M)`` and vector columns ``f`` ``(3, M)``.

    R(q) f is bilinear in (q, q f): ``(R f)_i = Σ_k q_k (B vec(q fᵀ))_ki`` with B the quadratic form of
    :func:`twisttilt.rotations.quat_wxyz2mat` (homogeneous, so also for the non-unit quaternions of the RK4
    stages): an outer product, one (12, 12) product and one sum, cheap for one vehicle and for many.
    """
    M = q.shape[1]
    qf = (q[:, None] * f[None]).reshape(12, M)
    return np.add.reduce((_QUAT_ROTATE @ qf).reshape(4, 3, M) * q[:, None], axis=0)


def _derivative_cols(
    xs: np.ndarray, f_B: np.ndarray, a_W: np.ndarray, alpha_C: np.ndarray, plant: DesignPlant
) -> np.ndarray:
    """Return ``dx/dt`` as columns ``(13, M)`` for the state columns ``xs`` and the step constants."""
    M = xs.shape[1]
    w = xs[10:13]
    sw = (xs[6:13, None] * w[None]).reshape(21, M)  # q Ωᵀ (rows 0–11) and Ω Ωᵀ (rows 12–20) in one product
    out = np.empty((13, M))
    out[0:3] = xs[3:6]
    np.add(_rotate_cols(xs[6:10], f_B), a_W, out=out[3:6])
    np.matmul(_QUAT_RATE, sw[:12], out=out[6:10])
    np.subtract(alpha_C, _lin(plant.gyro_form, sw[12:]), out=out[10:13])
    return out


def state_derivative(
    x: np.ndarray, U_B: np.ndarray, F_ext_W: np.ndarray, *, plant: DesignPlant
) -> np.ndarray:
    """Return ``dx/dt`` ``(..., 13)`` of the rigid body (eq. 4.5–4.6) under a body wrench about B.

    ``U_B`` ``(..., 6)`` is (u_F, u_τ) in B about the B origin; ``F_ext_W`` ``(..., 3)`` is an external
    force in W through the centre of mass. Gyroscopic term h = Ω × IΩ; τ_g arises from integrating at C.
    """
    x = np.asarray(x, dtype=float)
    batch = x.shape[:-1]
    xs = x.reshape(-1, 13).T
    consts = _step_constants(_cols(U_B, batch, 6), _cols(F_ext_W, batch, 3), plant)
    return np.ascontiguousarray(_derivative_cols(xs, *consts, plant).T).reshape(x.shape)


def rk4_step(
    x: np.ndarray, U_B: np.ndarray, F_ext_W: np.ndarray, dt_s: float, *, plant: DesignPlant
) -> np.ndarray:
    """Return the ``(..., 13)`` state after one RK4 step of ``dt_s`` with the wrench held constant.

    The quaternion is renormalised after the step. The wrench terms that do not depend on the state
    (u_F/m, g + F/m, I⁻¹τ_C) are computed once per step, not once per stage.
    """
    x = np.asarray(x, dtype=float)
    batch = x.shape[:-1]
    xs = np.ascontiguousarray(x.reshape(-1, 13).T)
    consts = _step_constants(_cols(U_B, batch, 6), _cols(F_ext_W, batch, 3), plant)
    h = 0.5 * dt_s
    k1 = _derivative_cols(xs, *consts, plant)
    k2 = _derivative_cols(xs + h * k1, *consts, plant)
    k3 = _derivative_cols(xs + h * k2, *consts, plant)
    k4 = _derivative_cols(xs + dt_s * k3, *consts, plant)
    # x + (dt/6)(k1 + 2(k2 + k3) + k4), in place, in that order.
    acc = np.add(k2, k3, out=k2)
    acc *= 2.0
    acc += k1
    acc += k4
    acc *= dt_s / 6.0
    acc += xs
    q = acc[6:10]
    q /= np.sqrt(np.add.reduce(q * q, axis=0))
    return np.ascontiguousarray(acc.T).reshape(x.shape)


def body_origin_kinematics(x: np.ndarray, *, plant: DesignPlant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (p_WB (..., 3) m, v_WB (..., 3) m/s, R_WB (..., 3, 3)) of the body origin B from the C state.

    p_WB = p_WC − R c and v_WB = v_WC − R (Ω × c), with R = R(q_WB) (one product from q qᵀ).
    """
    x = np.asarray(x, dtype=float)
    batch = x.shape[:-1]
    xs = x.reshape(-1, 13).T
    M = xs.shape[1]
    q = xs[6:10]
    R9 = _QUAT_TO_MAT_T @ (q[:, None] * q[None]).reshape(16, M)
    if plant.com_at_origin:  # C = B: the C state is the B state
        p_WB, v_WB = xs[0:3], xs[3:6]
    else:
        R3 = R9.reshape(3, 3, M)
        c = plant.com_cols_m
        w = xs[10:13]
        w_x_c = w[CROSS_NEXT] * c[CROSS_PREV] - w[CROSS_PREV] * c[CROSS_NEXT]
        p_WB = xs[0:3] - np.add.reduce(R3 * c[None], axis=1)
        v_WB = xs[3:6] - np.add.reduce(R3 * w_x_c[None], axis=1)
    return (
        np.ascontiguousarray(p_WB.T).reshape(*batch, 3),
        np.ascontiguousarray(v_WB.T).reshape(*batch, 3),
        np.ascontiguousarray(R9.T).reshape(*batch, 3, 3),
    )


def state_at_rest(p_WB_m: np.ndarray, *, plant: DesignPlant, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
    """Return the ``(*batch_shape, 13)`` state at rest, level, with the body origin at ``p_WB_m``."""
    x = np.zeros((*batch_shape, 13))
    x[..., 0:3] = np.asarray(p_WB_m) + plant.com_B_m
    x[..., 6] = 1.0
    return x
