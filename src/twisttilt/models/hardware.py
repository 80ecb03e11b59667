"""The hardware's flaws (section 6.7 of the dissertation; issue 17) as seeded, switchable plant effects.

The parameters are data, in ``models/data/hardware-<name>.toml`` (:func:`load_hardware`; the shipped set is
``dissertation-2022``). The switches are :class:`~twisttilt.models.effects.Effects` fields
(:data:`~twisttilt.models.effects.HARDWARE_EFFECTS`); a vehicle's ``hardware`` key ("ideal" or a parameter set's
name) turns them all on or off. The effects:

* ``frame_flex``: a compliant hinge at each arm root (the body is "quite flexible at its joints"), built into the
  MuJoCo model (:mod:`twisttilt.models.multibody.builder`): the frame, which carries the pose sensors, rotates
  against the arms by torque / stiffness.
* ``tether``: the power cables hang from the frame to the floor: each adds the weight of its hanging length
  ``λ g h`` and a horizontal restoring force ``λ g`` per metre of travel (a slack hanging chain), plus a constant
  pull towards the batteries (:func:`tether_force_W`); yawing the vehicle winds the cables, which run together
  to the batteries, about one another: a restoring yaw couple ``−k_ψ (ψ − ψ_start)`` (:func:`tether_twist_moment_W`).
* ``zero_offsets``: each joint's encoder zero is set by hand each run: joint j of arm a flies at ``ref + δ_aj``,
  ``δ ~ N(0, σ_j²)``, drawn per vehicle from its seed (:func:`draw_zero_offsets`).
* ``backlash``: a dead band between the gearhead's motor side (the encoder and the motor) and the output, a
  limited free hinge in the MuJoCo model (builder).
* ``joint_wires``: the wires crossing each joint limit its range, and now and then snag, pulling with a constant
  torque for a while (a seeded Poisson process, :class:`SnagProcess`); ``slip_rings = true`` removes both.
* ``pose_transport``: the fused pose goes through LabVIEW and Wi-Fi to the MyRIO: every sample gets a random extra
  delay (Gaussian jitter, rounded to sensor ticks) and is lost in Gilbert–Elliott bursts; the MyRIO uses the newest
  sample that has arrived and holds it otherwise (:class:`PoseTransport`).
* ``rotor_spread``: per-arm thrust-coefficient and ESC-gain factors ``1 + σ N(0, 1)``, drawn per vehicle.
* ``rotor_drag``: a rotor moving edgewise through the air tilts its wake and flaps its blades back: an in-plane
  drag (the H-force and induced drag) ``F = −κ (T / (ω R)) v⊥ = −κ (C_p ω / R) v⊥`` against the hub's velocity
  component ``v⊥`` perpendicular to the rotor axis (:func:`rotor_drag_W`); κ is dimensionless (momentum theory:
  order 1). On a vehicle whose rotors sit r from the centre it damps yaw with ``Σ κ C_p ω r² / R`` N·m·s/rad.
* ``sensor_mount``: the pose sensors are not mounted flush on the frame (section 6.7), so the attitude they report
  is the body's turned by a fixed misalignment ``R_m`` per run: ``R_meas = R_WB R_m``, ``w_meas = R_mᵀ w_B``, with
  ``R_m`` the ZYX rotation of angles drawn ``N(0, σ²)`` (roll, pitch, yaw) from a stream of its own
  (:func:`draw_mount_misalignment`). The controller levels the sensors, so the body hangs tilted by ``−R_m``: a
  level-hover thrust tilt that pushes the vehicle sideways, turning with its yaw.
* ``ground_effect``: the thrust gain ``T/T∞ = 1 / (1 − (R / 4z)²)`` of a rotor of radius R at height z above the
  floor (Cheeseman and Bennett's image-vortex result), with z held ≥ ``min_height_rotor_radii`` R
  (:func:`ground_effect_gain`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from twisttilt.errors import InputError
from twisttilt.files import TableReader, read_toml

HARDWARE_NAMES = ("ideal", "dissertation-2022")
"""The hardware options of a vehicle: ``ideal`` (no hardware effect) or a shipped parameter set."""

_STREAM = 0x48_57  # the hardware draws' seed-sequence tag: independent of the sensor noise stream of the same seed


class HardwareFileError(InputError):
    """A hardware-effects file cannot be read: names the file, the key and what was expected."""


def hardware_path(name: str) -> Path:
    """Return the shipped parameter file of hardware set ``name`` (not "ideal")."""
    if name not in HARDWARE_NAMES or name == "ideal":
        sets = [n for n in HARDWARE_NAMES if n != "ideal"]
        raise HardwareFileError(f"unknown hardware {name!r}: expected one of {sets}")
    return Path(str(resources.files("twisttilt.models") / "data" / f"hardware-{name}.toml"))


@dataclass(frozen=True, slots=True)
class HardwareParams:
    """The parameters of the hardware effects (units in the names, radians inside), from a hardware file."""

    floor_below_start_m: float
    flex_root_radius_m: float
    flex_stiffness_N_m_rad: float
    flex_damping_N_m_s_rad: float
    tether_cables: int
    tether_attach_radius_m: float
    tether_linear_density_kg_m: float
    tether_pull_N: float
    tether_pull_azimuth_rad: float
    zero_offset_std_rad: tuple[float, float]  # (alpha, beta)
    backlash_rad: tuple[float, float]  # full width of the dead band (alpha, beta)
    slip_rings: bool
    wire_range_rad: float
    snag_rate_per_s: float
    snag_torque_N_m: float
    snag_duration_s: float
    wifi_latency_s: float
    wifi_jitter_s: float
    loss_enter_probability: float
    loss_leave_probability: float
    max_delay_ticks: int
    thrust_coefficient_std: float
    esc_gain_std: float
    ground_min_height_rotor_radii: float
    rotor_drag_ratio: float = 0.0  # κ of rotor_drag_W (dimensionless); 0: a file without [rotor_drag]
    tether_twist_N_m_rad: float = 0.0  # the cables' yaw winding stiffness; 0: a file without tether.twist_...
    mount_std_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)  # roll, pitch, yaw; 0: a file without [sensor_mount]
    provenance: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("floor_below_start_m", "flex_root_radius_m", "flex_stiffness_N_m_rad", "wire_range_rad",
                     "snag_duration_s", "ground_min_height_rotor_radii"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("flex_damping_N_m_s_rad", "tether_attach_radius_m", "tether_linear_density_kg_m", "tether_pull_N",
                     "snag_rate_per_s", "snag_torque_N_m", "wifi_latency_s", "wifi_jitter_s",
                     "thrust_coefficient_std", "esc_gain_std", "rotor_drag_ratio", "tether_twist_N_m_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number ≥ 0, got {v!r}")
        if len(self.mount_std_rad) != 3 or not all(math.isfinite(v) and v >= 0 for v in self.mount_std_rad):
            raise ValueError(f"mount_std_rad must be 3 finite numbers ≥ 0, got {self.mount_std_rad!r}")
        for name in ("loss_enter_probability", "loss_leave_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be a probability, got {getattr(self, name)!r}")
        if self.loss_enter_probability > 0 and self.loss_leave_probability == 0:
            raise ValueError("loss_leave_probability must be > 0 when bursts can start (a burst would never end)")
        if self.tether_cables < 0 or self.max_delay_ticks < 0:
            raise ValueError("tether_cables and max_delay_ticks must be ≥ 0")


def load_hardware(name_or_path: str | Path = "dissertation-2022") -> HardwareParams:
    """Return the :class:`HardwareParams` of a shipped hardware set (by name) or a ``.toml`` file; errors name the
    file and key."""
    path = Path(name_or_path) if str(name_or_path).endswith(".toml") else hardware_path(str(name_or_path))
    doc = read_toml(path, kind="hardware", error=HardwareFileError)
    r = TableReader(path, error=HardwareFileError)
    sections = {"lab": {"floor_below_start_m"},
                "frame_flex": {"root_radius_m", "stiffness_N_m_rad", "damping_N_m_s_rad"},
                "tether": {"cables", "attach_radius_m", "linear_density_kg_m", "pull_N", "pull_azimuth_deg"},
                "zero_offsets": {"alpha_std_deg", "beta_std_deg"}, "backlash": {"alpha_deg", "beta_deg"},
                "joint_wires": {"slip_rings", "range_deg", "snag_rate_per_s", "snag_torque_N_m", "snag_duration_s"},
                "pose_transport": {"wifi_latency_ms", "wifi_jitter_ms", "loss_enter_probability",
                                   "loss_leave_probability", "max_delay_ticks"},
                "rotor_spread": {"thrust_coefficient_std", "esc_gain_std"},
                "ground_effect": {"min_height_rotor_radii"}}
    # Sections added after the first files were written: optional, absent meaning the effect's no-op value, so a
    # hardware file written before them (a calibration's output) still reads.
    optional = {"rotor_drag": {"drag_ratio"}, "sensor_mount": {"roll_std_deg", "pitch_std_deg", "yaw_std_deg"}}
    r.only(doc, {"schema", "name", "description", *sections, *optional}, "")
    t = {s: r.table(doc, s, "") for s in sections}
    for s, keys in optional.items():
        if s in doc:
            t[s] = r.table(doc, s, "")
            r.only(t[s], keys, f"{s}.")
    optional_keys = {"tether": {"twist_stiffness_N_m_rad"}}  # keys added later: absent, the effect's no-op value
    for s, keys in sections.items():
        r.only(t[s], keys | optional_keys.get(s, set()), f"{s}.")
    d = math.radians

    def num(s: str, k: str, **kw) -> float:
        return r.number(t[s], k, f"{s}.", **kw)

    slip = t["joint_wires"].get("slip_rings")
    if not isinstance(slip, bool):
        raise r.fail("joint_wires.slip_rings", f"expected true or false, got {slip!r}")
    try:
        return HardwareParams(
            floor_below_start_m=num("lab", "floor_below_start_m", lo=0, lo_open=True, hi=100, unit="m"),
            flex_root_radius_m=num("frame_flex", "root_radius_m", lo=0, lo_open=True, hi=10, unit="m"),
            flex_stiffness_N_m_rad=num("frame_flex", "stiffness_N_m_rad", lo=0, lo_open=True, unit="N·m/rad"),
            flex_damping_N_m_s_rad=num("frame_flex", "damping_N_m_s_rad", lo=0, unit="N·m·s/rad"),
            tether_cables=r.whole(t["tether"], "cables", "tether.", lo=0, hi=64, unit="cables"),
            tether_attach_radius_m=num("tether", "attach_radius_m", lo=0, hi=10, unit="m"),
            tether_linear_density_kg_m=num("tether", "linear_density_kg_m", lo=0, hi=10, unit="kg/m"),
            tether_pull_N=num("tether", "pull_N", lo=0, hi=1000, unit="N"),
            tether_pull_azimuth_rad=d(num("tether", "pull_azimuth_deg", lo=-360, hi=360, unit="deg")),
            tether_twist_N_m_rad=(num("tether", "twist_stiffness_N_m_rad", lo=0, hi=1000, unit="N·m/rad")
                                  if "twist_stiffness_N_m_rad" in t["tether"] else 0.0),
            zero_offset_std_rad=(d(num("zero_offsets", "alpha_std_deg", lo=0, hi=90, unit="deg")),
                                 d(num("zero_offsets", "beta_std_deg", lo=0, hi=90, unit="deg"))),
            backlash_rad=(d(num("backlash", "alpha_deg", lo=0, hi=90, unit="deg")),
                          d(num("backlash", "beta_deg", lo=0, hi=90, unit="deg"))),
            slip_rings=slip,
            wire_range_rad=d(num("joint_wires", "range_deg", lo=0, lo_open=True, hi=3600, unit="deg")),
            snag_rate_per_s=num("joint_wires", "snag_rate_per_s", lo=0, hi=1000, unit="1/s"),
            snag_torque_N_m=num("joint_wires", "snag_torque_N_m", lo=0, hi=100, unit="N·m"),
            snag_duration_s=num("joint_wires", "snag_duration_s", lo=0, lo_open=True, hi=1000, unit="s"),
            wifi_latency_s=1e-3 * num("pose_transport", "wifi_latency_ms", lo=0, hi=10_000, unit="ms"),
            wifi_jitter_s=1e-3 * num("pose_transport", "wifi_jitter_ms", lo=0, hi=10_000, unit="ms"),
            loss_enter_probability=num("pose_transport", "loss_enter_probability", lo=0, hi=1, unit="per sample"),
            loss_leave_probability=num("pose_transport", "loss_leave_probability", lo=0, hi=1, unit="per sample"),
            max_delay_ticks=r.whole(t["pose_transport"], "max_delay_ticks", "pose_transport.", lo=0, hi=1000,
                                    unit="sensor ticks"),
            thrust_coefficient_std=num("rotor_spread", "thrust_coefficient_std", lo=0, hi=0.5, unit="fraction"),
            esc_gain_std=num("rotor_spread", "esc_gain_std", lo=0, hi=0.5, unit="fraction"),
            ground_min_height_rotor_radii=num("ground_effect", "min_height_rotor_radii", lo=0, lo_open=True, hi=100,
                                              unit="rotor radii"),
            rotor_drag_ratio=(num("rotor_drag", "drag_ratio", lo=0, hi=100, unit="dimensionless")
                              if "rotor_drag" in t else 0.0),
            mount_std_rad=(tuple(d(num("sensor_mount", f"{a}_std_deg", lo=0, hi=45, unit="deg"))
                                 for a in ("roll", "pitch", "yaw")) if "sensor_mount" in t else (0.0, 0.0, 0.0)),
            provenance=dict(r.provenance),
        )
    except ValueError as e:
        raise HardwareFileError(f"{path}: {e}") from None


def hardware_rng(seed: int) -> np.random.Generator:
    """Return the generator of one vehicle's hardware draws (zero offsets, spreads, snags, transport) for ``seed``:
    independent of the sensor noise drawn from the same seed."""
    return np.random.default_rng([int(seed), _STREAM])


def draw_zero_offsets(rng: np.random.Generator, std_rad: Sequence[float], n_arms: int) -> np.ndarray:
    """Return one run's hand-set joint zero offsets ``(n_arms, n_joints)`` rad, ``N(0, std_rad[j]²)``."""
    std = np.asarray(std_rad, dtype=float)
    return rng.standard_normal((n_arms, std.size)) * std


