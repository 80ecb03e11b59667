"""Forward and inverse kinematics of twist-tilt arms (DESIGN.md §3–§4; dissertation eq. 4.1, 4.9).

Conventions (DESIGN.md §3): a joint chain is a tuple of principal axes, each joint rotating about that axis
of the frame left by the joints before it; the propeller spins about the z axis after the last joint. For
the twist-tilt chain ``('x', 'y')`` (α about x_A, then β about the α-rotated y axis)

    t = Rx(α) Ry(β) ẑ = (sin β, −sin α cos β, cos α cos β).

A *thrust vector* ``q = ω² t`` is in rad²/s² (eq. 4.9 without C_p; force is ``C_p q``).

Inverse kinematics (x–y chain only) picks, among the two branches ``(α, β)`` and ``(α + π, π − β)`` and
their 2π wraps, the solution inside the joint limits nearest (Euclidean, joint space) to the previous joint
angles, so that a smooth command never makes a joint jump; if none is inside, the nearest is clamped onto
the limits. The angles that are undefined hold their last value:

* ``|q| ≤ zero_eps_rad2_s2``: both previous angles are held and ω = 0;
* gimbal lock (t along the α axis x_A, cos β → 0): α is undefined. α is solved relative to the previous α,
  so at the lock one of the two branches is exactly "α held, β = ±π/2" and, not moving α, it is the
  nearest. Directions within ``lock_eps_rad`` of what the previous α reaches are snapped onto it (α held,
  direction error below ``lock_eps_rad``), which also absorbs rounding noise near the lock.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from twisttilt.rotations import AXIS_INDEX, sin_cos
from twisttilt.vehicle.params import ArmArrays

XY_CHAIN: tuple[str, str] = ("x", "y")
ZERO_EPS_RAD2_S2 = 1e-9
"""Below this ``|q|`` (rad²/s², i.e. ω below ~3e-5 rad/s) the thrust is zero: angles are held."""
LOCK_EPS_RAD = 1e-9
"""Largest direction error (rad) accepted to keep α at gimbal lock instead of recomputing it."""
LIMIT_TOL_RAD = 1e-9
"""Candidates this far outside a joint limit still count as inside (then clamped onto it)."""

_TWO_PI = 2.0 * np.pi
_HALF_PI = 0.5 * np.pi

def _fk_xy(joint_rad: np.ndarray) -> np.ndarray:
    """Return the ``(..., 3)`` unit thrust direction t = (sin β, −sin α cos β, cos α cos β) of x–y joint angles
    ``(..., 2)`` (no checks; sine and cosine from one half-angle tangent, :func:`rotations.sin_cos`)."""
    s, c = sin_cos(joint_rad)
    t = np.empty((*s.shape[:-1], 3))
    t[..., 0] = s[..., 1]
    np.multiply(s[..., 0], c[..., 1], out=t[..., 1])
    np.negative(t[..., 1], out=t[..., 1])
    np.multiply(c[..., 0], c[..., 1], out=t[..., 2])
    return t


def block_diagonal(R: np.ndarray) -> np.ndarray:
    """Return the ``(3n, 3n)`` block-diagonal matrix of ``n`` matrices ``R`` ``(n, 3, 3)``.

    ``(v.reshape(-1, 3n) @ block_diagonal(R).T)`` applies ``R_i`` to every ``v_i`` of ``(..., n, 3)`` at once.
    """
    n = R.shape[0]
    B = np.zeros((n, 3, n, 3))
    B[np.arange(n), :, np.arange(n), :] = R
    return B.reshape(3 * n, 3 * n)


# IK candidates, one column per (branch, joint), relative to prev:
_IK_PREV = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])  # prev @ _IK_PREV = (α_p, α_p, β_p, β_p)
_INV_TWO_PI = 1.0 / _TWO_PI
_OUTSIDE_PENALTY = 1e12  # rad², added to the squared distance of a branch outside the limits


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Joint limits of n x–y arms prepared for the inverse kinematics (built once by :func:`joint_limits`)."""

    lower_rad: np.ndarray  # (n, 2)
    upper_rad: np.ndarray  # (n, 2)
    cand_lower_rad: np.ndarray  # (n, 4) lower limits − LIMIT_TOL_RAD in the candidate layout (α, α, β, β)
    cand_upper_rad: np.ndarray  # (n, 4)
    full_range: bool  # every joint spans at least 2π: some wrap of every candidate is inside


