"""Scripted devices for the application tests, and tests of the scripting itself.

The devices answer with the real Python codecs (omburo.protocol), device side:
``dynamixel.decode_instruction`` / ``build_status`` and ``mip.reply`` / ``filter_data``.
They are scripted, not simulated: a servo is a register image with a status return level,
sticky error bits and a mute switch; the IMU ACKs, NACKs or ignores each command as told
and streams the filter packet it is given when configured. The physics-based devices of
sim_hw are used in test_app_sim.py.

Other test_app_* modules import ``Rig`` from here (pytest puts tests/ on sys.path).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

from omburo.host.firmware.facts import ACTUATION_WHEEL
from omburo.protocol import dynamixel as dxl
from omburo.protocol import mip

pytestmark = pytest.mark.ffi

PERIOD_US = 8000


@dataclass
class ScriptedServo:
    id: int
    level: int = 2  # Status Return Level (16): 2 = answers everything (factory default)
    error: int = 0  # error bits added to every status (e.g. 0x20 overload)
    mute: bool = False
    refuse_level: bool = False  # keeps register 16 at its value whatever is written
    position: int = 2048  # present position (36)
    speed_word: int = 0  # present speed (38), bit 10 = CW
    regs: dict[int, int] = field(default_factory=dict)
    once_error: list[int] = field(default_factory=list)  # errors for the next statuses
    # Whether a WRITE of register 16 is answered by the level it sets (as sim_hw's MX-64)
    # or by the level it had before; the e-manual does not say, the app must boot with both.
    level_after_write: bool = True

    def __post_init__(self) -> None:
        self.regs.setdefault(16, self.level)
        self.regs.setdefault(24, 0)

    def _status(self, params: bytes = b"") -> bytes:
        err = self.error | (self.once_error.pop(0) if self.once_error else 0)
        return dxl.build_status(self.id, err, params)

    def read(self, address: int, length: int) -> bytes:
        img = dict(self.regs)
        img[36], img[37] = self.position & 0xFF, self.position >> 8
        img[38], img[39] = self.speed_word & 0xFF, self.speed_word >> 8
        return bytes(img.get(address + k, 0) for k in range(length))

    def answers(self, code: int) -> bool:
        """As the MX-64 (and sim_hw): PING always, READ at level >= 1, the rest at 2."""
        level = self.regs[16]
        if code == dxl.Instruction.PING:
            return True
        if code in (dxl.Instruction.READ, dxl.Instruction.BULK_READ):
            return level >= 1
        return level >= 2

    def write(self, address: int, data: bytes) -> None:
        for k, b in enumerate(data):
            if address + k == 16 and self.refuse_level:
                continue
            self.regs[address + k] = b


class ScriptedBus:
    """Both servos on the half-duplex bus; every instruction the app sent is logged."""

    def __init__(self, servos: list[ScriptedServo]) -> None:
        self.servos = {s.id: s for s in servos}
        self.decoder = dxl.StreamDecoder("instruction", gap_s=None)
        self.log: list[tuple[int, dxl.InstructionPacket]] = []  # (time us, packet)

    def feed(self, data: bytes, t_us: int) -> bytes:
        out = b""
        for ip in self.decoder.feed(data):
            assert isinstance(ip, dxl.InstructionPacket)
            self.log.append((t_us, ip))
            out += self.handle(ip)
        return out

    def handle(self, ip: dxl.InstructionPacket) -> bytes:
        cmd = ip.command
        if isinstance(cmd, dxl.SyncWrite):
            for sid, chunk in cmd.data:
                s = self.servos.get(sid)
                if s is not None and not s.mute:
                    s.write(cmd.address, chunk)
            return b""
        if isinstance(cmd, dxl.BulkRead):
            out = b""
            for r in cmd.requests:
                s = self.servos.get(r.id)
                if s is None or s.mute or not s.answers(ip.instruction):
                    break  # the ones after it wait for a status that never comes
                out += s._status(s.read(r.address, r.length))
            return out
        s = self.servos.get(ip.id)
        if s is None or s.mute:
            return b""
        params = b""
        answers = s.answers(ip.instruction)
        if isinstance(cmd, dxl.Read):
            params = s.read(cmd.address, cmd.length)
        elif isinstance(cmd, dxl.Write):
            s.write(cmd.address, cmd.data)
        if s.level_after_write:
            answers = s.answers(ip.instruction)
        return s._status(params) if answers else b""

    def packets(self, since_us: int = 0) -> list[dxl.InstructionPacket]:
        return [p for t, p in self.log if t >= since_us]


@dataclass
class ScriptedImu:
    """A 3DM-GX4-25 as far as the app uses it: ACK (or as scripted) and a filter stream."""

    # (set, descriptor) -> list of answers for the next commands: an AckError code, or None
    # for silence; when the list is empty the command is ACKed.
    script: dict[tuple[int, int], list[int | None]] = field(default_factory=dict)
    idle: bool = False
    filter_stream: bool = False
    filter_format: list[tuple[int, int]] = field(default_factory=list)
    stop_streaming: bool = False
    log: list[tuple[int, int, int, bytes]] = field(default_factory=list)  # t, set, desc, data

    def __post_init__(self) -> None:
        self.decoder = mip.StreamDecoder()

    @property
    def streaming(self) -> bool:
        return (
            not self.idle and self.filter_stream and bool(self.filter_format)
        ) and not self.stop_streaming

    def feed(self, data: bytes, t_us: int) -> bytes:
        out = b""
        for pkt in self.decoder.feed(data):
            for f in pkt.fields:
                self.log.append((t_us, pkt.descriptor_set, f.descriptor, f.data))
                out += self.command(pkt.descriptor_set, f.descriptor, f.data)
        return out

    def command(self, dset: int, desc: int, data: bytes) -> bytes:
        answers = self.script.get((dset, desc))
        if answers:
            a = answers.pop(0)
            return b"" if a is None else mip.reply(dset, desc, a)
        v = mip.decode_field_data(dset, desc, data)
        if (dset, desc) == (0x01, 0x02):
            self.idle = True
        elif (dset, desc) == (0x01, 0x06):
            self.idle = False
        elif (dset, desc) == (0x0C, 0x0A):
            self.filter_format = [tuple(e) for e in v["format"]]  # type: ignore[misc]
        elif (dset, desc) == (0x0C, 0x11) and v["device"] == 0x03:
            self.filter_stream = bool(v["enable"])
        return mip.reply(dset, desc, mip.AckError.OK)

    def commands(self) -> list[tuple[int, int]]:
        return [(s, d) for _, s, d, _ in self.log]


def filter_packet(
    pitch: float = 0.0,
    roll: float = 0.0,
    dpitch: float = 0.0,
    droll: float = 0.0,
    valid: int = 1,
) -> bytes:
    """The GX4's 0x82 packet: Euler (roll, pitch, yaw) and compensated rate (x, y, z)."""
    return mip.filter_data(
        euler_rpy_rad=(roll, pitch, 0.0),
        euler_valid=valid,
        rate_rad_s=(droll, dpitch, 0.0),
        rate_valid=valid,
    )


