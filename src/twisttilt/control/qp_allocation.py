"""Joint-aware constrained 12-input allocation: a small QP per vehicle, solved by daqp (issue 12 item 3).

The pseudo-inverse allocator (:func:`twisttilt.control.allocation.allocate_12`, eq. 5.10–5.11) picks the
minimum-norm ``q`` with ``W q = U`` and leaves the joints and propellers to cope. ``W`` is 6×12, so the
wrench-exact solutions form a 6-D affine set ``q = W⁺U + N z`` (``N`` an orthonormal basis of the nullspace
of ``W``), in the spirit of Su, Yu, Gerber, Ruan & Tsao (RA-L 2021). Among them this allocator chooses one
that the actuators can reach within one control period ``dt`` from the previous joint angles.

**The QP** (one per vehicle; ``x = q / s`` with ``s`` the mean ``ω²_max``, so numbers are O(1)). Let
``e1, e2, e3`` be the body-frame columns of ``R_BA,i Rx(α_p) Ry(β_p)`` of arm i at its previous joint
angles ``(α_p, β_p)``: ``e3`` is the previous thrust direction, ``e1 = ∂t/∂β`` and ``∂t/∂α = −cos β_p e2``.
Write ``a_i = e3·q_i`` (thrust along the previous direction), ``b_i = e1·q_i`` and ``c_i = e2·q_i``.

* cost: ``½ Σ_i |q_i|² + ½ λ Σ_i (b_i² + c_i²)`` (divided by s²). The first term is what W⁺ minimises,
  ``Σ ω_i⁴`` (eq. 5.10–5.11's quadratic thrust cost; ``Σ|q_i| = Σ ω_i²`` would make it a second-order cone
  program, and the QP would no longer reduce to W⁺U when no limit is active); the second,
  ``λ = motion_weight`` (default ``MOTION_WEIGHT`` = 0.1), penalises the thrust leaving its previous
  direction, i.e. joint motion weighted by thrust (``b ≈ a δβ``, ``c ≈ −a cos β_p δα``).
* ``W q = U`` (hard; solved in ``z`` with ``q = W⁺U + N z``, a 6-variable QP with no equality rows).
* per arm, 5 linear rows — the reachable set linearised about the previous direction:
  ``ω²_min ≤ a ≤ ω²_max / √(1 + tb² + tc²)`` (the lateral terms keep ``|q| ≤ ω²_max``: an inner bound),
  ``tan δβ_lo ≤ b / a ≤ tan δβ_hi`` and ``cl ≤ c / a ≤ ch``, written as ``b − tan δβ_hi a ≤ 0`` etc. Here
  ``[δβ_lo, δβ_hi] = [−Δβ, Δβ] ∩ [β_min − β_p, β_max − β_p]`` with ``Δ = joint rate × dt`` (capped at
  ``MAX_STEP_RAD`` for the linearisation), likewise α, and ``[cl, ch]`` is the hull of
  ``−sin δα cos(β_p + δβ)`` over the step box (exact for α-only motion; near gimbal lock, cos β_p → 0, it
  shrinks to the second-order ``sin Δα sin Δβ``: the thrust cannot swing sideways through α there).
  Propellers cannot reverse (``a ≥ ω²_min ≥ 0``).

The box and cone are an approximation of the true reachable set (a curved patch of the sphere, scaled by
``[ω_min, ω_max]``): first order in Δ, about 4° per 10 ms tick on the dissertation's vehicle
(``7.4 V / (100 · 0.010 V·s/rad) = 7.4 rad/s``, :func:`twisttilt.models.actuators.gearmotor_no_load_speed`).
After the IK the joint step is therefore clamped onto the exact box, so the commands never move faster than
the rate limit; ``wrench_residual`` reports what that (small) clamp costs.

**Infeasible wrench** (daqp exit flag ≠ 1 in the exact problem): a second QP in ``x`` minimises
``½ Σ_k w_k (W_k q − U_k)² / s_k² + ½ ε (|x|² + λ Σ (b² + c²))`` (``s_k`` = one full thrust
``C_p ω²_max``, ``ε = DEGRADED_EPS``) under the same limits, with the torque rows
divided by the arm length L (N like the force rows) and weighted ``TORQUE_PRIORITY`` (1e4) over the force
rows: **torque before force**, so attitude is kept and the force is given up first. ``given_up`` flags the
axes whose residual exceeds ``GIVE_UP_TOL`` (relative to ``C_p ω²_max``). In a degraded tick, arms whose
pseudo-inverse joints are more than ``REWIND_RAD`` away (pinned on a joint limit, e.g. past ±180° in a
flip) and whose pseudo-inverse direction is more than ``REWIND_MIN_ANGLE_RAD`` from where they point may be unloaded
so they can rewind (:func:`_rewind`, ``rewinding``).

**Transits** (before the QP, :func:`_plan_transits`): an arm pinned on a limit the wrench has turned past crosses to
its twin branch (α ± π, ±π − β), the same directions with both joints half a turn away, along a planned joint path
at the rate limit while the QP keeps using its thrust; the crossing's target is controller memory
(``transit_rad``). This is what lets a 360° pitch through: arms 2 and 4 must each cross once per turn. One limit
transit runs at a time. An arm near mid-range α whose wanted direction passes through its gimbal lock (β = ±90°) makes
a *lock transit* instead: α swings half a turn while the direction is at the lock, where that costs almost no thrust
direction, so the arm leaves the lock with β heading back to mid-range rather than on to its limit (arms 1 and 3 of
a pitch turn, arms 2 and 4 of a roll flip).

**After the QP**, per arm: the IK target is ``q_qp,i`` or, for an arm left (nearly) without thrust, the
pseudo-inverse ``(W⁺U)_i`` (``unloaded``: near-zero thrust and rewinding arms turn toward where the
unconstrained allocation wants them instead of holding); near gimbal lock a loaded arm's α is drawn toward
mid-range (``homing``, :func:`_home_alpha_near_lock`); the step is clamped onto the exact rate box; and
``ω² = t · q_qp,i`` along the commanded direction t.

``saturated`` is true when a limit shapes the answer: a limit row with a nonzero multiplier, the degraded
solve, a joint clamped by the IK or the rate box, or ω clipped. daqp is imported on the first call (the CLI
does not import it). Its C solver is called from compiled code (:func:`twisttilt.kernels.daqp_quadprog_rows`:
the exact path of a whole batch is one compiled call, :func:`_exact_path`) where the installed daqp's struct
layout is known, and ``daqp.solve`` from Python otherwise; both give the same answers bit for bit.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass, field

import numba
import numpy as np

from twisttilt import kernels
from twisttilt.control.allocation import AllocationModel, AllocationResult, allocate_6, allocation_model
from twisttilt.kinematics import LOCK_EPS_RAD, ZERO_EPS_RAD2_S2, ik_xy, thrust_direction
from twisttilt.models.actuators import gearmotor_no_load_speed
from twisttilt.vehicle.params import Vehicle

MAX_STEP_RAD = 0.5
"""Largest joint step per period used in the linearised reach (rad); the rate clamp after the IK is exact."""
TORQUE_PRIORITY = 1e4
"""Degraded solve: weight of the (1/L-scaled) torque rows relative to the force rows."""
DEGRADED_EPS = 1e-4
"""Degraded solve: weight of the thrust and motion cost relative to the wrench residual (makes H definite)."""
GIVE_UP_TOL = 1e-3
"""An axis is given up when its residual exceeds this fraction of ``C_p ω²_max`` (N; torque rows times 1/L)."""
LIMIT_NAMES: tuple[str, ...] = ("thrust", "beta_high", "beta_low", "alpha_side_high", "alpha_side_low")
"""Columns of ``active_limits``, the rows of each arm in order: the ω row (min or max), the upper and lower β
step edges (rate or joint limit), the upper and lower bounds of c / a (α's sideways reach; c grows with −δα
where cos β > 0)."""
MOTION_WEIGHT = 0.1
"""Default λ: on the multibody model a 90° pitch hold tracked best at 0.1 of 0, 0.1, 0.3 and 1 (3 noise seeds)."""
LOCK_HOMING_COS = math.sin(math.radians(10.0))
"""Within this |cos β| of gimbal lock (10°) a loaded arm's α is drawn toward the middle of its range."""
REWIND_RAD = 0.5
"""Degraded solve: an arm whose pseudo-inverse joints are farther than this (rad, either joint) may be unloaded."""
TRANSIT_MIN_ANGLE_RAD = math.radians(15.0)
"""An arm blocked by a joint limit starts a transit once the pseudo-inverse direction is this far from where it
points (chosen: beyond the few degrees by which noise pushes an arm resting on a ±180° limit, as in an inverted
hold, so that resting arms stay)."""
TRANSIT_COOLDOWN = 100
"""Control periods after a transit during which the vehicle starts no other (1 s at 100 Hz; _plan_transits)."""
TWIN_TOL_RAD = math.radians(20.0)
"""A transit's target may point this far from the wanted direction (the QP corrects it on arrival)."""
TRANSIT_DETOUR_RAD = 1.0
"""An arm is blocked when reaching the pseudo-inverse direction takes this much more joint travel (rad) than the
angle between the two directions: the short way is through a joint limit."""
LOCK_BRANCH_RAD = math.radians(30.0)
"""Near gimbal lock an IK target on the far β branch whose α is farther than this from mid-range is moved to the
near branch (:func:`_lock_branch`): a half-turn swing of α under way is finished, not reversed."""
REWIND_MIN_ANGLE_RAD = math.radians(5.0)
"""Degraded solve: an arm is unloaded to rewind only when the pseudo-inverse direction is this far from where it
points (an arm resting on a limit with the wanted thrust just past it keeps its thrust; chosen: the design model's
inverted roll holds need more than the 0.1° they sit past the limit, the multibody flips were unchanged at 5°)."""
LOCK_SWITCH_RAD = math.radians(3.0)
"""A direction this far past gimbal lock (|β| − π/2, within the lock band) makes an arm near mid-range α swing it half
a turn (a lock transit, :func:`_plan_transits`; chosen: 5° left the swing too little of the lock band to finish in
on the design model's 360° pitch, 3° did not start one in the multibody 90° pitch holds)."""
UNLOADED_FRACTION = 0.02
"""An arm whose QP thrust is below this fraction of ω²_max is steered toward the pseudo-inverse direction."""
_ROWS = 5  # constraint rows per arm
_CLIP_TOL = 1e-9  # relative to ω²_max: a squared speed clipped by less is not reported as saturated
_BIG = 1e30  # daqp's infinity
_LAM_TOL = 1e-12  # multipliers below this (normalised units) do not shape the answer


