"""The simulated devices' figures against the manufacturers' documented units, through their
public interface: instruction packets in, status packets out (MX-64); MIP packets out (GX4-25).
Every register and field is decoded here by hand from the documents, not with the project's
codecs, so a misreading shared by the device model and the codecs shows.

The robot is made a free body for these tests (PlantParams with no viscous friction, the
body's centre of mass a thousandth of Table II's l above the axle, a thousandth of g): the
wheel then keeps any speed it is given, so the servo's true figures are known in closed
form; the body keeps a pitch rate, and its roll rate changes by 0.45 % in 0.5 s (the
rollers' kinematics).

Units (ROBOTIS e-manual, MX-64 control table): Present Position (36) 0..4095 per turn,
0.088 deg a unit (360/4096); Present Speed (38) 0.114 rpm a unit, bit 10 set for CW; Present
Load (40) 0.1 % of the maximum torque a unit, bit 10 CW; Goal Torque (71) 4.5 mA a unit.
The e-manual's stall torque and current: 6.0 N m / 4.1 A at 12 V, 7.3 N m / 5.2 A at 14.8 V.
MIP (MicroStrain DCP): fields big-endian IEEE-754 floats; 0x82/0x05 Euler angles (roll, pitch,
yaw, rad, then a u16 valid flag), 0x80/0x05 scaled gyro (rad/s); filter base rate 500 Hz.
"""

from __future__ import annotations

import itertools
import math
import struct
from dataclasses import replace

import pytest

from omburo.sim_hw.devices.drivetrain import ServoImperfections
from omburo.sim_hw.devices.engine import Engine, EngineConfig
from omburo.sim_hw.devices.sensors import ImuModel
from omburo.sim_hw.plant.params import PAPER

# l and g at the smallest the parameter check takes (a thousandth of Table II's,
# sim_hw/plant/params.py): gravity's torque on the body m_b g l is then a millionth of the paper's
# (about 3e-6 N m), far below the motor torques these figures are read at
FREE = replace(PAPER, mu_g=0.0, mu_1=0.0, mu_2=0.0, l=PAPER.l / 1000, g=PAPER.g / 1000)
RPM_UNIT_RAD_S = 0.114 * 2 * math.pi / 60  # e-manual: Present Speed 0.114 rpm a unit
COUNT_RAD = 2 * math.pi / 4096  # e-manual: 4096 positions a turn (0.088 deg)
BYTE_S_1M = 10 / 1_000_000  # one 8N1 byte at the bus's 1 Mbps


def _instruction(servo_id: int, instruction: int, params: list[int]) -> bytes:
    """Protocol 1.0 (e-manual): FF FF ID LEN INSTR PARAMS CHECKSUM, checksum ~(sum) & 0xFF."""
    body = [servo_id, len(params) + 2, instruction, *params]
    return bytes([0xFF, 0xFF, *body, ~sum(body) & 0xFF])


def _write(e: Engine, servo_id: int, address: int, data: list[int]) -> None:
    pkt = _instruction(servo_id, 0x03, [address, *data])
    e.feed_dxl(pkt, e.t, e.t + len(pkt) * BYTE_S_1M)
    e.advance_to(e.t + 0.002)
    e.take_dxl()  # the status packet of the write


def _read(e: Engine, servo_id: int, address: int, n: int) -> list[int]:
    """READ_DATA (0x02), the status packet decoded by hand: FF FF ID LEN ERR PARAMS CHK."""
    pkt = _instruction(servo_id, 0x02, [address, n])
    e.feed_dxl(pkt, e.t, e.t + len(pkt) * BYTE_S_1M)
    e.advance_to(e.t + 0.001)
    out = e.take_dxl()
    assert out[:3] == bytes([0xFF, 0xFF, servo_id]) and out[3] == n + 2 and out[4] == 0, out
    assert (~sum(out[2:-1]) & 0xFF) == out[-1], "status checksum"
    return list(out[5 : 5 + n])


def _signed(word: int) -> int:
    """The e-manual's sign-magnitude words: bits 0-9 the magnitude, bit 10 set for CW."""
    return -(word & 0x3FF) if word & 0x400 else word & 0x3FF


def _word(b: list[int], at: int) -> int:
    return b[at] | b[at + 1] << 8


def _spinning(servo: ServoImperfections, w1: float = 3.0) -> Engine:
    """The free body's wheel at w1 rad/s relative to the body, the roller drive at rest."""
    state = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, w1, 4.0 * w1)  # phi2 = n phi1: motor 2 still
    return Engine(EngineConfig(params=FREE, initial_state=state, servo=servo))