def joint_limits(lower_rad: np.ndarray, upper_rad: np.ndarray) -> JointLimits:
    """Return the :class:`JointLimits` of the ``(n, 2)`` limit arrays (rad) of an x–y chain."""
    lo = np.array(lower_rad, dtype=float).reshape(-1, 2)
    hi = np.array(upper_rad, dtype=float).reshape(-1, 2)
    if np.any(hi < lo):
        raise ValueError("every upper joint limit must be at or above the lower one")
    return JointLimits(
        lower_rad=lo,
        upper_rad=hi,
        cand_lower_rad=lo @ _IK_PREV - LIMIT_TOL_RAD,
        cand_upper_rad=hi @ _IK_PREV + LIMIT_TOL_RAD,
        full_range=bool(np.all(hi - lo >= _TWO_PI)),
    )


@functools.lru_cache(maxsize=64)
def _joint_limits_cached(lower: bytes, upper: bytes) -> JointLimits:
    return joint_limits(np.frombuffer(lower), np.frombuffer(upper))


def _limits_of(lower_rad: np.ndarray, upper_rad: np.ndarray) -> JointLimits:
    """Return the :class:`JointLimits` of raw limit arrays, cached (the public IK is called at 100 Hz)."""
    lo = np.asarray(lower_rad, dtype=float)
    hi = np.asarray(upper_rad, dtype=float)
    if lo.shape != hi.shape or lo.shape[-1:] != (2,):
        raise ValueError(f"joint limits must both have shape (n, 2), got {lo.shape} and {hi.shape}")
    return _joint_limits_cached(lo.tobytes(), hi.tobytes())


def ik_supported(joint_axes: Sequence[str]) -> bool:
    """Return True when :func:`inverse_kinematics` handles the joint chain ``joint_axes`` (only x–y)."""
    return tuple(joint_axes) == XY_CHAIN


def require_ik(joint_axes: Sequence[str]) -> None:
    if not ik_supported(joint_axes):
        raise NotImplementedError(
            f"inverse kinematics is implemented for the twist-tilt chain {XY_CHAIN} only, got "
            f"{tuple(joint_axes)}; add a solver for this chain (see twisttilt.kinematics.ik_supported)"
        )


def _rotate(axis: str, c: np.ndarray, s: np.ndarray, v: list[np.ndarray]) -> list[np.ndarray]:
    """Return the components of ``v`` rotated about the principal ``axis`` by the angle with cos c, sin s."""
    x, y, z = v
    if axis == "x":
        return [x, c * y - s * z, s * y + c * z]
    if axis == "y":
        return [c * x + s * z, y, c * z - s * x]
    return [c * x - s * y, s * x + c * y, z]


def thrust_direction(joint_rad: np.ndarray, *, joint_axes: Sequence[str] = XY_CHAIN) -> np.ndarray:
    """Return the ``(..., 3)`` unit spin axis t in the arm frame A (dimensionless; eq. 4.1's t̂_i).

    ``t = R_{a1}(θ_1) R_{a2}(θ_2) … ẑ`` for the chain ``joint_axes = (a1, a2, …)`` and ``joint_rad``
    ``(..., n_joints)`` in rad. For the x–y chain ``t = (sin β, −sin α cos β, cos α cos β)``; for an empty
    chain ``t = ẑ``.
    """
    j = np.asarray(joint_rad, dtype=float)
    axes = tuple(joint_axes)
    if j.shape[-1:] != (len(axes),):
        raise ValueError(f"joint_rad has shape {j.shape}; its last axis must match the chain {axes}")
    if axes == XY_CHAIN:
        return _fk_xy(j)
    s, c = np.sin(j), np.cos(j)
    for a in axes:
        if a not in AXIS_INDEX:
            raise ValueError(f"joint axes must be 'x', 'y' or 'z', got {axes}")
    zero = np.zeros(j.shape[:-1])
    v = [zero, zero, zero + 1.0]
    for k in range(len(axes) - 1, -1, -1):
        v = _rotate(axes[k], c[..., k], s[..., k], v)
    return np.stack(v, -1)


def thrust_vectors_B(joint_rad: np.ndarray, omega_rad_s: np.ndarray, *, arms: ArmArrays) -> np.ndarray:
    """Return the ``(..., n, 3)`` thrust vectors ``q_i = ω_i² R_BA,i t_i`` in B, in rad²/s² (eq. 4.9).

    ``joint_rad`` is ``(..., n, n_joints)`` in rad, ``omega_rad_s`` is ``(..., n)``. The force of arm i on
    the body is ``C_p,i q_i`` (eq. 4.1, 4.7).
    """
    t_A = thrust_direction(joint_rad, joint_axes=arms.joint_axes)
    w = np.asarray(omega_rad_s, dtype=float)
    return np.einsum("aij,...aj->...ai", arms.R_BA, t_A) * (w * w)[..., None]


