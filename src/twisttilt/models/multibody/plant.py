"""Multibody plant (docs/models.md): MuJoCo model + the 500 Hz Python-side actuator models + sensors.

Per physics tick MuJoCo integrates the 13 bodies with native gearmotor, BLDC/ESC and thrust actuators. Every
``physics_hz / low_level_hz`` ticks the Python side runs what the MyRIO and the ESC do at 500 Hz: encoder
quantization → joint PID (Table 5.2, volts) → H-bridge voltage; the ESC's PWM from the controller's nominal
PWM→speed map times the actual supply voltage; thrust and drag controls ``C_p ω²`` from the propellers'
actual speeds; the Stribeck friction excess; the battery. The controller sees only the fused pose-sensor
measurement at 100 Hz.

Batch = single: :class:`MultibodyPlant` holds ``n`` vehicles on one :class:`mujoco.batch.Batch` and runs the
low level and the sensors on ``(n, …)`` arrays; :class:`MultibodyBackend`, the plant of one :func:`fly` run,
is its ``n = 1`` case, so there is one implementation. MuJoCo's batch is bit-identical to stepping one
``MjData`` per simulation at any thread count, and per-vehicle models (mass properties, motor constants,
rotor coefficients, start position) are compiled from each plant vehicle exactly as a single run compiles
its own, then handed to the batch with ``Batch.set_models`` (see :class:`MultibodyPlant`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, replace
from types import SimpleNamespace

import mujoco
import mujoco.batch
import numpy as np

from twisttilt import kernels as ll
from twisttilt.clock import LOW_LEVEL_HZ, Rates
from twisttilt.kinematics import thrust_vectors_B
from twisttilt.models import actuators as act
from twisttilt.models import hardware as hwm
from twisttilt.models.effects import Effects
from twisttilt.models.environment import Payload, PlantEnvironment, drag_force_W, environment_log, wind_history
from twisttilt.models.multibody.builder import (
    ENCLOSURE_LABELS,
    ModelIndex,
    MultibodyOptions,
    build_model,
    enclosure_side_touched,
    pose_sensor_suite,
)
from twisttilt.models.sensors import NormalBlocks, SensorParams, fuse, initial_sensor_state, sensor_step
from twisttilt.models.signals import Command, Failure, FailureKind, Measurement
from twisttilt.models.wrench import wrench_matrix
from twisttilt.rotations import QUAT_TO_MAT, euler_zyx2mat, mat2quat_wxyz, quat_wxyz2mat
from twisttilt.vehicle.params import JointLoopGains, Vehicle

MAX_STALE_TICKS = 50
"""A run fails when both pose sensors have been silent this many 100 Hz ticks (0.5 s)."""

_TWO_PI = 2.0 * np.pi
_N_WARNINGS = int(mujoco.mjtWarning.mjNWARNING)


@dataclass(frozen=True, slots=True)
class _Motors:
    """Per-vehicle, per-arm, per-joint gearmotor constants as arrays (n, n_arms, n_joints)."""

    kt: np.ndarray
    N: np.ndarray
    R: np.ndarray
    supply_V: np.ndarray
    counts: np.ndarray
    stribeck_N_m: np.ndarray
    stribeck_velocity_rad_s: np.ndarray


def _stack(vehicles: Sequence[Vehicle], arms_of, get) -> np.ndarray:
    """Return ``get(item)`` over ``arms_of(vehicle)`` stacked per vehicle: (n, …)."""
    return np.array([[get(x) for x in arms_of(v)] for v in vehicles], dtype=float)


def _propeller_motors(vehicles: Sequence[Vehicle], rotors_of) -> SimpleNamespace:
    """Return a duck-typed PropellerMotor whose constants are ``(n, n_arms)`` arrays, for the actuator functions."""
    return SimpleNamespace(**{
        f: _stack(vehicles, rotors_of, lambda r, f=f: getattr(r.motor, f))
        for f in ("torque_constant_N_m_A", "resistance_ohm", "current_limit_A", "no_load_current_A")
    })


def _joint_inertia(arm, j: int) -> float:
    """Return the inertia about joint j of ``arm`` of everything it moves, at zero angles (from the Vehicle)."""
    total = 0.0
    for joint in arm.joints[j:]:
        total += joint.link.inertia_about_origin_axis(arm.joints[j].axis)
    total += arm.rotor.link.inertia_about_origin_axis(arm.joints[j].axis)
    return total


def _make_ideal_servos(model: mujoco.MjModel, index: ModelIndex, arms, bandwidth_rad_s: float) -> None:
    """Turn every gearmotor of ``model`` into a stiff position servo (ctrl = angle), critically damped at
    ``bandwidth_rad_s``."""
    for a, arm in enumerate(arms):
        for j in range(len(arm.joints)):
            act_id = index.joint_actuator[a, j]
            inertia = _joint_inertia(arm, j) + model.dof_armature[index.joint_qvel[a, j]]
            kp = inertia * bandwidth_rad_s**2
            kv = 2.0 * inertia * bandwidth_rad_s
            model.actuator_dyntype[act_id] = mujoco.mjtDyn.mjDYN_NONE
            model.actuator_gainprm[act_id, :3] = [kp, 0, 0]
            model.actuator_biasprm[act_id, :3] = [0, -kp, -kv]
            model.actuator_ctrllimited[act_id] = 0
            model.actuator_forcelimited[act_id] = 0


def plant_model(vehicle: Vehicle, options: MultibodyOptions, effects: Effects) -> tuple[mujoco.MjModel, ModelIndex]:
    """Return the compiled MuJoCo model of one plant vehicle with the effects' post-compile edits, and its index."""
    model, index = build_model(vehicle, options)
    arms = vehicle.arms[:1] if options.single_arm else vehicle.arms
    if effects.ideal_actuators:
        _make_ideal_servos(model, index, arms, effects.ideal_servo_bandwidth_rad_s)
    if not effects.esc_asymmetry:
        lim = model.actuator_forcerange[index.prop_actuator, 1].copy()
        model.actuator_forcerange[index.prop_actuator, 0] = -lim
    return model, index


def _same_structure(a: ModelIndex, b: ModelIndex) -> bool:
    fields = ("joint_qpos", "joint_qvel", "prop_qvel", "joint_actuator", "prop_actuator", "thrust_actuator",
              "enclosure_sensordata")
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in fields) and (
        (a.free_qpos is None) == (b.free_qpos is None))


