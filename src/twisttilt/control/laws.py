"""High-level control laws of chapter 5: position (eq. 5.1, 5.3–5.4) and attitude (eq. 5.2, 5.5–5.6).

Conventions chosen where the text leaves room (docs/conventions.md):
- Position gains multiply the mass (eq. 5.1): they are accelerations per metre, per metre-second and per
  metre per second. The law runs in W and is then rotated into B.
- The attitude error is Lee's ``e_R = ½ vee(R_dᵀR − RᵀR_d)`` (eq. 5.5 as printed has no ½). With the ½,
  e_R ≈ the rotation-vector error for small angles, so Table 5.1's attitude gains keep their meaning as
  N·m per rad and N·m per rad/s; without it they would act doubled.
- ``e_Ω = Ω − RᵀR_d Ω_d`` (Lee et al.; eq. 5.6 as printed reads R R_dᵀ, which does not map the desired
  body rate into the current body frame).
- Integral terms use clamping anti-windup: each integrator state is held inside a box whose edge makes the
  integral term worth at most ``integral_limit`` (an acceleration for position, a torque for attitude).
- The attitude law's rate term may be low-passed per axis (``rate_filter_s``, a first-order filter
  ``ē_k = a ē_{k−1} + (1 − a) e_k``, ``a = τ/(τ + dt)``; 0 s: none, Table 5.1). The default gains of the 6-input
  scheme use it on yaw, whose rate feedback through the rotor speeds otherwise rings at the sampling rate
  (issue 13, :mod:`twisttilt.control.margins`).

Gain presets (:data:`PRESETS`): ``dissertation`` is Table 5.1 for both schemes; ``default`` is the gain set per
scheme chosen with the loop analysis (issue 13), which the run loop flies when no gains are given.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from twisttilt.files import read_toml
from twisttilt.kernels import attitude_law_rows, half_vee_antisym, position_law_rows
from twisttilt.rotations import skew
from twisttilt.vehicle.params import Vehicle, lumped_mass_properties


@dataclass(frozen=True, slots=True)
class PID3:
    """Per-axis PID gains ``(3,)`` each (x, y, z or roll, pitch, yaw) and the integral-term limit ``(3,)``."""

    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    integral_limit: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    rate_filter_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """``(3,)`` s: time constant of the first-order low-pass on the rate error (attitude law only; 0: none)."""
    integral_state_limit: np.ndarray = field(init=False, repr=False, compare=False)
    """``(3,)`` bound on the integrator state implied by ``integral_limit`` (0 where ki = 0)."""
    filters_rate: bool = field(init=False, repr=False, compare=False)
    """Some ``rate_filter_s`` is > 0 (checked once: an ``np.any`` costs ~3 µs a tick)."""

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "integral_limit", "rate_filter_s"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (3,) or np.any(a < 0) or np.any(np.isnan(a)):
                raise ValueError(f"PID3.{name} must be 3 non-negative numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, a)
        safe_ki = np.where(self.ki > 0, self.ki, 1.0)
        object.__setattr__(self, "integral_state_limit", np.where(self.ki > 0, self.integral_limit / safe_ki, 0.0))
        if not np.all(np.isfinite(self.rate_filter_s)):
            raise ValueError(f"PID3.rate_filter_s must be finite, got {self.rate_filter_s!r}")
        object.__setattr__(self, "filters_rate", bool(np.any(self.rate_filter_s > 0)))

    def rate_filter_weight(self, dt_s: float) -> np.ndarray:
        """Return ``(3,)`` the weight ``a = τ/(τ + dt)`` of the previous filtered rate error (0: no filter)."""
        return self.rate_filter_s / (self.rate_filter_s + float(dt_s))


TABLE_5_1_PATH = Path(str(resources.files("twisttilt.control") / "data" / "dissertation.toml"))
"""The gain file of dissertation Table 5.1 shipped with twisttilt (format: :mod:`twisttilt.control.gains`)."""

LAWS = ("position", "attitude")
"""The laws of a gain file's tables, in order."""
PID_TERMS = ("kp", "ki", "kd", "integral_limit")
"""The :class:`PID3` terms each law's table must have, in order."""
OPTIONAL_TERMS = ("rate_filter_s",)
"""The :class:`PID3` terms a law's table may have (absent: 0, no filter)."""

