"""``twisttilt sim-vehicle``: a simulated vehicle behind a UDP socket, paced to wall time, as the runtime will see
a real one (wire format: :mod:`twisttilt.link.wire`).

The plant (:class:`~twisttilt.models.multibody.plant.MultibodyPlant` or the design model) runs in this process on
its own monotonic schedule, tick 0 when the runtime's HELLO arrives. Every 100 Hz tick k:

1. the pose sensors sample the true state (multibody: :func:`~twisttilt.models.sensors.sensor_step` with the
   plant's own sensor parameters, noise stream and state, so latency, noise, random and burst losses are the
   sensor model's); each sample that arrives is one POSE datagram in its sensor's own frame S_i (a lost sample is
   not sent). The design model has no sensors: one exact sample of B (``FRAME_BODY``);
2. one STATE datagram: the joint angles and rotor speeds reached, the true state (this is a simulator), the
   plant's extra signals (currents, volts, duty, supply) and the count of commands that came late;
3. it waits up to ``command_wait_s`` after the tick's deadline (or after the STATE, if this tick started late)
   for tick k's COMMAND and applies it (a command
   that has not come by then is *late*: the previous one holds, and the late one is applied at the next
   joint-loop sub-tick after it arrives, as the MyRIO's 500 Hz loops would pick it up). A command that has not
   come by the end of the tick is counted late then, so the next STATE reports it (it came during the next tick
   once, under load, and the count reached the runtime one tick after the flights had parted);
4. the physics to tick k + 1 in joint-loop-rate chunks (500 Hz), each at its own wall-clock deadline, under the
   scenario's disturbance force (the world's, not commanded).

With every command on time this is the offline loop's order of calls (observe → actuate → advance), so the
runtime's flight matches ``fly`` (``tests/integration/test_sim_vehicle.py`` states the bound). Malformed datagrams
and datagrams from other addresses are counted and dropped. Default bind address 127.0.0.1.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from twisttilt.clock import LOW_LEVEL_HZ
from twisttilt.link import wire
from twisttilt.link.pacing import NS, Pacer, PacerConfig, now_ns, receive_by, timing_summary
from twisttilt.models.signals import Command
from twisttilt.rotations import mat2quat_wxyz
from twisttilt.scenarios import Scenario, reference_trajectory
from twisttilt.sim.logschema import LogSchema
from twisttilt.sim.loop import RunConfig, plant_for
from twisttilt.vehicle.params import Vehicle

DEFAULT_PORT = 14600


@dataclass(frozen=True, slots=True)
class SimVehicleConfig:
    """Where the simulated vehicle listens and how long it waits: ``command_wait_s`` after each tick's deadline
    for that tick's command; ``hello_timeout_s`` for a runtime to say HELLO (None: forever)."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    command_wait_s: float = 0.004
    hello_timeout_s: float | None = 60.0
    late_after_s: float = 0.001
    inner_hz: int = LOW_LEVEL_HZ
    duration_s: float | None = None  # serve this long (None: the scenario's length); no disturbance past its end
    pose_outages: tuple[tuple[float, float], ...] = ()  # fault injection: (start s, length s) with no POSE sent

    def __post_init__(self) -> None:
        for start, length in self.pose_outages:
            if not (start >= 0 and length > 0 and np.isfinite(start + length)):
                raise ValueError(f"a pose outage is (start ≥ 0, length > 0) s, got {(start, length)!r}")
        if self.duration_s is not None and not (self.duration_s > 0 and np.isfinite(self.duration_s)):
            raise ValueError(f"duration_s must be a finite number > 0, got {self.duration_s!r}")
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port < 65536:
            raise ValueError(f"port must be in 0..65535 (0: any free one), got {self.port!r}")
        if not (0 <= self.command_wait_s < 0.01):
            raise ValueError(f"command_wait_s must be in [0, 0.01) s, got {self.command_wait_s!r}")