def mount_rng(seed: int) -> np.random.Generator:
    """Return the generator of one vehicle's sensor-mount misalignment for ``seed``: a stream of its own, so the
    effect leaves every other hardware draw of the seed as it was before the effect existed."""
    return np.random.default_rng([int(seed), _STREAM, 1])


def draw_mount_misalignment(rng: np.random.Generator, std_rad: Sequence[float]) -> np.ndarray:
    """Return one run's sensor-mount misalignment ``R_m`` ``(3, 3)``: the ZYX rotation of (roll, pitch, yaw)
    angles ``N(0, std_rad²)`` rad."""
    from twisttilt.rotations import euler_zyx2mat

    return euler_zyx2mat(rng.standard_normal(3) * np.asarray(std_rad, dtype=float))


def draw_spread(rng: np.random.Generator, std: float, n_arms: int) -> np.ndarray:
    """Return per-arm factors ``(n_arms,)`` ``1 + std N(0, 1)``, held ≥ 0.5 (a rotor or ESC is never half off)."""
    return np.maximum(1.0 + std * rng.standard_normal(n_arms), 0.5)


def ground_effect_gain(height_m: np.ndarray, rotor_radius_m: np.ndarray | float, *,
                       min_height_rotor_radii: float) -> np.ndarray:
    """Return the thrust ratio ``T/T∞ = 1 / (1 − (R / 4z)²)`` (Cheeseman–Bennett) at rotor heights ``height_m``
    above the floor (any shape), the height held ≥ ``min_height_rotor_radii`` R; dimensionless, ≥ 1."""
    R = np.asarray(rotor_radius_m, dtype=float)
    z = np.maximum(np.asarray(height_m, dtype=float), min_height_rotor_radii * R)
    return 1.0 / (1.0 - (R / (4.0 * z)) ** 2)