class Rig:
    """The app between scripted devices, on a fixed time grid (``dt_us``).

    Every grid point: the clock moves, a 125 Hz tick is added when one is due, the IMU's
    packet is pushed when one is due and the IMU is streaming, the app is polled, and the
    bytes it sent are handed to the devices, whose answers are pushed before the next poll.
    """

    def __init__(
        self,
        servos: list[ScriptedServo] | None = None,
        imu: ScriptedImu | None = None,
        dt_us: int = 100,
        imu_phase_us: int = 3000,
        eeprom: bytes | None = None,
    ) -> None:
        from omburo.host.firmware.app import FirmwareApp
        from omburo.host.firmware.telemetry import TelemetryStream

        self.fw = FirmwareApp(eeprom=eeprom)
        self.servos = servos if servos is not None else [ScriptedServo(1), ScriptedServo(2)]
        self.bus = ScriptedBus(self.servos)
        self.imu = imu if imu is not None else ScriptedImu()
        self.dt_us = dt_us
        self.t_us = 0
        self.next_tick = PERIOD_US
        self.next_sample = imu_phase_us
        self.sample: Callable[[int], bytes] = lambda t: filter_packet()
        self.telemetry = TelemetryStream()
        self.telemetry_bytes = bytearray()  # everything the telemetry port sent (replies too)
        self.frames: list = []
        self.dxl_sent: list[tuple[int, bytes]] = []
        self.imu_pushed_at: list[int] = []

    def servo(self, sid: int) -> ScriptedServo:
        return self.bus.servos[sid]

    def exchange(self) -> None:
        from omburo.host.firmware.app import PORT_DXL, PORT_IMU, PORT_TELEMETRY

        for _ in range(8):  # until the devices have nothing more to say
            self.fw.poll()
            sent = self.fw.pop(PORT_DXL)
            if sent:
                self.dxl_sent.append((self.t_us, sent))
            replies = self.bus.feed(sent, self.t_us) if sent else b""
            imu_replies = self.imu.feed(self.fw.pop(PORT_IMU), self.t_us)
            out = self.fw.pop(PORT_TELEMETRY)
            self.telemetry_bytes += out
            self.frames += self.telemetry.feed(out)
            if not replies and not imu_replies:
                break
            self.fw.push(PORT_DXL, replies)
            self.fw.push(PORT_IMU, imu_replies)

    def run_us(self, duration_us: int) -> None:
        from omburo.host.firmware.app import PORT_IMU

        end = self.t_us + duration_us
        while self.t_us < end:
            self.t_us += self.dt_us
            self.fw.set_time_us(self.t_us)
            if self.t_us >= self.next_tick:
                self.fw.add_ticks(1)
                self.next_tick += PERIOD_US
            if self.t_us >= self.next_sample:
                self.next_sample += PERIOD_US
                if self.imu.streaming:
                    self.fw.push(PORT_IMU, self.sample(self.t_us))
                    self.imu_pushed_at.append(self.t_us)
            self.exchange()

    def run_until(self, cond: Callable[[], bool], limit_us: int = 2_000_000) -> None:
        end = self.t_us + limit_us
        while not cond():
            if self.t_us >= end:
                raise AssertionError(f"condition not met within {limit_us} us")
            self.run_us(self.dt_us)

    def boot(self) -> None:
        self.run_until(lambda: self.fw.state != "boot")
        assert self.fw.state == "run", self.fw.fault


