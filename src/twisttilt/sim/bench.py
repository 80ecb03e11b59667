"""Single-arm bench runs (section 4.3, Figs. 4.5, 4.8, 4.9): one arm with its housing fixed to the table,
joint references set by hand, the propeller held at a fixed speed by its ESC, no high-level control."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from twisttilt.clock import LOW_LEVEL_HZ
from twisttilt.models.signals import Command, Measurement
from twisttilt.scenarios import Scenario, ScenarioError
from twisttilt.sim.log import Log
from twisttilt.sim.loop import RunConfig, RunResult, fly_plant
from twisttilt.vehicle.params import Vehicle


@dataclass(frozen=True, slots=True)
class BenchSchedule:
    """The bench's "controller" (a :class:`~twisttilt.control.protocol.Controller`): open loop, it commands arm 1's
    joints to ``joint_ref_rad`` ``(K, n_joints)`` rad at tick k and its rotor to ``omega_rad_s``, whatever it
    measures. The memory is the tick index."""

    joint_ref_rad: np.ndarray
    omega_rad_s: float
    _rest: Command = field(init=False, repr=False, compare=False)  # the parts that do not change, for one arm

    def __post_init__(self) -> None:
        ref = np.asarray(self.joint_ref_rad, dtype=float)
        object.__setattr__(self, "joint_ref_rad", ref[:, None, None, :])  # (K, 1, 1, n_joints): row k is (n, 1, …)
        object.__setattr__(self, "_rest", Command(
            joint_rad=ref[:0], omega_rad_s=np.full((1, 1), float(self.omega_rad_s)), wrench_B=np.zeros((1, 6)),
            saturated=np.zeros(1, dtype=bool), singular=np.zeros(1, dtype=bool)))

    def initial_memory(self, batch_shape: tuple[int, ...]) -> int:
        if tuple(batch_shape) != (1,):
            raise ValueError(f"the bench holds one arm: batch shape (1,), got {batch_shape}")
        return 0

    def step(self, measurement: Measurement, reference, memory: int) -> tuple[Command, int]:
        return replace(self._rest, joint_rad=self.joint_ref_rad[memory]), memory + 1


def fly_bench(vehicle: Vehicle, scenario: Scenario, config: RunConfig | None = None, *,
              low_level_hz: int = LOW_LEVEL_HZ) -> RunResult:
    """Return the :class:`RunResult` of a single-arm bench scenario, logged at the 500 Hz low-level rate.

    The first arm of ``vehicle`` is mounted on the bench. The propeller starts at its commanded speed
    (``propeller_speed_fraction`` of the rotor's maximum), as on the bench where it is spun up first. The run
    is the one loop (:func:`~twisttilt.sim.loop.fly_plant`) at the low-level rate with a :class:`BenchSchedule`
    for controller and no sensors read; the log has the bench's columns (:meth:`LogSchema.bench_columns`).
    """
    config = config or RunConfig(fidelity="multibody")
    if scenario.bench is None:
        raise ScenarioError(f"{scenario.source}: scenario {scenario.name!r} is not a single-arm bench scenario")
    if str(config.fidelity) != "multibody":
        raise ScenarioError(f"single-arm scenario {scenario.name!r} needs the multibody fidelity, "
                            f"got --fidelity {config.fidelity}")
    from twisttilt.models.multibody.plant import MultibodyPlant

    # One loop tick per low-level tick: the references change at 500 Hz, as the bench's MyRIO sets them.
    bench = replace(config, control_hz=low_level_hz)
    plant = MultibodyPlant(
        [vehicle], rates=bench.rates, initial_poses=np.zeros((1, 6)), effects=config.effects, seeds=[config.seed],
        single_arm=True, low_level_hz=low_level_hz, precession_feedforward=config.precession_feedforward,
        hardware=config.hardware,
    )
    arm = plant.arms[0]
    names = tuple(j.name for j in arm.joints)
    dt = 1.0 / low_level_hz
    t = np.arange(round(scenario.duration_s / dt) + 1) * dt
    joint_ref = scenario.bench.joint_reference(names, t)
    omega_cmd = scenario.bench.propeller_speed_fraction * arm.rotor.max_speed_rad_s
    if plant.index.prop_qvel[0] >= 0:
        plant.qvel[0, plant.index.prop_qvel[0]] = omega_cmd
    plant.omega_state[:] = omega_cmd

    flight = fly_plant(plant, BenchSchedule(joint_ref, omega_cmd), scenario, bench, arms=plant.arms, full_log=True,
                       measure=False)
    sig, s = flight.signals, slice(0, int(flight.rows[0]))
    cols = flight.schema.bench_log(
        t_s=flight.t_s[s], joint_ref_rad=sig["joint_cmd"][s, 0, 0], joint_rad=sig["joint_act"][s, 0, 0],
        omega_cmd_rad_s=sig["omega_cmd"][s, 0, 0], omega_rad_s=sig["omega_act"][s, 0, 0],
        extras={name: a[s, 0] for name, a in flight.extras.items()},
    )
    failure = flight.failure[0]
    return RunResult(log=Log(cols), completed=failure is None, failure=failure, config=config,
                     scenario=scenario, vehicle_name=vehicle.name)