@dataclass(frozen=True, slots=True)
class QPAllocationModel:
    """The constant part of the constrained 12-input allocation (:func:`qp_allocation_model`)."""

    base: AllocationModel  # W, W⁺, joint limits and ω_max of the pseudo-inverse allocator
    dt_s: float  # control period over which the joints may move
    joint_rate_rad_s: np.ndarray  # (n, 2) largest joint speed (α, β)
    omega_min_rad_s: np.ndarray  # (n,) slowest allowed propeller speed (0: the ESC cannot reverse)
    motion_weight: float  # λ of the cost
    scale_rad2_s2: float  # s = mean ω²_max: x = q / s
    N: np.ndarray  # (12, 6) orthonormal nullspace basis of W
    N_arm: np.ndarray  # (n, 3, 6) the same, split by arm
    wrench_row_scale: np.ndarray  # (6,) (1, 1, 1, 1/L, 1/L, 1/L) / (C_p ω²_max): U in units of one full thrust
    W_scaled: np.ndarray  # (6, 12) W row-scaled by wrench_row_scale, per unit x: O(1) entries
    row_weight: np.ndarray  # (6,) degraded-solve weights (force 1, torque TORQUE_PRIORITY)
    give_up_tol: np.ndarray  # (6,) residual thresholds of ``given_up`` in the units of U (N, N·m)
    sense: np.ndarray  # (5n,) int32 zeros: every limit row is a plain inequality for daqp
    lock_homing_cos: float  # |cos β| below which a loaded arm's α drifts to mid-range (0: off)
    # Derived in __post_init__ (per-call constants of the kernels):
    step_rad: np.ndarray = field(init=False)  # (n, 2) joint rate × dt
    a_max_x: np.ndarray = field(init=False)  # (n,) ω²_max / s
    a_min_x: np.ndarray = field(init=False)  # (n,) ω²_min / s
    omega2_min_rad2_s2: np.ndarray = field(init=False)  # (n,)
    unloaded_w2: np.ndarray = field(init=False)  # (n,) UNLOADED_FRACTION ω²_max
    home_alpha_rad: np.ndarray = field(init=False)  # (n,) middle of α's range

    def __post_init__(self) -> None:
        n = self.base.n_arms
        if not self.dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {self.dt_s}")
        if self.joint_rate_rad_s.shape != (n, 2) or not np.all(self.joint_rate_rad_s > 0):
            raise ValueError(f"joint_rate_rad_s must be (n, 2) = ({n}, 2) and > 0, got {self.joint_rate_rad_s}")
        if self.omega_min_rad_s.shape != (n,) or np.any(self.omega_min_rad_s < 0) or np.any(
            self.omega_min_rad_s >= self.base.omega_max_rad_s
        ):
            raise ValueError("omega_min_rad_s must be (n,), ≥ 0 and below the maximum speed")
        if not self.motion_weight >= 0:
            raise ValueError(f"motion_weight must be ≥ 0, got {self.motion_weight}")
        lim = self.base.limits
        derived = {
            "step_rad": self.joint_rate_rad_s * self.dt_s,
            "a_max_x": self.base.omega2_max_rad2_s2 / self.scale_rad2_s2,
            "a_min_x": self.omega_min_rad_s**2 / self.scale_rad2_s2,
            "omega2_min_rad2_s2": self.omega_min_rad_s**2,
            "unloaded_w2": UNLOADED_FRACTION * self.base.omega2_max_rad2_s2,
            "home_alpha_rad": 0.5 * (lim.lower_rad[:, 0] + lim.upper_rad[:, 0]),
        }
        for name, value in derived.items():
            object.__setattr__(self, name, np.ascontiguousarray(value))


def joint_rate_limits(vehicle: Vehicle) -> np.ndarray:
    """Return the ``(n, 2)`` joint rate limits in rad/s: each joint gearmotor's no-load speed at its rail.

    Raises ValueError for a joint without a gearmotor (then pass ``joint_rate_rad_s`` explicitly).
    """
    rates = []
    for arm in vehicle.arms:
        row = []
        for j in arm.joints:
            if j.motor is None:
                raise ValueError(f"joint {j.name} of arm {arm.name} has no gearmotor: give joint_rate_rad_s")
            row.append(gearmotor_no_load_speed(motor=j.motor))
        rates.append(row)
    return np.array(rates, dtype=float)


def qp_allocation_model(
    vehicle: Vehicle, *, dt_s: float, joint_rate_rad_s: np.ndarray | None = None,
    omega_min_rad_s: float | np.ndarray = 0.0, motion_weight: float = MOTION_WEIGHT,
    lock_homing_cos: float = LOCK_HOMING_COS,
) -> QPAllocationModel:
    """Return the :class:`QPAllocationModel` of ``vehicle`` for the control period ``dt_s`` (s).

    ``joint_rate_rad_s`` ``(n, 2)`` defaults to :func:`joint_rate_limits` (gearmotor no-load speeds);
    ``omega_min_rad_s`` (scalar or ``(n,)``) is the slowest allowed propeller speed; ``motion_weight`` is λ.
    """
    base = allocation_model(vehicle)
    n = base.n_arms
    rate = joint_rate_limits(vehicle) if joint_rate_rad_s is None else np.asarray(joint_rate_rad_s, dtype=float)
    rate = np.broadcast_to(rate, (n, 2)).copy()
    w_min = np.broadcast_to(np.asarray(omega_min_rad_s, dtype=float), (n,)).copy()
    s = float(np.mean(base.omega2_max_rad2_s2))
    _, _, Vt = np.linalg.svd(base.W)
    N = np.ascontiguousarray(Vt[6:].T)
    cp_max = float(np.mean(base.arms.thrust_coefficient_N_s2)) * s
    scale = np.array([1.0, 1.0, 1.0, 1.0 / base.arm_length_m, 1.0 / base.arm_length_m, 1.0 / base.arm_length_m])
    scale /= cp_max
    return QPAllocationModel(
        base=base, dt_s=float(dt_s), joint_rate_rad_s=rate, omega_min_rad_s=w_min,
        motion_weight=float(motion_weight), scale_rad2_s2=s, N=N, N_arm=np.ascontiguousarray(N.reshape(n, 3, 6)),
        wrench_row_scale=scale, W_scaled=base.W * scale[:, None] * s,
        row_weight=np.array([1.0, 1.0, 1.0, TORQUE_PRIORITY, TORQUE_PRIORITY, TORQUE_PRIORITY]),
        give_up_tol=GIVE_UP_TOL / scale, sense=np.zeros(_ROWS * n, dtype=np.int32),
        lock_homing_cos=float(lock_homing_cos),
    )


@dataclass(frozen=True, slots=True)
class QPProblem:
    """The per-vehicle QP data of :func:`allocation_qp` (rows ``m`` = flattened batch), normalised units."""

    x0: np.ndarray  # (m, 12) W⁺U / s: the pseudo-inverse answer
    H_z: np.ndarray  # (m, 6, 6) cost in z (x = x0 + N z)
    f_z: np.ndarray  # (m, 6)
    G: np.ndarray  # (m, 5n, 12) limit rows in x
    lower: np.ndarray  # (m, 5n) lower bounds of G x (−inf where one-sided)
    upper: np.ndarray  # (m, 5n)
    S: np.ndarray  # (m, 2n, 12) lateral components (b, c) of every arm, for the motion term
    prev_rad: np.ndarray  # (m, n, 2) previous joints clipped into the limits
    step_low_rad: np.ndarray  # (m, n, 2) exact joint step box (rate and limits), lower edge
    step_high_rad: np.ndarray  # (m, n, 2)


@functools.lru_cache(maxsize=32)
def _layout(m: int, n: int, degraded: bool) -> tuple[int, tuple[tuple[int, int, tuple[int, ...]], ...]]:
    """Return (size, ((start, stop, shape) of every field)) of the :func:`_qp_rows` buffer, in its order.

    Without ``degraded`` the last three fields (the degraded QP: G, H_d, f_d) have no rows.
    """
    nv, nr = 3 * n, 5 * n
    shapes = ((n, 2), (n, 2), (n, 2), (nv,), (n, 5, 3), (n, 3, 3), (nr,), (nr,), (nr, 6), (nr,), (nr,), (6, 6),
              (6,), (nr, nv), (nv, nv), (nv,))
    out, o = [], 0
    for k, sh in enumerate(shapes):
        rows = m if degraded or k < 13 else 0
        size = rows * math.prod(sh)
        out.append((o, o + size, (rows, *sh)))
        o += size
    return o, tuple(out)


def _fields(buf: np.ndarray, m: int, n: int, degraded: bool) -> list[np.ndarray]:
    """Return the arrays :func:`_qp_rows` wrote into ``buf`` as views, field after field (C order).

    One buffer, not 16 returned arrays: boxing a returned array costs about a microsecond at batch shape ().
    """
    return [buf[a:b].reshape(sh) for a, b, sh in _layout(m, n, degraded)[1]]