_DATA = resources.files("twisttilt.control") / "data"
PRESETS: dict[str, dict[str, Path]] = {
    "dissertation": {"12-input": TABLE_5_1_PATH, "6-input": TABLE_5_1_PATH},
    "default": {s: Path(str(_DATA / f"default-{s}.toml")) for s in ("12-input", "6-input")},
}
"""The named gain presets: ``{name: {scheme: gain file}}`` (``--gains NAME``). ``dissertation``: Table 5.1, both
schemes; ``default``: the per-scheme gains of issue 13 (≥ 30° phase margin, ζ ≥ 0.5 on every axis by the loop
analysis, attitude integrals), which runs fly when no gains are given."""
DEFAULT_PRESET = "default"


@functools.cache
def _file_numbers(path: Path) -> dict[str, dict[str, tuple[float, ...]]]:
    """Return ``{law: {term: 3 floats}}`` of a shipped gain file, read once (the file's full check, naming a bad
    key, is :func:`twisttilt.control.gains.load_gains`, which the tests run on every shipped file)."""
    doc = read_toml(path, kind="gain", error=ValueError)
    return {law: {t: tuple(float(x) for x in doc[law][t]) for t in (*PID_TERMS, *OPTIONAL_TERMS) if t in doc[law]}
            for law in LAWS}


def _table_5_1_numbers() -> dict[str, dict[str, tuple[float, ...]]]:
    return _file_numbers(TABLE_5_1_PATH)


@dataclass(frozen=True, slots=True)
class HighLevelGains:
    """Gains of the position and attitude laws."""

    position: PID3
    attitude: PID3

    @classmethod
    def table_5_1(cls) -> HighLevelGains:
        """Return the gains of dissertation Table 5.1 (attitude integral gains are 0 there), from the shipped gain
        file :data:`TABLE_5_1_PATH` (read once; each call returns new arrays, which a caller may change)."""
        numbers = _table_5_1_numbers()
        return cls(**{law: PID3(**{t: np.array(v) for t, v in numbers[law].items()}) for law in LAWS})

    @classmethod
    def preset(cls, name: str, scheme: str) -> HighLevelGains:
        """Return the gains of preset ``name`` (:data:`PRESETS`) for ``scheme`` ("12-input" or "6-input"), read once
        from the shipped file; each call returns new arrays. An unknown name or scheme is a ``KeyError``."""
        if name not in PRESETS:
            raise KeyError(f"unknown gain preset {name!r}; expected one of {', '.join(PRESETS)}")
        numbers = _file_numbers(PRESETS[name][str(scheme)])
        return cls(**{law: PID3(**{t: np.array(v) for t, v in numbers[law].items()}) for law in LAWS})

    @classmethod
    def default(cls, scheme: str) -> HighLevelGains:
        """Return the default gains of ``scheme`` (preset :data:`DEFAULT_PRESET`)."""
        return cls.preset(DEFAULT_PRESET, scheme)


@dataclass(frozen=True, slots=True)
class ControllerModel:
    """The controller's own model of the vehicle (which may differ from the plant)."""

    mass_kg: float
    inertia_B_kg_m2: np.ndarray  # (3, 3) about the B origin
    com_B_m: np.ndarray  # (3,)
    gravity_m_s2: float
    com_skew_T: np.ndarray = field(init=False, repr=False, compare=False)  # [c]×ᵀ: g @ com_skew_T = c × g

    def __post_init__(self) -> None:
        object.__setattr__(self, "inertia_B_kg_m2", np.ascontiguousarray(self.inertia_B_kg_m2, dtype=float))
        object.__setattr__(self, "com_skew_T", np.ascontiguousarray(skew(np.asarray(self.com_B_m, float)).T))


_NO_ROWS = np.zeros((0, 3))  # the filtered rate error's rows when the law has none


