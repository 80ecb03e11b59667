"""The 12-input and 6-input control schemes (Fig. 5.1 and 5.5): laws → wrench mapper → IK → commands.

A scheme is a pure function of the measurement, the reference and the controller memory; it returns the
actuator commands and the new memory. Every array may carry leading batch axes ``(...)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from twisttilt.control.allocation import AllocationModel, allocate_6, allocate_12, allocation_model
from twisttilt.control.laws import (
    ControllerModel,
    HighLevelGains,
    attitude_law,
    controller_model,
    position_law,
)
from twisttilt.control.qp_allocation import (
    QPAllocationModel,
    QPAllocationResult,
    allocate_6_qp,
    allocate_12_qp,
    joint_rate_limits,
    qp_allocation_model,
)
from twisttilt.models.signals import Command, Measurement
from twisttilt.rotations import euler_rates2body_rates, euler_zyx2mat
from twisttilt.vehicle.params import Vehicle

ALLOCATORS = ("pinv", "qp")
"""The wrench mappers: for the 12-input scheme the pseudo-inverse of eq. 5.11 or the joint-aware constrained QP;
for the 6-input scheme, what it hands over to past its blend band (φ ≥ 65°): the blend toward W⁺U or the QP
(:func:`~twisttilt.control.qp_allocation.allocate_6_qp`)."""


class Scheme(StrEnum):
    """Which wrench mapper the controller uses."""

    TWELVE_INPUT = "12-input"
    SIX_INPUT = "6-input"


@dataclass(frozen=True, slots=True)
class Reference:
    """Desired position, velocity, Z-Y-X attitude (roll, pitch, yaw) and its rates; ``(..., 3)`` each.

    ``R_WB`` ``(..., 3, 3)`` and ``w_B_rad_s`` ``(..., 3)``, optional, are the attitude and body rate those angles
    and rates give (:func:`reference_attitude`), when the caller has them for the whole trajectory at once.
    ``dw_B_rad_s2`` ``(..., 3)`` rad/s², optional, is the reference's body angular acceleration: given, the attitude
    law feeds it forward (:func:`~twisttilt.control.laws.attitude_law`); None, the dissertation's law.
    """

    p_W_m: np.ndarray
    v_W_m_s: np.ndarray
    rpy_rad: np.ndarray
    rpy_rate_rad_s: np.ndarray
    R_WB: np.ndarray | None = None
    w_B_rad_s: np.ndarray | None = None
    dw_B_rad_s2: np.ndarray | None = None


def reference_attitude(rpy_rad: np.ndarray, rpy_rate_rad_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (R_ref_WB ``(..., 3, 3)``, w_ref_B ``(..., 3)`` rad/s) of Z-Y-X reference angles and their rates.

    Elementwise, so a whole trajectory ``(K, 3)`` at once gives each tick the bits it would get alone: the run
    loops compute it once instead of once per tick (≈ 25 µs a tick at n = 1).
    """
    return euler_zyx2mat(rpy_rad), euler_rates2body_rates(rpy_rad, rpy_rate_rad_s)


@dataclass(frozen=True, slots=True)
class ControllerMemory:
    """Controller state carried between high-level ticks."""

    position_integral_m_s: np.ndarray  # (..., 3)
    attitude_integral_rad_s: np.ndarray  # (..., 3)
    joint_rad: np.ndarray  # (..., n_arms, n_joints): last commanded joint angles (IK continuity)
    rate_error_filtered_rad_s: np.ndarray  # (..., 3): the attitude law's low-passed rate error ē_Ω (laws.py)
    # (..., n_arms, n_joints): allocator "qp", the joint targets of arms in transit to their twin branch (NaN: none)
    transit_rad: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class ControllerParams:
    """Everything a scheme needs that does not change during a run."""

    scheme: Scheme
    gains: HighLevelGains
    model: ControllerModel
    allocation: AllocationModel
    dt_s: float
    allocator: str = "pinv"  # "pinv" (eq. 5.11; 6-input: blend toward W⁺U) or "qp" (qp_allocation; 6-input: past 65°)
    qp: QPAllocationModel | None = None  # the constrained allocator's model, needed by allocator="qp"

    def __post_init__(self) -> None:
        object.__setattr__(self, "scheme", Scheme(self.scheme))
        if not self.dt_s > 0:
            raise ValueError(f"controller period must be > 0 s, got {self.dt_s}")
        if self.allocator not in ALLOCATORS:
            raise ValueError(f"allocator must be 'pinv' or 'qp', got {self.allocator!r}")
        if self.allocator == "qp" and self.qp is None:
            raise ValueError("allocator='qp' needs a QPAllocationModel (controller_params builds it)")


