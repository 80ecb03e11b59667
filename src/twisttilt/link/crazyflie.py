"""The real pose sensors: two Crazyflie boards with Lighthouse decks read with ``cflib`` (an optional extra),
their samples fused as the simulator's sensor model fuses them (:func:`twisttilt.models.sensors.fuse`).

Each board streams one log block at ``period_ms`` (10 ms: 100 Hz, the radio link's rate) of the compressed state
estimate, :data:`LOG_VARIABLES`: position (mm) and velocity (mm/s) as int16, the attitude quaternion compressed
into a uint32 (:func:`quat_decompress`) and the gyro rates (mrad/s) as int16, 22 bytes (a Crazyflie log block
holds at most :data:`MAX_LOG_BLOCK_BYTES`). The Lighthouse frame must be set up as W (x forward, y left, z up,
origin at home) and each board mounted with B's axes, where the sensor file puts it (``mount_B_m``).

Split so that everything but the radio is testable without hardware: :func:`row_from_log` decodes one block
into a packed sample (the layout of :class:`~twisttilt.models.sensors.SensorReadings`), :class:`BoardFusion`
holds each board's newest sample and fuses them per control tick; :func:`connect` is the thin cflib glue (the
tests pass a stand-in for the ``cflib`` modules).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from twisttilt.models.sensors import SensorParams, SensorReadings, fuse
from twisttilt.models.signals import Measurement

MAX_LOG_BLOCK_BYTES = 26  # a Crazyflie log packet's payload for one block's variables
TYPE_BYTES = {"int16_t": 2, "uint16_t": 2, "int32_t": 4, "uint32_t": 4, "float": 4}
LOG_VARIABLES: tuple[tuple[str, str], ...] = (
    ("stateEstimateZ.x", "int16_t"), ("stateEstimateZ.y", "int16_t"), ("stateEstimateZ.z", "int16_t"),
    ("stateEstimateZ.vx", "int16_t"), ("stateEstimateZ.vy", "int16_t"), ("stateEstimateZ.vz", "int16_t"),
    ("stateEstimateZ.quat", "uint32_t"),
    ("stateEstimateZ.rateRoll", "int16_t"), ("stateEstimateZ.ratePitch", "int16_t"),
    ("stateEstimateZ.rateYaw", "int16_t"),
)
# The firmware logs the pitch rate with its legacy sign (the negated gyro y); these signs turn the three rates
# back into the gyro's body rates about x, y, z. Check on a board: pitching nose down (+ about y, left) must read
# a negative ratePitch.
RATE_SIGNS = np.array([1.0, -1.0, 1.0])
_SMALL_MAX = 1.0 / np.sqrt(2.0)  # the second-largest component of a unit quaternion is at most this
_MASK9 = (1 << 9) - 1


def log_block_bytes(variables: Sequence[tuple[str, str]] = LOG_VARIABLES) -> int:
    """Return the bytes one log block of ``variables`` ((name, type) pairs) takes."""
    return sum(TYPE_BYTES[t] for _, t in variables)


def quat_compress(q_xyzw: np.ndarray) -> np.ndarray:
    """Return the Crazyflie's 32-bit compression ``(…,)`` uint32 of unit quaternions ``(…, 4)`` in its order
    (x, y, z, w): the index of the largest component in the top 2 bits, then the other three (in index order) as a
    sign bit and 9 bits of magnitude over 1/√2 each, the largest made positive (q and −q are one rotation)."""
    q = np.asarray(q_xyzw, dtype=float)
    largest = np.argmax(np.abs(q), axis=-1)
    negate = np.take_along_axis(q, largest[..., None], -1)[..., 0] < 0
    comp = largest.astype(np.uint64)
    for i in range(4):
        skip = largest == i
        neg = ((q[..., i] < 0) ^ negate).astype(np.uint64)
        mag = np.floor(_MASK9 * np.abs(q[..., i]) / _SMALL_MAX + 0.5).astype(np.uint64)
        comp = np.where(skip, comp, (comp << np.uint64(10)) | (neg << np.uint64(9)) | mag)
    return comp.astype(np.uint32)


def quat_decompress(comp: np.ndarray) -> np.ndarray:
    """Return the unit quaternions (x, y, z, w) ``(…, 4)`` of compressed ``comp`` ``(…,)`` (:func:`quat_compress`;
    each small component to ±1/√2 / 511 ≈ 1.4e-3, the largest from the unit norm)."""
    c = np.asarray(comp, dtype=np.uint64)
    largest = (c >> np.uint64(30)).astype(int)
    q = np.zeros((*c.shape, 4))
    for i in (3, 2, 1, 0):  # the last packed component is in the lowest bits
        take = largest != i
        mag = (c & np.uint64(_MASK9)).astype(float)
        neg = ((c >> np.uint64(9)) & np.uint64(1)).astype(bool)
        q[..., i] = np.where(take, np.where(neg, -1.0, 1.0) * _SMALL_MAX * mag / _MASK9, 0.0)
        c = np.where(take, c >> np.uint64(10), c)
    rest = np.sqrt(np.maximum(0.0, 1.0 - np.sum(q * q, axis=-1)))
    np.put_along_axis(q, largest[..., None], rest[..., None], -1)
    return q


def row_from_log(data: Mapping[str, float]) -> np.ndarray:
    """Return one board's packed sample ``(13,)``: p_WS m, q_WS (w, x, y, z), v_WS m/s, ω in S rad/s, from one log
    block's values by name (:data:`LOG_VARIABLES`; mm, mm/s, the compressed quaternion, mrad/s)."""
    z = "stateEstimateZ."
    p = np.array([data[z + "x"], data[z + "y"], data[z + "z"]], dtype=float) * 1e-3
    v = np.array([data[z + "vx"], data[z + "vy"], data[z + "vz"]], dtype=float) * 1e-3
    x, y, zq, w = quat_decompress(np.uint32(int(data[z + "quat"])))
    rates = np.array([data[z + "rateRoll"], data[z + "ratePitch"], data[z + "rateYaw"]], dtype=float) * 1e-3
    return np.concatenate([p, [w, x, y, zq], v, RATE_SIGNS * rates])