class MultibodyPlant:
    """``n`` multibody vehicles with their low-level loops and sensors, stepped together; ``(n, …)`` arrays.

    A :class:`~twisttilt.models.plant.Plant`: the loop drives it through observe → actuate → advance.

    Each vehicle has its own plant (``vehicles[i]``: mass properties, motors, rotor coefficients, supply; all
    with one structure), start pose ``initial_poses[i]`` ``(6,)`` (position m, ZYX Euler rad), noise stream
    ``np.random.default_rng(seeds[i])`` and sensor-noise factor ``sensor_noise_scale[i]``. Vehicle i's
    trajectory depends on nothing else: the batch is bit-identical to one MjData per vehicle, and the
    Python side is elementwise over the vehicle axis.

    ``hardware``: the parameters of the hardware effects (:class:`~twisttilt.models.hardware.HardwareParams`) that
    ``effects`` switches on; None loads the vehicle's hardware set (the shipped ``dissertation-2022`` one for an
    ``ideal`` vehicle).

    ``supply_compensation``: the ESC divides the PWM→speed map by the supply voltage the low level last measured
    instead of the nominal voltage the map was made at (section 6.7); False (the default here) is the
    dissertation's vehicle. ``RunConfig.supply_compensation`` (True) sets it for flights.

    Per-vehicle MuJoCo parameters: each distinct (vehicle, start position) is compiled as a single run would
    compile it, and the batch runs simulation i on that model (``Batch.set_models``). Expanding model fields
    (``Batch.expand``) would not do: a different mass also changes ``stat.meaninertia``, which scales the
    contact solver's tolerance and cannot be expanded, so the platform contact would differ from the single run.
    """

    def __init__(
        self, vehicles: Sequence[Vehicle], *, rates: Rates, initial_poses: np.ndarray, effects: Effects,
        seeds: Sequence[int], platform: bool = False, enclosure: bool = False, single_arm: bool = False,
        low_level_hz: int = LOW_LEVEL_HZ, derivative_filter_s: float | None = None,
        sensor_noise_scale: float | np.ndarray = 1.0, threads: int = 0, nominal_vehicle: Vehicle | None = None,
        integrator: str = "RK4", precession_feedforward: bool = False,
        environment: PlantEnvironment | None = None, duration_s: float = 0.0, supply_compensation: bool = False,
        hardware: hwm.HardwareParams | None = None,
    ) -> None:
        poses, noise_scale = self._checked_inputs(
            vehicles, rates=rates, initial_poses=initial_poses, seeds=seeds, low_level_hz=low_level_hz,
            sensor_noise_scale=sensor_noise_scale)
        self.n = len(vehicles)
        self.vehicles = tuple(vehicles)
        self.vehicle = vehicles[0]
        self.effects = effects
        self.rates = rates
        self.low_dt_s = 1.0 / low_level_hz
        self.physics_per_low = rates.physics_hz // low_level_hz
        # The joint loops cancel the propellers' precession torque on the joints (eq. 4.24–4.25, the feed-forward
        # section 4.3.3 tried on the bench; issue 13), from the commanded speeds and the encoders' rates.
        self.precession_feedforward = bool(precession_feedforward)
        # The ESC map scaled to the measured supply voltage (section 6.7 asks for it; issue 13), else the map at the
        # nominal voltage it was made at, as the dissertation's vehicle flew.
        self.supply_compensation = bool(supply_compensation)
        # The hardware's flaws (section 6.7): their parameters from the vehicle's hardware set (the shipped one when
        # the vehicle is "ideal" but an effect is switched on by hand).
        hw = hardware
        if effects.hardware and hw is None:
            name = getattr(vehicles[0], "hardware", "ideal")
            hw = hwm.load_hardware(name if name != "ideal" else "dissertation-2022")
        self.hw = hw
        n_chain = max((len(a.joints) for a in vehicles[0].arms), default=0)
        options = MultibodyOptions(
            timestep_s=rates.physics_dt_s, offset_masses=effects.offset_masses, friction=effects.friction,
            inductance=effects.inductance and not effects.ideal_actuators,
            spinning_propellers=effects.gyroscopic and not effects.ideal_actuators,
            platform=platform, enclosure=enclosure, single_arm=single_arm, integrator=integrator,
            payload_positions_m=tuple(p.position_B_m for p in environment.payloads) if environment else (),
            frame_flex=((hw.flex_root_radius_m, hw.flex_stiffness_N_m_rad, hw.flex_damping_N_m_s_rad)
                        if effects.frame_flex else None),
            backlash_rad=(tuple(hw.backlash_rad[min(k, 1)] for k in range(n_chain)) if effects.backlash else None),
            wire_range_rad=(hw.wire_range_rad if effects.joint_wires and not hw.slip_rings else None),
        )
        self._compile_batch(options, poses, threads=threads)
        self._bind_state()
        self._state_maps()
        arms_of = (lambda v: v.arms[:1]) if single_arm else (lambda v: v.arms)
        self.arms = arms_of(self.vehicle)
        self.n_arms = len(self.arms)
        self.n_joints = self.index.joint_qpos.shape[1]
        self._place(poses)
        self._actuator_constants(arms_of)
        self._low_level_state(arms_of, nominal_vehicle, derivative_filter_s)
        self._sensors(seeds, noise_scale)
        self._environment(environment, seeds, duration_s)
        self._hardware(seeds, poses)

    def _hardware(self, seeds: Sequence[int], poses: np.ndarray) -> None:
        """Set up the hardware effects' per-vehicle draws (zero offsets, rotor and ESC spread, snags, the pose link)
        from each vehicle's :func:`~twisttilt.models.hardware.hardware_rng`, and the tether and floor geometry."""
        e, hw, n, na, nj = self.effects, self.hw, self.n, self.n_arms, self.n_joints
        self.zero_offset_rad = np.zeros((n, na, nj))
        self.thrust_spread = np.ones((n, na))
        self.esc_gain = np.ones((n, na))
        self._snags = self._transport = self._tether = self._rotor_drag = self._mount = None
        self._ground = self._hardware_forces = False
        self._frame_com_m = np.array([v.body.com_m for v in self.vehicles], dtype=float)
        if hw is None:
            return
        rngs = [hwm.hardware_rng(s) for s in seeds]
        # The draws in a fixed order per vehicle, whichever effects are on, so one effect's ablation leaves the
        # others' draws unchanged.
        for i, g in enumerate(rngs):
            offsets = hwm.draw_zero_offsets(g, hw.zero_offset_std_rad[:nj] + (0.0,) * max(nj - 2, 0), na)
            thrust = hwm.draw_spread(g, hw.thrust_coefficient_std, na)
            gain = hwm.draw_spread(g, hw.esc_gain_std, na)
            if e.zero_offsets:
                self.zero_offset_rad[i] = offsets
            if e.rotor_spread:
                self.thrust_spread[i], self.esc_gain[i] = thrust, gain
        if e.rotor_spread:
            self._arm_par[..., ll.A_C_P] = self.C_p * self.thrust_spread
        self.floor_z_m = poses[:, 2] - hw.floor_below_start_m
        free = self._free is not None
        if e.joint_wires and not hw.slip_rings and hw.snag_rate_per_s > 0:
            self._snags = hwm.SnagProcess([np.random.default_rng(g.integers(2**63)) for g in rngs], na * nj,
                                          rate_per_s=hw.snag_rate_per_s, torque_N_m=hw.snag_torque_N_m,
                                          duration_s=hw.snag_duration_s)
        if e.pose_transport and free:
            self._transport = hwm.PoseTransport(
                [np.random.default_rng(g.integers(2**63)) for g in rngs], 18, rate_hz=self.sensor_params.rate_hz,
                latency_s=hw.wifi_latency_s, jitter_s=hw.wifi_jitter_s,
                loss_enter_probability=hw.loss_enter_probability,
                loss_leave_probability=hw.loss_leave_probability, max_delay_ticks=hw.max_delay_ticks)
        if e.tether and free and hw.tether_cables > 0:
            attach = hwm.tether_attach_points_B(hw, [a.azimuth_rad for a in self.arms])
            p, _, R, _ = self._truth()
            self._truth_now = None
            self._tether = (attach, p[:, None, :] + attach @ R.swapaxes(-1, -2), np.arctan2(R[:, 1, 0], R[:, 0, 0]))
        if e.ground_effect and free:
            self._ground = True
            self._rotor_B_m = np.array([a.p_BA_m for a in self.arms])  # (n_arms, 3) rotor centres in B
            self._rotor_radius_m = np.array([0.5 * a.rotor.diameter_m for a in self.arms])
        self._hardware_forces = self._tether is not None
        if e.sensor_mount and free and any(hw.mount_std_rad):
            self._mount = np.stack([hwm.draw_mount_misalignment(hwm.mount_rng(s), hw.mount_std_rad) for s in seeds])
        if e.rotor_drag and free and hw.rotor_drag_ratio > 0:
            # the thrust sites' positions and axes (MuJoCo outputs, fresh after every step), bound only here: a
            # plant without the effect registers no extra output
            self._site_xpos, self._site_xmat = self.batch.bind("site_xpos"), self.batch.bind("site_xmat")
            self._rotor_drag = (np.array([0.5 * a.rotor.diameter_m for a in self.arms]),
                                self.C_p * self.thrust_spread)

    def hardware_forces_W(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the tether's total force ``(n, 3)`` N in W and its moment about B ``(n, 3)`` N·m in W at the
        present state (zeros without the tether effect)."""
        out_F, out_M = np.zeros((self.n, 3)), np.zeros((self.n, 3))
        if self._tether is None:
            return out_F, out_M
        attach_B, rest_W, start_yaw = self._tether
        g = self.batch.state[:, self._free]
        R = quat_wxyz2mat(g[:, None, 3:7] / np.linalg.norm(g[:, 3:7], axis=-1)[:, None, None])[:, 0]
        arm_W = attach_B @ R.swapaxes(-1, -2)  # (n, k, 3)
        F = hwm.tether_force_W(g[:, None, :3] + arm_W, rest_W, self.floor_z_m, hw=self.hw,
                               gravity_m_s2=self.vehicle.gravity_m_s2)
        M = np.cross(arm_W, F).sum(1)
        if self.hw.tether_twist_N_m_rad > 0:  # the cables wound about one another: a couple
            M = M + hwm.tether_twist_moment_W(R, start_yaw, hw=self.hw)
        return F.sum(1), M

    def rotor_drag_forces_W(self) -> np.ndarray:
        """Return each rotor's in-plane drag ``(n, n_arms, 3)`` N in W at the present state
        (:func:`~twisttilt.models.hardware.rotor_drag_W`: the hub's velocity from the frame's twist, the axis from
        the thrust site); zeros without the effect."""
        if self._rotor_drag is None:
            return np.zeros((self.n, self.n_arms, 3))
        radius_m, C_p = self._rotor_drag
        ix = self.index
        g = self.batch.state[:, self._free]
        R = quat_wxyz2mat(g[:, None, 3:7] / np.linalg.norm(g[:, 3:7], axis=-1)[:, None, None])[:, 0]
        w_W = np.einsum("nij,nj->ni", R, g[:, 10:13])
        hub_W = self._site_xpos[:, ix.thrust_site] - g[:, None, :3]  # (n, n_arms, 3) from B
        v_hub = g[:, None, 7:10] + np.cross(w_W[:, None, :], hub_W)
        axis = self._site_xmat[:, ix.thrust_site].reshape(self.n, self.n_arms, 3, 3)[..., :, 2]  # z column
        return hwm.rotor_drag_W(v_hub, axis, self.rotor_speeds(), C_p, radius_m, drag_ratio=self.hw.rotor_drag_ratio)

    def ground_effect_gain(self) -> np.ndarray:
        """Return each rotor's ground-effect thrust gain ``(n, n_arms)`` at the present state (ones without it)."""
        if not self._ground:
            return np.ones((self.n, self.n_arms))
        g = self.batch.state[:, self._free]
        R = quat_wxyz2mat(g[:, None, 3:7] / np.linalg.norm(g[:, 3:7], axis=-1)[:, None, None])[:, 0]
        z = g[:, None, 2] + np.einsum("nj,aj->na", R[:, 2, :], self._rotor_B_m)  # rotor centres' heights in W
        return hwm.ground_effect_gain(z - self.floor_z_m[:, None], self._rotor_radius_m,
                                      min_height_rotor_radii=self.hw.ground_min_height_rotor_radii)

    def _environment(self, environment: PlantEnvironment | None, seeds: Sequence[int], duration_s: float) -> None:
        """Set up the scenario's payloads (attached at their ``t_s``) and wind (drag at B every 500 Hz tick)."""
        env = environment if environment is not None and not environment.empty else None
        self._pending: list[tuple[int, Payload]] = list(enumerate(env.payloads)) if env is not None else []
        self._has_payloads = bool(self._pending)
        self.payload_kg = np.zeros(self.n)
        self.wind = env.wind if env is not None else None
        self.wind_now = self.drag_W_N = None
        if self.wind is not None:
            if self._free is None:
                raise ValueError("wind needs a free-flying vehicle (not the single-arm bench)")
            self._wind = wind_history(self.wind, duration_s=duration_s, seeds=seeds)
            # xfrc_applied acts at the frame body's own centre of mass; the drag acts at B, R c_frame away from it.
            self._frame_com_B_m = np.array([v.body.com_m for v in self.vehicles], dtype=float)
            self._update_drag()

    def _update_drag(self) -> None:
        """Set the air velocity ``wind_now`` and the drag at B ``drag_W_N`` ``(n, 3)`` at the present state."""
        g = self.batch.state[:, self._free]
        R = quat_wxyz2mat(g[:, None, 3:7] / np.linalg.norm(g[:, 3:7], axis=-1)[:, None, None])[:, 0]
        self.wind_now = self._wind.at(self.time_s)
        self.drag_W_N = drag_force_W(self.wind_now, g[:, 7:10], R, aero=self.wind.aero)
        self._drag_R = R

    def air_drag_W_N(self) -> np.ndarray:
        """Return the wind's drag at B ``(n, 3)`` N in W at the present state and time (the force :meth:`advance`
        applies next); needs a scenario with wind."""
        if self.wind is None:
            raise ValueError("this plant has no wind")
        self._update_drag()
        return self.drag_W_N

    def attach_payload(self, k: int, payload: Payload) -> None:
        """Give payload body k its mass and inertia in every vehicle's model now, and rerun ``mj_setConst`` so the
        constants derived from the masses (subtree masses, inverse weights) follow; the state is unchanged, so the
        payload attaches moving with the body."""
        body = int(self.index.payload_bodies[k])
        current = self.batch.models
        models = [self.model] if current is None else ([current] if isinstance(current, mujoco.MjModel)
                                                       else list(current))
        seen: set[int] = set()
        for model in models:
            if id(model) in seen:
                continue
            seen.add(id(model))
            model.body_mass[body] = payload.mass_kg
            model.body_inertia[body] = payload.inertia_kg_m2
            mujoco.mj_setConst(model, mujoco.MjData(model))
        self.batch.set_models(models[0] if len(models) == 1 else models)
        self.payload_kg = self.payload_kg + payload.mass_kg

    @staticmethod
    def _checked_inputs(vehicles: Sequence[Vehicle], *, rates: Rates, initial_poses: np.ndarray,
                        seeds: Sequence[int], low_level_hz: int,
                        sensor_noise_scale: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the start poses ``(n, 6)`` and the sensor-noise factors ``(n,)``, after checking the inputs."""
        n = len(vehicles)
        if n < 1:
            raise ValueError("a multibody plant needs at least one vehicle")
        if rates.physics_hz % low_level_hz or low_level_hz % rates.control_hz:
            raise ValueError(
                f"low-level rate {low_level_hz} Hz must divide the physics rate {rates.physics_hz} Hz and be a "
                f"multiple of the control rate {rates.control_hz} Hz"
            )
        poses = np.asarray(initial_poses, dtype=float).reshape(n, 6)
        if len(seeds) != n:
            raise ValueError(f"expected {n} seeds, got {len(seeds)}")
        noise_scale = np.broadcast_to(np.asarray(sensor_noise_scale, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(noise_scale) & (noise_scale >= 0)):
            raise ValueError(f"sensor_noise_scale must be finite and ≥ 0, got {sensor_noise_scale!r}")
        return poses, noise_scale

    def _compile_batch(self, options: MultibodyOptions, poses: np.ndarray, *, threads: int) -> None:
        """Compile each vehicle's MuJoCo model and put them on one batch: ``index``, ``model``, ``batch``.

        One compile per distinct (vehicle, start position): a batch of copies shares one model.
        """
        cache: dict[tuple, mujoco.MjModel] = {}
        models = []
        for i, v in enumerate(self.vehicles):
            start = tuple(float(x) for x in poses[i, :3])
            key = (id(v), start)
            if key not in cache:
                cache[key], index = plant_model(v, replace(options, initial_position_m=start), self.effects)
                if i == 0:
                    self.index = index
                elif not _same_structure(index, self.index):
                    raise ValueError(f"plant vehicle {i} ({v.name}) has another multibody structure than vehicle 0")
            models.append(cache[key])
        self.model = models[0]
        self.batch = mujoco.batch.Batch(self.model, nsim=self.n, nthread=1 if self.n == 1 else threads)
        if len(cache) > 1:
            self.batch.set_models(models)

    def _bind_state(self) -> None:
        """Bind the batch's state arrays ``(n, …)`` that the plant reads and writes in place."""
        b = self.batch
        self.qpos, self.qvel, self.ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self.qfrc_applied, self.xfrc_applied = b.bind("qfrc_applied"), b.bind("xfrc_applied")
        self.qfrc_bias = b.bind("qfrc_bias")
        self.sensordata = b.bind("sensordata") if self.index.enclosure_sensordata.size else None

    def _place(self, poses: np.ndarray) -> None:
        """Put each free-flying vehicle at its start pose ``(n, 6)`` (position m, ZYX Euler rad)."""
        ix = self.index
        if ix.free_qpos is not None:
            self.qpos[:, ix.free_qpos[:3]] = poses[:, :3]
            self.qpos[:, ix.free_qpos[3:]] = mat2quat_wxyz(euler_zyx2mat(poses[:, None, 3:]))[:, 0]

    def _actuator_constants(self, arms_of) -> None:
        """Stack every vehicle's gearmotor, propeller-motor, rotor and supply constants to ``(n, …)`` arrays."""
        vehicles, n = self.vehicles, self.n
        joints_of = lambda v: [j.motor for a in arms_of(v) for j in a.joints]  # noqa: E731
        shape = (n, self.n_arms, self.n_joints)

        def per_joint(get) -> np.ndarray:
            return _stack(vehicles, joints_of, get).reshape(shape)

        self.motors = _Motors(
            kt=per_joint(lambda mo: mo.torque_constant_N_m_A), N=per_joint(lambda mo: mo.gear_ratio),
            R=per_joint(lambda mo: mo.resistance_ohm), supply_V=per_joint(lambda mo: mo.supply_V),
            counts=per_joint(lambda mo: mo.encoder_counts_per_rev),
            stribeck_N_m=per_joint(lambda mo: mo.stribeck_N_m),
            stribeck_velocity_rad_s=per_joint(lambda mo: mo.stribeck_velocity_rad_s),
        )
        self._count_per_rad = self.motors.counts / _TWO_PI
        self._rad_per_count = _TWO_PI / self.motors.counts
        # Duck-typed PropellerMotor / Supply with per-vehicle (n, n_arms) / (n,) arrays for the actuator functions.
        props = lambda v: [a.rotor for a in arms_of(v)]  # noqa: E731
        self.prop = _propeller_motors(vehicles, props)
        self.C_p = _stack(vehicles, props, lambda r: r.thrust_coefficient_N_s2)
        self.C_tau = _stack(vehicles, props, lambda r: r.drag_coefficient_N_m_s2)
        # Spinning inertia about the spin axis (propeller + motor bell) for the welded-propeller ablation.
        self.prop_inertia = _stack(vehicles, props, lambda r: r.link.inertia_kg_m2[2] + r.motor.rotor_inertia_kg_m2)
        self._arrays = self.vehicle.arrays()
        self._W = np.stack([wrench_matrix(v) for v in vehicles])  # (n, 6, 3 n_arms)
        self.supply = SimpleNamespace(**{
            f: np.array([getattr(v.supply, f) for v in vehicles])
            for f in ("nominal_V", "empty_V", "internal_resistance_ohm", "capacity_Ah")
        })
        self.nominal_V = self.supply.nominal_V

    def _low_level_state(self, arms_of, nominal_vehicle: Vehicle | None, derivative_filter_s: float | None) -> None:
        """Set up the 500 Hz low level: the ESC's PWM→speed map, the Table 5.2 joint-loop gains, the loops' start
        (arms held against gravity), the per-tick arrays it updates in place, packed for the kernel
        (:meth:`_low_level_tables`); the clock at 0 and no vehicle failed yet."""
        b, ix, n, arms, vehicles = self.batch, self.index, self.n, self.arms, self.vehicles
        shape = (n, self.n_arms, self.n_joints)
        props = lambda v: [a.rotor for a in arms_of(v)]  # noqa: E731
        # The ESC's PWM→speed map is the controller's (docs/conventions.md): built from the nominal vehicle, so a plant
        # with another supply voltage, C_τ or motor reaches another speed for the same duty (section 6.4.2).
        esc = [nominal_vehicle] * n if nominal_vehicle is not None else vehicles
        self.esc_motor = _propeller_motors(esc, props)
        self.esc_C_tau = _stack(esc, props, lambda r: r.drag_coefficient_N_m_s2)
        self.esc_nominal_V = np.array([v.supply.nominal_V for v in esc])

        # Table 5.2: each joint's loop from the vehicle (the first vehicle's: the MyRIO runs the same loops on every
        # vehicle of a batch), stacked to the (n_arms, n_joints) batch; derivative_filter_s overrides their filter.
        self.loop_gains = JointLoopGains.of_joints([a.joints for a in arms], derivative_filter_s=derivative_filter_s)
        # The run starts at rest with the arms already held (the MyRIO homes and settles them first):
        # each joint integrator holds its gravity load, V = τ_bias / (N k_t / R).
        b.forward()
        mo = self.motors
        holding_V = self.qfrc_bias[:, ix.joint_qvel] / (mo.N * mo.kt / mo.R)
        # The loop and supply states' arrays, and the per-tick arrays below, are updated in place by the low level.
        self.loop_state = act.JointLoopState.initial(self.qpos[:, ix.joint_qpos], integral_V=holding_V)
        self.supply_state = act.SupplyState.full((n,))
        self.stribeck_eps = np.array([[
            [act.stribeck_smoothing_velocity(motor=a.joints[j].motor, inertia_kg_m2=_joint_inertia(a, j)
                                             + a.joints[j].motor.armature_kg_m2, dt_s=self.low_dt_s)
             for j in range(self.n_joints)] for a in arms_of(v)] for v in vehicles
        ])
        self.joint_ref = np.zeros(shape)
        self.open_loop_V = np.full(shape, np.nan)  # NaN: the joint's loop is closed (see set_open_loop_volts)
        self.omega_cmd = np.zeros((n, self.n_arms))
        self.duty = np.zeros((n, self.n_arms))
        self.omega_state = np.zeros((n, self.n_arms))  # only used when the propellers do not spin in MuJoCo
        self.terminal_V = self.nominal_V.copy()
        self.prop_current_A = np.zeros((n, self.n_arms))
        self.joint_volts = np.zeros(shape)
        self.feedforward_V = np.zeros(shape)  # the precession feed-forward of the last tick, V (0 when off)
        self.charge_As = np.zeros((n, self.n_arms))
        self.esc_current_A = np.zeros((n, self.n_arms))  # supply side of each ESC (duty × motor current), A
        self.esc_charge_As = np.zeros((n, self.n_arms))  # its running integral, A·s
        self.supply_charge_As = np.zeros(n)
        self._low_level_tables()
        self.time_s = 0.0
        self.failures: list[Failure | None] = [None] * n
        self.alive = np.ones(n, dtype=bool)  # vehicles still stepped (a failed one is frozen by its owner)

    def _sensors(self, seeds: Sequence[int], noise_scale: np.ndarray) -> None:
        """Set up the pose sensors: their parameters, one noise stream per vehicle, and their state at the start."""
        effects = self.effects
        self.sensor_params = SensorParams.from_suite(
            pose_sensor_suite(self.vehicle), noise=effects.sensor_noise, latency=effects.latency,
            dropouts=effects.dropouts,
        )
        self.noise_scale = None if np.all(noise_scale == 1.0) else noise_scale
        # One stream per vehicle, drawn in blocks of ticks: the numbers of one draw per tick, fewer calls.
        self.rng = NormalBlocks([np.random.default_rng(s) for s in seeds])
        self._truth_now: tuple[np.ndarray, ...] | None = None
        p, v, R, w = self._truth()
        self.sensor_state = initial_sensor_state(p, R, params=self.sensor_params, v_WB_m_s=v, w_WB_B_rad_s=w)
        self._truth_now = None  # a set-up may still poke the state (the bench spins the propellers up)
        self.last_measurement: Measurement | None = None

    def _state_maps(self) -> None:
        """Precompute columns of the batch's state rows, which the truth and the low level read and write.

        qpos, qvel, ctrl and qfrc_applied are slices of one ``(n, nstate)`` row array, so the free joint comes out
        in one fancy index, and the compiled low level finds every joint angle and rate, rotor speed and control
        by its column.
        """
        ix, st = self.index, self.batch.state

        def col(view) -> int:
            return (view.ctypes.data - st.ctypes.data) // st.itemsize

        qpos0, qvel0, ctrl0, qfrc0 = col(self.qpos), col(self.qvel), col(self.ctrl), col(self.qfrc_applied)
        self._free = None if ix.free_qpos is None else np.concatenate([qpos0 + ix.free_qpos, qvel0 + ix.free_qvel])
        # (5, n_arms · n_joints): angle, rate, actuator control, applied torque, dof (a column of qfrc_bias)
        self._joint_cols = np.stack([qpos0 + ix.joint_qpos.ravel(), qvel0 + ix.joint_qvel.ravel(),
                                     ctrl0 + ix.joint_actuator.ravel(), qfrc0 + ix.joint_qvel.ravel(),
                                     ix.joint_qvel.ravel()]).astype(np.int64)
        # (3, n_arms): rotor speed, ESC control (−1: welded propellers), thrust control
        spinning = ix.prop_qvel[0] >= 0
        none = np.full(ix.prop_qvel.shape, -1)
        self._arm_cols = np.stack([qvel0 + ix.prop_qvel if spinning else none,
                                   ctrl0 + ix.prop_actuator if spinning else none,
                                   ctrl0 + ix.thrust_actuator]).astype(np.int64)

    def _low_level_tables(self) -> None:
        """Pack the constants of the compiled low level (:mod:`twisttilt.kernels`) and its call's arguments.

        Every array the kernel reads or updates is allocated here once and only ever changed in place, so one
        tuple of arguments serves the whole run.
        """
        n, na, e, mo = self.n, self.n_arms, self.effects, self.motors
        shape = (n, na, self.n_joints)
        spinning = self._arm_cols[0, 0] >= 0
        g = self.loop_gains
        joint = np.empty((*shape, ll.J_COUNT))
        columns = {
            ll.J_COUNT_PER_RAD: self._count_per_rad, ll.J_RAD_PER_COUNT: self._rad_per_count,
            ll.J_KP: g.kp, ll.J_KI: g.ki, ll.J_KD: g.kd,
            ll.J_FILTER: self.low_dt_s / (g.derivative_filter_s + self.low_dt_s),
            ll.J_INTEGRAL_LIMIT: g.integral_limit_V, ll.J_RAIL: np.abs(mo.supply_V), ll.J_SUPPLY: mo.supply_V,
            ll.J_PWM_STEP: mo.supply_V * act.PWM_RESOLUTION, ll.J_PWM_RESOLUTION: act.PWM_RESOLUTION,
            ll.J_STRIBECK: -mo.stribeck_N_m, ll.J_TORQUE_PER_V: mo.N * mo.kt / mo.R,
        }
        for c, value in columns.items():
            joint[..., c] = value
        pr = self.prop
        arm = np.empty((n, na, ll.A_COUNT))
        for c, value in {ll.A_KT: pr.torque_constant_N_m_A, ll.A_R: pr.resistance_ohm, ll.A_I_MAX: pr.current_limit_A,
                         ll.A_I_NO_LOAD: pr.no_load_current_A, ll.A_C_P: self.C_p, ll.A_C_TAU: self.C_tau,
                         ll.A_INERTIA: self.prop_inertia,
                         ll.A_SPIN: np.array([a.rotor.spin for a in self.arms], dtype=float)}.items():
            arm[..., c] = value
        esc = np.empty((n, na, ll.E_COUNT))
        em = self.esc_motor
        for c, value in {ll.E_KT: em.torque_constant_N_m_A, ll.E_R: em.resistance_ohm, ll.E_C_TAU: self.esc_C_tau,
                         ll.E_I_NO_LOAD: em.no_load_current_A, ll.E_NOMINAL_V: self.esc_nominal_V[:, None]}.items():
            esc[..., c] = value
        if np.any(esc[..., ll.E_NOMINAL_V] <= 0):
            raise ValueError(f"nominal supply must be > 0, got {self.esc_nominal_V}")
        self._esc_par = esc
        self._arm_par = arm
        su = self.supply
        supply = np.stack([su.empty_V, su.nominal_V, su.internal_resistance_ohm, su.capacity_Ah], -1)
        mode = ((ll.MODE_ENCODER if e.encoder_quantization else 0) | (ll.MODE_FRICTION if e.friction else 0)
                | (0 if e.esc_asymmetry else ll.MODE_ESC_BRAKES) | (ll.MODE_BATTERY if e.battery else 0)
                | (ll.MODE_IDEAL if e.ideal_actuators else 0) | (ll.MODE_SPINNING if spinning else 0)
                | (ll.MODE_PRECESSION_FF if self.precession_feedforward else 0))
        # Each arm's α and β among the flattened joints (the feed-forward of eq. 4.24–4.25 is for x–y arms).
        xy = [tuple(j.axis for j in a.joints) == ("x", "y") for a in self.arms]
        if self.precession_feedforward and not all(xy):
            raise ValueError("the precession feed-forward needs every arm's joints to be the x-y (alpha, beta) pair")
        self._arm_joints = np.array([[a * self.n_joints, a * self.n_joints + 1] if ok else [-1, -1]
                                     for a, ok in enumerate(xy)], dtype=np.int64)
        # Stribeck excess: exp and tanh from NumPy (docs/performance.md), on the joint rates gathered into a buffer.
        self._stribeck = e.friction and not e.ideal_actuators
        self._stribeck_exp = np.zeros((n, joint.shape[1] * joint.shape[2]))
        self._stribeck_tanh = np.zeros_like(self._stribeck_exp)
        self._joint_rate_rad_s = np.zeros_like(self._stribeck_exp)
        self._stribeck_velocity_rad_s = mo.stribeck_velocity_rad_s.reshape(n, -1)
        self._stribeck_smoothing_rad_s = self.stribeck_eps.reshape(n, -1)

        def flat(a: np.ndarray) -> np.ndarray:
            """Return the (n, n_arms · n_joints) view of a contiguous joint array (the kernel updates the original)."""
            out = a.reshape(n, -1)
            if not np.shares_memory(out, a):
                raise RuntimeError("the low level's joint arrays must be contiguous")
            return out

        ls, ss = self.loop_state, self.supply_state
        self._tick_args = (
            self.batch.state, self._joint_cols, self._arm_cols, self._arm_joints, joint.reshape(n, -1, ll.J_COUNT),
            arm, supply, mode, self.low_dt_s, flat(self.joint_ref), flat(self.open_loop_V), self.qfrc_bias,
            self._stribeck_exp, self._stribeck_tanh,
            flat(ls.integral_V), flat(ls.previous_measured_rad), flat(ls.derivative_rad_s), flat(self.feedforward_V),
            flat(self.joint_volts),
            self.duty, self.omega_cmd, self.omega_state, self.prop_current_A, self.charge_As,
            self.esc_current_A, self.esc_charge_As,
            self.terminal_V, self.supply_charge_As, ss.state_of_charge, ss.charge_drawn_As,
        )

    # ------------------------------------------------------------------------------------------- interface
    def _read_truth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return the true (p_WB m, v_WB m/s, unit q_WB w first with w ≥ 0, w_B rad/s, R_WB) of every vehicle.

        Read once per control tick: :meth:`observe` and :meth:`true_state` of one tick share it, until
        :meth:`advance` moves the state on.
        """
        if self._truth_now is not None:
            return self._truth_now
        if self._free is None:
            self._truth_now = self._fixed_base_truth
            return self._truth_now
        else:
            g = self.batch.state[:, self._free]
            # MuJoCo keeps the free joint's quaternion unit to rounding; normalised with w ≥ 0 it is what
            # mat2quat_wxyz(R) would give for R below, without its cost.
            q, outer = ll.unit_quaternions(g[:, 3:7])
            p, v, w = g[:, :3], g[:, 7:10], g[:, 10:13]
            # quat_wxyz2mat's product of the outer products: (n, 1, 16) @ (16, 9), stacked per vehicle, whose bits
            # cannot depend on n (see sensors._exact_samples)
            R = (outer.reshape(self.n, 1, 16) @ QUAT_TO_MAT).reshape(self.n, 3, 3)
            self._truth_now = (p, v, q, w, R)
            return self._truth_now

    @functools.cached_property
    def _fixed_base_truth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The truth of a model without a free joint (the single-arm bench): B at rest at W, once for the run."""
        z = np.zeros((self.n, 3))
        q = np.broadcast_to([1.0, 0.0, 0.0, 0.0], (self.n, 4)).copy()
        return z, z.copy(), q, z.copy(), quat_wxyz2mat(q[:, None])[:, 0]

    def _truth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return the true (p_WB m, v_WB m/s, R_WB, w_B rad/s) of every vehicle, ``(n, …)``."""
        p, v, _, w, R = self._read_truth()
        return p, v, R, w

    def observe(self) -> Measurement:
        """Return the controller's fused pose-sensor :class:`Measurement` of every vehicle, ``(n, …)``."""
        p, v, q, w, R = self._read_truth()
        readings, self.sensor_state = sensor_step(p, v, R, w, self.sensor_state, params=self.sensor_params,
                                                  rng=self.rng, noise_scale=self.noise_scale, q_WB_wxyz=q)
        meas, info = fuse(readings, params=self.sensor_params, previous=self.last_measurement)
        stale = info.stale_ticks >= MAX_STALE_TICKS
        if stale.any():
            for i in np.flatnonzero(stale):
                if self.failures[i] is None:
                    self.failures[i] = Failure(self.time_s, FailureKind.SENSORS_SILENT,
                                               value=int(info.stale_ticks[i]), limit=MAX_STALE_TICKS)
        self.last_measurement = meas
        if self._mount is not None:
            # the sensors' frame is the body's turned by R_m: they report R_WB R_m and rates in their own axes
            Rm = self._mount
            meas = Measurement(meas.p_WB_m, meas.v_WB_m_s, meas.R_WB @ Rm,
                               np.einsum("nji,nj->ni", Rm, meas.w_WB_B_rad_s))
        if self._transport is not None:
            # LabVIEW + Wi-Fi to the MyRIO: the fused pose as a packed sample, delayed, perhaps lost, held
            packed = np.concatenate([meas.p_WB_m, meas.v_WB_m_s, meas.R_WB.reshape(self.n, 9), meas.w_WB_B_rad_s], -1)
            got = self._transport.step(packed)
            return Measurement(got[:, :3], got[:, 3:6], got[:, 6:15].reshape(self.n, 3, 3), got[:, 15:18])
        return meas

    def true_state(self) -> Measurement:
        p, v, R, w = self._truth()
        return Measurement(p, v, R, w)

    def actuate(self, command: Command) -> None:
        """Hand the commands' joint angles and rotor speeds ``(n, …)`` to the joint loops and ESCs (:class:`Plant`)."""
        self.set_references(command.joint_rad, command.omega_rad_s)

    def failure(self) -> tuple[Failure | None, ...]:
        """Return why each vehicle cannot go on (enclosure contact, silent sensors, MuJoCo warning or error)."""
        return tuple(self.failures)

    def freeze(self, alive: np.ndarray) -> None:
        """Stop stepping the vehicles where ``alive`` ``(n,)`` is False; MuJoCo's batch steps only the others."""
        self.alive[:] = alive

    def set_references(self, joint_rad: np.ndarray, omega_rad_s: np.ndarray) -> None:
        """Hand new joint-angle ``(n, n_arms, n_joints)`` and rotor-speed ``(n, n_arms)`` references to the loops."""
        # In place: the low level's arguments hold these arrays.
        self.joint_ref[...] = np.reshape(joint_rad, self.joint_ref.shape)
        if self.effects.zero_offsets:
            # the joints' hand-set zeros: the encoder reads zero where the joint is at −δ, so it flies at ref + δ
            self.joint_ref += self.zero_offset_rad
        self.omega_cmd[...] = np.reshape(omega_rad_s, self.omega_cmd.shape)
        if self.supply_compensation:
            # duty = V_ss(ω) / V_measured: the supply voltage the 500 Hz low level last measured (the terminal
            # voltage, which sags with a battery), in place of the nominal voltage the map was made at (section 6.7).
            self._esc_par[..., ll.E_NOMINAL_V] = self.terminal_V[:, None]
        ll.esc_duty(self.omega_cmd, self._esc_par, self.duty)  # act.esc_duty_for_speed, compiled
        if self.effects.rotor_spread:
            self.duty *= self.esc_gain  # each ESC's own PWM→speed gain

    def set_open_loop_volts(self, volts_V: np.ndarray) -> None:
        """Drive joints open loop: ``(n, n_arms, n_joints)`` volts (PWM-quantised as the H-bridge applies them),
        NaN where the joint's Table 5.2 loop stays closed. Bench experiments (sysid) use it; flights never do."""
        self.open_loop_V[...] = np.reshape(volts_V, self.open_loop_V.shape)  # in place: a low-level argument

    def advance(self, n_ticks: int, force_W_N: np.ndarray) -> None:
        """Step the vehicles still alive ``n_ticks`` physics ticks under external forces ``(n, 3)`` or ``(3,)`` N."""
        ix = self.index
        if ix.free_qpos is not None:
            self.xfrc_applied[:, ix.frame_body, :3] = force_W_N
        ids = None if self.alive.all() else self.alive
        self._truth_now = None
        done = 0
        while done < n_ticks:
            while self._pending and self._pending[0][1].t_s <= self.time_s + 1e-9:
                self.attach_payload(*self._pending.pop(0))
            if self.wind is not None:
                self._apply_drag(force_W_N)
            if self._hardware_forces:
                F, M = self.hardware_forces_W()
                if self.wind is None:
                    self.xfrc_applied[:, ix.frame_body, :3] = force_W_N
                    self.xfrc_applied[:, ix.frame_body, 3:] = 0.0
                # xfrc_applied acts at the frame's centre of mass c: the moment about B less (R c) × F
                g = self.batch.state[:, self._free]
                com_W = np.einsum("nij,nj->ni", quat_wxyz2mat(
                    g[:, None, 3:7] / np.linalg.norm(g[:, 3:7], axis=-1)[:, None, None])[:, 0], self._frame_com_m)
                self.xfrc_applied[:, ix.frame_body, :3] += F
                self.xfrc_applied[:, ix.frame_body, 3:] += M - np.cross(com_W, F)
            if self._rotor_drag is not None:
                # at each propeller body's centre of mass, which is the hub's (the thrust site) to within mm
                self.xfrc_applied[:, ix.prop_body, :3] = self.rotor_drag_forces_W()
            if self._ground:
                self._arm_par[..., ll.A_C_P] = self.C_p * self.thrust_spread * self.ground_effect_gain()
            self._low_level()
            if self._snags is not None:
                tau = self._snags.torques(self.time_s)
                cols = self._joint_cols[3]
                if self._stribeck or self.effects.ideal_actuators:
                    self.batch.state[:, cols] += tau  # the kernel wrote the friction excess (or the servo bias)
                else:
                    self.batch.state[:, cols] = tau
            try:
                self.batch.step(ids, nstep=self.physics_per_low)
            except mujoco.batch.SimulationError as e:
                for i in e.ids:
                    if self.failures[i] is None:
                        self.failures[i] = Failure(self.time_s, FailureKind.MUJOCO_ERROR, str(self.batch.error(i)))
                self.alive[e.ids] = False
                ids = self.alive
            done += self.physics_per_low
            self.time_s += self.physics_per_low * self.rates.physics_dt_s
        if self.wind is not None:
            self._update_drag()
        self._check_health()

    def _apply_drag(self, force_W_N: np.ndarray) -> None:
        """Write the drag at B at the present state, with the scenario's force, into the frame's xfrc_applied.

        MuJoCo applies xfrc_applied at the body's own centre of mass p_C = p_B + R c_frame; a force F at B is F there
        plus the couple (p_B − p_C) × F = −(R c_frame) × F.
        """
        self._update_drag()
        F = self.drag_W_N
        arm_W = np.einsum("nij,nj->ni", self._drag_R, self._frame_com_B_m)
        frame = self.index.frame_body
        self.xfrc_applied[:, frame, :3] = force_W_N + F
        self.xfrc_applied[:, frame, 3:] = -np.cross(arm_W, F)

    def _low_level(self) -> None:
        """One 500 Hz tick of the MyRIO's joint loops and the ESCs (writes ctrl and qfrc_applied), compiled."""
        if self._stribeck:
            # actuators.stribeck_excess's exp(−(ω/v_s)²) and tanh(ω/ε) with NumPy's exp and tanh (same bits)
            w, x, t = self._joint_rate_rad_s, self._stribeck_exp, self._stribeck_tanh
            self.batch.state.take(self._joint_cols[1], axis=1, out=w)
            np.divide(w, self._stribeck_velocity_rad_s, out=x)
            np.square(x, out=x)
            np.negative(x, out=x)
            np.exp(x, out=x)
            np.divide(w, self._stribeck_smoothing_rad_s, out=t)
            np.tanh(t, out=t)
        ll.low_level_tick(*self._tick_args)

    def rotor_speeds(self) -> np.ndarray:
        """Return the ``(n, n_arms)`` rotor speeds in rad/s (the spin joints' speeds, or the separate state)."""
        ix = self.index
        if ix.prop_qvel[0] >= 0:
            return self.qvel[:, ix.prop_qvel]
        return self.omega_state.copy()

    def _check_health(self) -> None:
        number = self.batch.warning[..., 1]  # mjWarningStat: (lastinfo, number)
        # The common case in two calls: no warning counted and no enclosure contact sensor counting (both ≥ 0).
        sd = self.sensordata
        if not number.any() and (sd is None or not sd[:, self.index.enclosure_sensordata].any()):
            return
        warned = (number > 0).any(-1)
        side = enclosure_side_touched(self.sensordata, self.index) if self.sensordata is not None else None
        if not warned.any() and (side is None or (side < 0).all()):
            return
        for i in range(self.n):
            if self.failures[i] is not None or not self.alive[i]:
                continue
            if warned[i]:
                name = mujoco.mjtWarning(int(np.argmax(number[i, :_N_WARNINGS] > 0))).name
                self.failures[i] = Failure(self.time_s, FailureKind.MUJOCO_WARNING, name)
            elif side is not None and side[i] >= 0:
                self.failures[i] = Failure(self.time_s, FailureKind.ENCLOSURE_CONTACT, ENCLOSURE_LABELS[side[i]])

    def actuator_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (joint angles ``(n, n_arms, n_joints)`` rad, rotor speeds ``(n, n_arms)`` rad/s) reached."""
        q = self.qpos[:, self.index.joint_qpos]
        play = self.index.play_qpos
        if play.size and (play >= 0).any():
            q = q + np.where(play >= 0, self.qpos[:, np.maximum(play, 0)], 0.0)  # the output side of the gearheads
        return q, self.rotor_speeds()

    def applied_wrench_B(self, joint_rad: np.ndarray | None = None, omega_rad_s: np.ndarray | None = None
                         ) -> np.ndarray:
        """Return the ``(..., n, 6)`` wrench about B in B of the rotors' thrust and drag (eq. 4.7–4.9).

        At the actuator states ``joint_rad`` ``(..., n, n_arms, n_joints)`` rad and ``omega_rad_s``
        ``(..., n, n_arms)`` rad/s, by default the current ones (:meth:`actuator_state`): the leading axes let a
        run evaluate its whole log at once, one stacked product per vehicle and tick, so with the bits of each
        tick's own evaluation.
        """
        if joint_rad is None or omega_rad_s is None:
            joint_rad, omega_rad_s = self.actuator_state()
        q_B = thrust_vectors_B(joint_rad, omega_rad_s, arms=self._arrays)
        return (self._W @ q_B.reshape(*q_B.shape[:-2], -1, 1))[..., 0]

    def log_arrays(self) -> dict[str, np.ndarray]:
        """Return the extra per-tick signals: joint currents and volts ``(n, n_arms, n_joints)``; per arm
        ``(n, n_arms)`` the propeller motor current and charge (motor side), the ESC's supply-side current and
        charge (``esc_supply_current_A`` = duty × motor current, ``esc_supply_charge_As``) and the duty; the supply
        voltage and charge ``(n,)`` (A, V, A·s)."""
        mo = self.motors
        qd = self.qvel[:, self.index.joint_qvel]
        out = {
            "joint_current_A": (self.joint_volts - mo.kt * mo.N * qd) / mo.R, "joint_volts_V": self.joint_volts,
            "prop_current_A": self.prop_current_A, "prop_charge_As": self.charge_As.copy(),
            "esc_supply_current_A": self.esc_current_A, "esc_supply_charge_As": self.esc_charge_As.copy(),
            "esc_duty": self.duty,
            "supply_V": self.terminal_V, "supply_charge_As": self.supply_charge_As.copy(),
        }
        if self.wind is not None or self._has_payloads:
            out |= environment_log(self.wind_now, self.drag_W_N, self.payload_kg if self._has_payloads else None)
        return out




class MultibodyBackend:
    """One multibody vehicle with its low-level loops on single-vehicle shapes: the ``n = 1`` :class:`MultibodyPlant`
    (``plant``), for set-ups driven by hand (the single-arm bench, sysid's friction runs). Flights go through the
    loop, which drives the :class:`MultibodyPlant` itself; its extra signals are ``plant.log_arrays()``.
    """

    def __init__(
        self, vehicle: Vehicle, *, rates, initial_pose: np.ndarray, effects: Effects, seed: int,
        platform: bool = False, enclosure: bool = False, single_arm: bool = False, low_level_hz: int = LOW_LEVEL_HZ,
        derivative_filter_s: float | None = None, sensor_noise_scale: float = 1.0,
        nominal_vehicle: Vehicle | None = None, integrator: str = "RK4",
    ) -> None:
        self.plant = MultibodyPlant(
            [vehicle], rates=rates, initial_poses=np.asarray(initial_pose, dtype=float)[None], effects=effects,
            seeds=[seed], platform=platform, enclosure=enclosure, single_arm=single_arm,
            low_level_hz=low_level_hz, derivative_filter_s=derivative_filter_s,
            sensor_noise_scale=sensor_noise_scale, nominal_vehicle=nominal_vehicle, integrator=integrator,
        )
        pl = self.plant
        self.vehicle, self.effects, self.rates = vehicle, effects, rates
        self.model, self.index, self.arms = pl.model, pl.index, pl.arms
        self.n_arms, self.n_joints, self.physics_per_low = pl.n_arms, pl.n_joints, pl.physics_per_low
        # Writable views of the vehicle's state rows, for set-ups that poke the state (the bench spins up).
        self.data = SimpleNamespace(qpos=pl.qpos[0], qvel=pl.qvel[0], ctrl=pl.ctrl[0])
        self.omega_state = pl.omega_state[0]

    @property
    def time_s(self) -> float:
        return self.plant.time_s

    def observe(self) -> Measurement:
        m = self.plant.observe()
        return Measurement(m.p_WB_m[0], m.v_WB_m_s[0], m.R_WB[0], m.w_WB_B_rad_s[0])

    def true_state(self) -> Measurement:
        p, v, R, w = self.plant._truth()
        return Measurement(p[0], v[0], R[0], w[0])

    def actuate(self, command: Command) -> None:
        self.plant.set_references(command.joint_rad, command.omega_rad_s)

    def set_references(self, joint_rad: np.ndarray, omega_rad_s: np.ndarray) -> None:
        """Hand new joint-angle and rotor-speed references to the low-level loops and the ESCs."""
        self.plant.set_references(joint_rad, omega_rad_s)

    def set_open_loop_volts(self, volts_V: np.ndarray) -> None:
        """Drive joints open loop with ``(n_arms, n_joints)`` volts, NaN where the loop stays closed."""
        self.plant.set_open_loop_volts(volts_V)

    def advance(self, n_ticks: int, force_W_N: np.ndarray) -> None:
        self.plant.advance(n_ticks, force_W_N)

    def rotor_speeds(self) -> np.ndarray:
        """Return the ``(n_arms,)`` rotor speeds in rad/s."""
        return self.plant.rotor_speeds()[0]

    def failure(self) -> Failure | None:
        """Return why the plant cannot go on (enclosure contact, silent sensors, MuJoCo warning), or None."""
        return self.plant.failures[0]

    def actuator_state(self) -> tuple[np.ndarray, np.ndarray]:
        joint, omega = self.plant.actuator_state()
        return joint[0], omega[0]

    def applied_wrench_B(self, joint_rad: np.ndarray | None = None, omega_rad_s: np.ndarray | None = None
                         ) -> np.ndarray:
        """Return the ``(..., 6)`` wrench about B in B of the rotors' thrust and drag (eq. 4.7–4.9), at the actuator
        states ``(..., n_arms, n_joints)``, ``(..., n_arms)`` (a whole log at once), by default the current ones."""
        if joint_rad is None or omega_rad_s is None:
            return self.plant.applied_wrench_B()[0]
        return self.plant.applied_wrench_B(np.asarray(joint_rad)[..., None, :, :],
                                           np.asarray(omega_rad_s)[..., None, :])[..., 0, :]
