"""Control allocation: body wrench U = (u_F, u_τ) to joint angles and propeller speeds (chapter 5).

* 12-input scheme (eq. 5.7–5.11): ``U = W q`` with ``q`` the stacked per-arm body-frame thrust vectors
  ``q_i = ω_i² R_BA,i t_i`` (rad²/s², eq. 4.9); the minimum-norm ``q = W⁺ U`` then goes through the
  inverse kinematics of every arm.
* 6-input scheme (eq. 5.12–5.17): every thrust points along ``n = u_F / |u_F|``; each arm's joint angles
  come from the IK of ``n`` in its frame, and the squared speeds from the 4×n system
  ``[ρ; u_τ] = A(φ, θ) ω²`` derived here from the general map (:func:`parallel_thrust_matrix`).

Spin convention (docs/conventions.md, eq. 4.2): ``spin_i = +1`` (ccw seen from above, arms 1 and 3) puts the drag
torque ``−C_τ ω² t`` on the body, so ``J_i = C_p [d_i]× − spin_i C_τ I``, which is eq. 5.9's
``C_p [d_i]× + (−1)^i C_τ I`` for the dissertation's vehicle (eq. 5.9 prints ``c_p d_i``: the cross-product
matrix is meant, as eq. 4.8 shows).

Everything that depends only on the vehicle (W, W⁺, the 6-input pieces, prepared joint limits) is computed
once by :func:`allocation_model`; the allocators run at 100 Hz on batch shape () and are written with few
numpy calls. All functions take leading batch axes ``...``; one vehicle is batch shape ().
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twisttilt.kernels import (
    clip_squared_speeds,
    count_within,
    damped_coefficients,
    parallel_direction,
    parallel_system,
)
from twisttilt.kinematics import (
    JointLimits,
    block_diagonal,
    ik_xy,
    joint_limits,
    require_ik,
    thrust_direction,
    thrust_vectors_B_xy,
)
from twisttilt.models.wrench import torque_blocks, wrench_matrix
from twisttilt.vehicle.params import ArmArrays, Vehicle

SINGULAR_RATIO = 1e-2
"""6-input: flag ``singular`` when σ_min/σ_max of the row-scaled 4×n matrix is below this."""
FORCE_EPS_N = 1e-9
"""6-input: below this ``|u_F|`` (N) the common thrust direction is ẑ (φ = θ = 0)."""
SINGULAR_BLEND_DEG = (5.0, 25.0)
"""6-input (issue 12): within (inner, outer) degrees of φ = 90° the allocation blends toward W⁺U (12-input), W⁺U
alone inside ``inner``. Chosen, not from the dissertation (which avoided φ = π/2): ``inner`` well outside the
0.81° band where ``singular`` fires on the damped solve, ``outer`` beyond chapter 6's largest tilt (25°) from
the singularity's side, i.e. φ ≥ 65°, so the chapter 6 flights never blend."""
LOCK_HOLD_COS = float(np.sin(np.radians(10.0)))
"""6-input blend: within this |cos β| of an arm's gimbal lock (10°) its α step is scaled by |cos β| / this, down
to 0 (α held) at the lock; the speed is the thrust projected on the direction reached (:func:`allocate_6`)."""
_HOLD_TOL_RAD = 1e-9  # 6-input blend: a held α step that turns the thrust by less is not reported as saturated
_Z = np.array([0.0, 0.0, 1.0])
_CLIP_TOL = 1e-9  # relative to ω²_max: a squared speed clipped by less is not reported as saturated


def _arrays(vehicle_or_arrays: Vehicle | ArmArrays | AllocationModel) -> ArmArrays:
    """Return the :class:`ArmArrays` of a vehicle, of an allocation model, or the arrays themselves."""
    if isinstance(vehicle_or_arrays, ArmArrays):
        return vehicle_or_arrays
    if isinstance(vehicle_or_arrays, AllocationModel):
        return vehicle_or_arrays.arms
    if isinstance(vehicle_or_arrays, Vehicle):
        return vehicle_or_arrays.arrays()
    raise TypeError(f"expected a Vehicle, ArmArrays or AllocationModel, got {type(vehicle_or_arrays)!r}")


