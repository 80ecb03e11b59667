"""Rotation helpers on arrays with leading batch axes ``(..., 3)`` / ``(..., 3, 3)``.

Quaternions are always scalar-first (``q_wxyz``), as MuJoCo stores them. Euler angles are the
intrinsic Z-Y-X sequence (yaw, pitch, roll) of docs/conventions.md, returned and taken as ``(..., 3)`` arrays
ordered ``(roll, pitch, yaw)``.
"""

from __future__ import annotations

import numpy as np

AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


def skew(v: np.ndarray) -> np.ndarray:
    """Return the ``(..., 3, 3)`` cross-product matrix ``[v]×`` so that ``[v]× w = v × w``."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def vee(m: np.ndarray) -> np.ndarray:
    """Return the ``(..., 3)`` vector of a skew-symmetric ``(..., 3, 3)`` matrix (inverse of skew)."""
    return np.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], -1)


# Index cycles of the cross product: (a × b)_i = a_{next(i)} b_{prev(i)} − a_{prev(i)} b_{next(i)}.
CROSS_NEXT = np.array([1, 2, 0])
CROSS_PREV = np.array([2, 0, 1])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return ``a × b`` over the last axis; cheaper than ``np.cross`` on small arrays."""
    return a[..., CROSS_NEXT] * b[..., CROSS_PREV] - a[..., CROSS_PREV] * b[..., CROSS_NEXT]


