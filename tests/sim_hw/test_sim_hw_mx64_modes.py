"""The simulated MX-64 against the e-manual's Protocol 1.0 behaviour: what a write does to
Torque Enable, EEPROM and Lock, wheel and joint mode, Torque Limit, Present Load, Moving.

Sources: the "write rules" comment in sim_hw/devices/mx64_bus.py and docs/foreign-firmware.md
("MX-64 Protocol 1.0 behaviours"); the control table in docs/reference/dynamixel-mx64.md.
"""

from __future__ import annotations

import math

import pytest

from omburo.protocol import dynamixel as dxl
from omburo.protocol import mx64
from omburo.sim_hw.devices.engine import Engine, EngineConfig
from omburo.sim_hw.devices.motor import (
    CW_BIT,
    GOAL_TORQUE_UNIT_A,
    SPEED_UNIT_RAD_S,
    from_sign_magnitude,
)
from omburo.sim_hw.devices.mx64_bus import Measured, ServoRig
from omburo.sim_hw.plant.params import MX64

RANGE = dxl.ErrorFlags.RANGE


def exchange(e: Engine, packet: bytes, wait: float = 0.005) -> bytes:
    e.feed_dxl(packet, start=e.t)
    e.advance_to(e.t + wait)
    return e.take_dxl()


def status(e: Engine, packet: bytes) -> dxl.StatusPacket:
    out = dxl.StreamDecoder("status", gap_s=None).feed(exchange(e, packet))
    assert len(out) == 1
    return out[0]  # type: ignore[return-value]


def u16(v: int) -> bytes:
    return v.to_bytes(2, "little")


def read(e: Engine, sid: int, address: int, size: int) -> int:
    return status(e, dxl.read(sid, address, size)).value()


@pytest.fixture
def eng() -> Engine:
    return Engine(EngineConfig(seed=1))


# -- (a) Torque Enable (24) and goal writes


@pytest.mark.parametrize(
    ("address", "data"),
    [(30, u16(2100)), (32, u16(100)), (31, b"\x08"), (30, u16(2048) + u16(0))],
    ids=["goal-position", "moving-speed", "goal-high-byte", "goal-and-speed"],
)
def test_a_goal_or_speed_write_turns_the_torque_on(eng: Engine, address: int, data: bytes) -> None:
    assert read(eng, 1, 24, 1) == 0  # power-on: off
    assert status(eng, dxl.write(1, address, data)).error == 0
    assert read(eng, 1, 24, 1) == 1
    assert read(eng, 2, 24, 1) == 0  # only the servo written to


def test_what_does_not_turn_the_torque_on(eng: Engine) -> None:
    # Goal Torque (71), torque mode (70), Torque Limit (34), a refused goal write
    for address, data in ((70, b"\x01"), (71, u16(100)), (34, u16(500)), (30, u16(4096))):
        exchange(eng, dxl.write(1, address, data))
        assert read(eng, 1, 24, 1) == 0, address
    # a write that covers Torque Enable itself keeps the value it writes there
    exchange(eng, dxl.write(1, 24, bytes(6) + u16(2048)))  # 24..31, 24 = 0, goal 2048
    assert read(eng, 1, 24, 1) == 0 and read(eng, 1, 30, 2) == 2048
    # REG_WRITE holds the goal: the torque comes on at ACTION, not before
    exchange(eng, dxl.reg_write(1, 30, u16(2000)))
    assert read(eng, 1, 24, 1) == 0
    exchange(eng, dxl.action(1))
    assert read(eng, 1, 24, 1) == 1


def test_sync_write_of_goals_turns_both_on_and_the_wheel_moves(eng: Engine) -> None:
    exchange(eng, dxl.sync_write(30, 2, {1: u16(2048 + 300), 2: u16(2048)}))
    assert read(eng, 1, 24, 1) == read(eng, 2, 24, 1) == 1
    eng.advance_to(eng.t + 0.3)
    # the wheel went to its goal: with the torque left off it could not have moved there
    assert abs(read(eng, 1, 36, 2) - (2048 + 300)) < 40


# -- (b) EEPROM with the torque on, Lock (47)


def test_eeprom_is_written_with_the_torque_on(eng: Engine) -> None:
    exchange(eng, dxl.write(1, 24, b"\x01"))
    assert status(eng, dxl.write(1, 5, b"\x10")).error == 0  # Return Delay Time
    assert read(eng, 1, 5, 1) == 0x10
    # the mode follows the Angle Limits at once: both 0 is wheel mode, torque still on
    assert status(eng, dxl.write(1, 6, u16(0) + u16(0))).error == 0
    assert eng.servos[0].mode.name == "WHEEL" and read(eng, 1, 24, 1) == 1