def thrust_vectors_B_xy(
    joint_rad: np.ndarray, omega2_rad2_s2: np.ndarray, R_BA_block_T: np.ndarray
) -> np.ndarray:
    """Return :func:`thrust_vectors_B` of an x–y chain from squared speeds, with no checks (hot path).

    ``R_BA_block_T`` is ``block_diagonal(R_BA).T`` ``(3n, 3n)``, built once per allocation model.
    """
    t = _fk_xy(joint_rad)
    flat = t.reshape(*t.shape[:-2], R_BA_block_T.shape[0])
    # einsum, not BLAS: bit-identical rows for one vehicle and for a batch (see allocation.allocate_12).
    return np.einsum("...j,jk->...k", flat, R_BA_block_T).reshape(t.shape) * omega2_rad2_s2[..., None]


# The IK runs at 100 Hz on batch shape (), where ~35 NumPy calls cost ~35 µs; most of them are now three
# compiled kernels. The transcendental functions stay NumPy's, whose tan and arctan2 are vectorised with other
# last bits than libm's: NumPy computes tan(α_p/2) and both arctan2 between the kernels, and every other
# operation is the same IEEE operation in the same order as in plain NumPy (tests/test_kinematics.py pins it).
# The scalar helpers are repeated in sim/lowlevel.py on purpose: numba's cache tracks a kernel's own file only.


@numba.njit(inline="always")
def _maximum(a: float, b: float) -> float:
    """np.maximum of two floats, to the bit: NaN propagates, and a tie (−0 vs +0) gives b."""
    return a if (a > b or a != a) else b


@numba.njit(inline="always")
def _minimum(a: float, b: float) -> float:
    """np.minimum of two floats, to the bit: NaN propagates, and a tie (−0 vs +0) gives b."""
    return a if (a < b or a != a) else b


@numba.njit(cache=True)
def _ik_clip_prev(prev, lower, upper):
    """Return (P, α_p/2): ``prev`` ``(M, n, 2)`` clipped to the limits ``(n, 2)``, and half its α ``(M, n)``."""
    m, n, _ = prev.shape
    P = np.empty_like(prev)
    half = np.empty((m, n))
    for i in range(m):
        for a in range(n):
            for j in range(2):
                P[i, a, j] = _minimum(_maximum(prev[i, a, j], lower[a, j]), upper[a, j])
            half[i, a] = 0.5 * P[i, a, 0]
    return P, half


@numba.njit(cache=True)
def _ik_planes(q, tan_half, lock_eps_rad):
    """Return (num, den ``(M, n, 2)``, r ``(M, n)``): the arguments of the two arctan2 of the IK, and |q|.

    ``q`` ``(M, n, 3)``; ``tan_half`` ``(M, n)`` = tan(α_p/2). (y1, z1) are (q_y, q_z) seen in the frame Rx(α_p);
    num/den are (−y1, z1) for Δα and (q_x, ρ) for β1, with y1 snapped to 0 within ``lock_eps_rad`` of the lock.
    """
    m, n, _ = q.shape
    num = np.empty((m, n, 2))
    den = np.empty((m, n, 2))
    r = np.empty((m, n))
    for i in range(m):
        for a in range(n):
            t = tan_half[i, a]
            i2 = 2.0 / (1.0 + t * t)  # rotations.sin_cos
            sa = i2 * t
            ca = i2 - 1.0
            qx, qy, qz = q[i, a, 0], q[i, a, 1], q[i, a, 2]
            y1 = ca * qy + sa * qz
            z1 = ca * qz - sa * qy
            rho2 = y1 * y1 + z1 * z1
            rho = np.sqrt(rho2)
            rr = np.sqrt(qx * qx + rho2)
            if not np.abs(y1) > lock_eps_rad * rr:
                y1 = 0.0
                rho = np.abs(z1)
            num[i, a, 0] = -y1
            den[i, a, 0] = z1
            num[i, a, 1] = qx
            den[i, a, 1] = rho
            r[i, a] = rr
    return num, den, r