def controller_params(
    vehicle: Vehicle, *, scheme: Scheme | str, dt_s: float = 0.01, gains: HighLevelGains | None = None,
    offset_masses: bool = False, allocator: str = "pinv",
) -> ControllerParams:
    """Return the constants of a scheme for ``vehicle`` (the scheme's default gains,
    :meth:`HighLevelGains.default`, unless given; Table 5.1 is ``HighLevelGains.table_5_1()``).

    ``allocator="qp"`` selects the joint-aware constrained allocator
    (:func:`twisttilt.control.qp_allocation.allocate_12_qp`, joint rates from the gearmotors, period ``dt_s``): the
    12-input scheme's mapper, and the 6-input scheme's past φ = 65°
    (:func:`~twisttilt.control.qp_allocation.allocate_6_qp`).
    """
    return ControllerParams(
        scheme=Scheme(scheme),
        gains=gains or HighLevelGains.default(str(Scheme(scheme))),
        model=controller_model(vehicle, offset_masses=offset_masses),
        allocation=allocation_model(vehicle, joint_step_rad=_joint_steps(vehicle, dt_s)),
        dt_s=dt_s,
        allocator=allocator,
        qp=qp_allocation_model(vehicle, dt_s=dt_s) if allocator == "qp" else None,
    )


def _joint_steps(vehicle: Vehicle, dt_s: float) -> np.ndarray | None:
    """Return the ``(n, 2)`` most each joint moves in one period ``dt_s`` (no-load speed × period), None when a
    joint has no gearmotor model (the 6-input blend then does not limit the joint steps)."""
    if any(j.motor is None for arm in vehicle.arms for j in arm.joints):
        return None
    return joint_rate_limits(vehicle) * dt_s


def initial_memory(params: ControllerParams, batch_shape: tuple[int, ...] = ()) -> ControllerMemory:
    """Return zeroed controller memory with joints at 0 for ``batch_shape`` vehicles."""
    n = params.allocation.arms.R_BA.shape[0]
    n_joints = len(params.allocation.arms.joint_axes)
    return ControllerMemory(
        position_integral_m_s=np.zeros((*batch_shape, 3)),
        attitude_integral_rad_s=np.zeros((*batch_shape, 3)),
        joint_rad=np.zeros((*batch_shape, n, n_joints)),
        rate_error_filtered_rad_s=np.zeros((*batch_shape, 3)),
        transit_rad=np.full((*batch_shape, n, n_joints), np.nan) if params.allocator == "qp" else None,
    )


def controller_step(
    meas: Measurement, ref: Reference, memory: ControllerMemory, *, params: ControllerParams
) -> tuple[Command, ControllerMemory]:
    """Return (actuator commands, new memory) of one high-level tick of the chosen scheme."""
    g = params.gains
    u_F, pos_int = position_law(
        meas.p_WB_m, meas.v_WB_m_s, meas.R_WB, ref.p_W_m, ref.v_W_m_s, memory.position_integral_m_s,
        gains=g.position, model=params.model, dt_s=params.dt_s,
    )
    if ref.R_WB is None or ref.w_B_rad_s is None:
        R_ref, w_ref_B = reference_attitude(ref.rpy_rad, ref.rpy_rate_rad_s)
    else:
        R_ref, w_ref_B = ref.R_WB, ref.w_B_rad_s
    u_tau, att_int, rate_f = attitude_law(
        meas.R_WB, meas.w_WB_B_rad_s, R_ref, w_ref_B, memory.attitude_integral_rad_s,
        gains=g.attitude, model=params.model, dt_s=params.dt_s, rate_filtered_rad_s=memory.rate_error_filtered_rad_s,
        dw_ref_B_rad_s2=ref.dw_B_rad_s2,
    )
    U = np.concatenate([u_F, u_tau], axis=-1)
    if params.qp is not None and params.allocator == "qp":
        if params.scheme is Scheme.TWELVE_INPUT:
            res = allocate_12_qp(U, memory.joint_rad, model=params.qp, thrust_vectors=False,
                                 transit_rad=memory.transit_rad)
        else:
            res = allocate_6_qp(U, memory.joint_rad, model6=params.allocation, model=params.qp, thrust_vectors=False,
                                transit_rad=memory.transit_rad)
    else:
        allocate = allocate_12 if params.scheme is Scheme.TWELVE_INPUT else allocate_6
        res = allocate(U, memory.joint_rad, model=params.allocation, thrust_vectors=False)
    cmd = Command(
        joint_rad=res.joint_rad, omega_rad_s=res.omega_rad_s, wrench_B=U, saturated=res.saturated,
        singular=res.singular, diagnostics=qp_diagnostics(res) if isinstance(res, QPAllocationResult) else None,
    )
    transit = res.transit_rad if isinstance(res, QPAllocationResult) else memory.transit_rad
    return cmd, ControllerMemory(pos_int, att_int, res.joint_rad, rate_f, transit)