@numba.njit(cache=True)
def _qp_rows(buf, U, prev_in, lower_rad, upper_rad, step_rad, cap_rad, R_BA, W_pinv, N, s, a_max_full, a_min, lam,
             Ws, row_scale, row_weight, eps, degraded):
    """Build every row's QP (module docstring), and its degraded form if ``degraded``, into ``buf`` (zeroed,
    :func:`_layout`).

    One loop over the m vehicles; a row reads only its own inputs.
    """
    m, n = prev_in.shape[0], prev_in.shape[1]
    nv = 3 * n
    big = _BIG
    nr = 5 * n
    o = 0
    prev = buf[o : o + m * n * 2].reshape((m, n, 2))
    o += m * n * 2
    step_lo = buf[o : o + m * n * 2].reshape((m, n, 2))
    o += m * n * 2
    step_hi = buf[o : o + m * n * 2].reshape((m, n, 2))
    o += m * n * 2
    x0 = buf[o : o + m * nv].reshape((m, nv))
    o += m * nv
    rows = buf[o : o + m * n * 15].reshape((m, n, 5, 3))
    o += m * n * 15
    E = buf[o : o + m * n * 9].reshape((m, n, 3, 3))
    o += m * n * 9
    lower = buf[o : o + m * nr].reshape((m, nr))
    o += m * nr
    upper = buf[o : o + m * nr].reshape((m, nr))
    o += m * nr
    A_z = buf[o : o + m * nr * 6].reshape((m, nr, 6))
    o += m * nr * 6
    lo_z = buf[o : o + m * nr].reshape((m, nr))
    o += m * nr
    hi_z = buf[o : o + m * nr].reshape((m, nr))
    o += m * nr
    H_z = buf[o : o + m * 36].reshape((m, 6, 6))
    o += m * 36
    f_z = buf[o : o + m * 6].reshape((m, 6))
    o += m * 6
    md = m if degraded else 0
    G = buf[o : o + md * nr * nv].reshape((md, nr, nv))
    o += md * nr * nv
    H_d = buf[o : o + md * nv * nv].reshape((md, nv, nv))
    o += md * nv * nv
    f_d = buf[o : o + md * nv].reshape((md, nv))
    two_pi = 2.0 * np.pi
    loc = np.empty((3, 3))
    for r in range(m):
        for i in range(nv):
            acc = 0.0
            for j in range(6):
                acc += W_pinv[i, j] * U[r, j]
            x0[r, i] = acc / s
        SN = np.zeros((2 * n, 6))
        Sx0 = np.zeros(2 * n)
        for a in range(n):
            dl = np.empty(2)
            dh = np.empty(2)
            for k in range(2):
                p = min(max(prev_in[r, a, k], lower_rad[a, k]), upper_rad[a, k])
                prev[r, a, k] = p
                d_lo = max(-step_rad[a, k], lower_rad[a, k] - p)
                d_hi = min(step_rad[a, k], upper_rad[a, k] - p)
                step_lo[r, a, k] = p + d_lo
                step_hi[r, a, k] = p + d_hi
                dl[k] = max(d_lo, -cap_rad)
                dh[k] = min(d_hi, cap_rad)
            al, be = prev[r, a, 0], prev[r, a, 1]
            sa, ca, sb, cb = np.sin(al), np.cos(al), np.sin(be), np.cos(be)
            loc[0, 0], loc[0, 1], loc[0, 2] = cb, sa * sb, -ca * sb  # e1 = ∂t/∂β (arm frame)
            loc[1, 0], loc[1, 1], loc[1, 2] = 0.0, ca, sa  # e2
            loc[2, 0], loc[2, 1], loc[2, 2] = sb, -sa * cb, ca * cb  # e3 = t
            for k in range(3):
                for i in range(3):
                    acc = 0.0
                    for j in range(3):
                        acc += R_BA[a, i, j] * loc[k, j]
                    E[r, a, k, i] = acc
            tb_lo, tb_hi = np.tan(dl[1]), np.tan(dh[1])
            b_lo, b_hi = be + dl[1], be + dh[1]
            c_lo, c_hi = np.cos(b_lo), np.cos(b_hi)
            cmax = 1.0 if np.floor(b_hi / two_pi) >= np.ceil(b_lo / two_pi) else max(c_lo, c_hi)
            cmin = -1.0 if np.floor((b_hi - np.pi) / two_pi) >= np.ceil((b_lo - np.pi) / two_pi) else min(c_lo, c_hi)
            s_lo, s_hi = -np.sin(dh[0]), -np.sin(dl[0])
            p1, p2, p3, p4 = s_lo * cmin, s_lo * cmax, s_hi * cmin, s_hi * cmax
            tc_lo = min(min(p1, p2), min(p3, p4))
            tc_hi = max(max(p1, p2), max(p3, p4))
            tb = max(abs(tb_lo), abs(tb_hi))
            tc = max(abs(tc_lo), abs(tc_hi))
            for i in range(3):
                rows[r, a, 0, i] = E[r, a, 2, i]
                rows[r, a, 1, i] = E[r, a, 0, i] - tb_hi * E[r, a, 2, i]
                rows[r, a, 2, i] = E[r, a, 0, i] - tb_lo * E[r, a, 2, i]
                rows[r, a, 3, i] = E[r, a, 1, i] - tc_hi * E[r, a, 2, i]
                rows[r, a, 4, i] = E[r, a, 1, i] - tc_lo * E[r, a, 2, i]
            b = 5 * a
            lower[r, b] = a_min[a]
            upper[r, b] = a_max_full[a] / np.sqrt(1.0 + tb * tb + tc * tc)
            for k in range(1, 5):
                lower[r, b + k] = -np.inf if k % 2 == 1 else 0.0
                upper[r, b + k] = 0.0 if k % 2 == 1 else np.inf
            for k in range(5):
                g0 = 0.0
                for i in range(3):
                    if degraded:
                        G[r, b + k, 3 * a + i] = rows[r, a, k, i]
                    g0 += rows[r, a, k, i] * x0[r, 3 * a + i]
                    for j in range(6):
                        A_z[r, b + k, j] += rows[r, a, k, i] * N[3 * a + i, j]
                lo_z[r, b + k] = max(lower[r, b + k] - g0, -big)
                hi_z[r, b + k] = min(upper[r, b + k] - g0, big)
            for k in range(2):
                acc = 0.0
                for i in range(3):
                    acc += E[r, a, k, i] * x0[r, 3 * a + i]
                    for j in range(6):
                        SN[2 * a + k, j] += E[r, a, k, i] * N[3 * a + i, j]
                Sx0[2 * a + k] = acc
        for j in range(6):
            for k in range(6):
                acc = 0.0
                for i in range(2 * n):
                    acc += SN[i, j] * SN[i, k]
                H_z[r, j, k] = lam * acc + (1.0 if j == k else 0.0)
            acc = 0.0
            for i in range(2 * n):
                acc += SN[i, j] * Sx0[i]
            f_z[r, j] = lam * acc
        if not degraded:
            continue
        # Degraded QP in x: Wsᵀ D Ws + ε (I + λ SᵀS), −Wsᵀ D b (S: the per-arm (e1, e2) rows, block diagonal).
        for i in range(nv):
            for j in range(nv):
                acc = 0.0
                for k in range(6):
                    acc += Ws[k, i] * row_weight[k] * Ws[k, j]
                H_d[r, i, j] = acc + (eps if i == j else 0.0)
            acc = 0.0
            for k in range(6):
                acc += Ws[k, i] * row_weight[k] * U[r, k] * row_scale[k]
            f_d[r, i] = -acc
        for a in range(n):
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for k in range(2):
                        acc += E[r, a, k, i] * E[r, a, k, j]
                    H_d[r, 3 * a + i, 3 * a + j] += eps * lam * acc


_SOLVE_FIELDS = (0, 1, 2, 3, 8, 9, 10, 11, 12)
"""The :func:`_layout` fields the exact solve reads: prev, step_lo, step_hi, x0, A_z, lo_z, hi_z, H_z, f_z."""


def _build(U2: np.ndarray, prev_joint_rad: np.ndarray | None, model: QPAllocationModel, degraded: bool,
           which: tuple[int, ...] | None = None, step_rad: np.ndarray | None = None) -> list:
    """Return the :func:`_layout` fields of the QPs of ``U2`` ``(m, 6)`` (``which``: only those, in that order).

    ``step_rad`` ``(n, 2)`` replaces the model's joint travel per period for every row (0: the joint is held)."""
    base = model.base
    n = base.n_arms
    m = U2.shape[0]
    prev = np.zeros((m, n, 2)) if prev_joint_rad is None else np.asarray(prev_joint_rad, float).reshape(m, n, 2)
    s = model.scale_rad2_s2
    buf = np.zeros(_layout(m, n, degraded)[0])
    _qp_rows(
        buf, np.ascontiguousarray(U2), np.ascontiguousarray(prev), base.limits.lower_rad, base.limits.upper_rad,
        model.step_rad if step_rad is None else step_rad, MAX_STEP_RAD, base.arms.R_BA, base.W_pinv, model.N, s,
        model.a_max_x, model.a_min_x, model.motion_weight,
        model.W_scaled, model.wrench_row_scale, model.row_weight, DEGRADED_EPS, degraded,
    )
    if which is None:
        return _fields(buf, m, n, degraded)
    spans = _layout(m, n, degraded)[1]
    return [buf[spans[k][0] : spans[k][1]].reshape(spans[k][2]) for k in which]


@functools.lru_cache(maxsize=32)
def _layout_bounds(m: int, n: int) -> np.ndarray:
    """Return the (start, stop) of every :func:`_layout` field of the exact QPs, ``(16, 2)`` int64, for
    :func:`_exact_path`."""
    out = np.array([(a, b) for a, b, _ in _layout(m, n, False)[1]], dtype=np.int64)
    out.flags.writeable = False
    return out


@numba.njit(cache=True)
def _exact_path(buf, spans, out, U, prev_in, lower_rad, upper_rad, step_rad, cap_rad, R_BA, W_pinv, N, s,
                a_max_full, a_min, lam, Ws, row_scale, row_weight, eps, fn, settings, problem, result, sense, R_AB,
                unloaded_w2, cand_lower, cand_upper, full_range, zero_eps, lock_eps, home, lock_cos, w2_min, w2_max,
                W, give_up_tol, lam_tol, clip_tol):
    """The exact path of :func:`allocate_12_qp` in one compiled call: :func:`_qp_rows` into ``buf`` (zeroed,
    ``spans`` = :func:`_layout_bounds`), every row's daqp solve through its C entry point (``fn, settings,
    problem, result`` = ``DaqpEntry.args``, :func:`twisttilt.kernels.daqp_quadprog_rows`: same inputs and
    settings as ``daqp.solve``) into ``out`` (z, x_d, λ, :data:`~twisttilt.kernels.DAQP_STATS` columns), then,
    when every row is optimal, :func:`_post` with no row degraded. Returns (floats, bools of :func:`_post`, any
    row degraded): with a degraded row the two buffers have no rows and the caller finishes from ``buf`` and
    ``out``. Batch = single: each row's QP, solve and post-solve read only that row.
    """
    m, n = prev_in.shape[0], prev_in.shape[1]
    nv, nr = 3 * n, 5 * n
    _qp_rows(buf, U, prev_in, lower_rad, upper_rad, step_rad, cap_rad, R_BA, W_pinv, N, s, a_max_full, a_min, lam,
             Ws, row_scale, row_weight, eps, False)
    prev = buf[spans[0, 0] : spans[0, 1]].reshape((m, n, 2))
    step_lo = buf[spans[1, 0] : spans[1, 1]].reshape((m, n, 2))
    step_hi = buf[spans[2, 0] : spans[2, 1]].reshape((m, n, 2))
    x0 = buf[spans[3, 0] : spans[3, 1]].reshape((m, nv))
    A_z = buf[spans[8, 0] : spans[8, 1]].reshape((m, nr, 6))
    lo_z = buf[spans[9, 0] : spans[9, 1]].reshape((m, nr))
    hi_z = buf[spans[10, 0] : spans[10, 1]].reshape((m, nr))
    H_z = buf[spans[11, 0] : spans[11, 1]].reshape((m, 6, 6))
    f_z = buf[spans[12, 0] : spans[12, 1]].reshape((m, 6))
    z = out[:, :6]
    x_d = out[:, 6 : 6 + nv]
    lam_rows = out[:, 6 + nv : 6 + nv + nr]
    stats = out[:, 6 + nv + nr :]
    kernels.daqp_quadprog_rows(fn, settings, problem, result, H_z, f_z, A_z, hi_z, lo_z, sense, z, lam_rows, stats)
    for k in range(m):
        if stats[k, 0] != 1:
            return np.empty((0, 9 * n + 6)), np.empty((0, 6 + 3 * n + 1 + _ROWS * n), dtype=np.bool_), True
    degraded = np.zeros(m, dtype=np.bool_)
    rewinding = np.zeros((m, n), dtype=np.bool_)
    fl, bl = _post(x0, z, x_d, degraded, rewinding, N, s, R_AB, unloaded_w2, prev, lower_rad, upper_rad, cand_lower,
                   cand_upper, full_range, zero_eps, lock_eps, home, step_rad, lock_cos, step_lo, step_hi, R_BA,
                   w2_min, w2_max, W, U, give_up_tol, lam_rows, lam_tol, clip_tol)
    return fl, bl, False


