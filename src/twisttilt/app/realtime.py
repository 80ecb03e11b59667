"""What ``twisttilt run`` and ``twisttilt sim-vehicle`` do, as Python functions (the CLI only parses and prints).

``run`` flies a scenario in real time (:func:`twisttilt.link.runtime.run_realtime`) against the simulator in this
process, paced to wall time, or against a vehicle over the UDP link (``--link``: a ``twisttilt sim-vehicle`` or a
real one speaking :mod:`twisttilt.link.wire`). It writes ``log.parquet`` (the columns of ``fly`` plus the timing
columns), ``metrics.json`` (as ``fly``'s), ``timing.json`` and ``run.json``; stopped by SIGINT/SIGTERM it writes
what it logged so far, atomically, and says so in ``run.json`` (``"stopped": true``).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from twisttilt.analysis.metrics import json_safe, run_metrics
from twisttilt.control.gains import gains_for, resolve_gains
from twisttilt.errors import InputError
from twisttilt.files import atomic_folder, check_output_path, write_atomic
from twisttilt.link.runtime import RealtimeConfig, RealtimeFlight, ScenarioReference, run_realtime, stop_on_signals
from twisttilt.scenarios import Scenario, load_scenario, reference_trajectory
from twisttilt.sim.loop import RunConfig, plant_for, scheme_controller
from twisttilt.vehicle import load_vehicle

REALTIME_OUTPUT_FILES = ("log.parquet", "metrics.json", "timing.json", "run.json")


@dataclass(frozen=True, slots=True)
class RunOutcome:
    """Where ``run`` wrote its files, the flight, its metrics and the link's statistics (None in process)."""

    out_dir: Path
    flight: RealtimeFlight
    metrics: dict
    link_stats: dict | None
    wall_s: float


def parse_endpoint(text: str, *, option: str, bind: bool = False) -> tuple[str, int]:
    """Return (host, port) of ``HOST:PORT`` (``udp://`` or ``udp:`` may lead); InputError names ``option``.
    ``bind``: an address to listen on, where port 0 asks for any free one."""
    body = text.removeprefix("udp://").removeprefix("udp:")
    host, sep, port = body.rpartition(":")
    lo = 0 if bind else 1
    if not sep or not host or not port.isdigit() or not lo <= int(port) < 65536:
        raise InputError(f"{option}: expected HOST:PORT with a port in {lo}..65535 (e.g. 127.0.0.1:14551), "
                         f"got {text!r}")
    return host, int(port)


def truncated(scenario: Scenario, duration_s: float | None, control_hz: int) -> int | None:
    """Return how many control ticks fly ``duration_s`` s (None: the scenario's length); past the scenario's end
    the reference holds its last pose."""
    if duration_s is None:
        return None
    if not (duration_s > 0 and np.isfinite(duration_s)):
        raise InputError(f"--duration: expected a finite number of seconds > 0, got {duration_s!r}")
    return round(duration_s * control_hz) + 1