def rotor_drag_W(v_hub_W_m_s: np.ndarray, axis_W: np.ndarray, omega_rad_s: np.ndarray,
                 thrust_coefficient_N_s2: np.ndarray, rotor_radius_m: np.ndarray, *, drag_ratio: float) -> np.ndarray:
    """Return each rotor's in-plane drag ``(..., n_arms, 3)`` N in W: ``−κ (C_p |ω| / R) v⊥``.

    ``v_hub_W_m_s`` ``(..., n_arms, 3)``: the hub's velocity through still air; ``axis_W`` ``(..., n_arms, 3)``: the
    rotor axes (unit); ``omega_rad_s`` ``(..., n_arms)``; ``thrust_coefficient_N_s2`` and ``rotor_radius_m``
    broadcast to ``(..., n_arms)``. ``v⊥ = v − (v·n) n``. With ``T = C_p ω²`` this is ``κ T / (ω R)`` per m/s: the
    rotor drag of the blade-flapping and induced-drag models, linear in the edgewise speed while it is small
    against the tip speed ``ω R`` (advance ratio ≪ 1).
    """
    v = np.asarray(v_hub_W_m_s, dtype=float)
    n = np.asarray(axis_W, dtype=float)
    v_perp = v - np.sum(v * n, axis=-1, keepdims=True) * n
    c = drag_ratio * np.asarray(thrust_coefficient_N_s2) * np.abs(omega_rad_s) / np.asarray(rotor_radius_m)
    return -c[..., None] * v_perp


