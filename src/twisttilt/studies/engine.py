"""What sweeps and tuning share: one flight → one row of metrics, and running many of them on Dask or serially.

A run's row never depends on where it ran: every task is a pure function of its arguments (the vehicle, the
scenario, the configuration and the seed travel with it), so a serial run, a two-worker local cluster and a
user's cluster give the same bits. A task that raises becomes a failed row with the reason; a worker that dies
fails its task the same way; nothing is dropped.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from twisttilt.analysis.metrics import METRIC_KEYS, tracking_errors
from twisttilt.scenarios import Scenario
from twisttilt.sim.logschema import LogSchema
from twisttilt.sim.loop import RunConfig, fly
from twisttilt.vehicle.params import Vehicle

FAILURE_COST = 1000.0
"""Tracking cost of a run that failed (diverged, touched the enclosure, raised): far above any flown run's."""

METRIC_COLUMNS = (
    *(f"rms_{k}" for k in METRIC_KEYS), *(f"max_{k}" for k in METRIC_KEYS),
    "rms_position_cm", "rms_attitude_deg", "max_position_cm", "max_attitude_deg", "charge_total_As",
    "charge_motor_total_As", "sim_s",
)
"""Metric columns of a flight row (m and degrees as the names say; NaN where undefined)."""

DASHBOARD_ADDRESS = "127.0.0.1:0"
"""Where a local cluster's dashboard listens: loopback, a free port (issue 14: it listened on every interface)."""

NONDETERMINISTIC_COLUMNS = ("wall_s",)
"""Columns that depend on the machine, not on the inputs (left out when comparing serial and Dask tables)."""


def flight_row(vehicle: Vehicle, scenario: Scenario, config: RunConfig, *, plant_vehicle: Vehicle | None = None
               ) -> dict[str, Any]:
    """Return one run's row: ``completed``, ``failure`` (None or the reason) and :data:`METRIC_COLUMNS`.

    RMS and max errors per DOF over the logged part (tracking_metrics of chapter 6), the RMS and max of the
    error *norms* (position in cm, attitude in degrees over roll, pitch, yaw), the propeller charge on the
    multibody model, how far the run got (``sim_s``) and its wall time. An exception becomes a failed row.
    """
    t0 = time.perf_counter()
    row: dict[str, Any] = {"completed": False, "failure": None, **dict.fromkeys(METRIC_COLUMNS, math.nan)}
    try:
        result = fly(vehicle, scenario, config, plant_vehicle=plant_vehicle)
        frame = result.log.to_frame()
        row["completed"], row["failure"] = bool(result.completed), result.failure_message
        row["sim_s"] = float(frame["time_s"].iloc[-1]) if len(frame) else 0.0
        if len(frame):
            err = tracking_errors(frame)
            for k in METRIC_KEYS:
                e = err[k].to_numpy(dtype=float)
                row[f"rms_{k}"] = float(np.sqrt(np.mean(e**2)))
                row[f"max_{k}"] = float(np.max(np.abs(e)))
            pos = 100.0 * np.linalg.norm(err[["x_m", "y_m", "z_m"]].to_numpy(dtype=float), axis=1)
            att = np.linalg.norm(err[["roll_deg", "pitch_deg", "yaw_deg"]].to_numpy(dtype=float), axis=1)
            row["rms_position_cm"], row["max_position_cm"] = float(np.sqrt(np.mean(pos**2))), float(pos.max())
            row["rms_attitude_deg"], row["max_attitude_deg"] = float(np.sqrt(np.mean(att**2))), float(att.max())
        if LogSchema.extra_column("prop_charge_As", 1) in frame.columns and len(frame) >= 2:
            from twisttilt.analysis.charge import charge_table

            charge = charge_table(frame)
            row["charge_total_As"] = charge.total_As  # the ESCs' supply side (Table 6.1's quantity)
            row["charge_motor_total_As"] = charge.motor_total_As
    except Exception as e:
        row["completed"], row["failure"] = False, f"error: {type(e).__name__}: {e}"
    row["wall_s"] = time.perf_counter() - t0
    return row