def _dense(rows: np.ndarray) -> np.ndarray:
    """Return the ``(m, k n, 3n)`` block-diagonal matrix of per-arm rows ``(m, n, k, 3)``."""
    m, n, k, _ = rows.shape
    G = np.zeros((m, n, k, n, 3))
    idx = np.arange(n)
    G[:, idx, :, idx, :] = rows.transpose(1, 0, 2, 3)
    return G.reshape(m, k * n, 3 * n)


def allocation_qp(U: np.ndarray, prev_joint_rad: np.ndarray | None, *, model: QPAllocationModel) -> QPProblem:
    """Return the :class:`QPProblem` of the wrenches ``U`` ``(..., 6)`` from ``prev_joint_rad`` ``(..., n, 2)``.

    See the module docstring for the rows and the cost; every batch row is one vehicle's problem.
    """
    U2 = np.asarray(U, dtype=float).reshape(-1, 6)
    prev, step_lo, step_hi, x0, _, E, lower, upper, _, _, _, H_z, f_z, G, _, _ = _build(U2, prev_joint_rad, model,
                                                                                        True)
    return QPProblem(x0=x0, H_z=H_z, f_z=f_z, G=G, lower=lower, upper=upper, S=_dense(E[:, :, :2]),
                     prev_rad=prev, step_low_rad=step_lo, step_high_rad=step_hi)


@dataclass(frozen=True, slots=True)
class QPAllocationResult(AllocationResult):
    """:class:`AllocationResult` of the constrained allocator plus what the solver did (batch axes ``...``)."""

    q_qp_B: np.ndarray  # (..., n, 3) thrust vectors the QP chose (before IK, rate clamp and ω clip), rad²/s²
    wrench_residual: np.ndarray  # (..., 6) W q_achieved − U of the commanded joints and speeds, N and N·m
    solve_time_s: np.ndarray  # (...,) daqp's setup + solve time (both solves when degraded), s
    iterations: np.ndarray  # (...,) int: daqp iterations (both solves when degraded)
    active_limits: np.ndarray  # (..., n, 5) bool: limit rows with a nonzero multiplier, columns LIMIT_NAMES
    rate_clamped: np.ndarray  # (..., n) bool: the IK step left the exact joint step box and was clamped onto it
    unloaded: np.ndarray  # (..., n) bool: the QP left the arm (nearly) without thrust; it turns toward W⁺U
    rewinding: np.ndarray  # (..., n) bool: degraded solve, the arm was unloaded to rewind (``REWIND_RAD``)
    homing: np.ndarray  # (..., n) bool: near gimbal lock, α was drawn toward mid-range (``LOCK_HOMING_COS``)
    degraded: np.ndarray  # (...,) bool: W q = U was infeasible within the limits (torque before force)
    given_up: np.ndarray  # (..., 6) bool: wrench axes (Fx, Fy, Fz, τx, τy, τz) not produced by the QP
    transiting: np.ndarray  # (..., n) bool: the arm's joints follow a planned transit to its twin branch
    transit_rad: np.ndarray  # (..., n, 2) transit targets (NaN: none; (NaN, k): k periods of cool-down): memory


_DAQP: list = []  # the daqp module once imported (an import statement costs ~14 µs a call even when cached)


def _daqp():
    if not _DAQP:
        import daqp  # lazy: the light entry points (twisttilt.app.cli) must not import it

        _DAQP.append(daqp)
    return _DAQP[0]


def allocate_12_qp(
    U: np.ndarray, prev_joint_rad: np.ndarray | None, *, model: QPAllocationModel, thrust_vectors: bool = True,
    transit_rad: np.ndarray | None = None,
) -> QPAllocationResult:
    """Return the constrained 12-input :class:`QPAllocationResult` for body wrenches ``U`` ``(..., 6)``.

    ``U = (u_F [N], u_τ [N·m])`` in B; ``prev_joint_rad`` ``(..., n, 2)`` (None: zeros) are the joint angles
    commanded one period ago. One daqp solve per vehicle (module docstring) gives ``q_qp``; then per arm:

    * joint target: the IK (:func:`twisttilt.kinematics.ik_xy`, nearest ``prev_joint_rad``, within the joint
      limits) of ``q_qp,i`` — or, for an *unloaded* arm (``|q_qp,i| < UNLOADED_FRACTION ω²_max``), of the
      pseudo-inverse thrust ``(W⁺U)_i``: an arm the QP does not use turns toward where the unconstrained
      allocation wants it (out of a joint limit or a gimbal lock, through near-zero thrust) instead of
      holding still;
    * the step from ``prev_joint_rad`` clamped onto the exact rate and limit box (``rate_clamped``);
    * ``ω² = t · q_qp,i`` (the QP thrust projected on the commanded direction t, which is ``|q_qp,i|`` when
      unclamped), clipped to ``[ω²_min, ω²_max]``.

    **Transits** (:func:`_plan_transits`): an arm *blocked* by a joint limit — the pseudo-inverse direction more
    than ``TRANSIT_MIN_ANGLE_RAD`` from where it points, and its nearest joints within the limits more than
    ``TRANSIT_DETOUR_RAD`` of extra travel away (a 360° pitch: arms 2 and 4 reach α = ±180° at 180° of pitch) —
    moves both joints straight toward its twin branch at the rate limit, its direction planned rather than chosen,
    while the QP still uses its thrust along the planned direction (``transiting``). ``transit_rad``
    ``(..., n, 2)`` is the previous call's ``transit_rad`` output (None: nothing under way), which carries each
    transit's target and the cool-down after it: controller memory, passed in and returned. Calls with a transit
    to plan take the step-by-step solve (the same QPs; a few hundred milliseconds of a flip).

    ``q_B`` (``thrust_vectors=True``) are the thrusts of the commanded joints and speeds, rad²/s², and
    ``wrench_residual = W q_B − U`` whatever ``thrust_vectors``; ``singular`` is False and
    ``phi_rad``/``theta_rad`` 0 (as :func:`allocate_12`).
    """
    base = model.base
    n = base.n_arms
    U = np.asarray(U, dtype=float)
    batch = U.shape[:-1]
    U2 = U.reshape(-1, 6)
    m = U2.shape[0]
    lim = base.limits
    sense = model.sense
    # The solver's per-row outputs in one buffer (fewer allocations: each costs ~0.5 µs at batch shape ()):
    # z, x_d, λ, then daqp's (exit flag, iterations, setup + solve time, cost) (kernels.DAQP_STATS).
    nr = _ROWS * n
    out = np.zeros((m, 6 + 3 * n + nr + kernels.DAQP_STATS))
    entry = kernels.daqp_entry()  # daqp's C solver called from compiled code (None: daqp.solve from Python)
    t_in = None if transit_rad is None else np.asarray(transit_rad, dtype=float).reshape(m, n, 2)
    transit = np.full((m, n, 2), np.nan)
    held = np.zeros((m, n), dtype=bool)
    U2 = np.ascontiguousarray(U2)
    prev_in = (np.zeros((m, n, 2)) if prev_joint_rad is None
               else np.ascontiguousarray(np.asarray(prev_joint_rad, dtype=float).reshape(m, n, 2)))
    # Rare calls (an arm far off the pseudo-inverse direction while no cool-down runs, or a transit under way) take
    # the step-by-step path, which plans the transits (_plan_transits) before the solves.
    plan_rows, n_plan, cooling = _turned_rows(
        U2, prev_in, lim.lower_rad, lim.upper_rad, base.W_pinv, model.scale_rad2_s2, base.R_AB, TRANSIT_MIN_ANGLE_RAD,
        _NO_TRANSIT if t_in is None else np.ascontiguousarray(t_in), t_in is not None, model.home_alpha_rad,
        model.lock_homing_cos, LOCK_SWITCH_RAD if model.lock_homing_cos > 0 else 0.0)
    planning = n_plan > 0
    if not planning and transit_rad is not None:
        left = cooling - 1.0  # (as _plan_transits counts a cool-down on)
        transit[:, :, 1] = np.where(left > 0.0, left, np.nan)[:, None]
    if planning and n_plan < m:
        # Only those rows take the step-by-step path (rows are independent: batch = single).
        return _split_rows(U, prev_joint_rad, t_in, plan_rows, model, thrust_vectors)
    if planning:
        entry = None
    if entry is not None:
        # One compiled call: every row's exact QP, its solve and, when no row is degraded, the post-solve.
        size, spans = _layout(m, n, False)
        buf = np.zeros(size)
        fl, bl, any_degraded = _exact_path(
            buf, _layout_bounds(m, n), out, U2, prev_in, lim.lower_rad, lim.upper_rad, model.step_rad,
            MAX_STEP_RAD, base.arms.R_BA, base.W_pinv, model.N, model.scale_rad2_s2, model.a_max_x, model.a_min_x,
            model.motion_weight, model.W_scaled, model.wrench_row_scale, model.row_weight, DEGRADED_EPS,
            *entry.args, sense, base.R_AB, model.unloaded_w2, lim.cand_lower_rad,
            lim.cand_upper_rad, lim.full_range, ZERO_EPS_RAD2_S2, LOCK_EPS_RAD, model.home_alpha_rad,
            model.lock_homing_cos, model.omega2_min_rad2_s2, base.omega2_max_rad2_s2, base.W, model.give_up_tol,
            _LAM_TOL, _CLIP_TOL)
    if entry is None or any_degraded:
        z, x_d, lam_rows = out[:, :6], out[:, 6 : 6 + 3 * n], out[:, 6 + 3 * n : 6 + 3 * n + nr]
        iters_f, solve_time = out[:, -3], out[:, -2]
        if entry is not None:  # the exact solves are done (in buf and out); the degraded rows follow
            prev, step_lo, step_hi, x0 = (buf[a:b].reshape(sh) for a, b, sh in spans[:4])
            degraded = out[:, -4] != 1
        else:
            prev, step_lo, step_hi, x0, A_z, lo_z, hi_z, H_z, f_z = _build(U2, prev_joint_rad, model, False,
                                                                            _SOLVE_FIELDS)
            if planning:
                fields_out = (prev, step_lo, step_hi, x0, A_z, lo_z, hi_z, H_z, f_z)
                rows = np.flatnonzero(plan_rows)  # (the same test on the same bits as _build's)
                _plan_transits(rows, x0, prev, t_in, transit, held, model)
                _rebuild_held(np.flatnonzero(held.any(axis=1)), U2, held, model, fields_out)
            solve = _daqp().solve
            degraded = np.zeros(m, dtype=bool)
            any_degraded = False
            for k in range(m):  # (as _solve_rows does, without its buffers: this is the whole fallback path)
                zk, _, flag, info = solve(H_z[k], f_z[k], A_z[k], hi_z[k], lo_z[k], sense)
                solve_time[k] = info["setup_time"] + info["solve_time"]
                iters_f[k] = info["iterations"]
                if flag == 1:
                    z[k] = zk
                    lam_rows[k] = info["lam"]
                else:
                    degraded[k] = any_degraded = True
        iters = iters_f.astype(np.int64)
        rewinding = np.zeros((m, n), dtype=bool)
        if any_degraded:
            # W q = U is infeasible within the limits: the soft-wrench QP (torque before force), built for these
            # rows.
            idx = np.flatnonzero(degraded)
            _, _, _, _, _, _, lower, upper, _, _, _, _, _, G, H_d, f_d = _build(U2[idx], prev[idx], model, True)
            for j, k in enumerate(idx):
                if held[k].any():  # transiting arms keep their planned joints in the degraded solve too
                    f = _build(U2[k : k + 1], prev[k : k + 1].copy(), model, True,
                               step_rad=_held_steps(model, held[k]))
                    lower[j], upper[j], G[j], H_d[j], f_d[j] = f[6][0], f[7][0], f[13][0], f[14][0], f[15][0]
            x_j, lam_j, stats_d = _solve_rows(H_d, f_d, G, np.minimum(upper, _BIG), np.maximum(lower, -_BIG), sense)
            solve_time[idx] += stats_d[:, 2]
            iters[idx] += stats_d[:, 1].astype(np.int64)
            ok = stats_d[:, 0] == 1  # (the limit rows alone are always feasible: a = a_min, b = c = 0)
            x_d[idx[ok]] = x_j[ok]
            lam_rows[idx[ok]] = lam_j[ok]
            _rewind(idx, x0, prev, H_d, f_d, G, lower, upper, x_d, lam_rows, solve_time, iters, rewinding, model,
                    _solve_rows, held)
        fl, bl = _post(x0, z, x_d, degraded, rewinding, model.N, model.scale_rad2_s2, base.R_AB, model.unloaded_w2,
                       prev, lim.lower_rad, lim.upper_rad, lim.cand_lower_rad, lim.cand_upper_rad, lim.full_range,
                       ZERO_EPS_RAD2_S2, LOCK_EPS_RAD, model.home_alpha_rad, model.step_rad, model.lock_homing_cos,
                       step_lo, step_hi, base.arms.R_BA, model.omega2_min_rad2_s2, base.omega2_max_rad2_s2, base.W,
                       U2, model.give_up_tol, lam_rows, _LAM_TOL, _CLIP_TOL)
    else:  # no row degraded: _exact_path did it all
        solve_time = out[:, -2]
        iters = out[:, -3].astype(np.int64)
        degraded = np.zeros(m, dtype=bool)
        rewinding = np.zeros((m, n), dtype=bool)
    # Views of the two output buffers of _post, in its order (one boxed array each: see _fields); one vehicle
    # (batch shape ()) slices its single row, whose 1-D fields need no reshape.
    if batch == ():
        f0, b0 = fl[0], bl[0]
        joint_c, omega, q_B, q_qp, residual = (f0[a:b] if len(sh) < 2 else f0[a:b].reshape(sh)
                                               for a, b, sh in _post_spans(m, n, batch))
        given_up, rate_clamped, unloaded, homing, saturated, active = (
            b0[a:b] if len(sh) == 1 else b0[a:b].reshape(sh) for a, b, sh in _post_flag_spans(m, n, batch))
    else:
        joint_c, omega, q_B, q_qp, residual = (fl[:, a:b].reshape(sh) for a, b, sh in _post_spans(m, n, batch))
        given_up, rate_clamped, unloaded, homing, saturated, active = (
            bl[:, a:b].reshape(sh) for a, b, sh in _post_flag_spans(m, n, batch))
    zeros = np.zeros(batch)
    return QPAllocationResult(
        joint_rad=joint_c, omega_rad_s=omega, q_B=q_B if thrust_vectors else None, saturated=saturated,
        singular=np.zeros(batch, dtype=bool), phi_rad=zeros, theta_rad=zeros.copy(), q_qp_B=q_qp,
        wrench_residual=residual, solve_time_s=solve_time.reshape(batch), iterations=iters.reshape(batch),
        active_limits=active, rate_clamped=rate_clamped, unloaded=unloaded, rewinding=rewinding.reshape(*batch, n),
        homing=homing, degraded=degraded.reshape(batch), given_up=given_up, transiting=held.reshape(*batch, n),
        transit_rad=transit.reshape(*batch, n, 2),
    )