def sin_cos(angle_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (sin, cos) of ``angle_rad`` (any shape), from one tangent of the half angle.

    ``sin a = 2τ/(1 + τ²)``, ``cos a = 2/(1 + τ²) − 1`` with ``τ = tan(a/2)``: numpy's float64 tan is
    vectorised (≈ 2 ns an element here) while sin and cos are scalar loops (≈ 13 ns), and the batch kinematics
    need both. Within 4.5e-16 (absolute) of np.sin and np.cos for any angle (tests/physics/test_batch.py);
    a = ±π gives tan ≈ ±1.6e16, no overflow.
    """
    t = np.tan(0.5 * np.asarray(angle_rad, dtype=float))
    i2 = np.divide(2.0, 1.0 + t * t)
    return i2 * t, i2 - 1.0


def axis_rotation(axis: str, angle_rad: np.ndarray) -> np.ndarray:
    """Return the ``(..., 3, 3)`` rotation by ``angle_rad`` about the principal ``axis`` ('x', 'y', 'z')."""
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    if axis == "x":
        rows = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "y":
        rows = [[c, z, s], [z, o, z], [-s, z, c]]
    elif axis == "z":
        rows = [[c, -s, z], [s, c, z], [z, z, o]]
    else:
        raise ValueError(f"axis must be 'x', 'y' or 'z', got {axis!r}")
    return np.stack([np.stack(r, -1) for r in rows], -2)


def _quat_quadratic_form() -> np.ndarray:
    """Return C ``(16, 9)`` with ``R.ravel() = (q qᵀ).ravel() @ C`` for a unit quaternion q (w first)."""
    C = np.zeros((4, 4, 3, 3))
    w, x, y, z = range(4)
    entries = {
        (0, 0): [(w, w, 1), (x, x, 1), (y, y, -1), (z, z, -1)],
        (1, 1): [(w, w, 1), (x, x, -1), (y, y, 1), (z, z, -1)],
        (2, 2): [(w, w, 1), (x, x, -1), (y, y, -1), (z, z, 1)],
        (0, 1): [(x, y, 2), (w, z, -2)], (1, 0): [(x, y, 2), (w, z, 2)],
        (0, 2): [(x, z, 2), (w, y, 2)], (2, 0): [(x, z, 2), (w, y, -2)],
        (1, 2): [(y, z, 2), (w, x, -2)], (2, 1): [(y, z, 2), (w, x, 2)],
    }
    for (i, j), terms in entries.items():
        for k, m, c in terms:
            C[k, m, i, j] += c
    return C.reshape(16, 9)


QUAT_TO_MAT = _quat_quadratic_form()
"""(16, 9): vec(R) = vec(q qᵀ) @ QUAT_TO_MAT for a unit quaternion q (w first)."""


def quat_wxyz2mat(q_wxyz: np.ndarray) -> np.ndarray:
    """Return the ``(..., 3, 3)`` rotation matrix of a unit quaternion ``(..., 4)`` (w first).

    Uses the homogeneous quadratic form R = Σ C q_k q_m (one outer product and one matrix product), which
    is exact for unit quaternions and much cheaper than assembling nine entries on small arrays.
    """
    q = np.asarray(q_wxyz, dtype=float)
    outer = (q[..., :, None] * q[..., None, :]).reshape(*q.shape[:-1], 16)
    return (outer @ QUAT_TO_MAT).reshape(*q.shape[:-1], 3, 3)


def _shepperd_tables() -> tuple[np.ndarray, np.ndarray]:
    """Return (A ``(9, 16)``, b ``(16,)``) with ``4 q qᵀ = (R.ravel() @ A + b).reshape(4, 4)`` (q w-first)."""
    A = np.zeros((3, 3, 4, 4))
    signs = ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))  # diagonal: 1 + tr, 1 + 2 r_kk − tr
    for k in range(4):
        for i in range(3):
            A[i, i, k, k] = signs[k][i]
    # off-diagonal (row, col) of 4qqᵀ: r_ij ± r_ji, given as (i, j, sign of r_ji)
    for (a, c), (i, j, sgn) in {
        (0, 1): (2, 1, -1), (0, 2): (0, 2, -1), (0, 3): (1, 0, -1),
        (1, 2): (0, 1, 1), (1, 3): (0, 2, 1), (2, 3): (1, 2, 1),
    }.items():
        A[i, j, a, c] = A[i, j, c, a] = 1.0
        A[j, i, a, c] = A[j, i, c, a] = sgn
    return A.reshape(9, 16), np.eye(4).reshape(16)


_R9_TO_4QQT, _4QQT_CONST = _shepperd_tables()
_AR4 = np.arange(4)


def mat2quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Return the ``(..., 4)`` unit quaternion (w first, w ≥ 0) of a rotation matrix ``(..., 3, 3)``.

    4 q qᵀ is an affine function of R; its row with the largest diagonal, normalised, is ±q without
    cancellation (Shepperd's method in a few whole-array operations).
    """
    R = np.asarray(R, dtype=float)
    batch = R.shape[:-2]
    K = (R.reshape(*batch, 9) @ _R9_TO_4QQT + _4QQT_CONST).reshape(*batch, 4, 4)
    onehot = K[..., _AR4, _AR4].argmax(-1)[..., None] == _AR4
    row = (onehot[..., None, :] @ K)[..., 0, :]
    q = row / np.sqrt((row * row).sum(-1, keepdims=True))
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def euler_zyx2mat(rpy_rad: np.ndarray) -> np.ndarray:
    """Return ``R = Rz(yaw) Ry(pitch) Rx(roll)`` ``(..., 3, 3)`` from ``(..., 3)`` (roll, pitch, yaw) in rad."""
    rpy = np.asarray(rpy_rad, dtype=float)
    s, c = sin_cos(rpy)
    cr, cp, cy = c[..., 0], c[..., 1], c[..., 2]
    sr, sp, sy = s[..., 0], s[..., 1], s[..., 2]
    R = np.empty((*rpy.shape[:-1], 3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def mat2euler_zyx(R: np.ndarray) -> np.ndarray:
    """Return ``(..., 3)`` intrinsic Z-Y-X angles (roll, pitch, yaw) in rad of ``R`` ``(..., 3, 3)``."""
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], -1)


def euler_rates2body_rates(rpy_rad: np.ndarray, rpy_rate_rad_s: np.ndarray) -> np.ndarray:
    """Return the body rate ``w_B`` ``(..., 3)`` in rad/s of Z-Y-X Euler angles moving at the given rates."""
    s, c = sin_cos(rpy_rad)
    dr, dp, dy = rpy_rate_rad_s[..., 0], rpy_rate_rad_s[..., 1], rpy_rate_rad_s[..., 2]
    cp_dy = c[..., 1] * dy
    w = np.empty(np.broadcast_shapes(np.shape(rpy_rad), np.shape(rpy_rate_rad_s)))
    w[..., 0] = dr - s[..., 1] * dy
    w[..., 1] = c[..., 0] * dp + s[..., 0] * cp_dy
    w[..., 2] = c[..., 0] * cp_dy - s[..., 0] * dp
    return w


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Return angles wrapped to ``[-π, π)``."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def so3_exp(rotvec: np.ndarray) -> np.ndarray:
    """Return ``exp(skew(v))`` ``(..., 3, 3)`` of rotation vectors ``v`` ``(..., 3)`` (rad; Rodrigues' formula).

    The rotation by ``|v|`` about ``v / |v|``; the series ``sin θ/θ ≈ 1 − θ²/6``, ``(1 − cos θ)/θ² ≈ ½ − θ²/24``
    below 1e-4 rad keeps it exact to rounding near zero.
    """
    v = np.asarray(rotvec, dtype=float)
    th2 = (v * v).sum(-1)
    th = np.sqrt(th2)
    small = th < 1e-4
    safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = skew(v)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Return the rotation vector ``v`` ``(..., 3)`` (rad, ``|v| ≤ π``) with ``so3_exp(v) = R`` ``(..., 3, 3)``.

    Through the unit quaternion (w ≥ 0, Shepperd): ``v = 2 atan2(|q_xyz|, w) q_xyz/|q_xyz|``, which stays
    accurate at small angles and at π, where the ``arccos((tr R − 1)/2)`` form loses its axis. At exactly π the
    axis's sign is the quaternion's (either is a valid logarithm).
    """
    q = mat2quat_wxyz(R)
    xyz = q[..., 1:]
    n = np.sqrt((xyz * xyz).sum(-1))
    tiny = n < 1e-12
    scale = np.where(tiny, 2.0 / np.maximum(q[..., 0], 1e-300), 2.0 * np.arctan2(n, q[..., 0]) / np.where(tiny, 1.0, n))
    return xyz * scale[..., None]


def geodesic_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Return the angle ``|log(R_aᵀ R_b)|`` ``(...)`` in rad in [0, π] between two rotations ``(..., 3, 3)``."""
    return np.sqrt((so3_log(np.swapaxes(R_a, -1, -2) @ R_b) ** 2).sum(-1))


def continuous_quaternions(q_wxyz: np.ndarray) -> np.ndarray:
    """Return ``q`` ``(K, ..., 4)`` with each sample's sign flipped where needed so that consecutive samples along
    the first axis have q_k · q_{k−1} ≥ 0 (the same rotations; a plot of them does not jump). NaN rows are kept
    and do not reset the sign.

    The flip of sample k is m_k = m_{k−1} · sign(q_k · q_{k−1}) (the previous finite sample), a cumulative product,
    so the whole log is a few array operations (a loop over the samples cost ~30 µs a logged tick).
    """
    q = np.array(q_wxyz, dtype=float)
    K = q.shape[0]
    if K < 2:
        return q
    flat = q.reshape(K, -1, 4)
    M = flat.shape[1]
    finite = np.isfinite(flat).all(axis=-1)  # (K, M)
    last = np.maximum.accumulate(np.where(finite, np.arange(K)[:, None], -1), axis=0)
    prev = np.concatenate([np.full((1, M), -1), last[:-1]])  # the last finite sample before k (−1: none)
    dots = np.einsum("kmi,kmi->km", flat, flat[np.maximum(prev, 0), np.arange(M)])
    step = np.where(finite & (prev >= 0) & (dots < 0), -1.0, 1.0)
    flat *= np.cumprod(step, axis=0)[..., None]
    return flat.reshape(q.shape)