def tracking_cost(row: dict[str, Any]) -> float:
    """Return the tuning cost of a row: RMS position error in cm + RMS attitude error in degrees (norms).

    A failed run costs :data:`FAILURE_COST`: a gain set that loses the vehicle on some seed is never best.
    """
    if not row["completed"] or not (math.isfinite(row["rms_position_cm"]) and math.isfinite(row["rms_attitude_deg"])):
        return FAILURE_COST
    return float(row["rms_position_cm"] + row["rms_attitude_deg"])


# ---------------------------------------------------------------------------------------------- running tasks


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, *, workers: int = 2, announce: bool = False) -> Iterator[Any]:
    """Yield a ``distributed.Client``: to ``scheduler`` (an address) or to a new local cluster of ``workers``.

    The local cluster has one single-threaded *process* per worker (MuJoCo and NumPy hold the GIL for much of
    a step, so threads would not run flights in parallel), its HTTP server (dashboard) on a free loopback port
    (:data:`DASHBOARD_ADDRESS`: no other host can reach it, and two sweeps on one machine never collide on 8787;
    ``client.dashboard_link`` says where), its scheduler and workers on 127.0.0.1, and is shut down on exit.
    A user's cluster is only disconnected from. ``announce`` prints the local cluster's dashboard link on stderr
    (a user's cluster has its own).
    """
    from distributed import Client, LocalCluster

    if scheduler:
        client = Client(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    if workers < 1:
        raise ValueError(f"a local cluster needs at least 1 worker, got {workers}")
    # The dashboard serves worker addresses, logs, call stacks and exceptions: loopback only, as the scheduler
    # and workers are, on a free port.
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=DASHBOARD_ADDRESS, silence_logs=logging.ERROR)
    try:
        client = Client(cluster)
        if announce:
            import sys

            print(f"twisttilt: Dask dashboard (this host only): {client.dashboard_link}", file=sys.stderr, flush=True)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def progress_bar(total: int, *, desc: str, unit: str = "run", enabled: bool = True, **options: Any):
    """Return the progress bar every twisttilt command draws (one style): a tqdm bar on stderr of ``total``
    ``unit``s, labelled ``desc``; a no-op bar when not ``enabled``. ``options`` go to tqdm (e.g. ``file``)."""
    return _bar_class()(total=total, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True, **options)


@functools.cache
def _bar_class():
    """tqdm's bar, erased when the ``with`` block it serves raises: an error then stays the one line on stderr."""
    from tqdm.auto import tqdm

    class Bar(tqdm):
        def __exit__(self, exc_type, exc_value, traceback):
            if exc_type is not None:
                self.leave = False
            return super().__exit__(exc_type, exc_value, traceback)

    return Bar


def run_tasks(fn: Callable[..., dict], args: Sequence[tuple], *, client: Any | None = None,
              on_error: Callable[[tuple, BaseException], dict], progress: bool = False, desc: str = "runs",
              on_result: Callable[[int, dict], None] | None = None) -> list[dict]:
    """Return ``[fn(*a) for a in args]``, in order: serially without ``client``, else on its workers.

    A task whose future fails (a worker died, a result could not be unpickled) gives ``on_error(a, exc)``
    instead. ``progress`` draws a :func:`progress_bar` on stderr; ``on_result(i, row)`` is called as each task finishes.
    """
    out: list[dict | None] = [None] * len(args)
    with progress_bar(len(args), desc=desc, enabled=progress) as bar:
        if client is None:
            for i, a in enumerate(args):
                out[i] = fn(*a)
                bar.update(1)
                if on_result is not None:
                    on_result(i, out[i])
        else:
            from distributed import as_completed

            # pure=False: equal arguments must still run (and fail) as separate tasks.
            futures = [client.submit(fn, *a, pure=False) for a in args]
            where = {f.key: i for i, f in enumerate(futures)}
            for fut in as_completed(futures):
                i = where[fut.key]
                try:
                    out[i] = fut.result()
                except Exception as e:
                    out[i] = on_error(args[i], e)
                fut.release()
                bar.update(1)
                if on_result is not None:
                    on_result(i, out[i])
    return out  # type: ignore[return-value] - every slot holds a result or on_error's row
