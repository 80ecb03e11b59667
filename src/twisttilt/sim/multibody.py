"""Multibody plant backend (DESIGN.md §6–7): MuJoCo model + the 500 Hz Python-side actuator models + sensors.

Per physics tick MuJoCo integrates the 13 bodies with native gearmotor, BLDC/ESC and thrust actuators. Every
``physics_hz / low_level_hz`` ticks the Python side runs what the MyRIO and the ESC do at 500 Hz: encoder
quantization → joint PID (Table 5.2, volts) → H-bridge voltage; the ESC's PWM from the controller's nominal
PWM→speed map times the actual supply voltage; thrust and drag controls ``C_p ω²`` from the propellers'
actual speeds; the Stribeck friction excess; the battery. The controller sees only the fused pose-sensor
measurement at 100 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

from twisttilt import actuators as act
from twisttilt.allocation import wrench_matrix
from twisttilt.control.schemes import Command, Measurement
from twisttilt.kinematics import thrust_vectors_B
from twisttilt.rotations import euler_zyx2mat, mat2quat_wxyz, quat_wxyz2mat
from twisttilt.sensors import SensorParams, fuse, initial_sensor_state, sensor_step
from twisttilt.sim.effects import Effects
from twisttilt.vehicle.builder import SENSOR_SITES_B_M, MultibodyOptions, build_model, enclosure_contact
from twisttilt.vehicle.params import Vehicle

MAX_STALE_TICKS = 50
"""A run fails when both pose sensors have been silent this many 100 Hz ticks (0.5 s)."""

IDEAL_SERVO_BANDWIDTH_RAD_S = 600.0

DERIVATIVE_FILTER_S = 0.004
"""Low-pass on the joint loops' measured rate (assumed): one encoder count per 2 ms tick would otherwise kick
the stiff Table 5.2 D term by volts."""
"""Ideal-actuator ablation: joints follow their commands through critically damped servos this fast."""


@dataclass(frozen=True, slots=True)
class _Motors:
    """Per-arm, per-joint gearmotor constants as arrays (n_arms, n_joints)."""

    kt: np.ndarray
    N: np.ndarray
    R: np.ndarray
    supply_V: np.ndarray
    counts: np.ndarray
    stribeck_N_m: np.ndarray
    stribeck_velocity_rad_s: np.ndarray


class MultibodyBackend:
    """The multibody plant with its low-level loops; same four calls as the design backend."""

    def __init__(
        self, vehicle: Vehicle, *, rates, initial_pose: np.ndarray, effects: Effects, seed: int,
        platform: bool = False, enclosure: bool = False, single_arm: bool = False, low_level_hz: int = 500,
        derivative_filter_s: float | None = None, sensor_noise_scale: float = 1.0,
        nominal_vehicle: Vehicle | None = None,
    ) -> None:
        if rates.physics_hz % low_level_hz or low_level_hz % rates.control_hz:
            raise ValueError(
                f"low-level rate {low_level_hz} Hz must divide the physics rate {rates.physics_hz} Hz and be a "
                f"multiple of the control rate {rates.control_hz} Hz"
            )
        self.vehicle = vehicle
        self.effects = effects
        self.rates = rates
        self.low_dt_s = 1.0 / low_level_hz
        self.physics_per_low = rates.physics_hz // low_level_hz
        spinning = effects.gyroscopic and not effects.ideal_actuators
        self.options = MultibodyOptions(
            timestep_s=rates.physics_dt_s, offset_masses=effects.offset_masses, friction=effects.friction,
            inductance=effects.inductance and not effects.ideal_actuators, spinning_propellers=spinning,
            platform=platform, enclosure=enclosure, single_arm=single_arm,
            initial_position_m=tuple(float(x) for x in initial_pose[:3]),
        )
        self.model, self.index = build_model(vehicle, self.options)
        self.data = mujoco.MjData(self.model)
        m, ix = self.model, self.index
        arms = vehicle.arms[:1] if single_arm else vehicle.arms
        self.arms = arms
        self.n_arms = len(arms)
        self.n_joints = ix.joint_qpos.shape[1]

        if ix.free_qpos is not None:
            self.data.qpos[ix.free_qpos[:3]] = initial_pose[:3]
            self.data.qpos[ix.free_qpos[3:]] = mat2quat_wxyz(euler_zyx2mat(initial_pose[3:]))

        motors = [[j.motor for j in a.joints] for a in arms]
        self.motors = _Motors(
            kt=np.array([[mo.torque_constant_N_m_A for mo in row] for row in motors]),
            N=np.array([[mo.gear_ratio for mo in row] for row in motors]),
            R=np.array([[mo.resistance_ohm for mo in row] for row in motors]),
            supply_V=np.array([[mo.supply_V for mo in row] for row in motors]),
            counts=np.array([[mo.encoder_counts_per_rev for mo in row] for row in motors]),
            stribeck_N_m=np.array([[mo.stribeck_N_m for mo in row] for row in motors]),
            stribeck_velocity_rad_s=np.array([[mo.stribeck_velocity_rad_s for mo in row] for row in motors]),
        )
        self.gearmotors = motors
        self.prop_motors = [a.rotor.motor for a in arms]
        self.C_p = np.array([a.rotor.thrust_coefficient_N_s2 for a in arms])
        self.C_tau = np.array([a.rotor.drag_coefficient_N_m_s2 for a in arms])
        self.prop_kt = np.array([pm.torque_constant_N_m_A for pm in self.prop_motors])
        self.prop_R = np.array([pm.resistance_ohm for pm in self.prop_motors])
        self.prop_Imax = np.array([pm.current_limit_A for pm in self.prop_motors])
        # Spinning inertia about the spin axis (propeller + motor bell) for the welded-propeller ablation.
        self.prop_inertia = np.array([a.rotor.link.inertia_kg_m2[2] + a.rotor.motor.rotor_inertia_kg_m2 for a in arms])
        self._arrays = vehicle.arrays()
        self._W = wrench_matrix(vehicle)
        self.supply = vehicle.supply
        # The ESC's PWM→speed map is the controller's: it comes from the nominal vehicle (DESIGN.md §5), so a
        # plant with another supply voltage, C_τ or motor reaches another speed for the same duty.
        esc = nominal_vehicle or vehicle
        self.esc_motor = esc.arms[0].rotor.motor
        self.esc_C_tau = np.array([a.rotor.drag_coefficient_N_m_s2 for a in (esc.arms[:1] if single_arm else esc.arms)])
        self.nominal_V = esc.supply.nominal_V

        if effects.ideal_actuators:
            self._make_ideal_servos()
        if not effects.esc_asymmetry:
            lim = m.actuator_forcerange[ix.prop_actuator, 1].copy()
            m.actuator_forcerange[ix.prop_actuator, 0] = -lim

        # Table 5.2 gains by joint name, stacked to the (n_arms, n_joints) joint batch.
        filt = DERIVATIVE_FILTER_S if derivative_filter_s is None else derivative_filter_s
        per_joint = [[act.JointLoopGains.table_5_2(j.name, derivative_filter_s=filt) for j in a.joints] for a in arms]
        self.loop_gains = act.JointLoopGains(
            kp=np.array([[g.kp for g in row] for row in per_joint]),
            ki=np.array([[g.ki for g in row] for row in per_joint]),
            kd=np.array([[g.kd for g in row] for row in per_joint]),
            integral_limit_V=np.array([[g.integral_limit_V for g in row] for row in per_joint]),
            derivative_filter_s=np.array([[g.derivative_filter_s for g in row] for row in per_joint]),
        )
        # The run starts at rest with the arms already held (the MyRIO homes and settles them first):
        # each joint integrator holds its gravity load, V = τ_bias / (N k_t / R).
        mujoco.mj_forward(self.model, self.data)
        holding_V = self.data.qfrc_bias[self.index.joint_qvel] / (self.motors.N * self.motors.kt / self.motors.R)
        self.loop_state = act.JointLoopState.initial(self.data.qpos[self.index.joint_qpos], integral_V=holding_V)
        self.supply_state = act.SupplyState.full()
        self.stribeck_eps = np.array([
            [act.stribeck_smoothing_velocity(motor=motors[a][j], inertia_kg_m2=self._joint_inertia(a, j)
                                             + motors[a][j].armature_kg_m2, dt_s=self.low_dt_s)
             for j in range(self.n_joints)] for a in range(self.n_arms)
        ])
        self.joint_ref = np.zeros((self.n_arms, self.n_joints))
        self.omega_cmd = np.zeros(self.n_arms)
        self.duty = np.zeros(self.n_arms)
        self.omega_state = np.zeros(self.n_arms)  # only used when the propellers do not spin in MuJoCo
        self.terminal_V = self.supply.nominal_V
        self.prop_current_A = np.zeros(self.n_arms)
        self.joint_volts = np.zeros((self.n_arms, self.n_joints))
        self.charge_As = np.zeros(self.n_arms)
        self.supply_charge_As = 0.0
        self.force_W = np.zeros(3)
        self.time_s = 0.0
        self._failure: str | None = None

        self.sensor_params = SensorParams(
            mount_B_m=SENSOR_SITES_B_M, noise=effects.sensor_noise, latency=effects.latency,
            dropouts=effects.dropouts,
        )
        if sensor_noise_scale != 1.0:  # robustness sweeps: every noise standard deviation scaled alike
            sp = self.sensor_params
            self.sensor_params = replace(sp, **{k: getattr(sp, k) * sensor_noise_scale for k in (
                "position_noise_std_m", "attitude_noise_std_rad", "velocity_noise_std_m_s", "gyro_noise_std_rad_s")})
        self.rng = np.random.default_rng(seed)
        mujoco.mj_forward(self.model, self.data)
        p, v, R, w = self._truth()
        self.sensor_state = initial_sensor_state(p, R, params=self.sensor_params, v_WB_m_s=v, w_WB_B_rad_s=w)
        self.last_measurement: Measurement | None = None

    # ----------------------------------------------------------------------------------------------- set-up
    def _make_ideal_servos(self) -> None:
        """Turn every gearmotor into a stiff, critically damped position servo (ctrl = angle)."""
        m, ix = self.model, self.index
        for a in range(self.n_arms):
            for j in range(self.n_joints):
                act_id = ix.joint_actuator[a, j]
                dof = ix.joint_qvel[a, j]
                inertia = self._joint_inertia(a, j) + m.dof_armature[dof]
                kp = inertia * IDEAL_SERVO_BANDWIDTH_RAD_S**2
                kv = 2.0 * inertia * IDEAL_SERVO_BANDWIDTH_RAD_S
                m.actuator_dyntype[act_id] = mujoco.mjtDyn.mjDYN_NONE
                m.actuator_gainprm[act_id, :3] = [kp, 0, 0]
                m.actuator_biasprm[act_id, :3] = [0, -kp, -kv]
                m.actuator_ctrllimited[act_id] = 0
                m.actuator_forcelimited[act_id] = 0

    def _joint_inertia(self, a: int, j: int) -> float:
        """Return the inertia about joint (a, j) of everything it moves, at zero angles (from the Vehicle)."""
        arm = self.arms[a]
        total = 0.0
        for joint in arm.joints[j:]:
            total += joint.link.inertia_about_origin_axis(arm.joints[j].axis)
        total += arm.rotor.link.inertia_about_origin_axis(arm.joints[j].axis)
        return total

    # ------------------------------------------------------------------------------------------- interface
    def _truth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ix, d = self.index, self.data
        if ix.free_qpos is None:
            return np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)
        q = d.qpos[ix.free_qpos]
        qd = d.qvel[ix.free_qvel]
        return q[:3].copy(), qd[:3].copy(), quat_wxyz2mat(q[3:]), qd[3:].copy()

    def observe(self) -> Measurement:
        p, v, R, w = self._truth()
        readings, self.sensor_state = sensor_step(p, v, R, w, self.sensor_state, params=self.sensor_params,
                                                  rng=self.rng)
        meas, info = fuse(readings, params=self.sensor_params, previous=self.last_measurement)
        if int(np.max(info.stale_ticks)) >= MAX_STALE_TICKS and self._failure is None:
            self._failure = (f"failed at t = {self.time_s:.2f} s: both pose sensors silent for "
                             f"{int(np.max(info.stale_ticks))} ticks")
        self.last_measurement = meas
        return meas

    def true_state(self) -> Measurement:
        p, v, R, w = self._truth()
        return Measurement(p, v, R, w)

    def actuate(self, command: Command) -> None:
        self.set_references(command.joint_rad, command.omega_rad_s)

    def set_references(self, joint_rad: np.ndarray, omega_rad_s: np.ndarray) -> None:
        """Hand new joint-angle and rotor-speed references to the low-level loops and the ESCs."""
        self.joint_ref = np.asarray(joint_rad, dtype=float).reshape(self.n_arms, self.n_joints)
        self.omega_cmd = np.asarray(omega_rad_s, dtype=float).reshape(self.n_arms)
        self.duty = act.esc_duty_for_speed(
            self.omega_cmd, motor=self.esc_motor, drag_coefficient=self.esc_C_tau, nominal_supply_V=self.nominal_V
        )

    def advance(self, n_ticks: int, force_W_N: np.ndarray) -> None:
        m, d, ix = self.model, self.data, self.index
        if ix.free_qpos is not None:
            d.xfrc_applied[ix.frame_body, :3] = force_W_N
        done = 0
        while done < n_ticks:
            self._low_level()
            mujoco.mj_step(m, d, nstep=self.physics_per_low)
            done += self.physics_per_low
            self.time_s += self.physics_per_low * self.rates.physics_dt_s
        self._check_health()

    def _low_level(self) -> None:
        """One 500 Hz tick of the MyRIO's joint loops and the ESCs (writes data.ctrl and data.qfrc_applied)."""
        d, ix, e = self.data, self.index, self.effects
        q = d.qpos[ix.joint_qpos]
        qd = d.qvel[ix.joint_qvel]
        if e.ideal_actuators:
            d.ctrl[ix.joint_actuator] = self.joint_ref
            # Cancel gravity and velocity-product torques on the joints, so the servos hold the commands.
            d.qfrc_applied[ix.joint_qvel] = d.qfrc_bias[ix.joint_qvel]
        else:
            measured = act.encoder_angle(q, counts_per_rev=self.motors.counts) if e.encoder_quantization else q
            volts, self.loop_state = act.joint_loop_step(
                self.joint_ref, measured, self.loop_state, gains=self.loop_gains, dt_s=self.low_dt_s,
                supply_V=self.motors.supply_V,
            )
            # The MyRIO writes a quantised PWM duty; the H-bridge turns it into an average voltage.
            volts = act.quantised_volts(volts, supply_V=self.motors.supply_V)
            self.joint_volts = volts
            d.ctrl[ix.joint_actuator] = volts
            if e.friction:
                d.qfrc_applied[ix.joint_qvel] = act.stribeck_excess(
                    qd, excess_N_m=self.motors.stribeck_N_m, velocity_rad_s=self.motors.stribeck_velocity_rad_s,
                    smoothing_rad_s=self.stribeck_eps,
                )

        motor_V = self.duty * self.terminal_V
        omega = self.rotor_speeds()
        current = act.bldc_current(motor_V, omega, motor=self.prop_motors[0])
        if not e.esc_asymmetry:
            current = np.clip((motor_V - self.prop_kt * omega) / self.prop_R, -self.prop_Imax, self.prop_Imax)
        self.prop_current_A = current
        supply_current = float(np.sum(act.esc_supply_current(self.duty, current)))
        if e.battery:
            v, self.supply_state = act.supply_step(
                self.supply_state, supply_current, supply=self.supply, dt_s=self.low_dt_s
            )
            self.terminal_V = float(v)
        self.charge_As += current * self.low_dt_s
        self.supply_charge_As += supply_current * self.low_dt_s

        if e.ideal_actuators:
            self.omega_state = self.omega_cmd.copy()
        elif ix.prop_qvel[0] < 0:  # welded propellers: integrate the ESC + rotor ODE here
            self.omega_state = self._integrate_omega(self.omega_state, motor_V)
        else:
            d.ctrl[ix.prop_actuator] = motor_V
        omega = self.rotor_speeds()
        d.ctrl[ix.thrust_actuator] = self.C_p * omega * omega

    def _integrate_omega(self, omega: np.ndarray, motor_V: np.ndarray) -> np.ndarray:
        n_sub = 4
        h = self.low_dt_s / n_sub
        for _ in range(n_sub):
            omega = np.maximum(omega + h * act.propeller_speed_derivative(
                omega, motor_V, inertia_kg_m2=float(self.prop_inertia[0]), motor=self.prop_motors[0],
                drag_coefficient=self.C_tau), 0.0)
        return omega

    def rotor_speeds(self) -> np.ndarray:
        """Return the ``(n_arms,)`` rotor speeds in rad/s (the spin joints' speeds, or the separate state)."""
        ix = self.index
        if ix.prop_qvel[0] >= 0:
            return self.data.qvel[ix.prop_qvel].copy()
        return self.omega_state.copy()

    def _check_health(self) -> None:
        if self._failure is not None:
            return
        m, d = self.model, self.data
        for k in range(int(mujoco.mjtWarning.mjNWARNING)):
            if d.warning[k].number > 0:
                name = mujoco.mjtWarning(k).name
                self._failure = f"failed at t = {self.time_s:.2f} s: MuJoCo warning {name}"
                return
        side = enclosure_contact(m, d, self.index)
        if side is not None:
            self._failure = f"failed at t = {self.time_s:.2f} s: touched the enclosure ({side})"

    def failure(self) -> str | None:
        """Return why the plant cannot go on (enclosure contact, silent sensors, MuJoCo warning), or None."""
        return self._failure

    def actuator_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos[self.index.joint_qpos].copy(), self.rotor_speeds()

    def applied_wrench_B(self) -> np.ndarray:
        """Return the ``(6,)`` wrench about B in B of the rotors' actual thrust and drag (eq. 4.7–4.9)."""
        joint, omega = self.actuator_state()
        q_B = thrust_vectors_B(joint, omega, arms=self._arrays)
        return q_B.reshape(-1) @ self._W.T

    def log_signals(self) -> dict[str, np.ndarray | float]:
        """Return the extra per-tick signals of the multibody plant (currents, supply, charge)."""
        qd = self.data.qvel[self.index.joint_qvel]
        mo = self.motors
        joint_current = (self.joint_volts - mo.kt * mo.N * qd) / mo.R
        out: dict[str, np.ndarray | float] = {}
        for a, arm in enumerate(self.arms):
            for j, joint in enumerate(arm.joints):
                out[f"{joint.name}_current_A_{a + 1}"] = joint_current[a, j]
                out[f"{joint.name}_volts_V_{a + 1}"] = self.joint_volts[a, j]
            out[f"prop_current_A_{a + 1}"] = self.prop_current_A[a]
            out[f"prop_charge_As_{a + 1}"] = self.charge_As[a]
            out[f"esc_duty_{a + 1}"] = self.duty[a]
        out["supply_V"] = self.terminal_V
        out["supply_charge_As"] = self.supply_charge_As
        return out