def controller_model(vehicle: Vehicle, *, offset_masses: bool = False) -> ControllerModel:
    """Return the controller's model of ``vehicle``; by default it does not know the MyRIO offset (it puts the
    offset masses at B, see :class:`~twisttilt.vehicle.params.PointMass`)."""
    mp = lumped_mass_properties(vehicle, offset_masses=offset_masses)
    return ControllerModel(
        mass_kg=mp.mass_kg, inertia_B_kg_m2=mp.inertia_origin_B_kg_m2, com_B_m=mp.com_B_m,
        gravity_m_s2=vehicle.gravity_m_s2,
    )


def _rows(batch: tuple[int, ...], a: np.ndarray, tail: tuple[int, ...]) -> np.ndarray:
    """Return ``a`` broadcast to ``(*batch, *tail)`` as C-contiguous float rows ``(m, *tail)`` (a view when it is
    one already)."""
    a = np.asarray(a, dtype=float)
    if a.shape[: a.ndim - len(tail)] != batch:
        a = np.broadcast_to(a, (*batch, *tail))
    return np.ascontiguousarray(a.reshape(-1, *tail))


def _batch_shape(*shapes: tuple[int, ...]) -> tuple[int, ...]:
    first = shapes[0]
    return first if all(s == first for s in shapes) else np.broadcast_shapes(*shapes)