@dataclass
class _Board:
    row: np.ndarray | None = None
    fresh: bool = False
    last_fresh_tick: int = -1


class BoardFusion:
    """The boards' newest samples, fused once per control tick with the sensor file's mounts (``params``)."""

    def __init__(self, params: SensorParams | None = None) -> None:
        self.params = params or SensorParams()
        self.boards = [_Board() for _ in range(self.params.n_sensors)]
        self.previous: Measurement | None = None
        self.received = [0] * self.params.n_sensors

    def on_log(self, board: int, data: Mapping[str, float]) -> None:
        """Take one log block of ``board`` (0-based), as cflib's callback hands it."""
        self.boards[board].row = row_from_log(data)
        self.boards[board].fresh = True
        self.received[board] += 1

    def measurement(self, k: int) -> tuple[Measurement, int] | None:
        """Return tick ``k``'s fused measurement ``(1, …)`` and the ticks since any board was fresh (0: one was),
        or None before every board has sent once; a board without a new block holds its last."""
        if any(b.row is None for b in self.boards):
            return None
        packed = np.stack([b.row for b in self.boards])[None]
        valid = np.array([[b.fresh for b in self.boards]])
        age = np.array([[0 if b.fresh else k - b.last_fresh_tick for b in self.boards]], dtype=np.int64)
        for b in self.boards:
            if b.fresh:
                b.last_fresh_tick, b.fresh = k, False
        meas, info = fuse(SensorReadings(packed=packed, valid=valid, age_ticks=age), params=self.params,
                          previous=self.previous)
        self.previous = meas
        return meas, int(info.stale_ticks[0])


def connect(uris: Sequence[str], fusion: BoardFusion, *, period_ms: int = 10, cflib=None) -> Callable[[], None]:
    """Open each board at ``uris`` (one per sensor of ``fusion``, in the sensor file's order), start its log block
    every ``period_ms`` into ``fusion``; return the function that stops the blocks and closes the links.

    ``cflib``: an object with the attributes ``crtp``, ``Crazyflie``, ``SyncCrazyflie`` and ``LogConfig`` (the
    cflib modules' names; default: cflib itself, which must be installed).
    """
    if len(uris) != len(fusion.boards):
        raise ValueError(f"{len(uris)} URIs for {len(fusion.boards)} sensors")
    if log_block_bytes() > MAX_LOG_BLOCK_BYTES:
        raise ValueError(f"a log block of {log_block_bytes()} bytes is over {MAX_LOG_BLOCK_BYTES}")
    if cflib is None:
        cflib = _cflib()
    cflib.crtp.init_drivers()
    opened = []
    for i, uri in enumerate(uris):
        scf = cflib.SyncCrazyflie(uri, cf=cflib.Crazyflie(rw_cache="./cache"))
        scf.open_link()
        block = cflib.LogConfig(name=f"twisttilt{i}", period_in_ms=period_ms)
        for name, kind in LOG_VARIABLES:
            block.add_variable(name, kind)
        scf.cf.log.add_config(block)
        block.data_received_cb.add_callback(lambda _ts, data, _conf, i=i: fusion.on_log(i, data))
        block.start()
        opened.append((scf, block))

    def stop() -> None:
        for scf, block in opened:
            block.stop()
            scf.close_link()

    return stop


def _cflib():
    """Return cflib's modules under the names :func:`connect` uses (ImportError: the ``crazyflie`` extra)."""
    from types import SimpleNamespace

    try:
        import cflib.crtp
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.log import LogConfig
        from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    except ImportError as e:
        raise ImportError("the Crazyflie bridge needs cflib: pip install 'cflib>=0.1.34,<0.2'") from e
    return SimpleNamespace(crtp=cflib.crtp, Crazyflie=Crazyflie, SyncCrazyflie=SyncCrazyflie, LogConfig=LogConfig)