def _run_command_into(
    *, scenario: str = "hover", controller: str = "12-input", fidelity: str = "multibody",
    vehicle: str = "twist-tilt-quad", seed: int = 0, out: Path, gains: str | Path | None = None,
    duration_s: float | None = None,
    link: str | None = None, paced: bool = True, stop: threading.Event | None = None,
    link_timeout_s: float = 5.0, priority: int | None = None, mavlink: str | None = None, announce=None,
    signing_key: Path | None = None, failsafes: str | Path | None = None, warn=None, mocap: str | None = None,
    bind: str = "127.0.0.1",
) -> RunOutcome:
    """Fly ``scenario`` in real time and write :data:`REALTIME_OUTPUT_FILES` to ``out``.

    ``link``: ``HOST:PORT`` of a vehicle (``twisttilt sim-vehicle``) to fly over UDP; None flies the simulator of
    ``fidelity`` in this process. ``mavlink``: ``HOST:PORT`` to serve the MAVLink endpoint on
    (:mod:`twisttilt.link.mavlink`); the reference then comes from it (arm, take-off, offboard set-points, land)
    and the scenario is only the world (start pose, platform, enclosure); ``duration_s`` bounds the run (default
    300 s); ``failsafes``: the endpoint's failsafe file (:mod:`twisttilt.link.failsafes`, default ``lab``).
    ``mocap``: ``HOST:PORT`` to receive the pose on as MAVLink ODOMETRY / ATT_POS_MOCAP
    (:mod:`twisttilt.link.mocap`): the controller then flies on it instead of the plant's own sensors.
    ``bind``: the address the vehicle link's socket binds (a vehicle on another host needs this host's address on
    that network). ``warn`` gets a warning line when a socket listens beyond this host. ``stop`` (default: a new
    event set by SIGINT/SIGTERM) ends the run early; the rows flown are written all the same. Bad input raises
    :class:`~twisttilt.errors.InputError` before anything is written.
    """
    veh = load_vehicle(vehicle)
    scen = load_scenario(scenario)
    if scen.kind == "single-arm":
        raise InputError(f"run: scenario {scen.name!r} is a single-arm bench run; run flies flight scenarios")
    gain_file = resolve_gains(gains, controller) if gains is not None else None
    config = RunConfig(scheme=controller, fidelity=fidelity, seed=seed, gains=gains_for(controller, gain_file))
    endpoint = parse_endpoint(link, option="--link") if link is not None else None
    if mavlink is not None and endpoint is None and (config.fidelity != "multibody" or not scen.platform):
        raise InputError("--mavlink flies from the ground: the simulator needs one (--fidelity multibody and a "
                         f"scenario with [environment] platform = true), got --fidelity {fidelity}, scenario "
                         f"{scen.name!r}")
    if signing_key is not None and mavlink is None:
        raise InputError("--signing-key signs the MAVLink endpoint: give --mavlink HOST:PORT too")
    if bind != "127.0.0.1" and link is None:
        raise InputError("--bind is the vehicle link's address: give --link HOST:PORT too")
    if failsafes is not None and mavlink is None:
        raise InputError("--failsafes sets the MAVLink endpoint's failsafes: give --mavlink HOST:PORT too")
    safety = None
    if mavlink is not None:
        from twisttilt.link.failsafes import DEFAULT_FAILSAFES, read_failsafes

        safety = read_failsafes(failsafes if failsafes is not None else DEFAULT_FAILSAFES)
    max_ticks = truncated(scen, duration_s, config.control_hz)
    out = Path(out)
    ref = ScenarioReference(reference_trajectory(scen, dt_s=config.rates.control_dt_s), length=max_ticks)
    controller_obj = scheme_controller(veh, config)
    mav = None
    if mavlink is not None:
        from twisttilt.link.mavlink import EndpointConfig, MavlinkEndpoint, read_signing_key

        host, port = parse_endpoint(mavlink, option="--mavlink", bind=True)
        key = read_signing_key(signing_key) if signing_key is not None else None
        if warn is not None and not is_loopback(host):
            warn(beyond_loopback_warning("--mavlink", host, signed=key is not None))
        max_ticks = round((duration_s or 300.0) * config.control_hz) + 1
        try:
            mav = MavlinkEndpoint(veh, scheme=str(config.scheme), dt_s=config.rates.control_dt_s,
                                       gains=config.gains, home_W_m=np.array(scen.initial[:3], dtype=float),
                                       home_yaw_rad=float(scen.initial[5]), slew_m_s=float(scen.slew_rate[0]),
                                       slew_yaw_rad_s=float(scen.slew_rate[5]),
                                  config=EndpointConfig(**safety.limits, host=host, port=port, signing_key=key))
        except OSError as e:
            raise InputError(f"--mavlink {mavlink}: cannot listen there ({e.strerror or e})") from None
        ref, controller_obj = mav.reference, mav.controller
        if announce is not None:
            announce(f"mavlink endpoint on {mav.address[0]}:{mav.address[1]}")
    link_plant = scratch = None
    if endpoint is None:
        plant, scratch = (plant_for(config, scen, veh, n=1, initial_poses=np.array(scen.initial, dtype=float)[None],
                                    nominal=veh) for _ in range(2))
    else:
        from twisttilt.link.vehicle_link import VehicleLink

        if warn is not None and not is_loopback(bind):
            warn(beyond_loopback_warning("--bind", bind, signed=False))

        # With the MAVLink endpoint its failsafe lands on a lost pose (hold, then land after pose_lost_s); the
        # link then declares the position lost only after 3 s, so the landing can finish.
        try:
            plant = link_plant = VehicleLink(veh, endpoint, control_hz=config.control_hz,
                                             connect_timeout_s=link_timeout_s, bind_host=bind,
                                             stale_limit_ticks=3 * config.control_hz if mav is not None else 50)
        except OSError as e:
            if mav is not None:
                mav.close()
            raise InputError(f"--bind {bind}: cannot bind the vehicle link there ({e.strerror or e})") from None
    source = None
    if mocap is not None:
        from twisttilt.link.mocap import MavlinkPoseSource, MocapPlant

        m_host, m_port = parse_endpoint(mocap, option="--mocap", bind=True)
        if warn is not None and not is_loopback(m_host):
            warn(beyond_loopback_warning("--mocap", m_host, signed=True))
        try:
            source = MavlinkPoseSource(m_host, m_port)
        except OSError as e:
            raise InputError(f"--mocap {mocap}: cannot listen there ({e.strerror or e})") from None
        plant = MocapPlant(plant, source)
        if announce is not None:
            announce(f"mocap pose source on {source.address[0]}:{source.address[1]}")
    stop = stop or threading.Event()
    realtime_priority(priority)
    started = datetime.now(UTC)
    t0 = time.perf_counter()
    try:
        with stop_on_signals(stop):
            flight = run_realtime(plant, controller_obj, ref, config, arms=veh.arms, scratch=scratch,
                                  realtime=RealtimeConfig(paced=paced, max_ticks=max_ticks), stop=stop,
                                  on_tick=None if mav is None else mav.on_tick,
                                  tracking=scen.tracking_bounds if mav is None else None)
    finally:
        if link_plant is not None:
            link_plant.close()
        if mav is not None:
            mav.close()
        if source is not None:
            source.close()
    wall = time.perf_counter() - t0
    flight.log.write_parquet(out / "log.parquet")
    frame = flight.log.to_frame()
    metrics = {"scenario": scen.name, "controller": str(config.scheme), "fidelity": str(config.fidelity),
               "completed": flight.completed, "stopped": flight.stopped,
               "failure": None if flight.failure is None else flight.failure.message}
    if mav is not None:  # a live reference: the scenario's phases do not apply
        metrics |= {"reference": "mavlink offboard", "rms_error": {
            f"{c}_m": float(np.sqrt(np.mean((frame[f"{c}_m"] - frame[f"{c}_ref_m"]) ** 2))) for c in "xyz"}}
    elif len(frame) > 1:
        metrics |= run_metrics(frame, scen, failure=flight.failure)
    metrics = json_safe(metrics)
    write_atomic(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    stats = link_plant.stats() if link_plant is not None else None
    timing = {"high_level": None if flight.timing is None else flight.timing.as_dict(),
              "joint_loop": None if flight.inner_timing is None else flight.inner_timing.as_dict(),
              "pose_age_s": _quantiles(frame["pose_age_s"].to_numpy(float)) if len(frame) else None,
              "busy_s": _quantiles(frame["busy_s"].to_numpy(float)) if len(frame) else None,
              "link": stats}
    write_atomic(out / "timing.json", json.dumps(json_safe(timing), indent=2) + "\n")
    from twisttilt import __version__

    run_doc = {
        "vehicle": {"name": veh.name, "source": veh.source}, "scenario": {"name": scen.name, "source": scen.source},
        "controller": str(config.scheme), "fidelity": str(config.fidelity), "seed": seed,
        "plant": f"link udp {endpoint[0]}:{endpoint[1]}" if endpoint else "simulator in process, paced to wall time"
        if paced else "simulator in process, unpaced",
        "rates_hz": {"physics": config.rates.physics_hz, "control": config.rates.control_hz},
        "package_version": __version__, "started_utc": started.isoformat(), "wall_time_s": wall,
        "ticks": len(frame), "stopped": flight.stopped, "completed": flight.completed,
        "failure": metrics["failure"],
    }
    if source is not None:
        st = source.stats
        run_doc["mocap"] = {"address": f"{source.address[0]}:{source.address[1]}", "used": st.used,
                            "refused": st.refused, "bad": st.bad, "ignored": st.ignored}
    if mav is not None:
        from twisttilt.link.mavlink import signing_counts

        st = mav.stats
        run_doc["mavlink"] = {"address": f"{mav.address[0]}:{mav.address[1]}", "received": st.received,
                              "bad": st.bad, "acks": [list(a) for a in st.acks], "sent": st.sent,
                              "refused_setpoints": st.refused_setpoints, "refused_params": st.refused_params,
                              "events": [e.as_dict() for e in mav.events], "parameters": mav.params.values,
                              "signing": mav.config.signing_key is not None, "refused": signing_counts(mav),
                              "failsafes": safety.as_dict()}
    write_atomic(out / "run.json", json.dumps(run_doc, indent=2) + "\n")
    return RunOutcome(out_dir=out, flight=flight, metrics=metrics, link_stats=stats, wall_s=wall)


def run_command(*, out: Path, overwrite: bool = False, **options) -> RunOutcome:
    """Fly a scenario in real time (:func:`_run_command_into` names every option) and write
    :data:`REALTIME_OUTPUT_FILES` into ``out``, atomically: the files go into a temporary folder that becomes ``out``
    when the flight has stopped (at its end, or on SIGINT/SIGTERM) and every file is written; ``out`` must be new or
    empty (``overwrite``: replaced whole), which is checked before anything is set up."""
    final = Path(out)
    with atomic_folder(final, error=InputError, overwrite=overwrite) as tmp:
        outcome = _run_command_into(out=tmp, **options)
    return replace(outcome, out_dir=final)


def is_loopback(host: str) -> bool:
    """True when ``host`` (an address or a name) is a loopback address: only this machine can reach it."""
    import ipaddress
    import socket

    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        return False


def beyond_loopback_warning(option: str, host: str, *, signed: bool) -> str:
    """Return the warning printed when ``option`` binds ``host``, which is not a loopback address."""
    tail = ("" if signed else "; nothing authenticates them: fly the real vehicle with --signing-key on the MAVLink "
            "endpoint and on a network only the lab reaches")
    return (f"warning: {option} {host} is not a loopback address: hosts on the network can reach this port{tail}")


def _outage(item: str) -> tuple[float, float]:
    """Return (start s, length s) of one ``--pose-outage`` item ``START+LENGTH``."""
    start, sep, length = item.partition("+")
    try:
        value = (float(start), float(length))
    except ValueError:
        value = None
    if not sep or value is None or not (value[0] >= 0 and value[1] > 0 and np.isfinite(sum(value))):
        raise InputError(f"--pose-outage: expected START+LENGTH in seconds (e.g. 12+0.2), got {item!r}")
    return value


def realtime_priority(priority: int | None) -> None:
    """Put this process under SCHED_FIFO at ``priority`` (``--priority``); InputError when it is not allowed."""
    from twisttilt.link.pacing import set_realtime_priority

    try:
        set_realtime_priority(priority)
    except (ValueError, PermissionError, OSError) as e:
        raise InputError(f"--priority {priority}: cannot run under SCHED_FIFO ({e}); expected 1..99 and "
                         "CAP_SYS_NICE") from None


def _quantiles(a: np.ndarray) -> dict[str, float] | None:
    """Return p50, p99 and max of the finite values of ``a`` (None when there are none)."""
    a = a[np.isfinite(a)]
    if not len(a):
        return None
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def sim_vehicle_command(*, scenario: str = "hover", fidelity: str = "multibody", vehicle: str = "twist-tilt-quad",
                        seed: int = 0, host: str = "127.0.0.1", port: int = 14600, stats_out: Path | None = None,
                        hello_timeout_s: float | None = 60.0, announce=print, priority: int | None = None,
                        duration_s: float | None = None, pose_outages: str = "", warn=None) -> dict:
    """Serve one flight of ``scenario`` as a simulated vehicle on UDP ``host:port`` (:mod:`twisttilt.link.sim_vehicle`);
    ``announce`` gets the line ``listening on HOST:PORT`` once bound (port 0: a free one). Return (and with
    ``stats_out`` write) its statistics: late commands, command latency, its own timing."""
    from twisttilt.link.sim_vehicle import SimVehicle, SimVehicleConfig

    if stats_out is not None:
        check_output_path(stats_out, error=InputError, option="--stats")  # before serving, not after the flight
    veh = load_vehicle(vehicle)
    scen = load_scenario(scenario)
    if scen.kind == "single-arm":
        raise InputError(f"sim-vehicle: scenario {scen.name!r} is a single-arm bench run; it serves flights")
    config = RunConfig(fidelity=fidelity, seed=seed)
    outages = [_outage(item) for item in pose_outages.split(",") if item]
    if warn is not None and not is_loopback(host):
        warn(beyond_loopback_warning("--bind", host, signed=False))
    try:
        sim = SimVehicle(veh, scen, config, SimVehicleConfig(host=host, port=port, hello_timeout_s=hello_timeout_s,
                                                             duration_s=duration_s, pose_outages=tuple(outages)))
    except OSError as e:
        raise InputError(f"sim-vehicle: cannot listen on {host}:{port} ({e.strerror or e})") from None
    stop = threading.Event()
    realtime_priority(priority)
    try:
        announce(f"listening on {sim.address[0]}:{sim.address[1]}")
        with stop_on_signals(stop):
            stats = sim.serve(stop)
    finally:
        sim.close()
    if stats_out is not None:
        write_atomic(Path(stats_out), json.dumps(json_safe(stats), indent=2) + "\n")
    return stats