def _parallel_pieces(arms: ArmArrays) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(A0 (4, n), G (4n, 3))`` with ``A(n̂) = A0 + (G n̂).reshape(4, n)`` for a unit ``n̂``.

    Row 0 is ``C_p,i`` (``ρ = Σ C_p,i ω_i²`` since ``|n̂| = 1``); torque row k, column i is ``(J_i n̂)_k``.
    """
    n = arms.R_BA.shape[0]
    A0 = np.zeros((4, n))
    A0[0] = arms.thrust_coefficient_N_s2
    G = np.zeros((4 * n, 3))
    G[n:] = torque_blocks(arms).transpose(1, 0, 2).reshape(3 * n, 3)
    return A0, G


def parallel_thrust_matrix(
    vehicle: Vehicle | ArmArrays, phi_rad: np.ndarray, theta_rad: np.ndarray
) -> np.ndarray:
    """Return the ``(..., 4, n)`` map ``ω² ↦ (ρ, u_τx, u_τy, u_τz)`` for parallel thrusts (eq. 5.12–5.15).

    Derived from the general map (eq. 4.7–4.8, 5.8–5.9) with every ``q_i = ω_i² n`` along
    ``n = (sin φ cos θ, sin φ sin θ, cos φ)`` in B: row 0 is ``C_p,i`` and column i of the torque rows is
    ``J_i n = C_p,i d_i × n − spin_i C_τ,i n``, in N (row 0) and N·m (rows 1–3) per rad²/s².

    Eq. 5.15 as printed has ``C_τ cθ`` in row 4, column 1 (``C_p D sφ sθ − C_τ cθ``); the derivation, and the
    symmetry with columns 2–4 (``± C_τ cφ``), give ``C_p D sφ sθ − C_τ cφ``: a typo in the dissertation.
    Every other entry agrees with eq. 5.15 for the dissertation's vehicle (tests/unit/test_allocation.py).
    """
    arms = _arrays(vehicle)
    phi = np.asarray(phi_rad, dtype=float)
    theta = np.asarray(theta_rad, dtype=float)
    sp = np.sin(phi)
    n_B = np.stack(np.broadcast_arrays(sp * np.cos(theta), sp * np.sin(theta), np.cos(phi)), -1)
    A0, G = _parallel_pieces(arms)
    return A0 + (G @ n_B[..., None])[..., 0].reshape(*n_B.shape[:-1], 4, A0.shape[1])


@dataclass(frozen=True, slots=True)
class AllocationModel:
    """Everything the allocators need, computed once from the vehicle (:func:`allocation_model`)."""

    arms: ArmArrays
    n_arms: int
    W: np.ndarray  # (6, 3n) wrench map, eq. 5.8
    W_pinv: np.ndarray  # (3n, 6) right pseudo-inverse Wᵀ(WWᵀ)⁻¹, eq. 5.11
    W_pinv_A: np.ndarray  # (3n, 6) blockdiag(R_BA,iᵀ) W⁺: U ↦ stacked q_i in the arm frames
    W_pinv_A_T: np.ndarray  # (6, 3n) its transpose, contiguous: a batch of U (rows) times it is one GEMM
    R_AB: np.ndarray  # (n, 3, 3) body → arm rotations
    R_BA_block_T: np.ndarray  # (3n, 3n) block_diagonal(R_BA)ᵀ: stacked arm-frame vectors → B, one product
    omega_max_rad_s: np.ndarray  # (n,)
    omega2_max_rad2_s2: np.ndarray  # (n,)
    omega2_clip_low: np.ndarray  # (n,) ω² below this is reported as clipped (saturated): −1e-9 ω²_max
    omega2_clip_high: np.ndarray  # (n,) ω² above this is reported as clipped: (1 + 1e-9) ω²_max
    arm_length_m: float  # characteristic arm length L scaling the torque rows (mean |d_i|)
    row_scale: np.ndarray  # (4,) = (1, 1/L, 1/L, 1/L)
    parallel_A0_scaled: np.ndarray  # (4, n) row-scaled A0 of _parallel_pieces
    parallel_G_scaled: np.ndarray  # (4n, 3) row-scaled G of _parallel_pieces
    parallel_map: np.ndarray  # (7n, 3) [G_scaled; R_AB stacked]: n_B ↦ (A_s − A0_s, n in every arm frame)
    limits: JointLimits  # joint limits prepared for the IK
    singular_ratio: float
    force_eps_N: float
    blend_inner_rad: float  # 6-input: W⁺U alone within this of φ = π/2 (0 with blend_outer_rad: off)
    blend_outer_rad: float  # 6-input: blending toward W⁺U starts within this of φ = π/2; 0: the damped solve only
    joint_step_rad: np.ndarray | None  # (n, 2) most a joint moves in one control period (blend rows), None: any


@dataclass(frozen=True, slots=True)
class AllocationResult:
    """Actuator commands of one allocation (leading batch axes ``...``)."""

    joint_rad: np.ndarray  # (..., n, 2) joint angles after IK (and clamping to the limits)
    omega_rad_s: np.ndarray  # (..., n) propeller speeds after clipping to [0, max speed]
    q_B: np.ndarray | None  # (..., n, 3) thrust vectors ω² R_BA t commanded, rad²/s² (eq. 4.9); None if not asked
    saturated: np.ndarray  # (...,) bool: some ω clipped or some joint clamped to its limits
    singular: np.ndarray  # (...,) bool: 6-input matrix near rank deficiency (always False for 12-input)
    phi_rad: np.ndarray  # (...,) 6-input polar angle of u_F from z_B (0 for 12-input)
    theta_rad: np.ndarray  # (...,) 6-input azimuth of u_F about z_B (0 for 12-input)


def allocation_model(
    vehicle: Vehicle | ArmArrays, *, singular_ratio: float = SINGULAR_RATIO, force_eps_N: float = FORCE_EPS_N,
    singular_blend_deg: tuple[float, float] | None = SINGULAR_BLEND_DEG, joint_step_rad: np.ndarray | None = None,
) -> AllocationModel:
    """Return the :class:`AllocationModel` of ``vehicle``: W (eq. 5.8), W⁺ (eq. 5.11) and 6-input pieces.

    W⁺ = Wᵀ(WWᵀ)⁻¹, computed once, when W has full row rank 6 (as for the dissertation's vehicle);
    otherwise the SVD pseudo-inverse (least-squares wrench). The allocators need an x–y joint chain.
    ``singular_ratio`` and ``force_eps_N`` are the 6-input thresholds of :func:`allocate_6`;
    ``singular_blend_deg`` its (inner, outer) blend band about φ = 90° (None: the dissertation's damped solve
    alone, which gives up the torque about the lost axis there); ``joint_step_rad`` ``(n, 2)`` the most each joint
    moves in one control period on the blended rows (rate × period; None: unlimited).
    """
    arms = _arrays(vehicle)
    require_ik(arms.joint_axes)
    if singular_blend_deg is not None and not 0.0 <= singular_blend_deg[0] < singular_blend_deg[1] <= 90.0:
        raise ValueError(f"singular_blend_deg must be (inner, outer) with 0 <= inner < outer <= 90, "
                         f"got {singular_blend_deg}")
    n = arms.R_BA.shape[0]
    W = wrench_matrix(arms)
    if np.linalg.matrix_rank(W) == 6:
        W_pinv = W.T @ np.linalg.inv(W @ W.T)
    else:
        W_pinv = np.linalg.pinv(W)
    R_AB = np.ascontiguousarray(np.swapaxes(arms.R_BA, -1, -2))
    W_pinv_A = (R_AB @ W_pinv.reshape(n, 3, 6)).reshape(3 * n, 6)
    L = float(np.mean(np.linalg.norm(arms.p_BA_m, axis=-1)))
    L = L if L > 1e-9 else 1.0
    row_scale = np.array([1.0, 1.0 / L, 1.0 / L, 1.0 / L])
    A0, G = _parallel_pieces(arms)
    G_s = G * np.repeat(row_scale, n)[:, None]
    w_max = np.asarray(arms.max_speed_rad_s, dtype=float)
    return AllocationModel(
        arms=arms,
        n_arms=n,
        W=W,
        W_pinv=W_pinv,
        W_pinv_A=W_pinv_A,
        W_pinv_A_T=np.ascontiguousarray(W_pinv_A.T),
        R_AB=R_AB,
        R_BA_block_T=np.ascontiguousarray(block_diagonal(arms.R_BA).T),
        omega_max_rad_s=w_max,
        omega2_max_rad2_s2=w_max * w_max,
        omega2_clip_low=-_CLIP_TOL * w_max * w_max,
        omega2_clip_high=(1.0 + _CLIP_TOL) * w_max * w_max,
        arm_length_m=L,
        row_scale=row_scale,
        parallel_A0_scaled=A0 * row_scale[:, None],
        parallel_G_scaled=G_s,
        parallel_map=np.concatenate([G_s, R_AB.reshape(3 * n, 3)]),
        limits=joint_limits(arms.lower_rad, arms.upper_rad),
        singular_ratio=float(singular_ratio),
        force_eps_N=float(force_eps_N),
        blend_inner_rad=0.0 if singular_blend_deg is None else float(np.radians(singular_blend_deg[0])),
        blend_outer_rad=0.0 if singular_blend_deg is None else float(np.radians(singular_blend_deg[1])),
        joint_step_rad=None if joint_step_rad is None else np.broadcast_to(
            np.asarray(joint_step_rad, dtype=float), (n, 2)).copy(),
    )


def _prev(prev_joint_rad: np.ndarray | None, batch: tuple[int, ...], n: int) -> np.ndarray:
    if prev_joint_rad is None:
        return np.zeros((*batch, n, 2))
    return np.asarray(prev_joint_rad, dtype=float)


def allocate_12(
    U: np.ndarray, prev_joint_rad: np.ndarray | None, *, model: AllocationModel, thrust_vectors: bool = True
) -> AllocationResult:
    """Return the 12-input :class:`AllocationResult` for the body wrench ``U`` ``(..., 6)`` (eq. 5.7–5.11).

    ``U = (u_F [N], u_τ [N·m])`` in B. ``q = W⁺ U`` (minimum ``Σ|q_i|²``, eq. 5.10–5.11), then per-arm IK
    nearest ``prev_joint_rad`` ``(..., n, 2)`` (None: zeros) and ω clipped to the maximum speed.
    ``singular`` is always False; ``phi_rad`` and ``theta_rad`` are 0. ``thrust_vectors=False`` leaves ``q_B``
    None (the control loop does not use it; its forward kinematics cost ~12 µs a call at batch shape ()).
    """
    U = np.asarray(U, dtype=float)
    batch = U.shape[:-1]
    n = model.n_arms
    # einsum, not BLAS: a GEMM's FMA kernels round a batch row differently from a single vector, and the
    # allocators are bit-identical for one vehicle and for a batch (tests/unit/test_allocation.py).
    q_A = np.einsum("...j,jk->...k", U, model.W_pinv_A_T).reshape(*batch, n, 3)
    joint, omega, clamped = ik_xy(q_A, _prev(prev_joint_rad, batch, n), model.limits)
    fast = omega > model.omega_max_rad_s
    omega = np.minimum(omega, model.omega_max_rad_s)
    zeros = np.zeros(batch)
    return AllocationResult(
        joint_rad=joint,
        omega_rad_s=omega,
        q_B=thrust_vectors_B_xy(joint, omega * omega, model.R_BA_block_T) if thrust_vectors else None,
        saturated=np.logical_or.reduce(fast | clamped, axis=-1),
        singular=np.zeros(batch, dtype=bool),
        phi_rad=zeros,
        theta_rad=zeros.copy(),
    )


def allocate_6(
    U: np.ndarray, prev_joint_rad: np.ndarray | None, *, model: AllocationModel, thrust_vectors: bool = True
) -> AllocationResult:
    """Return the 6-input :class:`AllocationResult` for the body wrench ``U`` ``(..., 6)`` (eq. 5.12–5.17).

    ``ρ = |u_F|``, ``φ = acos(u_Fz / ρ)``, ``θ = atan2(u_Fy, u_Fx)`` (eq. 5.12–5.14; φ = θ = 0 and n = ẑ for
    ``ρ ≤ force_eps_N``). Every arm points along ``n`` (IK of n in its frame, nearest ``prev_joint_rad``);
    ``ω²`` solves ``[ρ; u_τ] = A(φ, θ) ω²`` (eq. 5.15, :func:`parallel_thrust_matrix`), then is clipped to
    ``[0, ω²_max]`` (``saturated``).

    Singularity (eq. 5.16–5.17: rank 3 at φ = π/2): the torque rows are divided by the arm length L so all
    rows are in N per rad²/s²; with the SVD ``A_s = Σ σ_k u_k v_kᵀ`` of this scaled matrix, ``singular`` is
    ``σ_min < r σ_max`` with ``r = model.singular_ratio`` (default 1e-2; on the dissertation's vehicle the
    ratio is 0.040 away from the singularity, limited by the drag-torque yaw authority C_τ / (C_p L), and
    ``singular`` is raised within 0.81° of φ = 90°, for every θ). The solve is
    ``ω² = Σ σ_k / max(σ_k, r σ_max)² (u_kᵀ b_s) v_k``: the exact inverse when not singular and, below the
    threshold, a damping that fades the ill-conditioned direction continuously to zero (truncation at
    σ = 0), so the output stays finite and continuous in U; the part of U in the lost direction (at
    φ = π/2 the torque about the axis normal to n in the body plane, eq. 5.17) is then not produced.

    Through the singularity (issue 12): within ``model.blend_outer_rad`` of φ = π/2 the thrust vectors blend
    toward the 12-input allocation W⁺U (:func:`singular_blend_weight`, W⁺U alone within ``blend_inner_rad``),
    which keeps all six axes controllable; ``singular`` is True on those rows. The arms then no longer point
    exactly along one n. ``allocation_model(..., singular_blend_deg=None)`` keeps the damped solve alone.

    ``q_B`` is ``ω_i² n`` when every joint range spans 2π (no joint can be clamped, and the IK reaches n
    to within ``LOCK_EPS_RAD``), otherwise the forward kinematics of the (clamped) joint angles; None with
    ``thrust_vectors=False``. All outputs are finite for finite U, including U = 0 and φ exactly π/2.
    """
    U = np.asarray(U, dtype=float)
    batch = U.shape[:-1]
    n = model.n_arms
    # The elementwise work is compiled (kernels.parallel_*, ~25 NumPy calls on tiny arrays otherwise); the
    # matrix products, the SVD and arctan2 stay NumPy's.
    U2 = np.ascontiguousarray(U.reshape(-1, 6))
    rho, n_B, n_xy = parallel_direction(np.ascontiguousarray(U2[:, :3]), model.force_eps_N)
    phi = np.arctan2(n_xy, n_B[:, 2])  # = acos(u_Fz / ρ), accurate near 0 and π
    theta = np.arctan2(n_B[:, 1], n_B[:, 0])
    # Row-scaled system A_s ω² = b_s (torque rows divided by L), and the common direction n in each arm
    # frame (unit magnitude: direction only, ω comes from the 4×n system), from one product.
    lin = (model.parallel_map @ n_B[..., None])[..., 0]
    A_s, n_A, b_s = parallel_system(lin, model.parallel_A0_scaled, U2, model.row_scale, rho)
    Uu, s, Vt = np.linalg.svd(A_s, full_matrices=False)
    c, singular = damped_coefficients((b_s[..., None, :] @ Uu)[..., 0, :], s, model.singular_ratio)
    omega2, omega, clipped = clip_squared_speeds(
        (c[..., None, :] @ Vt)[..., 0, :], model.omega2_clip_low, model.omega2_clip_high, model.omega2_max_rad2_s2
    )
    prev = _prev(prev_joint_rad, batch, n)
    joint, _, clamped = ik_xy(n_A.reshape(*batch, n, 3), prev, model.limits, None)
    blended = None
    # A compiled count first: at n = 1 the mask and its any() cost ~4 µs a call, and almost no row is near φ = π/2.
    if model.blend_outer_rad > 0.0 and count_within(phi, 0.5 * np.pi, model.blend_outer_rad):
        near = np.abs(phi - 0.5 * np.pi) < model.blend_outer_rad
        joint, omega, clamped, clipped, omega2, blended = _blend_toward_12(
            U2, near, phi, n_A, omega2, joint, omega, clamped, clipped, prev, model
        )
        singular = singular | near
    omega2 = omega2.reshape(*batch, n)
    if not thrust_vectors:
        q_B = None
    elif model.limits.full_range:
        # No joint can be clamped and the IK reaches n to within LOCK_EPS_RAD: the thrusts are ω² n, except on
        # the blended rows (forward kinematics there; row by row, so a batch row keeps its single-run bits).
        q_B = omega2[..., None] * n_B.reshape(*batch, 3)[..., None, :]
        if blended is not None:
            q_flat = q_B.reshape(-1, n, 3)
            q_flat[blended] = thrust_vectors_B_xy(joint.reshape(-1, n, 2)[blended], omega2.reshape(-1, n)[blended],
                                                  model.R_BA_block_T)
    else:
        q_B = thrust_vectors_B_xy(joint, omega2, model.R_BA_block_T)
    return AllocationResult(
        joint_rad=joint,
        omega_rad_s=omega.reshape(*batch, n),
        q_B=q_B,
        saturated=np.logical_or.reduce(clipped.reshape(*batch, n) | clamped, axis=-1),
        singular=singular.reshape(batch),
        phi_rad=phi.reshape(batch),
        theta_rad=theta.reshape(batch),
    )


def singular_blend_weight(phi_rad: np.ndarray, *, inner_rad: float, outer_rad: float) -> np.ndarray:
    """Return the 6-input scheme's weight of the 12-input allocation ``(...,)`` in [0, 1] at polar angle φ.

    1 within ``inner_rad`` of φ = π/2 (where eq. 5.16–5.17's rank loss is), 0 beyond ``outer_rad``, and the
    C¹ smoothstep ``3x² − 2x³`` of x = (outer − |φ − π/2|) / (outer − inner) between, so the commands stay
    continuous in U.
    """
    d = np.abs(np.asarray(phi_rad, dtype=float) - 0.5 * np.pi)
    x = np.clip((outer_rad - d) / (outer_rad - inner_rad), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _blend_toward_12(U2, near, phi, n_A, omega2, joint, omega, clamped, clipped, prev, model):
    """The rows of :func:`allocate_6` within ``blend_outer_rad`` of φ = π/2, re-allocated from the blend
    q = (1 − w) ω²_6 n + w W⁺U of the two schemes' thrust vectors (arm frames), w of
    :func:`singular_blend_weight`. Both are wrench-exact where the 6-input system is regular (the blend
    band starts outside the ``singular`` band), so the blend is too; at φ = π/2 it is W⁺U alone, which
    keeps all six axes. Returns the updated (joint, ω, clamped, clipped, ω², blended rows)."""
    n = model.n_arms
    shape = joint.shape
    rows = near.reshape(-1)
    w = singular_blend_weight(phi.reshape(-1)[rows], inner_rad=model.blend_inner_rad,
                              outer_rad=model.blend_outer_rad)[:, None, None]
    q12_A = np.einsum("...j,jk->...k", U2[rows], model.W_pinv_A_T).reshape(-1, n, 3)
    q6_A = omega2[rows][..., None] * n_A[rows]
    q_A = (1.0 - w) * q6_A + w * q12_A
    prev_rows = np.broadcast_to(prev, shape).reshape(-1, n, 2)[rows]
    j_b, w_b, c_b = ik_xy(q_A, prev_rows, model.limits)
    if model.joint_step_rad is not None:
        # Near an arm's gimbal lock (its thrust along the α axis, arms 1 and 3 at φ = π/2, θ = 0) the IK's α
        # swings far for a small turn of q: each joint moves at most what its loop tracks in one period, and
        # the speed gives the thrust q projected on the direction reached, ω² = t·q (as the QP allocator).
        # At the lock itself α does not move the thrust, and just off it the IK's α follows the sign of a tiny
        # sideways residual (it swung through ±180° in a 90° pitch hold, 15° of attitude error as β left the
        # lock): within LOCK_HOLD_COS of the lock α's step fades to zero; the direction then misses q by at most
        # |cos β| times the step not taken, which the speed's projection below and the next period absorb.
        wanted = j_b - prev_rows
        held = wanted.copy()
        held[..., 0] *= np.minimum(np.abs(np.cos(prev_rows[..., 1])) / LOCK_HOLD_COS, 1.0)
        step = np.minimum(np.maximum(held, -model.joint_step_rad), model.joint_step_rad)
        # Flagged where the step not taken moves the thrust: any β not taken, α's scaled by |cos β| (at the lock
        # itself α's step does not change the direction, so holding it there shapes nothing).
        missed = np.abs(wanted - step)
        c_b = c_b | (missed[..., 1] > 0) | (np.abs(np.cos(prev_rows[..., 1])) * missed[..., 0] > _HOLD_TOL_RAD)
        j_b = prev_rows + step
        w2_b = np.maximum(np.einsum("...k,...k->...", thrust_direction(j_b), q_A), 0.0)
        w_b = np.sqrt(w2_b)
    fast = w_b > model.omega_max_rad_s
    w_b = np.minimum(w_b, model.omega_max_rad_s)
    joint = joint.reshape(-1, n, 2).copy()
    clamped = clamped.reshape(-1, n).copy()
    joint[rows], clamped[rows] = j_b, c_b
    omega, clipped, omega2 = omega.copy(), clipped.copy(), omega2.copy()
    omega[rows], clipped[rows], omega2[rows] = w_b, fast, w_b * w_b
    return joint.reshape(shape), omega, clamped.reshape(shape[:-1]), clipped, omega2, rows
