"""The engine's grid steps in C (sim_grid_steps, run a stretch at a time between events)
give the run that stepping grid point by grid point gives (Engine's docstring: a run
depends only on the configuration, the seed and the stamped input, never on how the calls
to advance_to are sliced): the same bytes at the same times, the same plant state, bit for
bit, in every servo mode and through faults. Planted bug: the push force taken at the
end of a stretch's first step instead of its start (engine.c, force) fails the pushed run."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from omburo.protocol import dynamixel as dxl
from omburo.protocol import mip, mx64
from omburo.sim_hw.devices.drivetrain import ServoImperfections
from omburo.sim_hw.devices.engine import DeviceFault, Engine, EngineConfig, Push
from omburo.sim_hw.devices.sensors import ImuModel
from omburo.sim_hw.devices.wire import ByteFaults
from omburo.sim_hw.plant.dynamics import Incline

REG = mx64.BY_KEY
Script = Callable[[int], tuple[bytes, bytes]]  # slot -> (bus bytes, IMU bytes) at its start

IMU_SETUP = [
    mip.imu_message_format([(0x04, 8), (0x05, 8), (0x0C, 8)]),
    mip.filter_message_format([(0x05, 4), (0x0E, 4)]),
    mip.stream_enable(mip.StreamDevice.IMU),
    mip.stream_enable(mip.StreamDevice.FILTER),
    mip.resume(),
]


def write(sid: int, key: str, value: int) -> bytes:
    reg = REG[key]
    return dxl.write(sid, reg.address, value.to_bytes(reg.size, "little"))


def torque_loop(k: int) -> tuple[bytes, bytes]:
    """A controller at 125 Hz (8 ms slots) in torque control mode, as the firmware runs
    the bus."""
    bus = b""
    if k == 0:
        bus = write(1, "torque_control_mode_enable", 1) + write(2, "torque_control_mode_enable", 1)
    elif k == 1:
        bus = write(1, "torque_enable", 1) + write(2, "torque_enable", 1)
    else:
        mag = (37 * k) % 700
        goal = {1: (mag | (0x400 if k % 2 else 0)).to_bytes(2, "little"), 2: b"\x90\x04"}
        bus = dxl.sync_write(71, 2, goal) + dxl.bulk_read([(1, 36, 4), (2, 36, 4)])
    return bus, IMU_SETUP[k] if k < len(IMU_SETUP) else b""


def wheel_mode(k: int) -> tuple[bytes, bytes]:
    steps = {
        0: write(1, "ccw_angle_limit", 0) + write(2, "ccw_angle_limit", 0),
        1: write(1, "torque_enable", 1) + write(2, "torque_enable", 1),
        2: write(1, "moving_speed", 300) + write(2, "moving_speed", 0x400 | 200),
        30: write(1, "torque_limit", 200),
    }
    return steps.get(k, dxl.read(1, 36, 4) if k % 2 else b""), b""


def position_mode(k: int) -> tuple[bytes, bytes]:
    steps = {
        0: write(1, "torque_enable", 1) + write(2, "torque_enable", 1),
        3: write(1, "goal_position", 3000) + write(2, "goal_position", 1000),
        20: write(1, "p_gain", 64),
    }
    return steps.get(k, b""), IMU_SETUP[k] if k < len(IMU_SETUP) else b""


def run(
    cfg: EngineConfig, script: Script, slots: int, slot_s: float, prepare=None, by_step=False
) -> tuple[list, Engine]:
    """Feed the script's bytes at the start of each slot; within it, advance as a lockstep
    client does (until output, two slots in three) or straight to the slot's end, or
    (``by_step``) to each grid point in turn; the output with its arrival times."""
    e = Engine(cfg)
    if prepare is not None:
        prepare(e)
    out: tuple[list, list] = ([], [])  # each link's bytes with their arrival times
    for k in range(slots):
        bus, imu = script(k)
        if bus:
            e.feed_dxl(bus, start=e.t)
        if imu:
            e.feed_imu(imu, start=e.t)
        end = (k + 1) * slot_s
        while e.t < end:
            if by_step:
                e.advance_to(min(end, (e.k + 1) * e.dt))
            else:
                e.advance_until_output(end) if k % 3 else e.advance_to(end)
            for got, link in zip(out, (e.dxl_link, e.imu_link), strict=True):  # arrived
                data, times = link.take_output(e.t)
                got += zip(data, times, strict=True)
    return out, e


def assert_same_run(
    cfg: EngineConfig, script: Script, slots: int, slot_s: float, prepare=None
) -> Engine:
    fast, e = run(cfg, script, slots, slot_s, prepare)
    ref, r = run(cfg, script, slots, slot_s, prepare, by_step=True)
    assert fast == ref  # bytes and their arrival times
    assert np.array_equal(e.state, r.state)
    assert e.snapshot() == r.snapshot()
    for s, t in zip(e.servos, r.servos, strict=True):
        assert s.image == t.image and s.temperature == t.temperature and s.tau == t.tau
        assert s.drive_state == t.drive_state and s.voltage_V == t.voltage_V
    assert e.fallen == r.fallen
    return e


def test_torque_mode_with_pushes_noise_and_lag() -> None:
    cfg = EngineConfig(
        seed=7,
        initial_state=(0.03, -0.02, 0, 0, 0, 0, 0, 0),
        imu=ImuModel(
            angle_bias_rad=(0.01, -0.02), gyro_bias_rad_s=(0.001, 0, -0.002), imu_euler_lag_s=0.003
        ),
        incline=Incline.degrees(5.0, 30.0),
        pushes=(Push(0.1, 0.05, (6.0, 0.0, 0.0)), Push(0.12, 0.1, (0.0, -3.0, 1.0))),
    )
    e = assert_same_run(cfg, torque_loop, 50, 0.008)
    assert e.imu.stats.imu_packets > 40 and e.bus.stats.statuses > 80


def test_device_and_byte_faults() -> None:
    faults = (
        DeviceFault(0.05, "imu_mute"),
        DeviceFault(0.0805, "imu_unmute"),
        DeviceFault(0.1, "servo_overload", 1),  # shutdown holds overload: torque off
        DeviceFault(0.2, "servo_clear", 1),
        DeviceFault(0.21, "imu_nan"),
        DeviceFault(0.25, "imu_sane"),
        DeviceFault(0.3, "servo_mute", 2),
    )
    cfg = EngineConfig(
        seed=3,
        device_faults=faults,
        dxl_rx_faults=ByteFaults(corrupt=0.01, drop=0.005),
        imu_tx_faults=ByteFaults(delay=0.01, insert=0.002),
        dxl_tx_faults=ByteFaults(drop=0.002),
    )
    e = assert_same_run(cfg, torque_loop, 50, 0.008)
    assert e.servos[0].get("torque_enable") == 0


@pytest.mark.parametrize("script", [wheel_mode, position_mode])
def test_wheel_and_position_modes(script: Script) -> None:
    e = assert_same_run(EngineConfig(seed=1), script, 60, 0.005)
    assert abs(e.tau[0]) > 0.0


def test_overheating_cuts_the_torque_mid_stretch() -> None:
    def hot(e: Engine) -> None:
        e.servos[0].temperature = 79.9995  # below the limit: the first step heats it past

    def full_torque(k: int) -> tuple[bytes, bytes]:
        if k:
            return b"", b""
        mode = write(1, "torque_control_mode_enable", 1) + write(1, "goal_torque", 1023)
        return mode + write(1, "torque_enable", 1), b""

    e = assert_same_run(EngineConfig(), full_torque, 10, 0.02, hot)
    s = e.servos[0]
    assert s.get("torque_enable") == 0 and e.tau[0] == 0.0  # cut, and it cools again


def test_a_fall_stops_the_body() -> None:
    cfg = EngineConfig(initial_state=(math.radians(60.0), 0.2, 0, 0, 0, 0, 0, 0))
    e = assert_same_run(cfg, position_mode, 60, 0.01)
    assert e.fallen and not np.any(e.state[4:])


REALISTIC = ServoImperfections.realistic()


@pytest.mark.parametrize("script", [torque_loop, wheel_mode, position_mode])
def test_servo_imperfections_in_every_mode(script: Script) -> None:
    """The drive train (backlash, friction, armature, compliance, the roller drive), the
    servo's own control (current loop, duty cycle, quantised and filtered speed) and the
    battery: stretches give the step-by-step numbers bit for bit, in each mode."""
    cfg = EngineConfig(seed=5, initial_state=(0.02, -0.01, 0.1, 0.3, 0, 0, 0, 0), servo=REALISTIC)
    e = assert_same_run(cfg, script, 60, 0.008)
    assert e.servos[0].voltage_V < 14.4  # the battery sags under the servos' current
    assert e.servos[1].drive_state.theta_m != 0.0


@pytest.mark.parametrize(
    "servo",
    [
        ServoImperfections(backlash_rad=REALISTIC.backlash_rad),
        ServoImperfections(coulomb_Nm=0.05, static_Nm=0.14, viscous_Nm_s=0.02),
        ServoImperfections(
            coulomb_Nm=0.075, static_Nm=0.097, viscous_Nm_s=0.015, load_friction=0.385
        ),  # BAM m5
        ServoImperfections(armature_kgm2=REALISTIC.armature_kgm2),
        ServoImperfections(current_tau_s=1e-3),
        ServoImperfections(speed_filter_s=0.01),
        ServoImperfections(speed_filter_s=0.01, encoder_step_rad=REALISTIC.encoder_step_rad),
        ServoImperfections(roller_play_rad=0.01, roller_compliance_rad_per_Nm=0.01),
        ServoImperfections(battery_resistance_ohm=0.08),
    ],
)
def test_each_servo_imperfection_alone(servo: ServoImperfections) -> None:
    assert_same_run(EngineConfig(seed=4, servo=servo), torque_loop, 30, 0.008)


@pytest.mark.parametrize("script", [torque_loop, wheel_mode])
def test_the_realistic_profile_whole(script: Script) -> None:
    """Every imperfection of the realistic profile at once (servo side, IMU, wheel: the
    registry of sim_hw/profile.py): stretches and single steps agree bit for bit."""
    from omburo.sim_hw.profile import Profile, apply_profile

    base = EngineConfig(seed=6, initial_state=(0.02, -0.01, 0.1, 0.3, 0, 0, 0, 0))
    cfg = apply_profile(Profile.realistic(), base)
    assert cfg.imu.bias.enabled and cfg.omniwheel.rollers.enabled and cfg.servo.armature_kgm2
    assert_same_run(cfg, script, 60, 0.008)