@pytest.mark.parametrize("w1", [3.0, -3.0])
def test_present_speed_and_position_are_the_e_manuals_units(w1: float) -> None:
    """The ideal servo at 3 rad/s either way: Present Speed +-round(3 / 0.01194) = 251, CW
    (bit 10) for the negative speed (the register rounds the true speed: within half a unit);
    Present Position moves 3 rad/s x 0.5 s / (2 pi / 4096) = 977.9 counts (each read rounds:
    within a count of the difference)."""
    e = _spinning(ServoImperfections.ideal(), w1)
    e.advance_to(0.1)
    first = _read(e, 1, 36, 4)
    t0 = e.t
    e.advance_to(0.6)
    second = _read(e, 1, 36, 4)
    speed = _signed(_word(second, 2))
    assert abs(speed - w1 / RPM_UNIT_RAD_S) <= 0.5, (
        f"Present Speed {speed} units at {w1} rad/s: the e-manual's 0.114 rpm a unit gives "
        f"{w1 / RPM_UNIT_RAD_S:.1f}"
    )
    moved = (_word(second, 0) - _word(first, 0) + 2048) % 4096 - 2048
    want = w1 * (e.t - t0) / COUNT_RAD
    assert abs(moved - want) <= 1.0, f"Present Position moved {moved}, {want:.1f} expected"
    assert _signed(_word(_read(e, 2, 38, 2), 0)) == 0  # the roller drive's motor: still


def test_present_position_at_rest_is_the_counts_from_the_centre() -> None:
    """The wheel at rest 100.3 counts (0.1539 rad) from the servo's zero: Present Position
    is the centre, 2048 (the e-manual's 180 deg), plus the angle rounded to the nearest of
    the 4096 counts: 2148, exactly (a count rounded up or down the wrong way reads 2149)."""
    beta = 100.3 * COUNT_RAD
    state = (0.0, 0.0, beta, 4.0 * beta, 0.0, 0.0, 0.0, 0.0)  # motor 2 at its zero too
    e = Engine(EngineConfig(params=FREE, initial_state=state))
    e.advance_to(0.1)
    assert _word(_read(e, 1, 36, 2), 0) == 2148
    assert _word(_read(e, 2, 36, 2), 0) == 2048


def test_present_speed_estimate_averages_to_the_true_speed() -> None:
    """The servo's own estimate (profile's speed_report: the 4096-count angle differenced
    each 1 ms, through a 10 ms filter) read every 2 ms for 0.5 s at a steady 3 rad/s. Its
    samples ripple by about a count per ms through the filter (1.5 rad/s x 1 - exp(-0.1),
    0.15 rad/s); their mean differs from the true speed by at most: the telescoped angle's
    rounding, 2 counts / 0.5 s = 0.006 rad/s; the filter's end terms, 10 ms x 0.3 rad/s /
    0.5 s = 0.006 rad/s; the register's rounding, half a unit (0.006 rad/s, not averaged if
    it is a truncation). 0.02 rad/s in all; a 1 % scale error at 3 rad/s is 0.03 rad/s."""
    imp = ServoImperfections(encoder_step_rad=COUNT_RAD, speed_filter_s=0.010)
    e = _spinning(imp)
    e.advance_to(0.2)
    samples = []
    while e.t < 0.7:
        samples.append(_signed(_word(_read(e, 1, 38, 2), 0)) * RPM_UNIT_RAD_S)
        e.advance_to(e.t + 0.001)
    mean = sum(samples) / len(samples)
    assert mean == pytest.approx(3.0, abs=0.02), (
        f"Present Speed's estimate averages {mean:.4f} rad/s at a true 3 rad/s "
        f"({mean / 3.0:.3f} x): the estimate's scale is off"
    )


def test_present_load_is_the_torque_in_tenths_of_a_percent_of_stall() -> None:
    """Torque control mode (70) with Goal Torque (71) 100 units CW: 0.45 A, at the e-manual's
    7.3 N m / 5.2 A 0.632 N m; the maximum torque at the 14.4 V battery, interpolated between
    6.0 N m (12 V) and 7.3 N m (14.8 V), 7.114 N m; Present Load 1000 x 0.632 / 7.114 = 88.8
    units CW. The wheel turns CCW, so the torque brakes it and the speed does not derate it.
    Within a unit: the register rounds, and the e-manual's figures carry 2-3 digits."""
    e = _spinning(ServoImperfections.ideal(), w1=3.0)
    _write(e, 1, 70, [1])  # Torque Control Mode Enable
    _write(e, 1, 71, [100, 0x04])  # Goal Torque: 100 | CW bit
    _write(e, 1, 24, [1])  # Torque Enable
    e.advance_to(e.t + 0.005)
    tau = 100 * 4.5e-3 * 7.3 / 5.2
    stall = 6.0 + (7.3 - 6.0) * (14.4 - 12.0) / (14.8 - 12.0)
    load = _signed(_word(_read(e, 1, 40, 2), 0))
    assert load == pytest.approx(-1000 * tau / stall, abs=1.0), (
        f"Present Load {load} for a {tau:.3f} N m CW torque: 0.1 % of {stall:.3f} N m gives "
        f"{-1000 * tau / stall:.1f}"
    )


