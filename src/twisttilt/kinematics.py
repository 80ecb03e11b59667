"""Forward and inverse kinematics of twist-tilt arms (docs/conventions.md; dissertation eq. 4.1, 4.9).

Conventions (docs/conventions.md): a joint chain is a tuple of principal axes, each joint rotating about that axis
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

import numpy as np

from twisttilt import kernels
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
    # One compiled call after NumPy's tan: sin_cos, the forward kinematics and the block product as ~13 NumPy calls
    # cost ~15 µs a call at n = 1 (docs/performance.md); the same bits, and batch rows those of single runs.
    j = np.asarray(joint_rad, dtype=float)
    n = j.shape[-2]
    w2 = np.asarray(omega2_rad2_s2, dtype=float)
    if w2.shape != j.shape[:-1]:
        w2 = np.broadcast_to(w2, j.shape[:-1])
    out = kernels.thrust_vectors_rows(np.tan(0.5 * j).reshape(-1, n, 2), R_BA_block_T,
                                      np.ascontiguousarray(w2.reshape(-1, n)))
    return out.reshape(*j.shape[:-1], 3)


# The IK runs at 100 Hz on batch shape (): three compiled kernels (twisttilt.kernels) around NumPy's tan and
# arctan2, which stay NumPy's for their last bits (docs/performance.md).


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
    P, half = kernels.ik_clip_prev(np.ascontiguousarray(prev).reshape(-1, n, 2), limits.lower_rad, limits.upper_rad)
    num, den, r = kernels.ik_planes(q3, np.tan(half), lock_eps_rad)
    joint, omega, clamped = kernels.ik_branches(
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
    ``ω = sqrt(|q|)``, ``β = asin(t_x)``, ``α = atan2(−t_y, t_z)`` (docs/conventions.md). Of both branches and their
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
