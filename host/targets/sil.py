"""Software-in-the-loop: the firmware's C core against the nonlinear plant, in lockstep.

Each 8 ms control period (125 Hz, Section II-D):
1. the sensors are sampled from the plant as the real ones quantize them: IMU Euler angles
   and rates as float32 (then through the core's own float-to-fixed boundary), with the
   IMU bias and the centre-of-mass offset; encoders as the MX-64's 12-bit present position
   (4096 counts per revolution) and its present-speed word (0.114 rpm units, bit 10 = CW);
2. the C core (the same source the board compiles) computes the goal-torque words;
3. the servos turn those words into motor torque, in the firmware's actuation mode
   (:class:`ServoModel`): goal torque (4.5 mA per unit, torque per amp of the MX-64) or
   wheel mode's speed loop on Moving Speed, limited by the motor's torque-speed line at
   14.4 V; the gear of eq. (1) maps them to the generalized forces u (u1 = tau1 - tau2,
   u2 = tau2 / n);
4. the plant integrates the period with u held (RK4 at 1 kHz; in wheel mode u is formed
   again every millisecond, as the speed loop acts).

A centre-of-mass offset d from the body's axis puts the centre of mass at atan(d / l) from
the axis the IMU is fixed to, so the IMU reads theta + atan(d / l) where the model's theta is
the angle of the centre-of-mass line (the inertia tensor's small rotation is neglected).
The IMU's attitude comes from sim_hw.devices.sensors (the same definition the simulated GX4 uses).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from omburo.host.firmware.facts import (
    ACTUATION_WHEEL,
    CONTROL_PERIOD_S,
    CONTROL_RATE_HZ,
    TORQUE_FRAC,
    VEL_FRAC,
)
from omburo.host.firmware.faults import APP_FAULT_CORE, FirmwareFault, core_fault_name
from omburo.host.firmware.loader import ffi, lib
from omburo.host.targets.result import TARGET_COLUMNS as LOG_COMMAND_COLUMNS
from omburo.host.targets.result import Progress, Run, commanded_motor_torque
from omburo.host.targets.robot import SimulatedRobot, robot_for, switch_off_pi
from omburo.host.targets.scenario import Scenario
from omburo.sim_hw.devices import motor, mx64_bus
from omburo.sim_hw.devices.sensors import true_euler
from omburo.sim_hw.plant import kinematics
from omburo.sim_hw.plant.dynamics import Plant
from omburo.sim_hw.plant.params import MX64, PAPER, MotorParams, PlantParams

__all__ = ["Run", "run_sil"]

PERIOD_S = CONTROL_PERIOD_S  # one control period (host/firmware/facts.py)
COUNTS_PER_REV = motor.COUNTS_PER_REV
CW_BIT = motor.CW_BIT  # bit 10 of speed / goal-torque words: clockwise (negative beta)
# Software-in-the-loop's own sensor noise, when a scenario leaves it to the target: white,
# one draw per control period on each reported angle and rate. Assumptions of this model,
# not datasheet figures: the 3DM-GX4-25's attitude and gyro noise are of this order or
# below (plausible ranges 0.005..0.1 deg and 0.001..0.01 rad/s at 125 Hz).
SIL_IMU_NOISE_DEG = 0.02
SIL_GYRO_NOISE_RAD_S = 0.005


class ServoModel:
    """What an MX-64 does with the core's goal word, in the firmware's actuation mode
    (``OMB_ACTUATION_WHEEL``, motor.mode in host/gains.toml): in torque-control mode a
    goal-torque word (addr 71) is a torque, once per control period; in wheel mode a Moving
    Speed word (addr 32) is the goal of the servo's speed loop, which acts every
    :attr:`substeps` of a period. Both are the ideal simulated servo's own laws, run by
    its own C step (sim_hw/devices/mx64_bus.py ``IdealServo``: plant.c's sim_servo_step)."""

    WHEEL_SUBSTEP_S = 1e-3  # the simulated servo's law acts every millisecond (its grid)

    def __init__(self, params: MotorParams = MX64, wheel: bool = ACTUATION_WHEEL) -> None:
        self.model = motor.MotorModel(params)
        self.wheel = wheel
        self.substeps = round(PERIOD_S / self.WHEEL_SUBSTEP_S) if wheel else 1
        mode = mx64_bus.ServoMode.WHEEL if wheel else mx64_bus.ServoMode.TORQUE
        self.servo = mx64_bus.IdealServo(mode, self.model)

    def torque(self, word: int, speed: float) -> float:
        """The torque (N m) of goal word ``word`` at shaft speed ``speed`` (rad/s)."""
        if self.wheel:
            goal = motor.from_sign_magnitude(word) * motor.SPEED_UNIT_RAD_S
        else:
            current = motor.from_sign_magnitude(word) * motor.GOAL_TORQUE_UNIT_A
            goal = self.model.torque_for_current(current)
        return self.servo.torque(goal, speed)


# The MX-64's register words, as the simulated servo produces them.
encoder_position = motor.position_counts  # present position (36): 12 bits, wrapping
encoder_speed = motor.speed_register  # present speed (38): 0.114 rpm units, bit 10 = CW


def run_sil(
    sc: Scenario,
    seed: int = 0,
    params: PlantParams = PAPER,
    motor: MotorParams = MX64,
    progress: Progress | None = None,
    configure: Callable[[object], None] | None = None,
) -> Run:
    """Run one scenario through software-in-the-loop; deterministic for a given seed.

    The body of ``SilTarget`` (host/targets/__init__.py), whose ``run`` checks the scenario
    once, before it calls this: called directly, nothing is refused (a field the sil target
    refuses, ``SilTarget.refuses``, is then not honoured either).

    Parameters
    ----------
    sc : Scenario
        What to run; its simulated robot is ``robot_for(sc, seed, params)``. Device and
        byte faults are not simulated here (the ``sil`` target refuses them).
    seed : int
        Seed of the sensor noise.
    params : PlantParams
        Plant parameters.
    motor : MotorParams
        The servos' motor.
    progress : callable, optional
        Called with the simulated time (s) once a simulated second.
    configure : callable, optional
        Gets the C core (an ``omb_core_t *``) after init, before arming, to change its
        run-time configuration (gains, limits) for experiments, through the core's setter
        (``omburo.host.firmware.core.configure``).

    Returns
    -------
    Run
        One row per control period.

    Raises
    ------
    ArithmeticError
        The plant left its model (the message gives the time).
    """
    robot = robot_for(sc, seed, params)
    return _run(sc, robot, motor, progress, configure)


def _run(
    sc: Scenario,
    robot: SimulatedRobot,
    motor: MotorParams,
    progress: Progress | None,
    configure: Callable[[object], None] | None,
) -> Run:
    params = robot.params
    rng = np.random.default_rng(robot.seed)
    plant = Plant(params, robot.incline)
    servo = ServoModel(motor)
    steps = round(sc.duration_s / PERIOD_S)

    core = ffi.new("omb_core_t *")
    out = ffi.new("omb_output_t *")
    lib.omb_core_init(core)
    if not sc.pi_enabled:
        switch_off_pi(core)
    if configure is not None:
        configure(core)
    lib.omb_core_arm(core)
    fix = ffi.new("int16_t *")

    state = np.array(robot.initial_state, dtype=float)
    offsets = robot.imu_angle_offset_rad
    noise = rng.standard_normal((steps, 4))
    angle_sigma = (
        math.radians(SIL_IMU_NOISE_DEG)
        if robot.imu_euler_noise_rad is None
        else robot.imu_euler_noise_rad
    )
    gyro_sigma = (
        SIL_GYRO_NOISE_RAD_S if robot.imu_gyro_noise_rad_s is None else robot.imu_gyro_noise_rad_s
    )
    vel_scale = 1 << VEL_FRAC  # the core's velocity format, Q3.12 m/s

    t_log = np.arange(steps) * PERIOD_S
    s_log = np.empty((steps, 8))
    imu_log = np.empty((steps, 2))
    att_log = np.empty((steps, 2))
    v_log = np.zeros((steps, 2))
    cmd_log = np.zeros((steps, 6))  # goal words 1, 2; u1, u2 (N m); applied torques 1, 2 (N m)
    core_fault_log = np.zeros(steps, dtype=np.uint8)  # enum omb_fault after each step
    faults: set[FirmwareFault] = set()
    lifted = False
    slip_periods = 0
    max_ratio = 0.0
    f32 = np.float32
    incline = robot.incline
    none = (0.0, 0.0, 0.0)

    for k in range(steps):
        t = k * PERIOD_S
        if sc.velocity is not None:
            vx, vy = sc.velocity(t)
            v_log[k] = vx, vy
            lib.omb_core_set_velocity(core, round(vx * vel_scale), round(vy * vel_scale))
        # 1. sensors, as the IMU (float32) and the MX-64 encoders (12 bits) report them
        roll, pitch, _ = true_euler(state, incline)
        dth1, dth2 = state[4], state[5]
        pitch_read = float(f32(pitch + offsets[0] + angle_sigma * noise[k, 0]))
        roll_read = float(f32(roll + offsets[1] + angle_sigma * noise[k, 1]))
        imu_log[k] = pitch_read, roll_read
        att_log[k] = pitch, roll
        lib.omb_imu_angle_from_float(pitch_read, fix)
        q_th1 = fix[0]
        lib.omb_imu_angle_from_float(roll_read, fix)
        q_th2 = fix[0]
        lib.omb_imu_rate_from_float(float(f32(dth1 + gyro_sigma * noise[k, 2])), fix)
        q_dth1 = fix[0]
        lib.omb_imu_rate_from_float(float(f32(dth2 + gyro_sigma * noise[k, 3])), fix)
        q_dth2 = fix[0]
        beta1, beta2 = kinematics.beta_from_phi_pair(params, state[2], state[3])  # eq. (1)
        w1, w2 = kinematics.beta_from_phi_pair(params, state[6], state[7])  # their speeds
        # 2. the firmware's core
        lib.omb_core_step_raw(
            core,
            q_th1,
            q_th2,
            q_dth1,
            q_dth2,
            encoder_position(beta1),
            encoder_position(beta2),
            encoder_speed(w1),
            encoder_speed(w2),
            lib.OMB_IMU_FRESH | lib.OMB_ENC_FRESH,
            out,
        )
        if out.fault:
            faults.add(FirmwareFault.of(APP_FAULT_CORE, out.fault))  # the core alone
            core_fault_log[k] = out.fault
        force = none
        for push in robot.pushes:
            if push.t <= t < push.t + push.duration_s:
                force = push.force_N
        s_log[k] = state
        # 3.-4. the servos, the gear to the generalized forces u, and the plant (RK4 at its
        # internal 1 kHz, u held over the period, or over each of the speed loop's substeps);
        # a held start holds the body over the periods that start before the release
        plant.held = t < robot.hold_s
        for j in range(servo.substeps):
            if j:
                w1, w2 = kinematics.beta_from_phi_pair(params, state[6], state[7])
            tau1 = servo.torque(out.goal_torque[0], w1)
            tau2 = servo.torque(out.goal_torque[1], w2)
            u = kinematics.u_from_motor_torque_pair(params, tau1, tau2)
            if j == 0:
                cmd_log[k] = (out.goal_torque[0], out.goal_torque[1],
                              out.u[0] / (1 << TORQUE_FRAC), out.u[1] / (1 << TORQUE_FRAC),
                              tau1, tau2)  # fmt: skip
            try:
                report = plant.advance(state, u, PERIOD_S / servo.substeps, force)
            except ArithmeticError:
                raise ArithmeticError(f"plant left the model at t = {t:.3f} s") from None
            lifted |= report.lifted_off
            slip_periods += report.slipped / servo.substeps
            max_ratio = max(max_ratio, report.max_friction_ratio)
        if progress is not None and k % round(CONTROL_RATE_HZ) == 0:
            progress(t)
        if abs(state[0]) > math.radians(80) or abs(state[1]) > math.radians(80):
            # lying on the ground: the model (a body that can pass through the floor) stops
            # meaning anything, so the run ends here
            steps = k + 1
            break

    t_log, s_log, v_log = t_log[:steps], s_log[:steps], v_log[:steps]
    imu_log, att_log = imu_log[:steps], att_log[:steps]
    cmd_log = cmd_log[:steps]
    log: dict[str, Any] = dict(zip(LOG_COMMAND_COLUMNS, cmd_log.T, strict=True))
    log["core_fault_name"] = [core_fault_name(int(c)) for c in core_fault_log[:steps]]
    xy = np.column_stack(plant.wheel_xy(s_log.T))
    return Run(
        scenario=sc,
        t=t_log,
        state=s_log,
        xy=xy,
        v_cmd=v_log,
        imu_pitch_roll=imu_log,
        attitude=att_log,
        faults=faults,
        lifted_off=lifted,
        slip_time_s=slip_periods * PERIOD_S,
        max_friction_ratio=max_ratio,
        # the core's u through the gear: what it commanded of each motor
        motor_torque=commanded_motor_torque(params, cmd_log[:, 2:4].T),
        extra={"log": log},
    )