@numba.njit(cache=True)
def _ik_branches(P, angles, r, lower, upper, cand_lower, cand_upper, full_range, zero_eps_rad2_s2):
    """Return (joint ``(M, n, 2)``, ω ``(M, n)``, clamped ``(M, n)``) from ``angles`` = (Δα1, β1) ``(M, n, 2)``.

    Both branches (α1, β1) and (α1 + π, π − β1), each joint on its 2π wrap nearest to ``P``, the nearer inside
    the limits (``cand_*`` ``(n, 4)`` in the layout (α, α, β, β)), clamped; zero thrust (``r`` ≤
    ``zero_eps_rad2_s2``, when ≥ 0) holds ``P``. ω = √r (unused for unit directions).
    """
    m, n, _ = P.shape
    joint = np.empty_like(P)
    omega = np.empty((m, n))
    clamped = np.empty((m, n), dtype=np.bool_)
    D = np.empty(4)
    X = np.empty(4)
    for i in range(m):
        for a in range(n):
            a_p, b_p = P[i, a, 0], P[i, a, 1]
            # columns (α1 − α_p, α2 − α_p, β1 − β_p, β2 − β_p), branch 2 = (α1 + π, π − β1)
            D[0] = angles[i, a, 0]
            D[1] = D[0] + np.pi
            beta1 = angles[i, a, 1]
            D[2] = beta1 - b_p
            D[3] = (-beta1 - b_p) + np.pi
            for c in range(4):
                d = D[c] - _TWO_PI * np.rint(D[c] * _INV_TWO_PI)
                p4 = a_p if c < 2 else b_p
                x = d + p4
                if x > cand_upper[a, c]:
                    x = x - _TWO_PI
                if x < cand_lower[a, c]:
                    x = x + _TWO_PI
                X[c] = x
                d = x - p4
                D[c] = d * d
            c1 = D[0] + D[2]
            c2 = D[1] + D[3]
            if not full_range:  # a branch with a joint outside its limits is penalised per joint outside
                for c in range(4):
                    D[c] = 1.0 if (X[c] > cand_upper[a, c] or X[c] < cand_lower[a, c]) else 0.0
                c1 += (D[0] + D[2]) * _OUTSIDE_PENALTY
                c2 += (D[1] + D[3]) * _OUTSIDE_PENALTY
            second = c2 < c1
            alpha = X[1] if second else X[0]
            beta = X[3] if second else X[2]
            clamp = False if full_range else _minimum(c1, c2) >= 0.5 * _OUTSIDE_PENALTY
            zero = zero_eps_rad2_s2 >= 0.0 and r[i, a] <= zero_eps_rad2_s2
            if zero:
                joint[i, a, 0], joint[i, a, 1] = a_p, b_p
            else:
                joint[i, a, 0] = _minimum(_maximum(alpha, lower[a, 0]), upper[a, 0])
                joint[i, a, 1] = _minimum(_maximum(beta, lower[a, 1]), upper[a, 1])
            omega[i, a] = np.sqrt(0.0 if zero else r[i, a])
            clamped[i, a] = clamp and not zero
    return joint, omega, clamped


