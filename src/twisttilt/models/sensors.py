"""Pose sensors of the twist-tilt vehicle and the controller's fusion of them (docs/models.md).

Hardware (dissertation §6.1, §6.3): two Crazyflie 2.1 with Lighthouse decks, mounted on connector plates
of the frame — *not* at the body origin B — stream their state over a 100 Hz radio link (and Wi-Fi) to the
MyRIO, which averages them and maps them to B assuming a rigid frame.

The suite's numbers (mounts, noise, latency, dropouts) are data with their sources, in the shipped
``vehicle/data/sensors/crazyflie-lighthouse.toml`` (:data:`SHIPPED_SUITE`).

Plant side, :func:`sensor_step` (called once per sensor tick with the TRUE state of B). Sensor ``i`` sits
at ``r_i = params.mount_B_m[i]`` in B; its frame S_i is rigidly mounted with the axes of B. It reports

- ``p_WS_m``: the position of its own point in W, ``p_WB + R_WB r_i``, plus Lighthouse position noise;
- ``q_WS_wxyz``: the attitude quaternion (w first) of its frame, ``R_WB Exp(δ)`` with δ a random rotation
  vector (std ``attitude_noise_std_rad`` per axis, expressed in S) — a small random rotation, not noise
  added to Euler angles;
- ``v_WS_m_s``: its velocity in W as the Crazyflie's onboard estimator gives it: the true velocity of the
  sensor point ``v_WB + R_WB (w × r_i)`` plus white noise;
- ``w_WS_S_rad_s``: its gyro body rate in S (= B axes): the true ``w_WB_B`` plus white noise.

Every sample is delayed by ``latency_ticks`` sensor ticks (radio + Wi-Fi) and may be missing: at random
(a lost packet, Bernoulli per sample) or in bursts (lost line of sight to the base stations, §6.3: a
Gilbert–Elliott two-state Markov chain per vehicle per sensor; in the burst state every sample is lost).
A missing sample has ``valid = False`` and repeats the sensor's last valid reading (a zero-order hold, as
the receiver keeps its last packet); ``age_ticks`` counts the ticks since that reading was fresh.

Controller side, :func:`fuse`: averages the valid sensors and maps them to B with the controller's own
copy of the mount positions (pass a :class:`SensorParams` with different mounts to model a mounting
error): ``p_B = p̄_S − R r̄``, attitude = normalised sign-aligned mean quaternion, ``w_B`` = mean gyro,
``v_B = v̄_S − R (w_B × r̄)`` (bars: weighted means over the valid sensors, which is the mean of the
per-sensor maps ``p_S,i − R r_i`` because the maps are linear in r_i). One sensor missing: the other
alone. All missing: the previous :class:`Measurement` is held and ``FuseInfo.stale_ticks`` counts up, so
the loop can declare a failure when the position has been lost for too long. The controller never sees
the truth.

Batches: every array may carry leading batch axes ``(...)`` (one vehicle = shape ``()``); the sensor axis
comes after them. Randomness comes from the ``rng`` passed in: one :class:`numpy.random.Generator` for the
whole batch (fastest), or one generator per vehicle (a sequence, flattened in C order) so that vehicle j
of a batch draws exactly what a single run with the same generator would — see :func:`spawn_generators`.
Each tick draws ``(n_sensors, 14)`` standard normals per vehicle whenever noise or dropouts are on (the
dropout and burst decisions compare normals with ``Φ⁻¹`` thresholds), so switching one of them off for an
ablation leaves the other's random stream unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtri

from twisttilt import kernels
from twisttilt.errors import InputError
from twisttilt.models.signals import Measurement
from twisttilt.rotations import QUAT_TO_MAT, mat2quat_wxyz
from twisttilt.vehicle.loader import load_pose_sensors
from twisttilt.vehicle.params import PoseSensorSuite

# Layout of one packed sample (last axis): position, quaternion, velocity, gyro, valid flag.
_P, _Q, _V, _W, _OK = slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13), kernels.SAMPLE_VALID
_SAMPLE = kernels.SAMPLE_WIDTH
# Layout of one tick's standard normals per sensor, aligned with the sample so that the additive noise is
# one multiply-add: position noise 0:3, attitude rotation vector 3:6, dropout 6, velocity noise 7:10,
# gyro noise 10:13, burst transition 13.
_DRAWS = kernels.DRAW_WIDTH
_ROTVEC, _DROP, _BURST = slice(3, 6), kernels.DRAW_DROP, kernels.DRAW_BURST


class SensorParamsError(InputError):
    """A sensor configuration is invalid."""


def _finite_nonneg(name: str, v: float) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
        raise SensorParamsError(f"{name} must be a finite number ≥ 0, got {v!r}")


def _probability(name: str, v: float) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not (0.0 <= v <= 1.0):
        raise SensorParamsError(f"{name} must be a probability in [0, 1], got {v!r}")


SHIPPED_SUITE = load_pose_sensors()
"""The shipped pose-sensor suite (``vehicle/data/sensors/crazyflie-lighthouse.toml``): the defaults of
:class:`SensorParams`, every value with its source there. The multibody plant uses its vehicle's suite
(:attr:`~twisttilt.vehicle.params.Vehicle.pose_sensors`), which for the shipped vehicle is this one."""


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Sensor mounting, noise, latency and dropouts; the defaults are :data:`SHIPPED_SUITE`'s (all *assumed*, each
    reason in its file), the switches turn them off for ablations. :meth:`from_suite` takes another suite."""

    mount_B_m: tuple[tuple[float, float, float], ...] = SHIPPED_SUITE.mount_B_m
    rate_hz: int = SHIPPED_SUITE.rate_hz  # latency is counted in these ticks
    position_noise_std_m: float = SHIPPED_SUITE.position_noise_std_m
    attitude_noise_std_rad: float = SHIPPED_SUITE.attitude_noise_std_rad
    velocity_noise_std_m_s: float = SHIPPED_SUITE.velocity_noise_std_m_s
    gyro_noise_std_rad_s: float = SHIPPED_SUITE.gyro_noise_std_rad_s
    latency_ticks: int = SHIPPED_SUITE.latency_ticks
    dropout_probability: float = SHIPPED_SUITE.dropout_probability  # independent lost packets
    burst_enter_probability: float = SHIPPED_SUITE.burst_enter_probability  # line of sight lost (§6.3) ...
    burst_leave_probability: float = SHIPPED_SUITE.burst_leave_probability  # ... and regained, per tick
    # Ablation switches: turn noise, latency and dropouts off individually.
    noise: bool = True
    latency: bool = True
    dropouts: bool = True

    _mount: np.ndarray = field(init=False, repr=False, compare=False)  # (n, 3)
    _skew_cols: np.ndarray = field(init=False, repr=False, compare=False)  # (3, 3n): w @ it = [w × r_i]
    _mount_skew: np.ndarray = field(init=False, repr=False, compare=False)  # (n, 12): [r_i, [r_i]× flat]
    _noise_scale: np.ndarray = field(init=False, repr=False, compare=False)  # (14,) std per draw column
    _z_drop: float = field(init=False, repr=False, compare=False)
    _z_enter: float = field(init=False, repr=False, compare=False)
    _z_stay: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            mount = np.array(self.mount_B_m, dtype=float)
        except (TypeError, ValueError) as e:
            raise SensorParamsError(f"mount_B_m must be a sequence of (x, y, z) in m: {e}") from None
        if mount.ndim != 2 or mount.shape[0] < 1 or mount.shape[1] != 3 or not np.all(np.isfinite(mount)):
            raise SensorParamsError(
                f"mount_B_m must hold ≥ 1 finite (x, y, z) positions in m, got {self.mount_B_m!r}"
            )
        object.__setattr__(self, "mount_B_m", tuple(tuple(float(c) for c in r) for r in mount))
        if isinstance(self.rate_hz, bool) or not isinstance(self.rate_hz, int) or self.rate_hz <= 0:
            raise SensorParamsError(f"rate_hz must be a positive integer, got {self.rate_hz!r}")
        for name in (
            "position_noise_std_m", "attitude_noise_std_rad", "velocity_noise_std_m_s", "gyro_noise_std_rad_s"
        ):
            _finite_nonneg(name, getattr(self, name))
        if isinstance(self.latency_ticks, bool) or not isinstance(self.latency_ticks, int | np.integer) \
                or self.latency_ticks < 0:
            raise SensorParamsError(
                f"latency_ticks must be an integer ≥ 0 (sensor ticks at {self.rate_hz} Hz), "
                f"got {self.latency_ticks!r}"
            )
        object.__setattr__(self, "latency_ticks", int(self.latency_ticks))
        for name in ("dropout_probability", "burst_enter_probability", "burst_leave_probability"):
            _probability(name, getattr(self, name))
        for name in ("noise", "latency", "dropouts"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise SensorParamsError(f"{name} must be a bool, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        n = mount.shape[0]
        sk = _skew_rows(mount)
        tables = {
            "_mount": mount,
            "_skew_cols": sk.reshape(n, 3, 3).transpose(1, 0, 2).reshape(3, 3 * n),
            "_mount_skew": np.concatenate([mount, sk], -1),
            "_noise_scale": np.array(
                [self.position_noise_std_m] * 3 + [self.attitude_noise_std_rad] * 3 + [0.0]
                + [self.velocity_noise_std_m_s] * 3 + [self.gyro_noise_std_rad_s] * 3 + [0.0]
            ) * (1.0 if self.noise else 0.0),
        }
        for name, arr in tables.items():
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        # u < p  ⇔  z < Φ⁻¹(p) for z ~ N(0, 1); Φ⁻¹(0) = −∞ and Φ⁻¹(1) = +∞ make 0 and 1 exact.
        object.__setattr__(self, "_z_drop", float(ndtri(self.dropout_probability)))
        object.__setattr__(self, "_z_enter", float(ndtri(self.burst_enter_probability)))
        # stay in the burst with probability 1 − p_leave: z < −Φ⁻¹(p_leave) (exact also for tiny p_leave)
        object.__setattr__(self, "_z_stay", float(-ndtri(self.burst_leave_probability)))

    @classmethod
    def from_suite(cls, suite: PoseSensorSuite, **overrides) -> SensorParams:
        """Return the parameters of a pose-sensor suite (e.g. :func:`~twisttilt.vehicle.load_pose_sensors` of a
        file), with ``overrides`` (the switches, or any field) on top."""
        values = {f: getattr(suite, f) for f in (
            "mount_B_m", "rate_hz", "position_noise_std_m", "attitude_noise_std_rad", "velocity_noise_std_m_s",
            "gyro_noise_std_rad_s", "latency_ticks", "dropout_probability", "burst_enter_probability",
            "burst_leave_probability")}
        return cls(**{**values, **overrides})

    @classmethod
    def ideal(cls, **overrides) -> SensorParams:
        """Return perfect sensors: no noise, no latency, no dropouts (mounts and values as given)."""
        return cls(**{"noise": False, "latency": False, "dropouts": False, **overrides})

    @property
    def n_sensors(self) -> int:
        return len(self.mount_B_m)

    @property
    def delay_ticks(self) -> int:
        """Return the latency in effect (0 when the latency switch is off)."""
        return self.latency_ticks if self.latency else 0

    @property
    def delay_s(self) -> float:
        return self.delay_ticks / self.rate_hz

    @property
    def random(self) -> bool:
        """Return whether a tick needs random numbers (noise or dropouts on)."""
        return self.noise or self.dropouts

    @property
    def burst_fraction(self) -> float:
        """Return the stationary fraction of ticks a sensor spends in a burst, p_enter / (p_enter + p_leave)."""
        if not self.dropouts:
            return 0.0
        e, le = self.burst_enter_probability, self.burst_leave_probability
        return 0.0 if e == 0 else e / (e + le)

    @property
    def missing_fraction(self) -> float:
        """Return the expected long-run fraction of missing samples per sensor."""
        if not self.dropouts:
            return 0.0
        return 1.0 - (1.0 - self.dropout_probability) * (1.0 - self.burst_fraction)


@dataclass(frozen=True, slots=True)
class SensorReadings:
    """What arrives at the controller in one tick; sensor axis after the batch axes.

    The four signals live side by side in ``packed`` (one array keeps :func:`fuse` cheap); read them
    through the properties, build readings from separate arrays with :meth:`from_signals`.
    """

    packed: np.ndarray  # (..., n, ≥13): p_WS_m 0:3, q_WS_wxyz 3:7, v_WS_m_s 7:10, w_WS_S_rad_s 10:13
    valid: np.ndarray  # (..., n) bool: fresh sample this tick (else the last valid one is repeated)
    age_ticks: np.ndarray  # (..., n) int: ticks since the repeated reading was fresh (0 when valid)

    @property
    def p_WS_m(self) -> np.ndarray:
        """Return ``(..., n, 3)``: the position of each sensor point in W."""
        return self.packed[..., _P]

    @property
    def q_WS_wxyz(self) -> np.ndarray:
        """Return ``(..., n, 4)``: the attitude quaternion of each sensor frame, w first."""
        return self.packed[..., _Q]

    @property
    def v_WS_m_s(self) -> np.ndarray:
        """Return ``(..., n, 3)``: the velocity of each sensor point in W (onboard estimate)."""
        return self.packed[..., _V]

    @property
    def w_WS_S_rad_s(self) -> np.ndarray:
        """Return ``(..., n, 3)``: the gyro body rate of each sensor in its frame (= B axes)."""
        return self.packed[..., _W]

    @classmethod
    def from_signals(
        cls, p_WS_m, q_WS_wxyz, v_WS_m_s, w_WS_S_rad_s, valid, age_ticks=None
    ) -> SensorReadings:
        """Return readings from separate ``(..., n, k)`` arrays (age 0 where valid, 1 elsewhere if omitted)."""
        valid = np.asarray(valid, dtype=bool)
        packed = np.concatenate(
            [np.asarray(a, dtype=float) for a in (p_WS_m, q_WS_wxyz, v_WS_m_s, w_WS_S_rad_s)], -1
        )
        age = np.where(valid, 0, 1) if age_ticks is None else np.asarray(age_ticks, dtype=np.int64)
        return cls(packed=packed, valid=valid, age_ticks=age)


@dataclass(frozen=True, slots=True)
class SensorState:
    """Sensor memory passed in and returned by :func:`sensor_step`; batch axes first."""

    pending: np.ndarray  # (..., L, n, 14) samples in flight (delay line), slot ``head`` is the oldest
    head: int
    held: np.ndarray  # (..., n, 14) last valid sample delivered per sensor
    age_ticks: np.ndarray  # (..., n) int
    burst: np.ndarray  # (..., n) bool: Gilbert–Elliott state (True: in a burst, every sample lost)


@dataclass(frozen=True, slots=True)
class FuseInfo:
    """Diagnostics of one fusion."""

    n_valid: np.ndarray  # (...,) int: sensors with a fresh sample
    stale_ticks: np.ndarray  # (...,) int: ticks since any sensor was fresh (0 when one is valid)


def spawn_generators(seed: int | np.random.SeedSequence, count: int) -> tuple[np.random.Generator, ...]:
    """Return ``count`` independent generators spawned from ``seed`` (one per vehicle of a batch).

    A batch run with ``rng=spawn_generators(s, N)`` equals the N single runs with
    ``rng=spawn_generators(s, N)[j]``, each from a fresh call.
    """
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return tuple(np.random.default_rng(c) for c in ss.spawn(count))


class NormalBlocks:
    """Per-vehicle standard-normal streams for :func:`sensor_step`, drawn ``block_ticks`` sensor ticks ahead.

    Tick k of vehicle i gets exactly what ``generators[i].standard_normal((n_sensors, 14))`` would give on its
    k-th call (a generator fills an array element after element from its bit stream, so one draw of
    ``(B, n, 14)`` is B successive draws of ``(n, 14)``), for one generator call per vehicle per block instead
    of one per vehicle per tick — the cost of a large batch's sensors.
    """

    def __init__(self, generators: Sequence[np.random.Generator], *, block_ticks: int = 64) -> None:
        if not generators or not all(isinstance(g, np.random.Generator) for g in generators):
            raise TypeError("NormalBlocks needs one numpy Generator per vehicle")
        if block_ticks < 1:
            raise ValueError(f"block_ticks must be ≥ 1, got {block_ticks}")
        self.generators = tuple(generators)
        self.block_ticks = int(block_ticks)
        self._buf: np.ndarray | None = None  # (block_ticks, count, n_sensors, 14)
        self._k = 0

    def __len__(self) -> int:
        return len(self.generators)

    def next(self, n_sensors: int) -> np.ndarray:
        """Return this tick's ``(count, n_sensors, 14)`` standard normals."""
        if self._buf is not None and self._buf.shape[2] != n_sensors:
            raise ValueError(f"these streams were drawn for {self._buf.shape[2]} sensors, not {n_sensors}")
        if self._buf is None or self._k == self._buf.shape[0]:
            self._buf = np.stack([g.standard_normal((self.block_ticks, n_sensors, _DRAWS)) for g in self.generators],
                                 axis=1)
            self._k = 0
        self._k += 1
        return self._buf[self._k - 1]


# ---------------------------------------------------------------------------------------------- helpers


def _hamilton(a, b):
    """Return a ⊗ b for two plain 4-sequences (w first); used to build the constant tables below."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _tables() -> np.ndarray:
    """Return QLT ``(4, 16)``: ``(q @ QLT).reshape(4, 4) = L(q)ᵀ`` with q ⊗ p = L(q) p, so p @ L(q)ᵀ = q ⊗ p."""
    eye4 = np.eye(4)
    qlt = np.zeros((4, 4, 4))
    for k in range(4):
        for j in range(4):
            qlt[k, j, :] = _hamilton(eye4[k], eye4[j])  # row j of L(e_k)ᵀ = e_k ⊗ e_j
    return qlt.reshape(4, 16)


_QLT = _tables()


def _skew_rows(mount: np.ndarray) -> np.ndarray:
    """Return ``(n, 9)``: row i is ``[r_i]×`` flattened, so that ``w @ [r_i]× = w × r_i``."""
    x, y, z = mount.T
    o = np.zeros_like(x)
    return np.stack([o, -z, y, z, o, -x, -y, x, o], -1)


def _exact_samples(p_WB_m, v_WB_m_s, R_WB, w_WB_B_rad_s, params: SensorParams, q_WB_wxyz=None) -> np.ndarray:
    """Return the packed noise-free samples ``(..., n, 14)`` of all sensors (valid flag set).

    ``q_WB_wxyz`` (unit, w ≥ 0) is R_WB's quaternion when the caller has it: it saves mat2quat_wxyz.
    """
    batch = p_WB_m.shape[:-1]
    n = params._mount.shape[0]
    RT = R_WB.swapaxes(-1, -2)
    # Stacked per vehicle (1 × k rows), not one 2-D product over vehicles: BLAS rounds by n (docs/performance.md).
    lever_W = params._mount @ RT  # (..., n, 3): R r_i
    wxr_W = (w_WB_B_rad_s[..., None, :] @ params._skew_cols).reshape(*batch, n, 3) @ RT  # R (w × r_i)
    q = mat2quat_wxyz(R_WB[..., None, :, :])[..., 0, :] if q_WB_wxyz is None else q_WB_wxyz
    m = math.prod(batch)
    return kernels.assemble_samples(p_WB_m.reshape(m, 3), q.reshape(m, 4), v_WB_m_s.reshape(m, 3),
                             w_WB_B_rad_s.reshape(m, 3), lever_W.reshape(m, n, 3),
                             wxr_W.reshape(m, n, 3)).reshape(*batch, n, _SAMPLE)


def _draw(rng, batch: tuple[int, ...], n: int) -> np.ndarray:
    if isinstance(rng, np.random.Generator):
        return rng.standard_normal((*batch, n, _DRAWS))
    if rng is None:
        raise ValueError("sensor noise or dropouts are on: pass rng (a numpy Generator or one per vehicle)")
    if isinstance(rng, NormalBlocks):
        count = math.prod(batch)
        if len(rng) != count:
            raise ValueError(f"got {len(rng)} noise streams for a batch of {count} vehicles {batch}")
        return rng.next(n).reshape(*batch, n, _DRAWS)
    if not isinstance(rng, Sequence):
        raise TypeError(f"rng must be a numpy Generator or a sequence of them, got {type(rng).__name__}")
    count = math.prod(batch)
    if len(rng) != count:
        raise ValueError(f"got {len(rng)} generators for a batch of {count} vehicles {batch}")
    return np.stack([g.standard_normal((n, _DRAWS)) for g in rng]).reshape(*batch, n, _DRAWS)


# ---------------------------------------------------------------------------------------------- API


def initial_sensor_state(
    p_WB_m: np.ndarray, R_WB: np.ndarray, *, params: SensorParams,
    v_WB_m_s: np.ndarray | None = None, w_WB_B_rad_s: np.ndarray | None = None,
) -> SensorState:
    """Return the sensor state of vehicles that have rested (or moved steadily) at this state for long.

    The delay line and the held readings are filled with exact, valid samples of the given state, so the
    first ``delay_ticks`` outputs report it; no burst is in progress. The batch shape is that of ``p_WB_m``.
    """
    p = np.asarray(p_WB_m, dtype=float)
    R = np.broadcast_to(np.asarray(R_WB, dtype=float), (*p.shape[:-1], 3, 3))
    v = np.zeros_like(p) if v_WB_m_s is None else np.broadcast_to(np.asarray(v_WB_m_s, float), p.shape)
    w = np.zeros_like(p) if w_WB_B_rad_s is None else np.broadcast_to(np.asarray(w_WB_B_rad_s, float), p.shape)
    sample = _exact_samples(p, v, R, w, params)
    batch, n, L = p.shape[:-1], params.n_sensors, params.delay_ticks
    pending = np.broadcast_to(sample[..., None, :, :], (*batch, L, n, _SAMPLE)).copy()
    return SensorState(
        pending=pending, head=0, held=sample, age_ticks=np.zeros((*batch, n), dtype=np.int64),
        burst=np.zeros((*batch, n), dtype=bool),
    )


def sensor_step(
    p_WB_m: np.ndarray, v_WB_m_s: np.ndarray, R_WB: np.ndarray, w_WB_B_rad_s: np.ndarray,
    state: SensorState, *, params: SensorParams,
    rng: np.random.Generator | Sequence[np.random.Generator] | NormalBlocks | None,
    noise_scale: float | np.ndarray | None = None, q_WB_wxyz: np.ndarray | None = None,
) -> tuple[SensorReadings, SensorState]:
    """Return (readings arriving this tick, new state) for the TRUE state of B at this sensor tick.

    ``rng`` may be ``None`` only when noise and dropouts are both off. ``noise_scale`` (batch shape, or a
    scalar) multiplies every noise standard deviation per vehicle (domain randomisation); None is 1.
    ``q_WB_wxyz`` ``(..., 4)``, optional: the unit quaternion (w ≥ 0) of ``R_WB``, when the caller has it.
    """
    n, L = params.n_sensors, params.delay_ticks
    batch = state.burst.shape[:-1]
    if state.pending.shape[-3] != L or state.burst.shape[-1] != n:
        raise ValueError(
            f"sensor state holds {state.pending.shape[-3]} pending ticks for {state.burst.shape[-1]} sensors, "
            f"params need {L} for {n}"
        )
    p_WB_m, v_WB_m_s = np.asarray(p_WB_m, dtype=float), np.asarray(v_WB_m_s, dtype=float)
    R_WB, w_WB_B_rad_s = np.asarray(R_WB, dtype=float), np.asarray(w_WB_B_rad_s, dtype=float)
    sample = _exact_samples(p_WB_m, v_WB_m_s, R_WB, w_WB_B_rad_s, params, q_WB_wxyz)
    m = math.prod(batch)
    flat = sample.reshape(m, n, _SAMPLE)
    z, noisy = _NO_DRAWS, _NO_QUATERNIONS
    if params.random:
        z = _draw(rng, batch, n).reshape(m, n, _DRAWS)
        if params.noise:
            std = params._noise_scale
            if noise_scale is not None:
                std = std * np.asarray(noise_scale, dtype=float)[..., None, None]
            # body-side small rotation q ⊗ Exp(δ) (all sensors share the body attitude of sensor 0's slot)
            Lt = (sample[..., :1, _Q] @ _QLT).reshape(m, 4, 4)
            rows = std.reshape(-1, _DRAWS)  # one row for all, or one per vehicle
            if rows.shape[0] not in (1, m):
                rows = np.broadcast_to(std, (*batch, 1, _DRAWS)).reshape(m, _DRAWS)
            noisy = kernels.add_sensor_noise(flat, z, rows) @ Lt  # the attitudes (deliver_samples writes them)
    pending, held, age, valid, burst = kernels.deliver_samples(
        flat, noisy, z, state.pending.reshape(m, L, n, _SAMPLE), state.head, state.held.reshape(m, n, _SAMPLE),
        state.age_ticks.reshape(m, n), state.burst.reshape(m, n), params.noise and params.random,
        params.dropouts and params.random, params._z_stay, params._z_enter, params._z_drop,
    )
    held, age = held.reshape(*batch, n, _SAMPLE), age.reshape(*batch, n)
    readings = SensorReadings(packed=held, valid=valid.reshape(*batch, n), age_ticks=age)
    return readings, SensorState(pending=pending.reshape(*batch, L, n, _SAMPLE), head=(state.head + 1) % L if L else 0,
                                 held=held, age_ticks=age, burst=burst.reshape(*batch, n))


# The tick's elementwise work (noise, the rotation-vector exponential, dropouts, the delay line) runs in two
# compiled kernels (twisttilt.kernels) around the one matrix product that turns the noise rotations into sensor
# attitudes, which stays NumPy's (docs/performance.md).
_NO_DRAWS = np.zeros((0, 0, _DRAWS))  # stand-ins (the kernels take arrays) when a tick draws no normals
_NO_QUATERNIONS = np.zeros((0, 0, 4))


def fuse(
    readings: SensorReadings, *, params: SensorParams, previous: Measurement | None = None
) -> tuple[Measurement, FuseInfo]:
    """Return the controller's :class:`Measurement` of B from the sensor readings (see the module doc).

    ``params`` is the controller's copy (only the mount positions are used). With no fresh sensor the
    ``previous`` measurement is held; without one, the held (last valid) readings are fused instead.
    """
    valid = readings.valid
    n = valid.shape[-1]
    if n != params.n_sensors:
        raise ValueError(f"readings of {n} sensors, params describe {params.n_sensors}")
    batch = valid.shape[:-1]
    packed = readings.packed
    m = math.prod(batch)
    # weights: the valid sensors equally, or with none valid all held readings equally; the quaternions' signs
    # aligned with sensor 0 (with two sensors; if it is not used its sign is irrelevant, and so is the other's)
    # or the first used one
    wt, signed, n_valid, none, stale = kernels.fuse_weights(
        np.reshape(valid, (m, n)), packed.reshape(m, n, -1), np.reshape(readings.age_ticks, (m, n)))
    wt, signed = wt.reshape(*batch, n), signed.reshape(*batch, n)
    n_valid, none, stale = n_valid.reshape(batch), none.reshape(batch), stale.reshape(batch)
    q = packed[..., _Q]
    qm = (signed[..., None, :] @ q)[..., 0, :]
    # quat_wxyz2mat of the normalised mean: its outer product from a kernel, its matrix product as there
    R = (kernels.normalised_outer(qm.reshape(m, 4)).reshape(*batch, 1, 16) @ QUAT_TO_MAT).reshape(*batch, 3, 3)
    mean = (wt[..., None, :] @ packed)[..., 0, :]
    w_B = mean[..., _W]
    lever = (wt[..., None, :] @ params._mount_skew)[..., 0, :]  # (..., 12): r̄ and Σ wt_i [r_i]× (stacked)
    r_bar = lever[..., :3]
    wxr = (w_B[..., None, :] @ lever[..., 3:].reshape(*lever.shape[:-1], 3, 3))  # (..., 1, 3) w × r̄
    lever_W = np.concatenate([r_bar[..., None, :], wxr], -2) @ R.swapaxes(-1, -2)
    p_B = mean[..., _P] - lever_W[..., 0, :]
    v_B = mean[..., _V] - lever_W[..., 1, :]
    if previous is not None and none.any():
        a = none[..., None]
        p_B = np.where(a, previous.p_WB_m, p_B)
        v_B = np.where(a, previous.v_WB_m_s, v_B)
        R = np.where(a[..., None], previous.R_WB, R)
        w_B = np.where(a, previous.w_WB_B_rad_s, w_B)
    return Measurement(p_WB_m=p_B, v_WB_m_s=v_B, R_WB=R, w_WB_B_rad_s=w_B), FuseInfo(n_valid, stale)