WRENCH_AXES = ("Fx", "Fy", "Fz", "tx", "ty", "tz")
"""The wrench's components in B, as the allocator diagnostics name them (forces N, torques N·m)."""


def qp_diagnostics(res: QPAllocationResult) -> dict[str, np.ndarray]:
    """Return the constrained allocator's per-tick figures as log columns, each ``(...,)`` (one per vehicle).

    ``alloc_solve_time_s`` (daqp setup + solve, s), ``alloc_iterations``, ``alloc_residual_<axis>_N`` /
    ``_N_m`` (W q − U of the commanded actuators), ``alloc_active_limits`` (limit rows with a nonzero
    multiplier, summed over arms), ``alloc_degraded`` (W q = U infeasible within the limits) and
    ``alloc_gave_up_<axis>`` (the axes the degraded solve did not produce) and ``alloc_transiting`` (arms in transit
    to their twin branch).
    """
    out = {"alloc_solve_time_s": res.solve_time_s, "alloc_iterations": res.iterations.astype(float)}
    for k, axis in enumerate(WRENCH_AXES):
        out[f"alloc_residual_{axis}_{'N' if k < 3 else 'N_m'}"] = res.wrench_residual[..., k]
    out["alloc_active_limits"] = res.active_limits.sum(axis=(-2, -1)).astype(float)
    out["alloc_degraded"] = res.degraded
    out["alloc_transiting"] = res.transiting.sum(axis=-1).astype(float)
    for k, axis in enumerate(WRENCH_AXES):
        out[f"alloc_gave_up_{axis}"] = res.given_up[..., k]
    return out


@dataclass(frozen=True, slots=True)
class SchemeController:
    """The 12-input or 6-input scheme as a :class:`~twisttilt.control.protocol.Controller` object.

    Wraps :func:`controller_step` with its constants: ``SchemeController(controller_params(vehicle, scheme=…,
    dt_s=…))``, or :meth:`for_vehicle`. The memory is a :class:`ControllerMemory`.
    """

    params: ControllerParams

    @classmethod
    def for_vehicle(cls, vehicle: Vehicle, *, scheme: Scheme | str, dt_s: float = 0.01,
                    gains: HighLevelGains | None = None, allocator: str = "pinv") -> SchemeController:
        """Return the scheme for ``vehicle`` at period ``dt_s`` with ``gains`` (the scheme's default when None) and
        the 12-input ``allocator`` (``"pinv"`` or ``"qp"``, :func:`controller_params`)."""
        return cls(controller_params(vehicle, scheme=scheme, dt_s=dt_s, gains=gains, allocator=allocator))

    def initial_memory(self, batch_shape: tuple[int, ...] = ()) -> ControllerMemory:
        """Return zeroed integrators with the joints at 0 for ``batch_shape`` vehicles."""
        return initial_memory(self.params, batch_shape)

    def step(self, measurement: Measurement, reference: Reference, memory: ControllerMemory
             ) -> tuple[Command, ControllerMemory]:
        """Return (actuator commands, new memory) of one high-level tick (:func:`controller_step`)."""
        return controller_step(measurement, reference, memory, params=self.params)