def tether_attach_points_B(hw: HardwareParams, arm_azimuths_rad: Sequence[float]) -> np.ndarray:
    """Return the cables' attachment points ``(n_cables, 3)`` m in B: at ``attach_radius_m`` from B in the arm plane,
    cable k at arm k's azimuth (cycled when there are more cables than arms)."""
    az = np.asarray(arm_azimuths_rad, dtype=float)
    k = np.arange(hw.tether_cables)
    a = az[k % az.size] if az.size else 2 * np.pi * k / max(hw.tether_cables, 1)
    return np.stack([hw.tether_attach_radius_m * np.cos(a), hw.tether_attach_radius_m * np.sin(a), 0 * a], -1)


def tether_force_W(attach_W_m: np.ndarray, rest_W_m: np.ndarray, floor_z_m: np.ndarray | float, *,
                   hw: HardwareParams, gravity_m_s2: float) -> np.ndarray:
    """Return each cable's force on the vehicle ``(..., n_cables, 3)`` N in W.

    ``attach_W_m`` ``(..., n_cables, 3)``: where the cables hold the frame now; ``rest_W_m`` the same at the start
    (where each cable's loose end lies on the floor beneath, so the restoring force is zero there);
    ``floor_z_m`` ``(...)``. A slack cable of linear density λ hanging a height ``h = z − z_floor`` weighs
    ``λ g h`` (its vertical load), and a hanging chain displaced sideways by d restores with ``λ g d`` (its weight
    times d / h); each cable also pulls ``pull_N`` horizontally towards the batteries at ``pull_azimuth_rad``.
    """
    lam_g = hw.tether_linear_density_kg_m * gravity_m_s2
    h = np.maximum(attach_W_m[..., 2] - np.asarray(floor_z_m, dtype=float)[..., None], 0.0)
    F = np.zeros_like(attach_W_m)
    F[..., :2] = -lam_g * (attach_W_m[..., :2] - rest_W_m[..., :2])
    F[..., 0] += hw.tether_pull_N * math.cos(hw.tether_pull_azimuth_rad)
    F[..., 1] += hw.tether_pull_N * math.sin(hw.tether_pull_azimuth_rad)
    F[..., 2] = -lam_g * h
    return F


