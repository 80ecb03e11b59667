"""All-attitude flight on the multibody model (issue 12), slow tier: the fast roll flip per allocator, and issue
12's accuracy goal on the manoeuvres that meet it.

The run status is honest: the pseudo-inverse allocator loses the vehicle once the flip passes 180° (its arms sit
on their ±180° joint limits), and the run says so as a structured failure at that time instead of diverging later
or "completing"; the constrained allocator flies the same flip to the end with tracking held.

The goal (issue 12): every effect on, after lift-off, geodesic attitude error RMS ≤ 3° and max ≤ 10°, position
error RMS ≤ 5 cm and max ≤ 15 cm. Measured with ``bench/attitude_runs.py`` (3 seeds, both schemes, both 12-input
allocators), the constrained allocator meets it for both schemes on the 360° pitch, the 180° roll at 0.5 rad/s
and at 0.1 rad/s and the 90° pitch hold; the slow tier asserts all but the 82 s slow roll (left to the bench) for
every seed the bench flies. The pseudo-inverse allocator does not meet it on any inverted or 360° manoeuvre
(docs/attitude.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import twisttilt
from twisttilt.analysis.metrics import attitude_errors, geodesic_metrics, liftoff_time
from twisttilt.models.signals import FailureKind
from twisttilt.scenarios import load_scenario, rotation_moves
from twisttilt.sim.loop import RunConfig, fly


@pytest.mark.slow
def test_fast_roll_flip_loses_tracking_with_pinv_and_holds_it_with_qp():
    vehicle = twisttilt.load_vehicle("twist-tilt-quad")
    scen = load_scenario("flip-roll-180-fast")
    first = rotation_moves(scen, dt_s=0.01)[0]
    bounds = scen.tracking_bounds

    pinv = fly(vehicle, scen, RunConfig(fidelity="multibody", allocator="pinv"))
    f = pinv.failure
    assert f is not None and f.kind is FailureKind.TRACKING_LOST and f.detail == "attitude"
    assert f.value > bounds.attitude_rad and f.t_s - f.since_s == pytest.approx(bounds.hold_s, abs=0.011)
    # Lost during the first flip, after its reference has passed 90°: the joints' ±180° region, not the start.
    half_way = first.t_start_s + 0.5 * first.duration_s
    assert half_way < f.since_s < first.t_start_s + first.duration_s + 2.0
    log = pinv.log.to_frame()
    assert log["time_s"].iloc[-1] == pytest.approx(f.t_s)  # the partial log ends at the failure
    err = attitude_errors(log)["attitude_deg"].to_numpy()
    assert (err[-100:] > math.degrees(bounds.attitude_rad)).all()

    qp = fly(vehicle, scen, RunConfig(fidelity="multibody", allocator="qp"))
    assert qp.completed, qp.failure
    frame = qp.log.to_frame()
    err = attitude_errors(frame)
    # Tracking held: the whole run inside the bounds, through the inverted hold, and every tick logged the solver.
    assert err["attitude_deg"].max() < math.degrees(bounds.attitude_rad)
    assert err["position_m"].max() < bounds.position_m
    upside_down = np.degrees(2 * np.arccos(np.clip(np.abs(frame["qw"].to_numpy()), 0, 1))).max()
    assert upside_down > 175.0
    assert (frame["alloc_solve_time_s"] > 0).all()


GOAL = {"attitude_rms_deg": 3.0, "attitude_max_deg": 10.0, "position_rms_m": 0.05, "position_max_m": 0.15}
"""Issue 12's accuracy goal after lift-off (the issue's numbers, not fitted to the runs)."""


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(("scheme", "name"), [
    ("12-input", "flip-roll-180-fast"), ("12-input", "hold-pitch-90"), ("12-input", "flip-pitch-360"),
    ("6-input", "flip-roll-180-fast"), ("6-input", "hold-pitch-90"), ("6-input", "flip-pitch-360"),
])
def test_constrained_allocator_meets_the_accuracy_goal_after_liftoff(scheme, name, seed):
    """Both schemes with allocator "qp" (the 6-input scheme hands over to it past 65° of thrust tilt)."""
    vehicle = twisttilt.load_vehicle("twist-tilt-quad")
    run = fly(vehicle, load_scenario(name), RunConfig(scheme=scheme, fidelity="multibody", allocator="qp", seed=seed))
    assert run.completed, run.failure
    frame = run.log.to_frame()
    t_up = liftoff_time(frame)
    assert t_up is not None and t_up < 3.0  # it lifted off the platform, climbing to 1 m
    m = geodesic_metrics(frame[frame["time_s"] >= t_up])
    rms, peak = m["rms_error"], m["max_error"]
    assert rms["attitude_deg"] <= GOAL["attitude_rms_deg"] and peak["attitude_deg"] <= GOAL["attitude_max_deg"]
    assert rms["position_m"] <= GOAL["position_rms_m"] and peak["position_m"] <= GOAL["position_max_m"]
    # The manoeuvre was flown, not skipped: the vehicle reached the reference's largest turn from level.
    tilt = np.degrees(2 * np.arccos(np.clip(np.abs(frame["qw"].to_numpy()), 0, 1))).max()
    assert tilt > (175.0 if name.startswith("flip") else 85.0)
    if name == "flip-pitch-360":  # arms 2 and 4 crossed to their twin branch (the transits), not pinned or rewound
        assert frame["alloc_transiting"].max() >= 1


@pytest.mark.slow
@pytest.mark.slow
@pytest.mark.parametrize(("scheme", "name"), [("12-input", "flip-roll-180"), ("6-input", "flip-roll-180-fast"),
                                              ("12-input", "flip-roll-180-fast")])
def test_constrained_allocator_flies_the_roll_flips_on_the_design_model(scheme, name):
    """The design model has no noise and ideal actuators: at 180° of roll every arm reaches a ±180° joint limit in
    the same period. Arms 2 and 4 cross gimbal lock at 90° with an α half-turn (lock transits), and an arm held on a
    limit by a hair keeps its thrust instead of being unloaded to rewind: these flips were lost at 42.4 s and 17.3 s
    before (the rewinds gave up 5.9 N of lift)."""
    frame = _design_flight_within_the_goal(scheme, name)
    assert frame["alloc_transiting"].max() >= 1  # the lock transits


@pytest.mark.xfail(strict=True, reason="known bug: on the noise-free design model the constrained allocator loses "
                   "the 360° pitch (arms 2 and 4 reach their α limits in the same period and cross one at a time, "
                   "the arms left have one-sided sideways authority) and the 6-input slow roll flip")
@pytest.mark.parametrize(("scheme", "name"), [("12-input", "flip-pitch-360"), ("6-input", "flip-pitch-360"),
                                              ("6-input", "flip-roll-180")])
def test_constrained_allocator_flies_the_flips_on_the_design_model(scheme, name):
    """The multibody model flies all three to issue 12's goal (tests above, bench/attitude_runs.py); on the design
    model all three lose tracking (2.0–2.6 m off). A pair of arms crossing together flies the design 360° within
    12–24 cm but lost the multibody one (docs/attitude.md). When this passes, drop the xfail."""
    _design_flight_within_the_goal(scheme, name)


def _design_flight_within_the_goal(scheme: str, name: str):
    """Fly ``name`` on the design model with the constrained allocator; assert it completes within issue 12's max
    errors and return its log frame."""
    vehicle = twisttilt.load_vehicle("twist-tilt-quad")
    run = fly(vehicle, load_scenario(name), RunConfig(scheme=scheme, fidelity="design", allocator="qp"))
    assert run.completed, run.failure
    frame = run.log.to_frame()
    m = geodesic_metrics(frame)
    assert m["max_error"]["attitude_deg"] <= GOAL["attitude_max_deg"]
    assert m["max_error"]["position_m"] <= GOAL["position_max_m"]
    return frame