def position_law(
    p_WB_m: np.ndarray, v_WB_m_s: np.ndarray, R_WB: np.ndarray, p_ref_W_m: np.ndarray,
    v_ref_W_m_s: np.ndarray, integral_m_s: np.ndarray, *, gains: PID3, model: ControllerModel, dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Return (u_F in B ``(..., 3)`` N, new integrator ``(..., 3)`` m·s) of eq. 5.1 with an integral term.

    u_F = m Rᵀ (g ẑ − K_p e_p − K_i ∫e_p − K_v e_v), e_p = p − p_d, e_v = ṗ − ṗ_d (eq. 5.3–5.4); the integrator
    ∫e_p advances by e_p dt and is clamped to ±``gains.integral_state_limit`` (anti-windup).
    """
    # One compiled call (kernels.position_law_rows): the law's ~12 NumPy calls on (n, 3) arrays cost ~25 µs a
    # tick at n = 1 (docs/performance.md).
    vecs = (p_WB_m, v_WB_m_s, p_ref_W_m, v_ref_W_m_s, integral_m_s)
    batch = _batch_shape(*(np.shape(a)[:-1] for a in vecs), np.shape(R_WB)[:-2])
    p, v, p_ref, v_ref, integral = (_rows(batch, a, (3,)) for a in vecs)
    u_F, integral = position_law_rows(p, v, _rows(batch, R_WB, (3, 3)), p_ref, v_ref, integral, gains.kp, gains.ki,
                                      gains.kd, gains.integral_state_limit, float(model.mass_kg),
                                      float(model.gravity_m_s2), float(dt_s))
    return u_F.reshape(*batch, 3), integral.reshape(*batch, 3)


def attitude_error(R_WB: np.ndarray, R_ref_WB: np.ndarray) -> np.ndarray:
    """Return e_R ``(..., 3)`` = ½ vee(R_dᵀR − RᵀR_d) (eq. 5.5 with Lee's ½; ≈ rotation vector, rad)."""
    M = np.swapaxes(R_ref_WB, -1, -2) @ R_WB
    return half_vee_antisym(np.ascontiguousarray(M, dtype=float))


def attitude_law(
    R_WB: np.ndarray, w_WB_B_rad_s: np.ndarray, R_ref_WB: np.ndarray, w_ref_B_rad_s: np.ndarray,
    integral_rad_s: np.ndarray, *, gains: PID3, model: ControllerModel, dt_s: float,
    rate_filtered_rad_s: np.ndarray | None = None, dw_ref_B_rad_s2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (u_τ in B ``(..., 3)`` N·m, new integrator ``(..., 3)`` rad·s, new filtered rate error ``(..., 3)``
    rad/s) of eq. 5.2.

    u_τ = h − τ_g − K_R e_R − K_i ∫e_R − K_Ω ē_Ω with h = Ω × IΩ and τ_g the gravity moment about B of the
    controller's model (zero when it puts the centre of mass at B); e_R = ½ vee(R_dᵀR − RᵀR_d) (eq. 5.5),
    e_Ω = Ω − RᵀR_d Ω_d (eq. 5.6). ē_Ω is e_Ω low-passed per axis (``ē_k = a ē_{k−1} + (1 − a) e_k``, ``a`` of
    :meth:`PID3.rate_filter_weight`; ``rate_filtered_rad_s`` is ē_{k−1}, zeros when None); without a filter (every
    ``rate_filter_s`` 0) ē_Ω is e_Ω itself.

    ``dw_ref_B_rad_s2`` ``(..., 3)`` (the reference's body angular acceleration Ω̇_d, in the reference frame) adds
    Lee, Leok & McClamroch's (CDC 2010, eq. 11) feed-forward ``+ I (RᵀR_d Ω̇_d − Ω × RᵀR_d Ω_d)``: the torque that
    turns the body along the reference when it is on it (e_R = e_Ω = 0 then gives I Ω̇ = I Ω̇_d exactly). None (the
    dissertation's eq. 5.2, and references whose rates step, e.g. slewed Euler angles): no such term.
    """
    M = np.swapaxes(R_ref_WB, -1, -2) @ R_WB  # R_dᵀ R; its transpose RᵀR_d maps Ω_d into the current body frame
    # RᵀR_d Ω_d = Rᵀ (R_d Ω_d): with one reference row for a batch, R_d Ω_d is computed once.
    w_ref_W = (R_ref_WB @ w_ref_B_rad_s[..., None])[..., 0]
    # The matrix products above are NumPy's (BLAS rounds with FMAs); the rest is one compiled call
    # (kernels.attitude_law_rows): ~20 NumPy calls on (n, 3) arrays cost ~30 µs a tick at n = 1.
    batch = _batch_shape(np.shape(M)[:-2], np.shape(R_WB)[:-2], np.shape(w_WB_B_rad_s)[:-1],
                         np.shape(w_ref_W)[:-1], np.shape(integral_rad_s)[:-1])
    if not gains.filters_rate:
        mode, weight, filtered = 0, gains.rate_filter_s, _NO_ROWS
    elif rate_filtered_rad_s is None:
        mode, weight, filtered = 1, gains.rate_filter_weight(dt_s), _NO_ROWS
    else:
        mode, weight, filtered = 2, gains.rate_filter_weight(dt_s), _rows(batch, rate_filtered_rad_s, (3,))
    u_tau, integral, e_w = attitude_law_rows(
        _rows(batch, M, (3, 3)), _rows(batch, R_WB, (3, 3)), _rows(batch, w_WB_B_rad_s, (3,)),
        _rows(batch, w_ref_W, (3,)), _rows(batch, integral_rad_s, (3,)), gains.kp, gains.ki, gains.kd,
        gains.integral_state_limit, weight, filtered, mode, model.inertia_B_kg_m2, model.com_skew_T,
        -model.gravity_m_s2 * model.mass_kg, float(dt_s))
    u_tau, integral, e_w = u_tau.reshape(*batch, 3), integral.reshape(*batch, 3), e_w.reshape(*batch, 3)
    if dw_ref_B_rad_s2 is not None:
        # RᵀR_d Ω̇_d − Ω × RᵀR_d Ω_d: the reference's acceleration seen in the body frame (Lee et al. 2010, eq. 11).
        dw_ref_W = (R_ref_WB @ np.asarray(dw_ref_B_rad_s2, dtype=float)[..., None])[..., 0]
        w_ref_here = np.einsum("...j,...ji->...i", w_ref_W, R_WB)
        a_B = np.einsum("...j,...ji->...i", dw_ref_W, R_WB) - np.cross(w_WB_B_rad_s, w_ref_here)
        u_tau = u_tau + np.einsum("...j,ij->...i", a_B, model.inertia_B_kg_m2)
    return u_tau, integral, e_w