def ik_xy(
    q_A: np.ndarray,
    prev_joint_rad: np.ndarray,
    limits: JointLimits,
    zero_eps_rad2_s2: float | None = ZERO_EPS_RAD2_S2,
    lock_eps_rad: float = LOCK_EPS_RAD,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Return (joint_rad (..., n, 2), omega_rad_s (..., n), clamped (..., n) bool): x–y chain IK.

    ``zero_eps_rad2_s2=None`` skips the zero-thrust test and ω (returned as None), for unit directions.
    ``q_A`` ``(..., n, 3)`` and ``prev_joint_rad`` ``(..., n, 2)`` broadcast against each other and the limits.
    Work relative to the previous α: with (y1, z1) = (q_y, q_z) seen in the frame Rx(α_p), branch 1 is
    α = α_p + atan2(−y1, z1), β = atan2(q_x, |(y1, z1)|); y1 = 0 means that α_p itself reaches q. At gimbal
    lock y1 = z1 = 0, so branch 1 or branch 2 (Δα = ±π, +π) keeps α = α_p: α holds its last value.
    Directions within ``lock_eps_rad`` of the plane reachable with α = α_p snap onto it (α held), which also
    absorbs rounding such as R_ABᵀ x̂ = (−1, 1e-16, 0) for the exact lock; ρ = |z1| there, exactly (sqrt of
    sums of squares, not hypot: thrusts are far from overflow, and sqrt(fl(z²)) = |z| in binary floating
    point). The joints cannot be outside their limits; measuring distances from a clipped prev also bounds
    them. Distance and box limits are separable per joint, so each joint's wrap nearest to prev is the nearest
    of all wraps; since prev lies inside the limits, one 2π step brings a wrap that left them back inside
    whenever the joint's range spans 2π. Of the two branches the nearer inside the limits wins, else the
    nearer of all, clamped onto the limits.
    """
    q = np.asarray(q_A, dtype=float)
    prev = np.asarray(prev_joint_rad, dtype=float)
    n = limits.lower_rad.shape[0]
    arms = q.shape[:-1]
    if arms != prev.shape[:-1] or arms[-1:] != (n,):  # (the allocators' shapes match: no broadcasting to pay)
        arms = np.broadcast_shapes(arms, prev.shape[:-1], (n,))
        q, prev = np.broadcast_to(q, (*arms, 3)), np.broadcast_to(prev, (*arms, 2))
    q3 = np.ascontiguousarray(q).reshape(-1, n, 3)
    P, half = _ik_clip_prev(np.ascontiguousarray(prev).reshape(-1, n, 2), limits.lower_rad, limits.upper_rad)
    num, den, r = _ik_planes(q3, np.tan(half), lock_eps_rad)
    joint, omega, clamped = _ik_branches(
        P, np.arctan2(num, den), r, limits.lower_rad, limits.upper_rad, limits.cand_lower_rad, limits.cand_upper_rad,
        limits.full_range, -1.0 if zero_eps_rad2_s2 is None else float(zero_eps_rad2_s2),
    )
    joint = joint.reshape(*arms, 2)
    clamped = clamped.reshape(arms)
    if zero_eps_rad2_s2 is None:
        return joint, None, clamped
    return joint, omega.reshape(arms), clamped


def inverse_kinematics(
    q_A: np.ndarray,
    prev_joint_rad: np.ndarray,
    *,
    lower_rad: np.ndarray,
    upper_rad: np.ndarray,
    joint_axes: Sequence[str] = XY_CHAIN,
    zero_eps_rad2_s2: float = ZERO_EPS_RAD2_S2,
    lock_eps_rad: float = LOCK_EPS_RAD,
) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(joint_rad (..., n, 2) in rad, omega_rad_s (..., n) in rad/s)`` realising ``q_A`` (eq. 4.9).

    ``q_A`` ``(..., n, 3)`` is the wanted thrust vector ``ω² t`` of each arm in its arm frame A, rad²/s²;
    ``ω = sqrt(|q|)``, ``β = asin(t_x)``, ``α = atan2(−t_y, t_z)`` (DESIGN.md §4). Of both branches and their
    2π wraps the candidate inside ``[lower_rad, upper_rad]`` (``(n, 2)``) nearest (Euclidean, joint space)
    to ``prev_joint_rad`` ``(..., n, 2)`` is returned; if none is inside, the nearest is clamped to the
    limits. ``|q| ≤ zero_eps_rad2_s2`` holds the previous angles (ω = 0); at gimbal lock α is held (module
    docstring). Only the x–y chain is supported (:func:`ik_supported`); others raise NotImplementedError.
    """
    require_ik(joint_axes)
    limits = _limits_of(lower_rad, upper_rad)
    joint, omega, _ = ik_xy(q_A, prev_joint_rad, limits, zero_eps_rad2_s2, lock_eps_rad)
    return joint, omega


def inverse_kinematics_B(
    q_B: np.ndarray,
    prev_joint_rad: np.ndarray,
    *,
    arms: ArmArrays,
    zero_eps_rad2_s2: float = ZERO_EPS_RAD2_S2,
    lock_eps_rad: float = LOCK_EPS_RAD,
) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(joint_rad (..., n, 2) in rad, omega_rad_s (..., n) in rad/s)`` realising ``q_B`` (eq. 4.9).

    ``q_B`` ``(..., n, 3)`` holds the thrust vectors ``q_i = ω_i² R_BA,i t_i`` in the body frame B
    (rad²/s²); they are rotated into the arm frames (``R_BA,iᵀ q_i``) and solved by
    :func:`inverse_kinematics` with the arms' joint limits.
    """
    require_ik(arms.joint_axes)
    q_A = (np.swapaxes(arms.R_BA, -1, -2) @ np.asarray(q_B, float)[..., None])[..., 0]
    limits = _limits_of(arms.lower_rad, arms.upper_rad)
    joint, omega, _ = ik_xy(q_A, prev_joint_rad, limits, zero_eps_rad2_s2, lock_eps_rad)
    return joint, omega