def _mip_packets(buf: bytearray) -> list[tuple[int, bytes]]:
    """Whole MIP packets taken off the front of ``buf``: (descriptor set, payload); a
    packet's Fletcher checksum checked (DCP: over every byte from 0x75 to the payload's end)."""
    out = []
    while True:
        i = buf.find(b"\x75\x65")
        if i < 0 or i + 4 > len(buf) or i + 6 + buf[i + 3] > len(buf):
            return out
        n = buf[i + 3]
        a = b = 0
        for x in buf[i : i + 4 + n]:
            a = (a + x) & 0xFF
            b = (b + a) & 0xFF
        assert bytes(buf[i + 4 + n : i + 6 + n]) == bytes([a, b]), "MIP checksum"
        out.append((buf[i + 2], bytes(buf[i + 4 : i + 4 + n])))
        del buf[: i + 6 + n]


def _field(payload: bytes, descriptor: int) -> tuple[float, ...] | None:
    """A field's three big-endian floats (field: length, descriptor, data)."""
    j = 0
    while j < len(payload):
        if payload[j + 1] == descriptor:
            return struct.unpack(">fff", payload[j + 2 : j + 14])
        j += payload[j]
    return None


@pytest.mark.parametrize("axis", ["theta1", "theta2"])
def test_gx4_angles_rates_and_rate_of_packets(axis: str) -> None:
    """The free body turning about one axis at 0.2 rad/s from 0.1 rad, the IMU ideal (no
    noise or lag), mounted as on OmBURo (z down, x back): a turn about one axis is that
    Euler angle whatever the order, so the filter's pitch reads theta1 (roll theta2) and the
    gyro's y reads theta1's rate (x theta2's), to float32's rounding and the time a packet
    is sampled within its period; the truth is the plant's state when the packet arrives.
    Packets: the factory's filter format, decimation 5 of the 500 Hz base rate, every 10 ms."""
    rate = 0.2
    state = [0.0] * 8
    state[0 if axis == "theta1" else 1] = 0.1
    state[4 if axis == "theta1" else 5] = rate
    e = Engine(EngineConfig(params=FREE, initial_state=tuple(state), imu=ImuModel.ideal(),
                            imu_stream_at_startup=True))  # fmt: skip
    e.advance_to(0.5)
    e.take_imu()  # may end inside a packet: the parser finds the next start
    arrivals, eulers, gyros, truths = [], [], [], []
    buf = bytearray()
    while e.t < 1.5:
        e.advance_to(e.t + 0.001)
        buf += e.take_imu()
        for descriptor_set, payload in _mip_packets(buf):
            if descriptor_set == 0x82 and (euler := _field(payload, 0x05)) is not None:
                arrivals.append(e.t)
                eulers.append(euler)
                x = e.snapshot()["state"]
                truths.append((x[0], x[4]) if axis == "theta1" else (x[1], x[5]))
            elif descriptor_set == 0x80 and (gyro := _field(payload, 0x05)) is not None:
                gyros.append((gyro, e.snapshot()["state"][4 if axis == "theta1" else 5]))
    periods = [b - a for a, b in itertools.pairwise(arrivals)]
    # 1 ms: the step at which the packets are collected here
    assert all(abs(p - 0.010) <= 0.0011 for p in periods), f"filter packets {sorted(periods)[:3]}"
    assert len(eulers) == pytest.approx(100, abs=1)  # 1 s at 500 Hz / 5
    for (roll, pitch, _yaw), (angle, angle_rate) in zip(eulers, truths, strict=True):
        want, other = (pitch, roll) if axis == "theta1" else (roll, pitch)
        # sampled within the period before it arrived (+1 ms of collection): up to 11 ms of
        # age at 0.2 rad/s; float32 rounds 0.1..0.3 rad to 1.5e-8
        assert angle - 0.011 * angle_rate - 1e-7 <= want <= angle + 1e-7, (axis, angle, want)
        assert abs(other) < 1e-6, f"{axis} alone turned, and the other angle read {other}"
    assert len(gyros) == pytest.approx(100, abs=1)  # the factory's 0x80 gyro: 1000 Hz / 10
    for (gx, gy, gz), angle_rate in gyros:
        # the roll rate changes by 0.45 % in 0.5 s (above): by 1e-4 in a packet's 11 ms of age
        assert (gy if axis == "theta1" else gx) == pytest.approx(angle_rate, rel=1e-3)
        assert abs(gx if axis == "theta1" else gy) < 1e-6 and abs(gz) < 1e-6