def tether_twist_moment_W(R_WB: np.ndarray, start_yaw_rad: np.ndarray, *, hw: HardwareParams) -> np.ndarray:
    """Return the cables' winding couple ``(..., 3)`` N·m in W: ``(0, 0, −k_ψ wrap(ψ − ψ_start))``, ψ the heading of
    the body's x axis in W (``atan2(R[1, 0], R[0, 0])``) and ψ_start its heading at the start, ``R_WB``
    ``(..., 3, 3)``, ``start_yaw_rad`` ``(...)``. Linear in the winding angle (the cables' twist stiffness)."""
    psi = np.arctan2(R_WB[..., 1, 0], R_WB[..., 0, 0])
    d = (psi - start_yaw_rad + np.pi) % (2 * np.pi) - np.pi
    M = np.zeros((*d.shape, 3))
    M[..., 2] = -hw.tether_twist_N_m_rad * d
    return M


class SnagProcess:
    """Snagging joint wires, per vehicle: snags start as a Poisson process of ``rate_per_s`` per vehicle, on a joint
    drawn uniformly, with a torque of ``torque_N_m`` and a random sign, for ``duration_s``.

    :meth:`torques` ``(n, n_joints_total)`` N·m at a time, stepped in order; the draws come from each vehicle's
    :func:`hardware_rng`.
    """

    def __init__(self, rngs: Sequence[np.random.Generator], n_joints_total: int, *, rate_per_s: float,
                 torque_N_m: float, duration_s: float) -> None:
        self.rngs = tuple(rngs)
        self.n_joints_total = int(n_joints_total)
        self.rate, self.torque, self.duration = float(rate_per_s), float(torque_N_m), float(duration_s)
        n = len(self.rngs)
        self.next_start_s = np.array([self._gap(g) for g in self.rngs])
        self.end_s = np.full(n, -np.inf)
        self.joint = np.zeros(n, dtype=np.intp)
        self.sign = np.ones(n)
        self._out = np.zeros((n, self.n_joints_total))

    def _gap(self, g: np.random.Generator) -> float:
        return g.exponential(1.0 / self.rate) if self.rate > 0 else np.inf

    def torques(self, t_s: float) -> np.ndarray:
        """Return the snag torques ``(n, n_joints_total)`` N·m at time ``t_s`` (one snag at a time per vehicle)."""
        for i in np.flatnonzero(self.next_start_s <= t_s):
            g = self.rngs[i]
            self.joint[i] = g.integers(self.n_joints_total)
            self.sign[i] = 1.0 if g.random() < 0.5 else -1.0
            self.end_s[i] = self.next_start_s[i] + self.duration
            self.next_start_s[i] = self.end_s[i] + self._gap(g)
        self._out[:] = 0.0
        on = np.flatnonzero(self.end_s > t_s)
        self._out[on, self.joint[on]] = self.sign[on] * self.torque
        return self._out


