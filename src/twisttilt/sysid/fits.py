"""Fits of the section 4.2 experiments, with standard errors, goodness of fit and outlier rejection.

Each ``fit_*`` function reads one bench file (formats in :mod:`twisttilt.sysid.formats`) and returns
:class:`~twisttilt.sysid.result.FittedParameter` values named by their vehicle-file key. The regression is
robust: a soft-L1 least-squares pass finds the bulk of the data, points further than ``REJECT_SIGMA``
robust standard deviations (1.4826·MAD) are rejected as outliers, and an ordinary least-squares refit of the
inliers gives the value and its standard error from the residual variance, s²(XᵀX)⁻¹ (or s²(JᵀJ)⁻¹ for a
nonlinear model). A fit whose data cannot determine a parameter (collinear regressors, relative standard
error above ``MAX_RELATIVE_STDERR``) raises :class:`~twisttilt.sysid.result.IllConditionedFit`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from twisttilt.models.actuators import bldc_steady_speed, propeller_speed_derivative
from twisttilt.sysid.formats import DRAG, ENCODER, ESC, GEARMOTOR, INDUCTANCE, THRUST
from twisttilt.sysid.result import BenchDataError, FittedParameter, IllConditionedFit
from twisttilt.vehicle.params import PropellerMotor

REJECT_SIGMA = 4.0
"""Points whose residual exceeds this many robust standard deviations are outliers (Gaussian: 6e-5 false)."""
MAX_RELATIVE_STDERR = 0.10
"""A parameter known to worse than 10 % (1σ) is not returned: the fit raises IllConditionedFit."""
MAX_CONDITION = 1e8
"""Condition number of the column-normalised regressor (Jacobian) above which a fit is refused."""


@dataclass(frozen=True, slots=True)
class RegressionFit:
    """Coefficients ``(p,)``, covariance ``(p, p)``, inlier mask ``(n,)``, RMSE and R² of a robust fit."""

    coef: np.ndarray
    cov: np.ndarray
    inliers: np.ndarray
    rmse: float
    r2: float

    @property
    def stderr(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))

    @property
    def n_points(self) -> int:
        return int(self.inliers.sum())

    @property
    def n_outliers(self) -> int:
        return int((~self.inliers).sum())


def _robust_sigma(r: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def _check_condition(J: np.ndarray, what: str, names: tuple[str, ...]) -> None:
    norms = np.linalg.norm(J, axis=0)
    if np.any(norms == 0):
        bad = names[int(np.flatnonzero(norms == 0)[0])]
        raise IllConditionedFit(f"{what}: the data carry no information on {bad} (its regressor is zero)")
    s = np.linalg.svd(J / norms, compute_uv=False)
    cond = s[0] / s[-1] if s[-1] > 0 else math.inf
    if cond > MAX_CONDITION:
        raise IllConditionedFit(
            f"{what}: badly conditioned (condition number {cond:.3g} > {MAX_CONDITION:.0e}); the regressors "
            f"{list(names)} are (nearly) collinear, e.g. all points at one speed"
        )


def robust_fit(
    residual: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    *,
    what: str,
    names: tuple[str, ...],
    y: np.ndarray,
    x_scale: np.ndarray | None = None,
    resolution: float = 0.0,
    groups: np.ndarray | None = None,
) -> RegressionFit:
    """Return the robust least-squares fit of ``residual(x)`` ``(n,)`` (model − data) started at ``x0``.

    Soft-L1 pass → reject |r| > REJECT_SIGMA·σ_robust → plain least squares on the inliers; the covariance is
    s²(JᵀJ)⁻¹ with s² = SSR/(n − p) at the solution (J the Jacobian of the residuals). ``y`` (the measured
    quantity) only serves R². ``resolution`` (the measurement's quantization step) floors the robust σ used for
    rejection: with coarse quantization most residuals can be exactly 0, the MAD collapses, and every point that
    is off by one step would otherwise be called an outlier. Raises IllConditionedFit when JᵀJ is near singular
    or too few inliers remain. ``groups`` ``(n,)`` labels correlated runs of residuals (e.g. one ESC step each)
    for a clustered standard error, used where it is the larger one.
    """
    x0 = np.asarray(x0, dtype=float)
    p = x0.size
    n = y.size
    if n <= p + 1:
        raise IllConditionedFit(f"{what}: {n} points cannot determine {p} parameters {list(names)} with a residual")
    xs = "jac" if x_scale is None else x_scale
    r0 = residual(x0)
    f_scale = max(_robust_sigma(r0), 1e-12 * max(float(np.max(np.abs(y))), 1e-300))
    first = least_squares(residual, x0, loss="soft_l1", f_scale=f_scale, x_scale=xs, method="trf")
    r = first.fun
    sigma = max(_robust_sigma(r), resolution)
    inliers = np.abs(r - np.median(r)) <= REJECT_SIGMA * sigma if sigma > 0 else np.ones(n, dtype=bool)
    if inliers.sum() <= p + 1:
        raise IllConditionedFit(f"{what}: only {int(inliers.sum())} inliers for {p} parameters {list(names)}")

    def res_in(x: np.ndarray) -> np.ndarray:
        return residual(x)[inliers]

    final = least_squares(res_in, first.x, x_scale=xs, method="trf")
    J = final.jac
    _check_condition(J, what, names)
    dof = int(inliers.sum()) - p
    ssr = float(final.fun @ final.fun)
    s2 = ssr / dof
    try:
        bread = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        raise IllConditionedFit(f"{what}: singular normal matrix for {list(names)}") from None
    cov = s2 * bread
    if groups is not None:
        # Residuals within one group (one ESC step) are correlated by model error and slow noise; the clustered
        # sandwich (JᵀJ)⁻¹ Σ_g (J_gᵀ r_g)(J_gᵀ r_g)ᵀ (JᵀJ)⁻¹ counts groups, not samples, as independent. The larger
        # of the two standard errors is kept, so the clustering can only widen the interval.
        g = np.asarray(groups)[inliers]
        labels = np.unique(g)
        if labels.size > p:
            meat = np.zeros((p, p))
            for lab in labels:
                sg = J[g == lab].T @ final.fun[g == lab]
                meat += np.outer(sg, sg)
            cl = bread @ meat @ bread * labels.size / (labels.size - 1)
            scale = np.sqrt(np.maximum(np.diag(cl), np.diag(cov)) / np.diag(cov))
            cov = cov * np.outer(scale, scale)
    yi = y[inliers]
    sst = float(((yi - yi.mean()) ** 2).sum())
    r2 = 1.0 - ssr / sst if sst > 0 else 0.0
    return RegressionFit(coef=final.x, cov=cov, inliers=inliers, rmse=math.sqrt(ssr / inliers.sum()), r2=r2)


def linear_fit(
    X: np.ndarray, y: np.ndarray, *, what: str, names: tuple[str, ...], resolution: float = 0.0
) -> RegressionFit:
    """Return the robust fit of y ≈ X·c for ``X`` ``(n, p)`` (see :func:`robust_fit`), started at OLS."""
    X = np.asarray(X, dtype=float)
    y = np.asarray(y, dtype=float)
    if X.shape[0] <= X.shape[1] + 1:
        raise IllConditionedFit(f"{what}: {X.shape[0]} points cannot determine {list(names)} with a residual")
    _check_condition(X, what, names)
    c0, *_ = np.linalg.lstsq(X, y, rcond=None)
    scale = np.where(c0 != 0, np.abs(c0), 1.0)
    return robust_fit(lambda c: X @ c - y, c0, what=what, names=names, y=y, x_scale=scale, resolution=resolution)


def _param(
    name: str,
    value: float,
    stderr: float,
    unit: str,
    path: Path,
    fit: RegressionFit | None,
    *,
    n: int = 0,
    rmse: float = 0.0,
    r2: float | None = None,
    note: str = "",
    check: bool = True,
) -> FittedParameter:
    """Return a FittedParameter, refusing (IllConditionedFit) one whose relative stderr is too large."""
    if fit is not None:
        n, rmse, r2 = fit.n_points, fit.rmse, fit.r2
        if fit.n_outliers:
            note = (note + "; " if note else "") + f"{fit.n_outliers} outlier(s) rejected"
    if not (math.isfinite(value) and math.isfinite(stderr)):
        raise IllConditionedFit(f"{path.name}: {name} came out as {value} ± {stderr}")
    if check and (value == 0 or stderr / abs(value) > MAX_RELATIVE_STDERR):
        raise IllConditionedFit(
            f"{path.name}: {name} = {value:.4g} ± {stderr:.2g} {unit} is not determined by the data "
            f"(relative standard error above {MAX_RELATIVE_STDERR:.0%}); add points over a wider range"
        )
    return FittedParameter(
        name=name,
        value=float(value),
        stderr=float(stderr),
        unit=unit,
        source_file=path.name,
        n_points=int(n),
        rmse=float(rmse),
        r2=r2,
        note=note,
    )


def _spread_check(x: np.ndarray, path: Path, column: str, what: str, *, min_distinct: int = 3) -> None:
    distinct = np.unique(np.round(x, 9)).size
    if distinct < min_distinct:
        raise IllConditionedFit(
            f"{path.name}: {what} needs {column} at ≥ {min_distinct} distinct values, the file has {distinct}"
        )


# ------------------------------------------------------------------------------------------------------------
# High level (section 4.2.1)
# ------------------------------------------------------------------------------------------------------------


def fit_thrust(path: str | Path, *, arm_type: str) -> list[FittedParameter]:
    """Return [C_p] in N·s² from the fulcrum (Fig. 4.2): F = C_p ω² + F_0 (eq. 4.1, with a tare intercept).

    F = scale·g·lever_arm_scale / lever_arm_propeller (moment balance about the fulcrum).
    """
    path = Path(path)
    t = THRUST.read(path)
    w = t.columns["omega"]
    g, ls, lp = t.constants["gravity"], t.constants["lever_arm_scale"], t.constants["lever_arm_propeller"]
    for name, v in (("gravity", g), ("lever_arm_scale", ls), ("lever_arm_propeller", lp)):
        if v <= 0:
            raise BenchDataError(path, f"constant {name} = {v} must be > 0", line=t.constant_lines[name])
    force = t.columns["scale"] * g * ls / lp
    _spread_check(w, path, "omega", "the thrust fit")
    fit = linear_fit(np.column_stack([w**2, np.ones_like(w)]), force, what=path.name, names=("C_p", "tare"))
    return [
        _param(
            f"arm_types.{arm_type}.rotor.thrust_coefficient_N_s2",
            fit.coef[0],
            fit.stderr[0],
            "N*s^2",
            path,
            fit,
            note=f"tare {fit.coef[1]:.3g} N",
        )
    ]


def fit_drag(path: str | Path, *, arm_type: str) -> list[FittedParameter]:
    """Return [C_τ] in N·m·s² from the α-motor current (eq. 4.17–4.19): K (I − I_bias) = C_τ ω² over all speeds.

    The bias current (propeller off) carries the gravity moment M L g of eq. 4.18 (= −K I_bias); the slope of
    the moment balance through the origin over every speed is eq. 4.19's k_r. Joint friction is ignored, as
    in the dissertation.
    """
    path = Path(path)
    t = DRAG.read(path)
    w = t.columns["omega"]
    K = t.constants["motor_constant"]
    if K <= 0:
        raise BenchDataError(
            path, f"constant motor_constant = {K} must be > 0", line=t.constant_lines["motor_constant"]
        )
    torque = K * (t.columns["current"] - t.constants["bias_current"])
    _spread_check(w[w > 0], path, "omega", "the drag fit", min_distinct=2)
    fit = linear_fit((w**2)[:, None], torque, what=path.name, names=("C_tau",))
    return [
        _param(f"arm_types.{arm_type}.rotor.drag_coefficient_N_m_s2", fit.coef[0], fit.stderr[0], "N*m*s^2", path, fit)
    ]


# ------------------------------------------------------------------------------------------------------------
# Low level (section 4.2.2)
# ------------------------------------------------------------------------------------------------------------


def fit_gearmotor(path: str | Path, *, motor: str) -> list[FittedParameter]:
    """Return [k_t] in N·m/A (= k_e in V·s/rad) from steady unloaded speeds: slope N k_e of V against ω.

    With a ``current`` column the resistive drop is removed, V − R i = N k_e ω (exact for the model of
    eq. 4.10–4.14, whatever the friction); without it V = N k_e ω + c·sgn ω, whose slope also holds the
    viscous friction R b/(N k_t) (a bias of order b_out / (N² k_t²/R), noted in the provenance).
    """
    path = Path(path)
    t = GEARMOTOR.read(path)
    w, v = t.columns["omega"], t.columns["voltage"]
    N = t.constants["gear_ratio"]
    if N <= 0:
        raise BenchDataError(path, f"constant gear_ratio = {N} must be > 0", line=t.constant_lines["gear_ratio"])
    _spread_check(w, path, "omega", "the motor-constant fit")
    if "current" in t.columns:
        y = v - t.constants["resistance"] * t.columns["current"]
        fit = linear_fit(w[:, None], y, what=path.name, names=("N k_e",))
        note = "V − R·i against ω"
    else:
        fit = linear_fit(np.column_stack([w, np.sign(w)]), v, what=path.name, names=("N k_e", "friction volts"))
        note = "V against ω without current: slope includes viscous friction"
    return [
        _param(
            f"motors.{motor}.torque_constant_N_m_A", fit.coef[0] / N, fit.stderr[0] / N, "N*m/A", path, fit, note=note
        )
    ]


def first_order_response(u: np.ndarray, *, dt_s: float, tau_s: float, gain: float, y0: float) -> np.ndarray:
    """Return y ``(n,)`` of τ ẏ = gain·u − y sampled exactly with u held between samples (ZOH), y[0] = y0."""
    a = math.exp(-dt_s / tau_s)
    zi = np.array([a * y0])
    y_next, _ = lfilter([0.0, (1.0 - a) * gain], [1.0, -a], u, zi=zi)
    y = y_next.copy()
    y[0] = y0
    return y


def fit_inductance(path: str | Path, *, motor: str) -> list[FittedParameter]:
    """Return [L] in H from the square-wave response (Fig. 4.4): L = τ (R1 + R_m) (eq. 4.20, → eq. 4.23 as R_m→0).

    The voltage across R1 obeys τ V̇1 = R1/(R1 + R_m) V_in − V1 (eq. 4.20), fitted (τ, gain, offset) to the
    whole record by simulating it exactly on the sample grid; uniform sampling is required.
    """
    path = Path(path)
    t = INDUCTANCE.read(path)
    time, u, y = t.columns["time"], t.columns["v_in"], t.columns["v_r1"]
    dts = np.diff(time)
    dt = float(np.median(dts))
    uneven = np.flatnonzero(np.abs(dts - dt) > 0.01 * dt)
    if uneven.size:
        k = int(uneven[0])  # the first sample that does not follow its predecessor by the common spacing
        raise BenchDataError(
            path,
            f"sample spacing {dts[k]:.3g} s differs from {dt:.3g} s; expected uniform sampling",
            line=int(t.lines[k + 1]),
            column="time",
        )
    r1, rm = t.constants["r1"], t.constants["motor_resistance"]
    if r1 <= 0 or rm < 0:
        raise BenchDataError(path, "constants r1 must be > 0 and motor_resistance ≥ 0", line=t.constant_lines["r1"])
    if np.ptp(u) <= 0:
        raise IllConditionedFit(f"{path.name}: v_in never changes; the inductance needs a square wave")
    n_edges = int(np.count_nonzero(np.abs(np.diff(u)) > 0.5 * np.ptp(u)))
    if n_edges < 1:
        raise IllConditionedFit(f"{path.name}: no edge in v_in; the inductance needs a square wave")
    gain0 = r1 / (r1 + rm)
    # Starting τ: the 63 % point after the first edge (eq. 4.22's reading of the scope).
    e = int(np.flatnonzero(np.abs(np.diff(u)) > 0.5 * np.ptp(u))[0]) + 1
    target = y[e - 1] + 0.632 * (gain0 * u[e] - y[e - 1])
    after = np.flatnonzero((y[e:] - target) * np.sign(u[e] - u[e - 1]) >= 0)
    tau0 = max(float(after[0]) * dt if after.size else 10 * dt, dt)

    def model(x: np.ndarray) -> np.ndarray:
        tau = math.exp(x[0])
        return first_order_response(u, dt_s=dt, tau_s=tau, gain=x[1], y0=y[0]) + x[2]

    fit = robust_fit(
        lambda x: model(x) - y,
        np.array([math.log(tau0), gain0, 0.0]),
        what=path.name,
        names=("log tau", "gain", "offset"),
        y=y,
        x_scale=np.array([1.0, 0.1, 0.1]),
    )
    tau = math.exp(fit.coef[0])
    if tau < 0.5 * dt:
        raise IllConditionedFit(f"{path.name}: time constant {tau:.3g} s is below the sample spacing {dt:.3g} s")
    L = tau * (r1 + rm)
    return [
        _param(
            f"motors.{motor}.inductance_H",
            L,
            L * fit.stderr[0],
            "H",
            path,
            fit,
            note=f"τ = {tau:.4g} s, R1 = {r1:g} Ω, R_m = {rm:g} Ω",
        )
    ]


def fit_encoder(path: str | Path, *, motor: str) -> list[FittedParameter]:
    """Return [counts per revolution] (a whole number): slope of counts against turns through the origin."""
    path = Path(path)
    t = ENCODER.read(path)
    turns, counts = t.columns["turns"], t.columns["counts"]
    if np.all(turns == 0):
        raise IllConditionedFit(f"{path.name}: every row has 0 turns; counts per revolution need turns ≠ 0")
    # Counts are whole numbers: one count is the resolution below which residuals cannot be judged.
    fit = linear_fit(turns[:, None], counts, what=path.name, names=("counts/rev",), resolution=1.0)
    cpr = float(np.round(fit.coef[0]))
    if fit.stderr[0] > 0.5 or cpr < 1:
        raise IllConditionedFit(
            f"{path.name}: counts per revolution {fit.coef[0]:.2f} ± {fit.stderr[0]:.2f} is not determined to one "
            "count; turn the shaft more revolutions"
        )
    return [
        _param(
            f"motors.{motor}.encoder_counts_per_rev",
            cpr,
            float(fit.stderr[0]),
            "count/rev",
            path,
            fit,
            r2=None,
            note=f"slope {fit.coef[0]:.2f}, rounded",
        )
    ]


# ------------------------------------------------------------------------------------------------------------
# ESC + brushless motor (section 4.3.1, Fig. 4.6)
# ------------------------------------------------------------------------------------------------------------

SETTLE_FRACTION = 0.4
"""The last 40 % of each duty hold is taken as the steady plateau of the PWM→speed map."""


@dataclass(frozen=True, slots=True)
class EscRecord:
    """One ESC step file: time ``(n,)`` s, duty ``(n,)``, speed ``(n,)`` rad/s, supply V, step sample indices."""

    path: Path
    time_s: np.ndarray
    duty: np.ndarray
    omega_rad_s: np.ndarray
    supply_V: float
    steps: np.ndarray  # indices where a new duty hold starts (0 first)
    lines: np.ndarray

    @classmethod
    def read(cls, path: str | Path) -> EscRecord:
        path = Path(path)
        t = ESC.read(path)
        duty = t.columns["duty"]
        bad = np.flatnonzero((duty < 0) | (duty > 1))
        if bad.size:
            raise BenchDataError(path, f"duty {duty[bad[0]]} outside [0, 1]", line=int(t.lines[bad[0]]), column="duty")
        vs = t.constants["supply"]
        if vs <= 0:
            raise BenchDataError(path, f"constant supply = {vs} must be > 0", line=t.constant_lines["supply"])
        steps = np.concatenate([[0], np.flatnonzero(np.diff(duty) != 0) + 1])
        return cls(path, t.columns["time"], duty, t.columns["omega"], vs, steps, t.lines)

    def holds(self) -> list[tuple[int, int]]:
        """Return the [start, stop) sample ranges of the duty holds."""
        ends = np.concatenate([self.steps[1:], [len(self.duty)]])
        return [(int(a), int(b)) for a, b in zip(self.steps, ends, strict=True)]


@dataclass(frozen=True, slots=True)
class Plateau:
    """Steady speed of one duty hold: motor volts, mean speed (rad/s), its standard error, and the file.

    ``settled`` is False where the speed still drifts over the plateau window (a coast-down that outlasts its
    hold): such a hold is no point of the PWM→speed map and no starting speed of the next step.
    """

    supply_V: float
    duty: float
    motor_V: float
    omega_rad_s: float
    stderr_rad_s: float
    path: Path
    hold: tuple[int, int]
    settled: bool


def esc_plateaus(records: list[EscRecord], *, min_samples: int = 8) -> list[list[Plateau]]:
    """Return per record the plateau of every hold: robust mean of its last SETTLE_FRACTION, and whether it settled.

    A hold has settled when the drift of a straight line through its plateau window, |slope|·duration, stays
    within 6 standard errors of that drift (σ√12/√n, σ robust, n samples): more than noise alone gives, far less
    than a coast-down that outlasts its hold.
    """
    out = []
    for rec in records:
        row = []
        for a, b in rec.holds():
            s = a + math.ceil((1 - SETTLE_FRACTION) * (b - a))
            w, t = rec.omega_rad_s[s:b], rec.time_s[s:b]
            if w.size < min_samples:
                mean = float(np.median(rec.omega_rad_s[a:b]))
                row.append(
                    Plateau(
                        rec.supply_V,
                        float(rec.duty[a]),
                        float(rec.duty[a] * rec.supply_V),
                        mean,
                        math.inf,
                        rec.path,
                        (a, b),
                        False,
                    )
                )
                continue
            sig = _robust_sigma(w)
            keep = np.abs(w - np.median(w)) <= REJECT_SIGMA * sig if sig > 0 else np.ones(w.size, bool)
            w, t = w[keep], t[keep]
            se = float(np.std(w, ddof=1) / math.sqrt(w.size)) if w.size > 1 else 0.0
            slope = np.polyfit(t - t.mean(), w, 1)[0] if np.ptp(t) > 0 else 0.0
            drift = abs(slope) * float(np.ptp(t))
            settled = drift <= 6.0 * max(sig, 1e-3) / math.sqrt(w.size) * math.sqrt(12.0)
            row.append(
                Plateau(
                    rec.supply_V,
                    float(rec.duty[a]),
                    float(rec.duty[a] * rec.supply_V),
                    float(w.mean()),
                    se,
                    rec.path,
                    (a, b),
                    bool(settled),
                )
            )
        out.append(row)
    return out


def simulate_esc(
    duty: np.ndarray,
    time_s: np.ndarray,
    *,
    supply_V: np.ndarray,
    motor: PropellerMotor,
    drag_coefficient: float,
    inertia_kg_m2: float,
    omega0_rad_s: np.ndarray,
    substep_s: float = 1e-3,
) -> np.ndarray:
    """Return ω ``(n, m)`` rad/s of m propellers driven by duty ``(n, m)`` (held between samples) at supply ``(m,)``.

    RK4 of :func:`twisttilt.models.actuators.propeller_speed_derivative` (the simulator's ESC/BLDC physics) with at
    most ``substep_s`` steps; ω is clipped at 0 (the ESC cannot reverse). Batch = the m files at once.
    """
    duty = np.atleast_2d(np.asarray(duty, float).T).T if duty.ndim == 1 else np.asarray(duty, float)
    n, m = duty.shape
    out = np.empty((n, m))
    w = np.broadcast_to(np.asarray(omega0_rad_s, float), (m,)).copy()
    out[0] = w
    vs = np.asarray(supply_V, float)

    def f(omega: np.ndarray, volts: np.ndarray) -> np.ndarray:
        return propeller_speed_derivative(
            omega, volts, inertia_kg_m2=inertia_kg_m2, motor=motor, drag_coefficient=drag_coefficient
        )

    for k in range(n - 1):
        dt = float(time_s[k + 1] - time_s[k])
        nsub = max(1, math.ceil(dt / substep_s - 1e-9))
        h = dt / nsub
        v = duty[k] * vs
        for _ in range(nsub):
            k1 = f(w, v)
            k2 = f(np.maximum(w + 0.5 * h * k1, 0), v)
            k3 = f(np.maximum(w + 0.5 * h * k2, 0), v)
            k4 = f(np.maximum(w + h * k3, 0), v)
            w = np.maximum(w + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), 0.0)
        out[k + 1] = w
    return out


@dataclass(frozen=True, slots=True)
class EscResult:
    """ESC fit: the motor parameters, the PWM→speed map per supply and the spin-up/down time constants."""

    parameters: list[FittedParameter]
    map_rows: list[dict]  # per plateau: supply, duty, measured and fitted speed
    time_constants: list[dict]  # per supply and direction: median 63 % time, stderr, n steps
    motor: PropellerMotor
    inertia_kg_m2: float
    rmse_rad_s: float


def step_time_constants(records: list[EscRecord], *, min_change_rad_s: float = 30.0) -> list[dict]:
    """Return per supply voltage and direction the 63 % time of the duty steps (Fig. 4.6's ramp up / down).

    For each step the speed goes from the previous plateau to the new one; the time constant is the first
    time it has covered 63.2 % of that change (interpolated between samples). Median and its standard error
    (1.25·σ/√n) over the steps of one direction.
    """
    rows = []
    for rec, row in zip(records, esc_plateaus(records), strict=True):
        taus: dict[str, list[float]] = {"up": [], "down": []}
        for prev, cur in itertools.pairwise(row):
            if not (prev.settled and cur.settled):
                continue
            a, b = cur.hold
            w_prev, w_new = prev.omega_rad_s, cur.omega_rad_s
            change = w_new - w_prev
            if abs(change) < min_change_rad_s:
                continue
            target = w_prev + 0.632 * change
            seg = (rec.omega_rad_s[a:b] - target) * np.sign(change)
            hit = np.flatnonzero(seg >= 0)
            if not hit.size or hit[0] == 0:
                continue
            j = a + int(hit[0])
            w0, w1 = rec.omega_rad_s[j - 1], rec.omega_rad_s[j]
            frac = (target - w0) / (w1 - w0) if w1 != w0 else 1.0
            t_hit = rec.time_s[j - 1] + frac * (rec.time_s[j] - rec.time_s[j - 1])
            taus["up" if change > 0 else "down"].append(float(t_hit - rec.time_s[a]))
        for direction, vals in taus.items():
            if vals:
                v = np.asarray(vals)
                se = 1.25 * float(np.std(v, ddof=1)) / math.sqrt(v.size) if v.size > 1 else float("nan")
                rows.append(
                    {
                        "supply_V": rec.supply_V,
                        "direction": direction,
                        "tau_63_s": float(np.median(v)),
                        "stderr_s": se,
                        "n_steps": int(v.size),
                        "file": rec.path.name,
                    }
                )
    return rows


def _with_model_time_constants(measured: list[dict], model: list[dict]) -> list[dict]:
    """Return the measured time-constant rows with ``tau_63_model_s``, the same steps in the fitted model's run."""
    by_key = {(r["file"], r["direction"]): r["tau_63_s"] for r in model}
    return [r | {"tau_63_model_s": by_key.get((r["file"], r["direction"]), float("nan"))} for r in measured]


# Heuristics of :func:`fit_esc`, named so that a reader can find (and question) each one.
ESC_MIN_MAP_SPEED_RAD_S = 20.0
"""Plateaus at or below this speed (the propeller barely turning) are no points of the PWM→speed map."""
ESC_MIN_MAP_VOLTAGES = 3
"""The map has three unknowns (k_e, R C_τ/k_t, R I_0): it needs plateaus at this many distinct motor voltages."""
ESC_EDGE_MARGIN_SIGMAS = 3.0
ESC_EDGE_MARGIN_RAD_S = 2.0
"""A sample counts as coasting (or current-limited) only while its speed is beyond the regime's edge speed by
``ESC_EDGE_MARGIN_SIGMAS`` per-sample noise σ plus ``ESC_EDGE_MARGIN_RAD_S``: near the edge the regime is unsure."""
ESC_MIN_REGIME_SAMPLES = 10
"""Fewest coasting (or current-limited) samples that the spin-down (spin-up) fit accepts."""
ESC_INERTIA_START_FACTOR = 1.4
"""The spin-down fit starts at J = this × the propeller's inertia (the motor's bell adds to it)."""
ESC_NO_LOAD_CURRENT_START_MIN_A = 0.05
"""The spin-down fit starts I_0 at the map intercept R·I_0 / R, but no lower than this."""
ESC_SLOPE_SAMPLES = 5
"""The spin-up fit starts I_max at the steepest initial slope: a line through this many samples from each step."""
ESC_MIN_STEP_SAMPLES = 8
"""An upward step shorter than this many samples gives no starting slope."""
ESC_LIMIT_ITERATIONS = 4
ESC_LIMIT_RTOL = 1e-3
"""The current-limited samples are re-selected with each new I_max, at most ``ESC_LIMIT_ITERATIONS`` times,
until I_max changes by less than ``ESC_LIMIT_RTOL`` (relative)."""
ESC_SIMULATION_SUBSTEP_S = 2.5e-3
"""RK4 substep of the whole-record simulation: 2 per 5 ms sample resolve the 20 ms electrical lag."""


@dataclass(frozen=True, slots=True)
class _SpeedMap:
    """Step 1 of :func:`fit_esc`: the PWM→speed map fit and the motor constants it gives (SI)."""

    fit: RegressionFit
    k_e: float  # V·s/rad (= k_t in N·m/A)
    r_cd_over_kt: float  # R C_τ / k_t, V·s²/rad²
    r_i0: float  # R I_0, V (the map's intercept)
    kv_rpm_V: float
    resistance_ohm: float
    rel_resistance: float  # relative 1σ of R: the map's k_e and ω² terms and drag.csv's C_τ


@dataclass(frozen=True, slots=True)
class _Step:
    """One duty hold after a settled one: its record, sample range [start, stop), speed before it, motor volts."""

    record: EscRecord
    start: int
    stop: int
    omega_before_rad_s: float
    motor_V: float


def _speed_map(plats: list[Plateau], label: str, *, drag_coefficient: float, drag_stderr: float) -> _SpeedMap:
    """Fit duty·V_s = k_e ω + (R C_τ/k_t) ω² + R I_0 over the plateaus (linear in the three coefficients)."""
    if len({round(p.motor_V, 6) for p in plats}) < ESC_MIN_MAP_VOLTAGES:
        raise IllConditionedFit(
            f"{label}: the PWM→speed map needs plateaus at ≥ {ESC_MIN_MAP_VOLTAGES} distinct motor voltages")
    w = np.array([p.omega_rad_s for p in plats])
    V = np.array([p.motor_V for p in plats])
    mfit = linear_fit(
        np.column_stack([w, w**2, np.ones_like(w)]),
        V,
        what=f"{label} (PWM→speed map)",
        names=("k_e", "R C_tau / k_t", "R I_0"),
    )
    ke, b2, c = mfit.coef
    se_ke, se_b2, _ = mfit.stderr
    if ke <= 0 or b2 <= 0:
        raise IllConditionedFit(f"{label}: PWM→speed map gives k_e = {ke:.3g}, R C_τ/k_t = {b2:.3g}; both must be > 0")
    return _SpeedMap(
        fit=mfit, k_e=ke, r_cd_over_kt=b2, r_i0=c, kv_rpm_V=60.0 / (2 * math.pi * ke),
        resistance_ohm=b2 * ke / drag_coefficient,
        rel_resistance=math.hypot(se_b2 / b2, drag_stderr / drag_coefficient, se_ke / ke),
    )


def _edge_margin(plats: list[Plateau]) -> float:
    """Return the margin (rad/s) beyond a regime's edge speed: from the median per-sample noise of the plateaus."""
    noise = float(np.median([p.stderr_rad_s * math.sqrt(SETTLE_FRACTION * (p.hold[1] - p.hold[0])) for p in plats]))
    return ESC_EDGE_MARGIN_SIGMAS * noise + ESC_EDGE_MARGIN_RAD_S


def _steps(records: list[EscRecord], per_record: list[list[Plateau]]) -> list[_Step]:
    """Return every duty hold that follows a settled one (its starting speed is known)."""
    steps = []
    for rec, row in zip(records, per_record, strict=True):
        for prev, cur in itertools.pairwise(row):
            if prev.settled:
                a, b = cur.hold
                steps.append(_Step(rec, a, b, prev.omega_rad_s, cur.motor_V))
    return steps


def _concatenated(segments_t: list, segments_w0: list, segments_w: list) -> tuple[np.ndarray, ...]:
    """Return (t, ω0, ω, group) ``(n,)`` each: the samples of every segment end to end, group = segment index."""
    groups = [np.full(x.size, k) for k, x in enumerate(segments_t)]
    return tuple(np.concatenate(x) if x else np.zeros(0) for x in (segments_t, segments_w0, segments_w, groups))


def _coasting_samples(steps: list[_Step], *, k_e: float, margin: float) -> tuple[np.ndarray, ...]:
    """Return (t since the step, ω before it, ω, step index) of the samples where the ESC current is 0: after a
    downward step, while k_e ω > V (by ``margin``)."""
    ct, cw0, cw = [], [], []
    for s in steps:
        if s.omega_before_rad_s <= s.motor_V / k_e + margin:
            continue
        rec, a, b = s.record, s.start, s.stop
        ww = rec.omega_rad_s[a + 1 : b]
        below = np.flatnonzero(ww < s.motor_V / k_e + margin)
        stop = int(below[0]) if below.size else ww.size
        ct.append(rec.time_s[a + 1 : a + 1 + stop] - rec.time_s[a])
        cw.append(ww[:stop])
        cw0.append(np.full(stop, s.omega_before_rad_s))
    return _concatenated(ct, cw0, cw)


def _current_limited_samples(steps: list[_Step], i_max: float, *, k_e: float, resistance_ohm: float,
                             margin: float) -> tuple[np.ndarray, ...]:
    """Return (t since the step, ω before it, ω, step index) of the samples where the ESC limits the current:
    after an upward step, while (V − k_e ω)/R > I_max (by ``margin``)."""
    lt, lw0, lw = [], [], []
    for s in steps:
        edge = (s.motor_V - resistance_ohm * i_max) / k_e - margin
        if s.omega_before_rad_s >= edge:
            continue
        rec, a, b = s.record, s.start, s.stop
        ww = rec.omega_rad_s[a + 1 : b]
        above = np.flatnonzero(ww > edge)
        stop = int(above[0]) if above.size else ww.size
        lt.append(rec.time_s[a + 1 : a + 1 + stop] - rec.time_s[a])
        lw.append(ww[:stop])
        lw0.append(np.full(stop, s.omega_before_rad_s))
    return _concatenated(lt, lw0, lw)


def _coast_speed(x: np.ndarray, t_s: np.ndarray, omega0_rad_s: np.ndarray, *, k_t: float, drag_coefficient: float):
    """ω ``(n,)`` of J ω̇ = −C_τ ω² − k_t I_0 from ω0, x = (log J, I_0): ω = s tan(atan(ω0/s) − √(k_t I_0 C_τ) t / J),
    s = √(k_t I_0/C_τ)."""
    C = drag_coefficient
    J, i0 = math.exp(x[0]), max(x[1], 1e-9)
    s = math.sqrt(k_t * i0 / C)
    phase = np.clip(np.arctan(omega0_rad_s / s) - math.sqrt(k_t * i0 * C) * t_s / J, 1e-9, math.pi / 2 - 1e-9)
    return s * np.tan(phase)


def _spin_up_speed(x: np.ndarray, t_s: np.ndarray, omega0_rad_s: np.ndarray, *, k_t: float, no_load_current_A: float,
                   drag_coefficient: float, inertia_kg_m2: float) -> np.ndarray:
    """ω ``(n,)`` of J ω̇ = k_t (I_max − I_0) − C_τ ω² from ω0, x = (I_max,): ω = s tanh(atanh(ω0/s) + √(A C_τ) t / J),
    A = k_t (I_max − I_0), s = √(A/C_τ)."""
    C = drag_coefficient
    A = k_t * max(x[0] - no_load_current_A, 1e-9)
    s = math.sqrt(A / C)
    return s * np.tanh(np.arctanh(np.clip(omega0_rad_s / s, 0.0, 1 - 1e-12)) + math.sqrt(A * C) * t_s / inertia_kg_m2)


def _fit_spin_down(steps: list[_Step], label: str, speed_map: _SpeedMap, *, margin: float, drag_coefficient: float,
                   propeller_inertia_kg_m2: float) -> RegressionFit:
    """Step 2: fit (log J, I_0) to every coasting sample (closed form, :func:`_coast_speed`)."""
    t_c, w0_c, w_c, g_c = _coasting_samples(steps, k_e=speed_map.k_e, margin=margin)
    if t_c.size < ESC_MIN_REGIME_SAMPLES:
        raise IllConditionedFit(f"{label}: fewer than {ESC_MIN_REGIME_SAMPLES} coasting samples; the spin inertia "
                                "needs downward duty steps")
    i0_start = max(speed_map.r_i0 / speed_map.resistance_ohm, ESC_NO_LOAD_CURRENT_START_MIN_A)
    return robust_fit(
        lambda x: _coast_speed(x, t_c, w0_c, k_t=speed_map.k_e, drag_coefficient=drag_coefficient) - w_c,
        np.array([math.log(ESC_INERTIA_START_FACTOR * propeller_inertia_kg_m2), i0_start]),
        what=f"{label} (spin-down)",
        names=("log J", "I_0"),
        y=w_c,
        x_scale=np.array([0.1, 0.1]),
        groups=g_c,
    )


def _initial_current_limit(steps: list[_Step], label: str, *, margin: float, k_t: float, drag_coefficient: float,
                           inertia_kg_m2: float, no_load_current_A: float) -> float:
    """Return the starting I_max (A): the steepest initial slope of the upward steps whose plateau lies clearly
    (``margin``) above the speed before them, through J ω̇ = k_t (I_max − I_0) − C_τ ω²."""
    n = ESC_SLOPE_SAMPLES
    first = []
    for s in steps:
        rec, a, b, w_prev = s.record, s.start, s.stop, s.omega_before_rad_s
        if b - a < ESC_MIN_STEP_SAMPLES or np.median(rec.omega_rad_s[b - (b - a) // 3 : b]) < w_prev + margin:
            continue
        slope = np.polyfit(rec.time_s[a : a + n] - rec.time_s[a], np.r_[w_prev, rec.omega_rad_s[a + 1 : a + n]], 1)[0]
        first.append((inertia_kg_m2 * slope + drag_coefficient * w_prev**2) / k_t + no_load_current_A)
    if not first:
        raise IllConditionedFit(f"{label}: no upward duty step; the ESC current limit needs spin-up steps")
    return float(np.max(first))


def _fit_spin_up(steps: list[_Step], label: str, speed_map: _SpeedMap, *, margin: float, drag_coefficient: float,
                 inertia_kg_m2: float, no_load_current_A: float) -> RegressionFit:
    """Step 3: fit I_max to the current-limited samples (closed form, :func:`_spin_up_speed`), re-selecting
    them with each new I_max until it settles."""
    shape = {"k_t": speed_map.k_e, "no_load_current_A": no_load_current_A, "drag_coefficient": drag_coefficient,
             "inertia_kg_m2": inertia_kg_m2}
    i_max = _initial_current_limit(steps, label, margin=margin, k_t=speed_map.k_e, drag_coefficient=drag_coefficient,
                                   inertia_kg_m2=inertia_kg_m2, no_load_current_A=no_load_current_A)
    lfit = None
    for _ in range(ESC_LIMIT_ITERATIONS):
        t_l, w0_l, w_l, g_l = _current_limited_samples(steps, i_max, k_e=speed_map.k_e,
                                                       resistance_ohm=speed_map.resistance_ohm, margin=margin)
        if t_l.size < ESC_MIN_REGIME_SAMPLES:
            raise IllConditionedFit(
                f"{label}: no spin-up reaches the ESC current limit (fewer than {ESC_MIN_REGIME_SAMPLES} "
                "current-limited samples); use larger upward duty steps"
            )
        lfit = robust_fit(
            lambda x, t=t_l, w0=w0_l, w=w_l: _spin_up_speed(x, t, w0, **shape) - w,
            np.array([i_max]),
            what=f"{label} (spin-up)",
            names=("I_max",),
            y=w_l,
            x_scale=np.array([1.0]),
            groups=g_l,
        )
        converged = abs(lfit.coef[0] - i_max) < ESC_LIMIT_RTOL * i_max
        i_max = float(lfit.coef[0])
        if converged:
            break
    assert lfit is not None
    return lfit


def _simulated_records(records: list[EscRecord], motor: PropellerMotor, *, drag_coefficient: float,
                       inertia_kg_m2: float) -> tuple[dict[Path, EscRecord], float]:
    """Return every record with ω replaced by the fitted model's forward simulation, and the whole-record RMSE
    (rad/s, outliers beyond ``REJECT_SIGMA`` rejected). Files on one time grid run as one batch (a column each)."""
    sq, n_all = 0.0, 0
    simulated: dict[Path, EscRecord] = {}
    groups: dict[bytes, list[EscRecord]] = {}
    for rec in records:
        groups.setdefault(rec.time_s.tobytes(), []).append(rec)
    for group in groups.values():
        sim = simulate_esc(
            np.column_stack([r.duty for r in group]),
            group[0].time_s,
            supply_V=np.array([r.supply_V for r in group]),
            motor=motor,
            drag_coefficient=drag_coefficient,
            inertia_kg_m2=inertia_kg_m2,
            omega0_rad_s=np.array([max(r.omega_rad_s[0], 0.0) for r in group]),
            substep_s=ESC_SIMULATION_SUBSTEP_S,
        )
        for j, rec in enumerate(group):
            simulated[rec.path] = dataclasses.replace(rec, omega_rad_s=sim[:, j])
            r = sim[:, j] - rec.omega_rad_s
            r = r[np.abs(r - np.median(r)) <= REJECT_SIGMA * max(_robust_sigma(r), 1e-9)]
            sq += float(r @ r)
            n_all += r.size
    return simulated, math.sqrt(sq / max(n_all, 1))


def fit_esc(
    paths: list[Path], *, motor_name: str, drag_coefficient: float, drag_stderr: float, propeller_inertia_kg_m2: float
) -> EscResult:
    """Return the ESC/BLDC fit from the step files at several supply voltages (section 4.3.1, Fig. 4.6).

    1. PWM→speed map (:func:`_speed_map`): on every plateau duty·V_s = k_e ω + (R C_τ/k_t) ω² + R I_0 (the
       steady state of :func:`~twisttilt.models.actuators.bldc_steady_speed`), linear in (k_e, R C_τ/k_t, R I_0)
       over all supplies; k_e gives Kv, and with the drag coefficient (from drag.csv) the ω² term gives R.
    2. Spin-down while coasting (ESC current 0 while k_e ω > V): J ω̇ = −C_τ ω² − k_t I_0, fitted in closed
       form (tan) to every coasting sample → spin inertia J and no-load current I_0; the motor's bell inertia is
       J − the propeller's (``propeller_inertia_kg_m2``).
    3. Spin-up while current-limited ((V − k_e ω)/R > I_max): J ω̇ = k_t (I_max − I_0) − C_τ ω², closed form
       (tanh) → I_max; the limited samples are re-selected with each new I_max until it settles.
    The fitted model is then simulated over every file (the simulator's ODE) for the whole-record RMSE. The
    per-step 63 % times (:func:`step_time_constants`) are the black-box spin-up/spin-down constants. The
    heuristics (speed and sample thresholds, margins, starting points) are the ``ESC_*`` module constants.
    """
    if not paths:
        raise IllConditionedFit("ESC fit: no esc_*.csv files")
    records = [EscRecord.read(p) for p in paths]
    label = ", ".join(p.name for p in paths) if len(paths) <= 3 else f"{paths[0].name} … ({len(paths)} files)"
    per_record = esc_plateaus(records)
    plats = [p for row in per_record for p in row if p.settled and p.omega_rad_s > ESC_MIN_MAP_SPEED_RAD_S]
    speed_map = _speed_map(plats, label, drag_coefficient=drag_coefficient, drag_stderr=drag_stderr)
    margin = _edge_margin(plats)
    steps = _steps(records, per_record)

    cfit = _fit_spin_down(steps, label, speed_map, margin=margin, drag_coefficient=drag_coefficient,
                          propeller_inertia_kg_m2=propeller_inertia_kg_m2)
    # The speed records fix C_τ/J and k_t I_0/J (and k_t (I_max − I_0)/J below): J, I_0 and I_max are all
    # proportional to the C_τ of drag.csv, whose relative uncertainty therefore adds to theirs.
    rel_cd = drag_stderr / drag_coefficient
    J = math.exp(cfit.coef[0])
    se_J = J * math.hypot(cfit.stderr[0], rel_cd)
    I0 = float(cfit.coef[1])
    se_I0 = math.hypot(float(cfit.stderr[1]), I0 * rel_cd)

    lfit = _fit_spin_up(steps, label, speed_map, margin=margin, drag_coefficient=drag_coefficient, inertia_kg_m2=J,
                        no_load_current_A=I0)
    i_max = float(lfit.coef[0])
    se_imax = math.hypot(float(lfit.stderr[0]), i_max * math.hypot(cfit.stderr[0], rel_cd))

    bell = J - propeller_inertia_kg_m2
    motor = PropellerMotor(
        name=motor_name,
        kv_rpm_V=speed_map.kv_rpm_V,
        resistance_ohm=speed_map.resistance_ohm,
        no_load_current_A=I0,
        rotor_inertia_kg_m2=max(bell, 0.0),
        current_limit_A=i_max,
    )
    simulated, rmse = _simulated_records(records, motor, drag_coefficient=drag_coefficient, inertia_kg_m2=J)
    V = np.array([p.motor_V for p in plats])
    plat_fit = bldc_steady_speed(V, motor=motor, drag_coefficient=drag_coefficient)
    map_rows = [
        {
            "file": p.path.name,
            "supply_V": p.supply_V,
            "duty": p.duty,
            "omega_measured_rad_s": p.omega_rad_s,
            "omega_fitted_rad_s": float(wf),
        }
        for p, wf in zip(plats, plat_fit, strict=True)
    ]
    params = _esc_parameters(motor_name, speed_map, cfit, lfit, src=Path(label), J=J, se_J=se_J, I0=I0, se_I0=se_I0,
                             bell=bell, se_imax=se_imax, rmse=rmse, n_plateaus=len(plats),
                             propeller_inertia_kg_m2=propeller_inertia_kg_m2)
    return EscResult(
        parameters=params,
        map_rows=map_rows,
        time_constants=_with_model_time_constants(
            step_time_constants(records), step_time_constants([simulated[r.path] for r in records])
        ),
        motor=motor,
        inertia_kg_m2=J,
        rmse_rad_s=rmse,
    )


def _esc_parameters(motor_name: str, speed_map: _SpeedMap, cfit: RegressionFit, lfit: RegressionFit, *, src: Path,
                    J: float, se_J: float, I0: float, se_I0: float, bell: float, se_imax: float, rmse: float,
                    n_plateaus: int, propeller_inertia_kg_m2: float) -> list[FittedParameter]:
    """Return the five fitted motor parameters of :func:`fit_esc`, each with its fit and how it was found."""
    mfit, ke, kv, R, c = speed_map.fit, speed_map.k_e, speed_map.kv_rpm_V, speed_map.resistance_ohm, speed_map.r_i0
    se_ke = mfit.stderr[0]
    i_max = float(lfit.coef[0])
    map_note = f"PWM→speed map over {n_plateaus} plateaus, RMSE {mfit.rmse:.3g} V"
    m = f"motors.{motor_name}."
    return [
        _param(m + "kv_rpm_V", kv, kv * se_ke / ke, "rpm/V", src, mfit, note=map_note),
        _param(m + "resistance_ohm", R, R * speed_map.rel_resistance, "ohm", src, mfit,
               note=map_note + ", with C_τ from drag.csv"),
        _param(
            m + "no_load_current_A",
            I0,
            se_I0,
            "A",
            src,
            cfit,
            check=False,
            note=f"coasting spin-downs (map intercept gives R·I_0 = {c:.3g} V, i.e. {c / R:.3g} A)",
        ),
        _param(
            m + "rotor_inertia_kg_m2",
            max(bell, 0.0),
            se_J,
            "kg*m^2",
            src,
            cfit,
            check=False,
            note=f"spin inertia J = {J:.4g} kg·m² from coasting, minus the propeller's {propeller_inertia_kg_m2:.4g}",
        ),
        _param(
            m + "current_limit_A",
            i_max,
            se_imax,
            "A",
            src,
            lfit,
            note=f"current-limited spin-ups; whole-record simulation RMSE {rmse:.3g} rad/s",
        ),
    ]