def test_lock_refuses_eeprom_with_range_error_until_power_off(eng: Engine) -> None:
    assert status(eng, dxl.write(1, 47, b"\x01")).error == 0
    before = bytes(eng.servos[0].image[:24])
    # the whole status: FF FF ID 02 08 CHK, Range Error and nothing else (no alarm)
    assert exchange(eng, dxl.write(1, 5, b"\x00")) == bytes.fromhex("FF FF 01 02 08 F4")
    assert status(eng, dxl.write(1, 3, b"\x07")).error == RANGE  # ID
    assert bytes(eng.servos[0].image[:24]) == before
    assert status(eng, dxl.write(1, 47, b"\x00")).error == RANGE  # only power-off clears it
    assert read(eng, 1, 47, 1) == 1
    # RAM stays writable, torque mode included (the MX-64 page locks the EEPROM area)
    for address, data in ((24, b"\x01"), (30, u16(1000)), (48, u16(10)), (70, b"\x01")):
        assert status(eng, dxl.write(1, address, data)).error == 0, address
    # the other servo is not locked
    assert status(eng, dxl.write(2, 5, b"\x00")).error == 0


# -- (c) modes


def test_multi_turn_limits_are_refused_clearly(eng: Engine) -> None:
    before = bytes(eng.servos[0].image[:24])  # the EEPROM area
    assert status(eng, dxl.write(1, 6, u16(4095) + u16(4095))).error == RANGE
    # CCW is 4095 at power-on: CW 4095 alone makes it multi-turn too
    assert status(eng, dxl.write(1, 6, u16(4095))).error == RANGE
    assert bytes(eng.servos[0].image[:24]) == before
    assert status(eng, dxl.write(1, 6, u16(4094))).error == 0  # a joint range is fine


WHEEL_INERTIA = 3.7e-3  # kg m^2: the paper's Table II wheel about its axle (order of it)
DT = 1e-3  # the engine's grid step


class Rig:
    """One ideal servo turning a free inertia on a bench (semi-implicit Euler at the grid
    step): its modes without the robot's body, which would tip over and pull back."""

    def __init__(self, **eeprom: int) -> None:
        self.rig = ServoRig()
        self.s = self.rig.servo
        self.beta = self.omega = self.t = 0.0
        for key, value in eeprom.items():
            self.write(key, value)
        self.write("torque_enable", 1)

    def write(self, key: str, value: int) -> int:
        reg = mx64.BY_KEY[key]
        data = value.to_bytes(reg.size, "little")
        return self.rig.write(reg.address, data, Measured(self.beta, self.omega))

    def get(self, key: str) -> int:
        self.rig.refresh(Measured(self.beta, self.omega), self.t)
        return self.s.get(key)

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            tau = self.rig.step(Measured(self.beta, self.omega), DT)
            self.omega += tau / WHEEL_INERTIA * DT
            self.beta += self.omega * DT
            self.t += DT


def test_wheel_mode_moving_speed_direction_and_stop() -> None:
    rig = Rig(cw_angle_limit=0, ccw_angle_limit=0)  # wheel mode: both Angle Limits 0
    # 300 units CCW. The assumed speed loop is proportional and the inertia free, so the
    # speed settles on the goal (within a unit of rounding in Present Speed)
    rig.write("moving_speed", 300)
    rig.run(0.3)
    assert rig.omega == pytest.approx(300 * SPEED_UNIT_RAD_S, rel=1e-3)
    present = rig.get("present_speed")
    assert present & CW_BIT == 0 and abs(present - 300) <= 1
    assert rig.get("moving") == 1
    # 1024 + 300: the same speed clockwise (bit 10 the direction)
    rig.write("moving_speed", CW_BIT | 300)
    rig.run(0.3)
    assert rig.omega == pytest.approx(-300 * SPEED_UNIT_RAD_S, rel=1e-3)
    assert rig.get("present_speed") & CW_BIT and abs(rig.get("present_speed") - 1324) <= 1
    # 1024 stops it as 0 does (CW zero, CCW zero)
    for stop in (CW_BIT, 0):
        rig.write("moving_speed", 300)
        rig.run(0.3)
        rig.write("moving_speed", stop)
        rig.run(0.3)
        assert abs(rig.omega) < SPEED_UNIT_RAD_S, stop
        assert rig.get("moving") == 0
    # Goal Position is not used in wheel mode (e-manual, Goal Position)
    rig.write("goal_position", 100)
    rig.run(0.1)
    assert abs(rig.omega) < SPEED_UNIT_RAD_S
    assert rig.write("moving_speed", 2048) == RANGE  # 0..2047