class PoseTransport:
    """The pose link from the host to the MyRIO (LabVIEW + Wi-Fi), per vehicle, one sample per sensor tick.

    Sample k (made at tick k) is lost while the vehicle's Gilbert–Elliott chain is in a burst (enter with
    ``loss_enter_probability``, leave with ``loss_leave_probability`` per tick), else it arrives
    ``d_k = clip(round((latency + jitter · N(0, 1)) · rate), 0, max_delay_ticks)`` ticks later. At each tick the
    receiver takes the newest-made sample that has arrived and is newer than the one it holds; otherwise it holds.
    :meth:`step` takes this tick's packed samples ``(n, w)`` and returns the delivered ones ``(n, w)``;
    ``delay_ticks`` / ``lost`` keep every draw, ``age_ticks`` the age of what was delivered (for statistics).
    """

    def __init__(self, rngs: Sequence[np.random.Generator], width: int, *, rate_hz: float, latency_s: float,
                 jitter_s: float, loss_enter_probability: float, loss_leave_probability: float,
                 max_delay_ticks: int) -> None:
        self.rngs = tuple(rngs)
        n = len(self.rngs)
        self.rate_hz = float(rate_hz)
        self.mean_ticks, self.jitter_ticks = latency_s * rate_hz, jitter_s * rate_hz
        self.p_enter, self.p_leave = float(loss_enter_probability), float(loss_leave_probability)
        self.K = int(max_delay_ticks) + 1
        self.buf = np.zeros((n, self.K, width))
        self.arrive = np.full((n, self.K), np.iinfo(np.int64).max, dtype=np.int64)
        self.made = np.full((n, self.K), -1, dtype=np.int64)
        self.held_made = np.full(n, -1, dtype=np.int64)
        self.held = None
        self.burst = np.zeros(n, dtype=bool)
        self.k = 0
        self.delay_ticks: list[np.ndarray] = []
        self.lost: list[np.ndarray] = []
        self.age_ticks: list[np.ndarray] = []

    def step(self, sample: np.ndarray) -> np.ndarray:
        """Send this tick's samples ``(n, w)`` and return what the receiver holds after this tick ``(n, w)``."""
        n, k = sample.shape[0], self.k
        if self.held is None:
            self.held = sample.copy()  # the link has delivered the resting state before the run starts
            self.held_made[:] = k - 1
        z = np.array([g.standard_normal() for g in self.rngs])
        u = np.array([g.random() for g in self.rngs])
        self.burst = np.where(self.burst, u >= self.p_leave, u < self.p_enter)
        d = np.clip(np.rint(self.mean_ticks + self.jitter_ticks * z), 0, self.K - 1).astype(np.int64)
        slot = k % self.K
        self.buf[:, slot] = sample
        self.arrive[:, slot] = np.where(self.burst, np.iinfo(np.int64).max, k + d)
        self.made[:, slot] = k
        ready = (self.arrive <= k) & (self.made > self.held_made[:, None])
        newest = np.where(ready, self.made, -1)
        j = newest.argmax(axis=1)
        got = newest[np.arange(n), j] >= 0
        self.held[got] = self.buf[np.flatnonzero(got), j[got]]
        self.held_made[got] = newest[np.flatnonzero(got), j[got]]
        self.delay_ticks.append(d)
        self.lost.append(self.burst.copy())
        self.age_ticks.append(k - self.held_made)
        self.k += 1
        return self.held.copy()