def _solve_rows(H: np.ndarray, f: np.ndarray, A: np.ndarray, bupper: np.ndarray, blower: np.ndarray,
                sense: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return daqp's (x ``(m, nx)``, λ ``(m, nc)``, stats ``(m, DAQP_STATS)``) of every row's QP
    ``min ½ xᵀ H x + fᵀ x`` s.t. ``blower ≤ A x ≤ bupper`` (C-contiguous rows; x and λ zero where not optimal).

    One compiled call through daqp's C entry point (:func:`twisttilt.kernels.daqp_quadprog_rows`), or, where that
    is not available, ``daqp.solve`` row by row: the same solver, inputs and settings either way.
    """
    m, nx = f.shape
    nc = bupper.shape[1]
    x, lam, stats = np.zeros((m, nx)), np.zeros((m, nc)), np.empty((m, kernels.DAQP_STATS))
    entry = kernels.daqp_entry()
    if entry is not None:
        kernels.daqp_quadprog_rows(*entry.args, H, f, A, bupper, blower, sense, x, lam, stats)
        return x, lam, stats
    solve = _daqp().solve
    for k in range(m):
        xk, fval, flag, info = solve(H[k], f[k], A[k], bupper[k], blower[k], sense)
        stats[k] = flag, info["iterations"], info["setup_time"] + info["solve_time"], fval
        if flag == 1:
            x[k] = xk
            lam[k] = info["lam"]
    return x, lam, stats


@functools.lru_cache(maxsize=64)
def _post_spans(m: int, n: int, batch: tuple[int, ...]) -> tuple[tuple[int, int, tuple[int, ...]], ...]:
    """Return the (start, stop, shape) column spans of :func:`_post`'s float buffer: joint, ω, q_B, q_qp, residual."""
    return _spans(((n, 2), (n,), (n, 3), (n, 3), (6,)), batch)


@functools.lru_cache(maxsize=64)
def _post_flag_spans(m: int, n: int, batch: tuple[int, ...]) -> tuple[tuple[int, int, tuple[int, ...]], ...]:
    """Return the spans of :func:`_post`'s bool buffer: given_up, rate_clamped, unloaded, homing, saturated,
    active limits."""
    return _spans(((6,), (n,), (n,), (n,), (), (n, _ROWS)), batch)


def _spans(shapes, batch):
    out, o = [], 0
    for sh in shapes:
        size = math.prod(sh)
        out.append((o, o + size, (*batch, *sh)))
        o += size
    return tuple(out)


@numba.njit(cache=True)
def _post(x0, z, x_d, degraded, rewinding, N, s, R_AB, unloaded_w2, prev, lower, upper, cand_lower, cand_upper,
          full_range, zero_eps, lock_eps, home, step, lock_cos, step_lo, step_hi, R_BA, w2_min, w2_max, W, U,
          give_up_tol, lam_rows, lam_tol, clip_tol):
    """Everything after the solves in one compiled call (:func:`allocate_12_qp`): the IK targets
    (:func:`_targets`), the IK (:func:`twisttilt.kinematics.ik_xy`'s kernels), α homing near gimbal lock
    (:func:`_home_kernel`, when ``lock_cos`` > 0) and the rate clamp, ω and flags (:func:`_finish`).

    Returns (floats ``(m, 9n + 6)``: joints, ω, q_B, q_qp, residual; bools ``(m, 6 + 3n + 1 + 5n)``:
    given_up, rate_clamped, unloaded, homing, saturated, active limits), the layouts of :func:`_post_spans` and
    :func:`_post_flag_spans`.
    """
    m, n = prev.shape[0], prev.shape[1]
    q_qp, q_A, unloaded = _targets(x0, z, x_d, degraded, rewinding, N, s, R_AB, unloaded_w2)
    P, half = kernels.ik_clip_prev(prev, lower, upper)
    num, den, r = kernels.ik_planes(q_A, np.tan(half), lock_eps)
    joint, _, clamped = kernels.ik_branches(P, np.arctan2(num, den), r, lower, upper, cand_lower, cand_upper,
                                            full_range, zero_eps)
    if lock_cos > 0:
        _lock_branch(joint, clamped, P, home, lower, upper, lock_cos)
        homing = _home_kernel(joint, unloaded, home, step, lock_cos)
    else:
        homing = np.zeros((m, n), dtype=np.bool_)
    joint_c, omega, q_B, residual, given_up, rate_clamped, saturated = _finish(
        joint, clamped, step_lo, step_hi, q_qp, R_BA, w2_min, w2_max, W, U, degraded, give_up_tol, lam_rows,
        lam_tol, clip_tol)
    fl = np.empty((m, 9 * n + 6))
    bl = np.empty((m, 6 + 3 * n + 1 + _ROWS * n), dtype=np.bool_)
    for r_ in range(m):
        for a in range(n):
            fl[r_, 2 * a] = joint_c[r_, a, 0]
            fl[r_, 2 * a + 1] = joint_c[r_, a, 1]
            fl[r_, 2 * n + a] = omega[r_, a]
            for i in range(3):
                fl[r_, 3 * n + 3 * a + i] = q_B[r_, a, i]
                fl[r_, 6 * n + 3 * a + i] = q_qp[r_, a, i]
            bl[r_, 6 + a] = rate_clamped[r_, a]
            bl[r_, 6 + n + a] = unloaded[r_, a]
            bl[r_, 6 + 2 * n + a] = homing[r_, a]
        for k in range(6):
            fl[r_, 9 * n + k] = residual[r_, k]
            bl[r_, k] = given_up[r_, k]
        bl[r_, 6 + 3 * n] = saturated[r_]
        for k in range(_ROWS * n):
            bl[r_, 7 + 3 * n + k] = abs(lam_rows[r_, k]) > lam_tol
    return fl, bl


@numba.njit(cache=True)
def _lock_branch(joint, clamped, prev, home, lower, upper, lock_cos):
    """Near gimbal lock, move an IK target that crossed onto the far β branch (|β| > π/2), of an arm whose α
    (``prev``, clipped) is more than ``LOCK_BRANCH_RAD`` from mid-range, to its twin ``(α ± π, ±π − β)`` (the same
    direction, |β| < π/2), in place, where the twin is within the limits (α up to ``LOCK_BRANCH_RAD`` past one,
    clipped onto it) and less than π − LOCK_BRANCH_RAD of α away (the swing's way on, not back through
    mid-range).

    Why: a direction passing through the lock is reached either by β running on past ±π/2 (α kept) or by α
    swinging half a turn (β kept on its side), and the IK's nearest-joint rule decides by where α happens to be
    when the direction crosses. An arm whose α was already swinging (a flip: seed 2 of the 6-input 360° pitch
    had arm 1 at α = −60° when its direction crossed, arm 3 at +89°) turned back onto the far branch, ended
    pinned on the β limit at 180° of pitch and later had to cross a half turn in both joints while its partner
    had gone the other way. At the lock the swing costs almost no thrust direction (|cos β| small), so a swing
    under way is finished. An arm resting at the lock (a 90° hold) keeps α near mid-range (α homing) and its
    continuous branch."""
    m, n = joint.shape[0], joint.shape[1]
    half = 0.5 * np.pi
    for r in range(m):
        for a in range(n):
            al, be = joint[r, a, 0], joint[r, a, 1]
            ap = prev[r, a, 0]
            if abs(be) <= half or abs(np.cos(be)) >= lock_cos or abs(ap - home[a]) <= LOCK_BRANCH_RAD:
                continue
            b2 = (np.pi - be) if be > 0.0 else (-np.pi - be)
            best, best_d, cut = 0.0, np.pi - LOCK_BRANCH_RAD, False  # (a twin behind mid-range: no swing)
            for da in (-np.pi, np.pi):
                # (a twin just past the α limit is taken clipped onto it: at the lock that turns the thrust by
                # |cos β| times the excess, under 5°)
                a2 = al + da
                if a2 < lower[a, 0] - LOCK_BRANCH_RAD or a2 > upper[a, 0] + LOCK_BRANCH_RAD:
                    continue
                a2c = min(max(a2, lower[a, 0]), upper[a, 0])
                d = abs(a2c - ap)
                if lower[a, 1] <= b2 <= upper[a, 1] and d < best_d:
                    best, best_d, cut = a2c, d, a2c != a2
            if best_d < np.pi - LOCK_BRANCH_RAD:
                joint[r, a, 0] = best
                joint[r, a, 1] = b2
                clamped[r, a] = cut


def _home_alpha_near_lock(joint: np.ndarray, unloaded: np.ndarray, model: QPAllocationModel) -> np.ndarray:
    """Move α of loaded arms near gimbal lock toward the middle of its range, in place (rate-limited).

    At β = ±90° the thrust does not depend on α, and just off it a small sideways demand swings α far (it
    drifted to its ±180° limit in a 90° pitch hold, leaving the arm on a limit corner when the vehicle came
    back level). Within ``lock_homing_cos`` of the lock (|cos β|), α steps toward the range's middle by up to
    ``(1 − |cos β| / lock_homing_cos) Δα`` a period: the thrust direction moves by at most |cos β| times that,
    which the next period's QP absorbs (and ``wrench_residual`` reports). Returns the ``(m, n)`` arms moved.
    """
    return _home_kernel(joint, unloaded, model.home_alpha_rad, model.step_rad, model.lock_homing_cos)


@numba.njit(cache=True)
def _home_kernel(joint, unloaded, home, step, lock_cos):
    m, n = joint.shape[0], joint.shape[1]
    moved = np.zeros((m, n), dtype=np.bool_)
    for r in range(m):
        for a in range(n):
            if unloaded[r, a]:
                continue
            lim = max(1.0 - abs(np.cos(joint[r, a, 1])) / lock_cos, 0.0) * step[a, 0]
            d = min(max(home[a] - joint[r, a, 0], -lim), lim)
            if d != 0.0:
                joint[r, a, 0] += d
                moved[r, a] = True
    return moved


_NO_TRANSIT = np.full((1, 1, 2), np.nan)  # _turned_rows' transit argument when there is none


@numba.njit(cache=True)
def _turned_rows(U, prev_in, lower, upper, W_pinv, s, R_AB, min_angle, t_in, has_t, home, lock_cos, lock_switch):
    """Return (``(m,)`` bool, their count, ``(m,)`` cool-down periods left): the rows that plan transits
    (:func:`_plan_transits`) — those with a transit under way in ``t_in`` (``has_t``), and, unless the vehicle is
    cooling down after one (no transit can start then), those with an arm whose previous direction (joints clipped
    into the limits) is more than ``min_angle`` from its pseudo-inverse thrust ``W⁺U`` (computed as
    :func:`_qp_rows` computes x0 and the clipped joints). A row that only cools down takes the compiled path, which
    solves the same QPs; the caller counts its cool-down on."""
    m, n = prev_in.shape[0], prev_in.shape[1]
    out = np.zeros(m, dtype=np.bool_)
    cool = np.zeros(m)
    c_min = np.cos(min_angle)
    q = np.empty(3)
    qa = np.empty(3)
    for r in range(m):
        if has_t:
            for a in range(n):
                t0, t1 = t_in[r, a, 0], t_in[r, a, 1]
                if not np.isnan(t0) and not np.isnan(t1):
                    out[r] = True
                elif np.isnan(t0) and not np.isnan(t1):
                    cool[r] = max(cool[r], t1)
            if out[r] or cool[r] > 0.0:
                continue
        for a in range(n):
            al = min(max(prev_in[r, a, 0], lower[a, 0]), upper[a, 0])
            be = min(max(prev_in[r, a, 1], lower[a, 1]), upper[a, 1])
            sa, ca, sb, cb = np.sin(al), np.cos(al), np.sin(be), np.cos(be)
            for i in range(3):
                acc = 0.0
                for j in range(6):
                    acc += W_pinv[3 * a + i, j] * U[r, j]
                q[i] = acc / s
            dot, qq = 0.0, 0.0
            for i in range(3):
                qi = R_AB[a, i, 0] * q[0] + R_AB[a, i, 1] * q[1] + R_AB[a, i, 2] * q[2]
                qq += qi * qi
                dot += qi * (sb if i == 0 else (-sa * cb if i == 1 else ca * cb))
            if qq > 1e-12 and dot < c_min * np.sqrt(qq):
                out[r] = True
            elif lock_switch > 0.0 and qq > 1e-12:
                for i in range(3):
                    qa[i] = R_AB[a, i, 0] * q[0] + R_AB[a, i, 1] * q[1] + R_AB[a, i, 2] * q[2]
                if not np.isnan(_lock_crossing(al, qa, home[a], lock_cos, lock_switch)):
                    out[r] = True
    return out, int(out.sum()), cool


@numba.njit(cache=True)
def _lock_crossing(alpha, q_A, home, lock_cos, lock_switch):
    """Return the β (rad) of a direction passing through the lock, NaN otherwise: an arm at α within
    ``LOCK_BRANCH_RAD`` of mid-range ``home`` asked for a direction ``q_A`` that, on its branch
    (β = atan2(q_x, −sin α q_y + cos α q_z), the β pointing best at this α), lies within the lock band
    (|cos β| < ``lock_cos``) and at least ``lock_switch`` past the lock (|β| − π/2). The arm follows it by swinging
    α half a turn (:func:`_plan_transits`)."""
    if abs(alpha - home) > LOCK_BRANCH_RAD:
        return np.nan
    b = np.arctan2(q_A[0], -np.sin(alpha) * q_A[1] + np.cos(alpha) * q_A[2])
    return b if abs(np.cos(b)) < lock_cos and abs(b) - 0.5 * np.pi >= lock_switch else np.nan


def _split_rows(U, prev_joint_rad, t_in, plan_rows, model, thrust_vectors) -> QPAllocationResult:
    """Return :func:`allocate_12_qp` of a batch whose ``plan_rows`` ``(m,)`` take the step-by-step path and whose
    other rows take the compiled one, merged row by row."""
    n = model.base.n_arms
    batch = np.shape(U)[:-1]
    U2 = np.asarray(U, dtype=float).reshape(-1, 6)
    m = U2.shape[0]
    prev = np.zeros((m, n, 2)) if prev_joint_rad is None else np.asarray(prev_joint_rad, dtype=float).reshape(m, n, 2)
    t2 = np.full((m, n, 2), np.nan) if t_in is None else t_in
    parts = []
    for rows in (np.flatnonzero(plan_rows), np.flatnonzero(~plan_rows)):
        parts.append((rows, allocate_12_qp(U2[rows], prev[rows], model=model, thrust_vectors=True,
                                           transit_rad=t2[rows])))
    merged = {}
    for name in (f.name for f in dataclasses.fields(QPAllocationResult)):
        first = getattr(parts[0][1], name)
        out = np.empty((m, *np.shape(first)[1:]), dtype=np.asarray(first).dtype)
        for rows, res in parts:
            out[rows] = getattr(res, name)
        merged[name] = out.reshape(*batch, *out.shape[1:])
    if not thrust_vectors:
        merged["q_B"] = None
    return QPAllocationResult(**merged)


def _rebuild_held(rows, U2, held, model, fields_out) -> None:
    """Rebuild the exact QPs of ``rows`` from their (planned) ``prev`` with the held arms' steps at zero, in place
    in ``fields_out`` = (prev, step_lo, step_hi, x0, A_z, lo_z, hi_z, H_z, f_z)."""
    prev = fields_out[0]
    for k in rows:
        fields = _build(U2[k : k + 1], prev[k : k + 1].copy(), model, False, _SOLVE_FIELDS,
                        step_rad=_held_steps(model, held[k]))
        for arr, f in zip(fields_out, fields, strict=True):
            arr[k] = f[0]


def _held_steps(model: QPAllocationModel, held: np.ndarray) -> np.ndarray:
    """Return the ``(n, 2)`` joint travel per period with the ``held`` ``(n,)`` arms' set to zero."""
    return np.where(held[:, None], 0.0, model.step_rad)


def _plan_transits(rows, x0, prev, transit_in, transit, held, model) -> None:
    """Plan the transits of the candidate ``rows``: fill ``transit`` ``(m, n, 2)`` and ``held`` ``(m, n)`` and
    move the held arms' ``prev`` to their planned joints, in place (:func:`allocate_12_qp`).

    Why: joints limited to ±180° (the wires) make "thrust along the direction just past the limit" reachable only
    on the arm's twin branch ``(α ± π, ±π − β)``, the same direction with both joints half a turn away. Left to the
    one-period QP, an arm on the limit stays there while the wrench turns away from it; in a 360° pitch arms 2 and
    4 did so together, and the rewind that the degraded solve then forced unloaded both at once (two arms give
    0.90 mg: the vehicle sank 30–46 cm). A transit moves both joints straight toward the twin at the rate limit:
    for arms 2 and 4 at (∓180°, 0) the path (−π + s, s) keeps their thrust along ``(sin s, sin s cos s,
    −cos² s)`` in the arm frame, on the side of the plane the wrench wants it, so the QP counts it as it goes
    (the two arms' radial parts cancel, and their equal z parts keep the roll torque balanced). A transit is
    started by a *blocked* arm (``TRANSIT_MIN_ANGLE_RAD``, ``TRANSIT_DETOUR_RAD``), the one farthest from its wanted
    direction when several are (:func:`_twin_choice` picks its target); the target then follows the wrench on its
    branch (:func:`_nearest_joints`, clipped to the limits) until the arm is within one period's travel. No
    transit starts while one is under way. A *lock transit* (:func:`_lock_crossing`, ``LOCK_SWITCH_RAD``) takes an
    arm near mid-range α whose wanted direction passes through its gimbal lock to its twin, α half a turn away, by
    the same planned path, which stays near the lock (on the noise-free design model arms 1 and 3 of a 360° pitch
    otherwise followed β on to its limit and all four arms reached their limits at 180° in the same period). The
    degraded solve's rewind (:func:`_rewind`) stays the fallback and is suppressed while a transit is under way.
    After a transit the vehicle's arms ``TRANSIT_COOLDOWN`` periods start none (``transit`` = (NaN, periods left)):
    once arms 2 and 4 had crossed, the sideways demands on arms 1 and 3 resting on α = ±180° started a second
    group straight away, and the two undid each other.
    """
    base = model.base
    n = base.n_arms
    step = model.step_rad
    q0_A = np.einsum("aij,maj->mai", base.R_AB, x0[rows].reshape(-1, n, 3) * model.scale_rad2_s2)
    p = prev[rows].copy()
    target, _, _ = ik_xy(q0_A, p, base.limits)
    q_norm = np.linalg.norm(q0_A, axis=-1)
    cos_angle = np.einsum("mai,mai->ma", thrust_direction(p), q0_A) / np.maximum(q_norm, 1e-300)
    angle = np.arccos(np.clip(cos_angle, -1.0, 1.0))
    travel = np.maximum(np.abs(target[..., 0] - p[..., 0]) * np.abs(np.cos(p[..., 1])),
                        np.abs(target[..., 1] - p[..., 1]))
    blocked = (travel > angle + TRANSIT_DETOUR_RAD) & (q_norm > model.unloaded_w2)
    moving = blocked & (angle > TRANSIT_MIN_ANGLE_RAD)
    # Directions passing through gimbal lock (β = ±π/2): an arm near mid-range α swings it half a turn while the
    # direction is near the lock, where that costs almost no thrust direction, and leaves the lock on the branch
    # whose β heads back to mid-range (the twin). Following β on past ±π/2 instead ends on the β limit half a turn
    # later: on the noise-free design model all four arms of a 360° pitch then reached their limits in the same
    # period (on the multibody model noise set the swing off, and the lock rule of _lock_branch finished it).
    lock_twin = np.full(p.shape, np.nan)
    if model.lock_homing_cos > 0:
        home = model.home_alpha_rad
        lo, hi = base.limits.lower_rad, base.limits.upper_rad
        for j, a in itertools.product(range(len(rows)), range(n)):
            al = float(np.clip(p[j, a, 0], lo[a, 0], hi[a, 0]))
            b = _lock_crossing(al, q0_A[j, a], home[a], model.lock_homing_cos, LOCK_SWITCH_RAD)
            if moving[j, a] or math.isnan(b):
                continue
            b2 = (np.pi - b) if b > 0.0 else (-np.pi - b)
            for da in ((np.pi, -np.pi) if al > home[a] else (-np.pi, np.pi)):
                a2 = al + da
                if lo[a, 0] - LOCK_BRANCH_RAD <= a2 <= hi[a, 0] + LOCK_BRANCH_RAD and lo[a, 1] <= b2 <= hi[a, 1]:
                    lock_twin[j, a] = (min(max(a2, lo[a, 0]), hi[a, 0]), b2)
                    break
    locking = np.isfinite(lock_twin[..., 0])
    moving |= locking
    going = np.zeros_like(moving)
    cooling = np.zeros(len(rows))
    if transit_in is not None:
        old = transit_in[rows]
        going = np.isfinite(old[..., 0]) & np.isfinite(old[..., 1])
        cooling = np.nanmax(np.where(np.isnan(old[..., 0]), old[..., 1], np.nan), axis=-1, initial=0.0)
        if going.any():
            follow = np.clip(_nearest_joints(q0_A, np.where(going[..., None], old, p)), base.limits.lower_rad,
                             base.limits.upper_rad)
            target = np.where(going[..., None], follow, target)
    # No transit starts while another arm of the vehicle is in one or cools down after one, and one limit transit
    # at a time: the blocked arm farthest from its wanted direction goes, the others wait. (Half-way its thrust is
    # mostly radial. A symmetric pair in transit together, arms 2 and 4 of a 360° pitch, left arms 1 and 3 on their
    # α limits with one-sided sideways authority: that lost the multibody 360°, seed 0, and one arm at a time with the
    # cool-down between flew all three seeds with a lower max error. Lock transits cost almost no thrust and all go.)
    moving &= ~going.any(axis=-1, keepdims=True) & (cooling <= 0)[:, None]
    crossing = moving & ~locking
    for j in np.flatnonzero(crossing.sum(axis=-1) > 1):
        lead = int(np.argmax(np.where(crossing[j], angle[j], -np.inf)))
        moving[j] &= locking[j]
        moving[j, lead] = True
    for j, a in zip(*np.nonzero(moving & ~locking), strict=True):
        target[j, a] = _twin_choice(p[j, a], target[j, a], q0_A[j, a], base.limits.lower_rad[a],
                                    base.limits.upper_rad[a])
    target = np.where((moving & locking)[..., None], lock_twin, target)
    moving |= going
    left = target - p
    hold = moving & ~np.all(np.abs(left) <= step * (1.0 + 1e-9), axis=-1)
    planned = p + np.clip(left, -step, step)
    arrived = going & ~hold
    for j, k in enumerate(rows):
        h = hold[j]
        held[k] = h
        transit[k, h] = target[j, h]
        prev[k, h] = planned[j, h]
        if not h.any():
            left_over = TRANSIT_COOLDOWN if arrived[j].any() else cooling[j] - 1
            if left_over > 0:
                transit[k, :, 1] = left_over  # (NaN, periods left): cooling down


def _nearest_joints(q_A: np.ndarray, ref_rad: np.ndarray) -> np.ndarray:
    """Return the x–y joints ``(..., 2)`` pointing along ``q_A`` ``(..., 3)`` nearest ``ref_rad`` ``(..., 2)``,
    ignoring the joint limits: of the two IK branches (α, β) and (α + π, π − β), each joint moved by whole turns
    next to ``ref_rad``, the one with the smaller largest joint difference. A transit's target follows the
    wrench with it: the limited IK (:func:`twisttilt.kinematics.ik_xy`) hops to the other branch as soon as the
    wanted direction crosses a limit, and the target sits on one (the twin of an arm pinned on α = ±π is on
    β = ±π); clipped instead, it stays on its branch."""
    q = np.asarray(q_A, dtype=float)
    r = np.linalg.norm(q, axis=-1)
    b1 = np.arcsin(np.clip(q[..., 0] / np.maximum(r, 1e-300), -1.0, 1.0))
    a1 = np.arctan2(-q[..., 1], q[..., 2])
    two_pi = 2.0 * np.pi
    best, best_d = None, None
    for a, b in ((a1, b1), (a1 + np.pi, np.pi - b1)):
        c = np.stack([a, b], -1)
        c = c + two_pi * np.round((ref_rad - c) / two_pi)
        d = np.max(np.abs(c - ref_rad), axis=-1)
        if best is None:
            best, best_d = c, d
        else:
            best = np.where((d < best_d)[..., None], c, best)
            best_d = np.minimum(d, best_d)
    return best


def _twin_choice(p: np.ndarray, target: np.ndarray, q_A: np.ndarray, lower: np.ndarray, upper: np.ndarray
                 ) -> np.ndarray:
    """Return the joints ``(2,)`` a new transit heads to: among the joints within the limits that point like
    ``target`` (itself, α ± 2π, and the twins (α ± π, ±π − β)) and are within 0.2 rad of the least travel from
    ``p``, the one whose path midpoint points most along the wanted thrust ``q_A`` plus the arm's outward radial
    axis x_A. At the midpoint of a half-turn transit the thrust is along ±x_A or ±y_A whatever the twin; outward
    (+x_A) on both arms of a symmetric pair cancels their sideways forces and torques (arms 2 and 4 in a pitch
    flip), where the IK's tie-break sent both the same way in the body and the wrench became infeasible."""
    a, b = float(target[0]), float(target[1])
    cands = [(a, b), (a - 2 * np.pi, b), (a + 2 * np.pi, b)]
    cands += [(a + da, sb * np.pi - b) for da in (-np.pi, np.pi) for sb in (-1.0, 1.0)]
    # The same direction's joints sit on one side of the limit; their projections on either edge point within a
    # few degrees of it and offer the other way round (the pair's outward crossing).
    cands += [(x, e) for x, _ in list(cands) for e in (lower[1], upper[1])]
    cands += [(e, y) for _, y in list(cands) for e in (lower[0], upper[0])]
    c = np.array([x for x in cands if lower[0] - 1e-9 <= x[0] <= upper[0] + 1e-9
                  and lower[1] - 1e-9 <= x[1] <= upper[1] + 1e-9])
    c = np.clip(c, lower, upper)
    q_hat = q_A / max(float(np.linalg.norm(q_A)), 1e-300)
    # (pointing better than where the arm points now: with the wanted thrust within TWIN_TOL_RAD of a pinned arm,
    # the arm itself qualified, the "transit" arrived at once and its cool-down blocked every real one for 1 s)
    now = float(thrust_direction(p) @ q_hat)
    c = c[thrust_direction(c) @ q_hat >= max(np.cos(TWIN_TOL_RAD), now + 1e-9)]
    if len(c) == 0:
        return np.asarray(target, dtype=float)
    travel = np.max(np.abs(c - p), axis=-1)
    c = c[travel <= travel.min() + 0.2]
    want = q_hat + np.array([1.0, 0.0, 0.0])
    score = thrust_direction(0.5 * (c + p)) @ want
    return c[int(np.argmax(score))]


def _rewind(rows, x0, prev, H_d, f_d, G, lower, upper, x_d, lam_rows, solve_time, iters, rewinding, model,
            solve_rows, held) -> None:
    """Degraded rows: unload one or two arms whose pseudo-inverse joints are far away (``REWIND_RAD``), in place.

    With every arm pinned on a joint limit (a flip past ±180°) no arm can follow the wrench. Unloading some lets
    them rewind toward where W⁺U wants them (the unloaded steering of :func:`allocate_12_qp`) while the others
    keep what they can, instead of all holding until the wrench has turned away from them. Every single far
    arm and every pair of far arms is tried (a pair keeps the torque balanced on a symmetric vehicle) and the
    group with the lowest degraded cost wins; an arm mid-rewind points nowhere useful, so keeping it unloaded
    stays the cheapest choice and the group does not hop between ticks (no memory needed). ``rows`` are the
    degraded rows of the batch; ``H_d, f_d, G, lower, upper`` hold their degraded QPs in that order. Every
    candidate group of every row is solved in one ``solve_rows`` call (:func:`_solve_rows`).
    """
    base = model.base
    n = base.n_arms
    q0_A = np.einsum("aij,maj->mai", base.R_AB, x0[rows].reshape(-1, n, 3) * model.scale_rad2_s2)
    target, _, _ = ik_xy(q0_A, prev[rows], base.limits)
    # (rows, n); not while arms are in transit: the transit is the rewind, its planned path keeps the arm's thrust
    # where the wrench wants it, and unloading the others then dropped the lift the pair in transit relies on
    far = (np.max(np.abs(target - prev[rows]), axis=-1) > REWIND_RAD) & ~held[rows].any(axis=-1, keepdims=True)
    # ... and only an arm the wrench has turned away from: one pinned on a limit by a hair (an inverted hold, where
    # the wanted thrust sits a fraction of a degree past ±180°) keeps its thrust; unloading it gave up lift
    r = np.linalg.norm(q0_A, axis=-1)
    cos_off = np.einsum("mai,mai->ma", thrust_direction(np.clip(prev[rows], base.limits.lower_rad,
                                                                  base.limits.upper_rad)), q0_A)
    far &= cos_off < np.cos(REWIND_MIN_ANGLE_RAD) * r
    # Every row's candidate groups, in the order tried (single arms, then pairs), solved in one call.
    far_arms = [[a for a, f in enumerate(row) if f] for row in far.tolist()]
    cands = [(j, group) for j, arms in enumerate(far_arms) for size in (1, 2)
             for group in itertools.combinations(arms, size)]
    if not cands:
        return
    js = np.array([j for j, _ in cands])
    up = np.minimum(upper[js], _BIG)
    for c, (j, group) in enumerate(cands):
        for a in group:
            up[c, _ROWS * a] = lower[j, _ROWS * a]  # thrust along the previous direction at its minimum
    xs, lams, stats = solve_rows(H_d[js], f_d[js], G[js], up, np.maximum(lower[js], -_BIG), model.sense)
    best: dict = {}
    for c, (j, group) in enumerate(cands):
        k = rows[j]
        solve_time[k] += stats[c, 2]
        iters[k] += int(stats[c, 1])
        if stats[c, 0] == 1 and (j not in best or stats[c, 3] < best[j][0]):
            best[j] = (stats[c, 3], c, group)
    for j, (_, c, group) in best.items():
        x_d[rows[j]], lam_rows[rows[j]] = xs[c], lams[c]
        rewinding[rows[j], list(group)] = True


@numba.njit(cache=True)
def _targets(x0, z, x_d, degraded, rewinding, N, s, R_AB, unloaded_w2):
    """Return (q_qp (m, n, 3) in B, IK targets q_A (m, n, 3) in the arm frames, unloaded (m, n)), rad²/s²."""
    m, nv = x0.shape
    n = nv // 3
    q_qp = np.empty((m, n, 3))
    q_A = np.empty((m, n, 3))
    unloaded = np.zeros((m, n), dtype=np.bool_)
    for r in range(m):
        for i in range(nv):
            if degraded[r]:
                v = x_d[r, i]
            else:
                v = x0[r, i]
                for j in range(6):
                    v += N[i, j] * z[r, j]
            q_qp[r, i // 3, i % 3] = v * s
        for a in range(n):
            q2 = q_qp[r, a, 0] ** 2 + q_qp[r, a, 1] ** 2 + q_qp[r, a, 2] ** 2
            unloaded[r, a] = rewinding[r, a] or q2 < unloaded_w2[a] * unloaded_w2[a]
            for i in range(3):
                acc = 0.0
                for j in range(3):
                    tgt = x0[r, 3 * a + j] * s if unloaded[r, a] else q_qp[r, a, j]
                    acc += R_AB[a, i, j] * tgt
                q_A[r, a, i] = acc
    return q_qp, q_A, unloaded


@numba.njit(cache=True)
def _finish(joint, clamped, step_lo, step_hi, q_qp, R_BA, w2_min, w2_max, W, U, degraded, give_up_tol, lam_rows,
            lam_tol, clip_tol):
    """Rate clamp, thrust directions, ω² = t·q_qp clipped, achieved thrusts, residuals and flags (docstring)."""
    m, n = joint.shape[0], joint.shape[1]
    joint_c = np.empty((m, n, 2))
    omega = np.empty((m, n))
    q_B = np.empty((m, n, 3))
    residual = np.empty((m, 6))
    given_up = np.zeros((m, 6), dtype=np.bool_)
    rate_clamped = np.zeros((m, n), dtype=np.bool_)
    saturated = np.zeros(m, dtype=np.bool_)
    t_A = np.empty(3)
    for r in range(m):
        sat = degraded[r]
        for k in range(lam_rows.shape[1]):
            if abs(lam_rows[r, k]) > lam_tol:
                sat = True
        for a in range(n):
            for k in range(2):
                v = min(max(joint[r, a, k], step_lo[r, a, k]), step_hi[r, a, k])
                if v != joint[r, a, k]:
                    rate_clamped[r, a] = True
                joint_c[r, a, k] = v
            sa, ca = np.sin(joint_c[r, a, 0]), np.cos(joint_c[r, a, 0])
            sb, cb = np.sin(joint_c[r, a, 1]), np.cos(joint_c[r, a, 1])
            t_A[0], t_A[1], t_A[2] = sb, -sa * cb, ca * cb
            w2 = 0.0
            for i in range(3):
                acc = 0.0
                for j in range(3):
                    acc += R_BA[a, i, j] * t_A[j]
                q_B[r, a, i] = acc
                w2 += acc * q_qp[r, a, i]
            if w2 > w2_max[a] * (1.0 + clip_tol) or w2 < w2_min[a] - clip_tol * w2_max[a]:
                sat = True
            w2 = min(max(w2, w2_min[a]), w2_max[a])
            omega[r, a] = np.sqrt(w2)
            for i in range(3):
                q_B[r, a, i] *= w2
            if clamped[r, a] or rate_clamped[r, a]:
                sat = True
        for k in range(6):
            acc = 0.0
            acc_qp = 0.0
            for i in range(3 * n):
                acc += W[k, i] * q_B[r, i // 3, i % 3]
                acc_qp += W[k, i] * q_qp[r, i // 3, i % 3]
            residual[r, k] = acc - U[r, k]
            given_up[r, k] = degraded[r] and abs(acc_qp - U[r, k]) > give_up_tol[k]
        saturated[r] = sat
    return joint_c, omega, q_B, residual, given_up, rate_clamped, saturated


def handover_angle_rad(model6: AllocationModel) -> float:
    """Return the polar angle φ (rad) of ``u_F`` from ``z_B`` from which :func:`allocate_6_qp` hands the 6-input
    scheme over to the constrained 12-input allocation: where the 6-input blend band starts (π/2 − its outer
    edge, 65° by default), or π/2 when the model has no blend band."""
    return 0.5 * np.pi - (model6.blend_outer_rad if model6.blend_outer_rad > 0.0 else 0.0)


def allocate_6_qp(
    U: np.ndarray, prev_joint_rad: np.ndarray | None, *, model6: AllocationModel, model: QPAllocationModel,
    thrust_vectors: bool = True, transit_rad: np.ndarray | None = None,
) -> QPAllocationResult:
    """Return the 6-input scheme's :class:`QPAllocationResult` with the constrained allocator past φ = π/2.

    Rows whose common thrust direction ``n = u_F / |u_F|`` is closer to the body plane than the blend band's outer
    edge, or beyond it (φ ≥ :func:`handover_angle_rad`, 65° by default), and rows whose 6-input joints are farther
    from ``prev_joint_rad`` than one period's travel (``model.step_rad``: back from the far side), are allocated by
    :func:`allocate_12_qp` and flagged ``singular``; the others by
    :func:`~twisttilt.control.allocation.allocate_6` (eq. 5.12–5.17), with the solver figures zero and
    ``wrench_residual = W q_B − U`` of its commands.

    Why (issue 12): the parallel-thrust constraint cannot fly the far side. Past φ = π/2 the 6-input map is
    regular again, but "thrust along −z_B" is reachable by an arm only at a joint angle of exactly ±180°
    (its direction ``(sin β, −cos β sin α, cos β cos α)`` in the arm frame equals −ẑ only for (α, β) = (π, 0) or
    (0, π)), so with joint ranges of ±180° (or less, with wires across the joints) every arm sits on, or cannot
    reach, the direction an inverted hover needs, and following it through noise needs 2π swings. The 12-input
    allocation's nullspace lets the arms point off −z_B with internal forces cancelling. The position and
    attitude laws stay the 6-input scheme's; only the wrench mapper changes, and ``singular`` says when.
    """
    U = np.asarray(U, dtype=float)
    batch = U.shape[:-1]
    base = model.base
    n = base.n_arms
    six = allocate_6(U, prev_joint_rad, model=model6, thrust_vectors=True)
    prev = np.zeros((*batch, n, 2)) if prev_joint_rad is None else np.broadcast_to(
        np.asarray(prev_joint_rad, dtype=float), (*batch, n, 2))
    # Handed over past the band, and wherever the 6-input joints are more than one period's travel away (coming
    # back from the far side the constrained allocation's arms need not be parallel: jumping to the parallel
    # joints put thrusts the wrong way for the 0.5 s the joints took, and lost the vehicle). The QP's cost draws
    # them back to parallel as the wrench returns to hover, and the 6-input scheme resumes within one step of it.
    reach = np.abs(six.joint_rad - prev) <= model.step_rad * (1.0 + 1e-9) + 1e-12
    hand = (six.phi_rad >= handover_angle_rad(model6)) | ~np.all(reach, axis=(-2, -1))
    q_B6 = six.q_B
    residual = np.einsum("kj,...j->...k", base.W, q_B6.reshape(*batch, 3 * n)) - U
    fields = {
        "joint_rad": six.joint_rad, "omega_rad_s": six.omega_rad_s, "q_B": q_B6, "saturated": six.saturated,
        "singular": six.singular, "phi_rad": six.phi_rad, "theta_rad": six.theta_rad, "q_qp_B": q_B6,
        "wrench_residual": residual, "solve_time_s": np.zeros(batch), "iterations": np.zeros(batch, dtype=np.int64),
        "active_limits": np.zeros((*batch, n, _ROWS), dtype=bool), "rate_clamped": np.zeros((*batch, n), dtype=bool),
        "unloaded": np.zeros((*batch, n), dtype=bool), "rewinding": np.zeros((*batch, n), dtype=bool),
        "homing": np.zeros((*batch, n), dtype=bool), "degraded": np.zeros(batch, dtype=bool),
        "given_up": np.zeros((*batch, 6), dtype=bool), "transiting": np.zeros((*batch, n), dtype=bool),
        "transit_rad": np.full((*batch, n, 2), np.nan),
    }
    if np.any(hand):
        if batch == ():
            qp = allocate_12_qp(U, prev_joint_rad, model=model, thrust_vectors=True, transit_rad=transit_rad)
            fields = {k: getattr(qp, k) for k in fields} | {
                "singular": np.array(True), "phi_rad": six.phi_rad, "theta_rad": six.theta_rad}
        else:
            rows = np.flatnonzero(hand.reshape(-1))
            t_rows = None if transit_rad is None else np.broadcast_to(
                np.asarray(transit_rad, dtype=float), (*batch, n, 2)).reshape(-1, n, 2)[rows]
            qp = allocate_12_qp(U.reshape(-1, 6)[rows], prev.reshape(-1, n, 2)[rows], model=model,
                                thrust_vectors=True, transit_rad=t_rows)
            merged = {}
            for k, v in fields.items():
                flat = np.array(v).reshape(-1, *np.shape(v)[len(batch):])
                if k == "singular":
                    flat[rows] = True
                elif k not in ("phi_rad", "theta_rad"):
                    flat[rows] = getattr(qp, k)
                merged[k] = flat.reshape(np.shape(v))
            fields = merged
    if not thrust_vectors:
        fields["q_B"] = None
    return QPAllocationResult(**fields)