def test_joint_mode_goes_to_goal_position_and_respects_the_angle_limits() -> None:
    rig = Rig()  # power-on limits 0 and 4095: joint mode
    start = rig.get("present_position")
    assert start == 2048
    for goal in (start + 400, start - 700, 4000):
        rig.write("goal_position", goal)
        rig.run(0.5)
        # the PD stand-in on a free inertia settles on the goal: within a count
        assert abs(rig.get("present_position") - goal) <= 1, goal
        assert rig.get("moving") == 0
    # limits 1000..3000: a goal beyond is clamped and answered with Angle Limit (0x02)
    rig.write("cw_angle_limit", 1000)
    rig.write("ccw_angle_limit", 3000)
    assert rig.write("goal_position", 3500) == dxl.ErrorFlags.ANGLE_LIMIT
    assert rig.get("goal_position") == 3000
    rig.run(0.5)
    assert abs(rig.get("present_position") - 3000) <= 1
    assert rig.write("goal_position", 4096) == RANGE  # 0..4095


def test_torque_limit_caps_the_wheel_and_joint_torque() -> None:
    for eeprom, key, goal in (
        ({"cw_angle_limit": 0, "ccw_angle_limit": 0}, "moving_speed", 1023),
        ({}, "goal_position", 2048 + 1000),
    ):
        rig = Rig(**eeprom)
        stall = rig.s.model.stall_torque
        rig.write("torque_limit", 200)  # about 20 % of the maximum torque
        rig.write(key, goal)  # far from the goal: the law asks for more than the cap
        rig.run(DT)
        assert rig.s.tau == pytest.approx(stall * 200 / 1023, rel=1e-12), key
        rig.write("torque_limit", 1023)
        rig.run(DT)
        assert rig.s.tau > 2 * stall * 200 / 1023, key  # uncapped the same request: more


def test_present_load_carries_the_direction_in_bit_10() -> None:
    e = Engine(EngineConfig(seed=1))
    for pkt in (dxl.write(1, 24, b"\x01"), dxl.write(1, 70, b"\x01")):
        exchange(e, pkt)
    stall = e.servos[0].model.stall_torque
    for goal, sign in ((300, 1), (CW_BIT | 300, -1)):
        exchange(e, dxl.write(1, 71, u16(goal)), wait=0.002)
        load = read(e, 1, 40, 2)
        tau = e.servos[0].tau  # the torque the last step applied
        assert math.copysign(1, tau) == sign
        assert bool(load & CW_BIT) == (sign < 0)  # e-manual: CCW load 0, CW load 1
        # Goal Torque 300 is 300 x 4.5 mA (e-manual); the default (ideal) motor gives k_t I
        # at once and holds it, so the read sees that torque: Load = 1000 tau / stall (0.1 %
        # of the stall torque per unit, motor.LOAD_FULL_SCALE), rounded to the unit
        want = sign * 300 * GOAL_TORQUE_UNIT_A * MX64.torque_per_amp_Nm_per_A / stall * 1000
        assert tau / stall * 1000 == pytest.approx(want, rel=1e-12), "torque is not k_t I"
        assert from_sign_magnitude(load) == pytest.approx(want, abs=0.5), "Present Load"


def test_joint_mode_moving_speed_limits_the_speed() -> None:
    """Moving Speed in joint mode is the speed towards the goal, 0 the motor's maximum
    without speed control (e-manual, Moving Speed)."""
    peaks = {}
    for limit in (0, 100, 300):
        rig = Rig()
        rig.write("moving_speed", limit)
        rig.write("goal_position", 2048 + 1500)  # 130 degrees away
        peak = 0.0
        for _ in range(3000):  # 3 s: 2.3 rad at 100 units (1.19 rad/s) takes 1.9 s
            rig.run(DT)
            peak = max(peak, rig.omega)
        peaks[limit] = peak
        assert abs(rig.get("present_position") - (2048 + 1500)) <= 1, limit  # still gets there
    # limited: at most the limit (the assumed law's speed loop slightly undershoots it;
    # 2 % is its settling, far below the next limit), near it while travelling
    for limit in (100, 300):
        assert 0.9 * limit * SPEED_UNIT_RAD_S < peaks[limit] <= 1.02 * limit * SPEED_UNIT_RAD_S
    assert peaks[0] > 2 * peaks[300]  # 0: no speed control, much faster