class SimVehicle:
    """The simulated vehicle: build it (binds the socket), then :meth:`serve` (blocks until done)."""

    def __init__(self, vehicle: Vehicle, scenario: Scenario, config: RunConfig, sim: SimVehicleConfig | None = None):
        self.sim = sim or SimVehicleConfig()
        self.config = config
        self.vehicle = vehicle
        self.scenario = scenario
        self.rates = config.rates
        self.ref = reference_trajectory(scenario, dt_s=self.rates.control_dt_s)
        self.plant = plant_for(config, scenario, vehicle, n=1,
                               initial_poses=np.array(scenario.initial, dtype=float)[None], nominal=vehicle)
        self._warm_up()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((self.sim.host, self.sim.port))
        self.address = self.sock.getsockname()
        joint, _ = self.plant.actuator_state()
        self.n_arms, self.n_joints = joint.shape[1], joint.shape[2]
        self.sensor_params = getattr(self.plant, "sensor_params", None)
        schema = LogSchema.of(vehicle.arms, self.plant.log_arrays())
        self.ready = wire.Ready(self.n_arms, self.n_joints,
                                1 if self.sensor_params is None else self.sensor_params.n_sensors,
                                wire.FRAME_BODY if self.sensor_params is None else wire.FRAME_SENSOR,
                                config.control_hz, schema.extras)
        self.client: tuple | None = None
        self.applied_tick = -1
        self.late_commands = 0
        self._counted_late = -1  # the last tick already counted late because it ended without its command
        self.counts = {"malformed": 0, "foreign": 0, "commands": 0, "stale_commands": 0, "ahead_commands": 0}
        self.command_latency_s: list[float] = []
        self.sent = 0
        self._late_now = False

    def _warm_up(self) -> None:
        """Compile the plant's and the sensors' kernels on a scratch copy before the clock can start."""
        scratch = plant_for(self.config, self.scenario, self.vehicle, n=1,
                            initial_poses=np.array(self.scenario.initial, dtype=float)[None], nominal=self.vehicle)
        truth = scratch.true_state()
        if getattr(scratch, "sensor_params", None) is not None:
            from twisttilt.models.sensors import sensor_step

            sensor_step(truth.p_WB_m, truth.v_WB_m_s, truth.R_WB, truth.w_WB_B_rad_s, scratch.sensor_state,
                        params=scratch.sensor_params, rng=scratch.rng, noise_scale=scratch.noise_scale)
        joint, omega = scratch.actuator_state()
        scratch.actuate(Command(joint, omega, np.zeros((1, 6)), np.zeros(1, bool), np.zeros(1, bool)))
        scratch.log_arrays()
        scratch.advance(self.rates.physics_hz // self.sim.inner_hz or 1, np.zeros((1, 3)))

    # ------------------------------------------------------------------------------------------------ datagrams
    def _send(self, data: bytes) -> None:
        if self.client is not None:
            self.sock.sendto(data, self.client)
            self.sent += 1

    def _handle(self, data: bytes, addr, k: int) -> bool:
        """Handle one datagram; return False on BYE."""
        try:
            head, payload = wire.decode_header(data)
            if self.client is not None and addr != self.client:
                self.counts["foreign"] += 1
                return True
            if head.type == wire.BYE:
                return False
            if head.type != wire.COMMAND:
                return True
            joint, omega = wire.decode_command(payload, self.n_arms, self.n_joints)
        except wire.WireError:
            self.counts["malformed"] += 1
            return True
        self.command_latency_s.append((now_ns() - head.stamp_ns) / NS)
        self.counts["commands"] += 1
        if head.tick <= self.applied_tick:  # an older command overtaken by a newer one
            self.counts["stale_commands"] += 1
            return True
        if head.tick > k:  # the runtime's clock is ahead of this one (this process ran late): apply it all the same
            self.counts["ahead_commands"] += 1
        self.plant.actuate(Command(joint[None], omega[None], np.zeros((1, 6)), np.zeros(1, bool), np.zeros(1, bool)))
        if (self._counted_late < head.tick < k) or (head.tick == k and self._late_now):
            self.late_commands += 1
        self.applied_tick = head.tick
        return True

    def _pump(self, until_ns: int, k: int, *, want_tick: int | None = None) -> bool:
        """Receive until ``until_ns`` (or, with ``want_tick``, until that tick's command is applied); False on BYE."""
        while True:
            if want_tick is not None and self.applied_tick >= want_tick:
                return True
            got = receive_by(self.sock, until_ns, wire.MAX_DATAGRAM)
            if got is None:
                return True
            data, addr = got
            if not self._handle(data, addr, k):
                return False

    # ------------------------------------------------------------------------------------------------ serving
    def wait_for_hello(self) -> bool:
        """Block until a runtime says HELLO (answer READY); False when ``hello_timeout_s`` passes first."""
        deadline = None if self.sim.hello_timeout_s is None else time.monotonic() + self.sim.hello_timeout_s
        while True:
            timeout = None if deadline is None else deadline - time.monotonic()
            if timeout is not None and timeout <= 0:
                return False
            self.sock.settimeout(timeout)
            try:
                data, addr = self.sock.recvfrom(wire.MAX_DATAGRAM)
            except TimeoutError:
                return False
            try:
                head, payload = wire.decode_header(data)
                if head.type != wire.HELLO:
                    continue
                hz = wire.decode_hello(payload)
            except wire.WireError:
                self.counts["malformed"] += 1
                continue
            if hz != self.config.control_hz:
                self.counts["malformed"] += 1
                continue
            self.client = addr
            self._send(wire.encode_ready(0, now_ns(), self.ready))
            return True

    def serve(self, stop: threading.Event | None = None) -> dict:
        """Fly the scenario's length (or until BYE or ``stop``) after a HELLO; return the statistics."""
        if not self.wait_for_hello():
            return {"served": False}
        rates = self.rates
        pacer = Pacer(PacerConfig(rates.control_dt_s, self.sim.late_after_s))
        per_chunk, chunks = rates.physics_per_control, 1
        if rates.physics_hz % self.sim.inner_hz == 0 and self.sim.inner_hz > self.config.control_hz:
            per_chunk = rates.physics_hz // self.sim.inner_hz
            chunks = rates.physics_per_control // per_chunk
        inner_ns = pacer.period_ns // chunks
        wait_ns = round(self.sim.command_wait_s * NS)
        inner_lateness: list[float] = []
        turnaround: list[float] = []
        d = self.sim.duration_s
        K = len(self.ref.t_s) if d is None else round(d * self.config.control_hz) + 1
        force = self.ref.force_W_N
        dt = rates.control_dt_s
        plant = self.plant
        ended = "scenario"
        failure = None
        self._late_now = False
        for k in range(K):
            if stop is not None and stop.is_set():
                ended = "stopped"
                break
            pacer.wait()
            stamp = now_ns()
            truth = plant.true_state()
            silent = any(start <= k * dt < start + length for start, length in self.sim.pose_outages)
            for sensor, values in self._samples(truth):
                if not silent:  # an injected outage: the samples are taken (the sensors run) but never arrive
                    self._send(wire.encode_pose(k, stamp, sensor, self.ready.frame, values))
            joint, omega = plant.actuator_state()
            truth_row = np.concatenate([truth.p_WB_m[0], truth.v_WB_m_s[0], truth.R_WB[0].ravel(),
                                        truth.w_WB_B_rad_s[0]])
            failure = plant.failure()[0]
            self._send(wire.encode_state(
                k, now_ns(), joint_rad=joint[0], omega_rad_s=omega[0], truth=truth_row,
                extras={n: np.asarray(v)[0] for n, v in plant.log_arrays().items()}, ready=self.ready,
                late_commands=self.late_commands, failure_kind=None if failure is None else failure.kind,
                failure_t_s=float("nan") if failure is None else failure.t_s,
                failure_value=float("nan") if failure is None else failure.value))
            if failure is not None:
                ended = "failure"
                break
            self._late_now = False
            # the runtime answers tick k's STATE: give it command_wait_s from the deadline, or from the STATE
            # when this tick started late (the physics of the last one overran)
            if not self._pump(max(pacer.deadline_ns(k), now_ns()) + wait_ns, k, want_tick=k):
                ended = "bye"
                break
            self._late_now = self.applied_tick < k
            if k == K - 1:
                break
            bye = False
            for j in range(chunks):
                deadline = pacer.deadline_ns(k) + j * inner_ns
                if j and not self._pump(deadline, k):
                    bye = True
                    break
                # sub-tick 0 starts once the command is in (its lateness is the command's turnaround); the
                # others are the 500 Hz schedule's own
                (inner_lateness if j else turnaround).append((now_ns() - deadline) / NS)
                if self._late_now and not self._pump(now_ns(), k):  # a late command: pick it up now
                    bye = True
                    break
                plant.advance(per_chunk, (force[k] if k < len(force) else np.zeros(3))[None])
            if bye:
                ended = "bye"
                break
            if self.applied_tick < k:  # tick k was flown on the previous command: late, and the next STATE says so
                self.late_commands += 1
                self._counted_late = k
        self._send(wire.encode_bye(k, now_ns()))
        lat = np.asarray(self.command_latency_s)
        inner = np.asarray(inner_lateness)
        return {
            "served": True, "ended": ended, "ticks": k + 1, "late_commands": self.late_commands,
            "failure": None if failure is None else failure.message, **self.counts, "datagrams_sent": self.sent,
            "command_latency_s": _q(lat),
            "timing": timing_summary(pacer.starts_ns, rates.control_dt_s, self.sim.late_after_s,
                                     pacer.t0_ns).as_dict(),
            "joint_loop_lateness_s": _q(inner), "joint_loop_late_ticks": int(np.count_nonzero(
                inner > self.sim.late_after_s)), "command_turnaround_s": _q(np.asarray(turnaround)),
        }

    def _samples(self, truth):
        """Yield (sensor index, 13 values) of every pose sample arriving this tick (see the module doc)."""
        if self.sensor_params is None:
            yield 0, np.concatenate([truth.p_WB_m[0], mat2quat_wxyz(truth.R_WB[0]), truth.v_WB_m_s[0],
                                     truth.w_WB_B_rad_s[0]])
            return
        from twisttilt.models.sensors import sensor_step

        p = self.plant
        readings, p.sensor_state = sensor_step(truth.p_WB_m, truth.v_WB_m_s, truth.R_WB, truth.w_WB_B_rad_s,
                                               p.sensor_state, params=p.sensor_params, rng=p.rng,
                                               noise_scale=p.noise_scale)
        for i in np.flatnonzero(readings.valid[0]):
            yield int(i), readings.packed[0, i, :13]

    def close(self) -> None:
        self.sock.close()


def _q(a: np.ndarray) -> dict | None:
    a = a[np.isfinite(a)] if len(a) else a
    if not len(a):
        return None
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "n": len(a)}
