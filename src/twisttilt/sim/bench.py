"""Single-arm bench runs (section 4.3, Figs. 4.5, 4.8, 4.9): one arm with its housing fixed to the table,
joint references set by hand, the propeller held at a fixed speed by its ESC, no high-level control."""

from __future__ import annotations

import numpy as np

from twisttilt.clock import Rates
from twisttilt.scenarios import Scenario, ScenarioError
from twisttilt.sim.log import Log
from twisttilt.sim.logschema import LogSchema
from twisttilt.sim.loop import RunConfig, RunResult
from twisttilt.vehicle.params import Vehicle


def fly_bench(vehicle: Vehicle, scenario: Scenario, config: RunConfig | None = None, *,
              low_level_hz: int = 500) -> RunResult:
    """Return the :class:`RunResult` of a single-arm bench scenario, logged at the 500 Hz low-level rate.

    The first arm of ``vehicle`` is mounted on the bench. The propeller starts at its commanded speed
    (``propeller_speed_fraction`` of the rotor's maximum), as on the bench where it is spun up first.
    """
    from twisttilt.models.multibody.plant import MultibodyBackend

    config = config or RunConfig(fidelity="multibody")
    if scenario.bench is None:
        raise ScenarioError(f"{scenario.source}: scenario {scenario.name!r} is not a single-arm bench scenario")
    if str(config.fidelity) != "multibody":
        raise ScenarioError(f"single-arm scenario {scenario.name!r} needs the multibody fidelity, "
                            f"got --fidelity {config.fidelity}")
    rates = config.rates
    backend = MultibodyBackend(
        vehicle, rates=Rates(physics_hz=rates.physics_hz, control_hz=low_level_hz), initial_pose=np.zeros(6),
        effects=config.effects, seed=config.seed, single_arm=True, low_level_hz=low_level_hz,
    )
    arm = backend.arms[0]
    names = tuple(j.name for j in arm.joints)
    dt = 1.0 / low_level_hz
    t = np.arange(round(scenario.duration_s / dt) + 1) * dt
    joint_ref = scenario.bench.joint_reference(names, t)
    omega_cmd = scenario.bench.propeller_speed_fraction * arm.rotor.max_speed_rad_s
    if backend.index.prop_qvel[0] >= 0:
        backend.data.qvel[backend.index.prop_qvel[0]] = omega_cmd
    backend.omega_state[:] = omega_cmd

    K = len(t)
    joints = np.full((K, len(names)), np.nan)
    omega = np.full(K, np.nan)
    plant = backend.plant  # the n = 1 MultibodyPlant, whose log_arrays the schema names
    schema = LogSchema.of(backend.arms, plant.log_arrays())
    extras = {name: np.full((K, *a.shape[1:]), np.nan) for name, a in plant.log_arrays().items()}
    failure = None
    k_done = 0
    for k in range(K):
        backend.set_references(joint_ref[k], np.array([omega_cmd]))
        joint_now, omega_now = backend.actuator_state()
        joints[k] = joint_now[0]
        omega[k] = omega_now[0]
        for name, value in plant.log_arrays().items():
            extras[name][k] = value[0]
        k_done = k + 1
        failure = backend.failure()
        if failure is not None or k == K - 1:
            break
        backend.advance(backend.physics_per_low, np.zeros(3))

    s = slice(0, k_done)
    cols = schema.bench_log(t_s=t[s], joint_ref_rad=joint_ref[s], joint_rad=joints[s],
                            omega_cmd_rad_s=np.full(k_done, omega_cmd), omega_rad_s=omega[s],
                            extras={name: a[s] for name, a in extras.items()})
    return RunResult(log=Log(cols), completed=failure is None, failure=failure, config=config,
                     scenario=scenario, vehicle_name=vehicle.name)