# --- expected byte sequences, from the Python codecs (not from the C)

IDS = (1, 2)


# Where the core's goal words go, in the build's actuation mode (motor.mode in
# host/gains.toml): Moving Speed (32) in wheel mode, Goal Torque (71) in torque mode
GOAL_ADDR = 32 if ACTUATION_WHEEL else 71


def expected_servo_config(sid: int, return_delay: int = 0, torque_limit: int = 1023) -> list:
    # wheel mode: Torque Control Mode off, then both Angle Limits (6, 8) 0 in one write
    mode = (
        [dxl.write(sid, 70, b"\x00"), dxl.write(sid, 6, bytes(4))]
        if ACTUATION_WHEEL
        else [
            dxl.write(sid, 70, b"\x01")  # Torque Control Mode Enable
        ]
    )
    return [
        dxl.ping(sid),
        dxl.write(sid, 16, b"\x02"),  # Status Return Level: answer all (below)
        dxl.write(sid, 24, b"\x00"),  # Torque Enable off
        *mode,
        dxl.write(sid, 5, bytes([return_delay])),  # Return Delay Time
        dxl.write(sid, 34, torque_limit.to_bytes(2, "little")),  # Torque Limit
        dxl.write(sid, 16, b"\x01"),  # Status Return Level 1: PING and READ only
        dxl.read(sid, 16, 1),
    ]


def expected_torque_on() -> list[bytes]:
    return [
        dxl.sync_write(GOAL_ADDR, 2, {1: b"\x00\x00", 2: b"\x00\x00"}),
        dxl.sync_write(24, 1, {1: b"\x01", 2: b"\x01"}),
        dxl.read(1, 24, 1),
        dxl.read(2, 24, 1),
    ]


def bulk_read_present() -> bytes:
    return dxl.bulk_read([(1, 36, 4), (2, 36, 4)])


def goal_sync(w1: int, w2: int) -> bytes:
    return dxl.sync_write(GOAL_ADDR, 2, {1: w1.to_bytes(2, "little"), 2: w2.to_bytes(2, "little")})


def torque_off() -> list[bytes]:
    return [
        dxl.sync_write(GOAL_ADDR, 2, {1: b"\x00\x00", 2: b"\x00\x00"}),
        dxl.sync_write(24, 1, {1: b"\x00", 2: b"\x00"}),
    ]


def expected_imu_config(decimation: int = 4) -> list[bytes]:
    return [
        mip.set_idle(),
        mip.stream_enable(mip.StreamDevice.IMU, False),
        mip.filter_message_format([(0x05, decimation), (0x0E, decimation)]),
        mip.stream_enable(mip.StreamDevice.FILTER, True),
        mip.resume(),
    ]


def encoded(packets: list[dxl.InstructionPacket]) -> list[bytes]:
    return [p.encode() for p in packets]


# --- tests of the scripting (so a wrong rig cannot make app tests pass)


def test_scripted_servo_answers_like_the_reference_vectors() -> None:
    """Reference sheet golden vectors: PING id 1 -> FF FF 01 02 00 FC; BULK_READ of two
    servos -> one status each, in list order; a level-1 servo is silent on WRITE."""
    bus = ScriptedBus([ScriptedServo(1), ScriptedServo(2)])
    assert bus.feed(bytes.fromhex("FFFF010201FB"), 0) == bytes.fromhex("FFFF010200FC")
    bus.servos[1].position, bus.servos[2].position = 0x0123, 0x0456
    out = bus.feed(dxl.bulk_read([(1, 36, 2), (2, 36, 2)]), 0)
    assert out == dxl.build_status(1, 0, b"\x23\x01") + dxl.build_status(2, 0, b"\x56\x04")
    bus.servos[2].regs[16] = 1
    assert bus.feed(dxl.write(2, 24, b"\x01"), 0) == b""
    assert bus.feed(dxl.read(2, 24, 1), 0) == dxl.build_status(2, 0, b"\x01")


def test_scripted_imu_acks_and_streams_only_when_configured() -> None:
    imu = ScriptedImu()
    assert imu.feed(mip.set_idle(), 0) == bytes.fromhex("75 65 01 04 04 F1 02 00 D6 6C")
    for cmd in expected_imu_config()[1:]:
        imu.feed(cmd, 0)
    assert imu.streaming
    assert imu.filter_format == [(0x05, 4), (0x0E, 4)]
    pkt = mip.decode_packet(filter_packet(pitch=0.1, roll=-0.2))
    v = pkt.values()
    assert math.isclose(v["filter_euler_rpy_rad"][1], 0.1, rel_tol=1e-7)
    assert math.isclose(v["filter_euler_rpy_rad"][0], -0.2, rel_tol=1e-7)
