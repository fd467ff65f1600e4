"""Decoder of the firmware's telemetry frame (docs/telemetry.md; built by
firmware/app/telemetry.c), with construct.

The layout is not written here: it comes from firmware/app/telemetry.toml through the
generated ``telemetry_layout`` (``python -m omburo.host.firmware.telemetry_gen``), the same
schema the C builder's offsets come from; names of states, faults and flags come from the
C enums through the cffi extension (``facts``, ``lib``).

- ``decode_frame(data)``: exactly one frame -> ``TelemetryFrame``; a bad frame raises
  ``TelemetryError`` (``.reason``: ``sync``, ``length``, ``schema``, ``version``,
  ``checksum``, ``truncated``), and nothing else. ``schema``: a well-formed frame (good
  checksum) of another layout: firmware and host were built from different schemas.
- ``TelemetryStream``: frames out of a byte stream cut anywhere; garbage is skipped, a bad
  candidate frame is counted in ``errors`` (by reason) and only its first byte dropped, so a
  good frame that starts inside it is still found; a frame of another schema is counted as
  ``schema`` and dropped whole. At most 260 bytes (the longest frame LEN allows) are kept.

The values are the firmware's own words (Q formats of docs/fixed-point.md, MX-64 register
words); ``TelemetryFrame`` has SI properties next to them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import construct as cs

from omburo.host.firmware import telemetry_layout as layout
from omburo.host.firmware.facts import (
    ANGLE_FRAC,
    APP_FAULT_NAMES,
    APP_STATE_NAMES,
    BRATE_FRAC,
    CONTROL_PERIOD_S,
    FAULT_NAMES,
    TORQUE_FRAC,
    VEL_FRAC,
)
from omburo.host.firmware.loader import ffi, lib
from omburo.protocol import mip, mx64
from omburo.sim_hw.devices import motor

SYNC = layout.SYNC
VERSION = layout.VERSION
SCHEMA = layout.SCHEMA
LENGTH = layout.LENGTH  # payload bytes: version .. last counter
FRAME_SIZE = layout.FRAME_SIZE  # 2 sync + 1 length + LENGTH + 2 checksum
COUNTER_NAMES = layout.COUNTER_NAMES


def _telemetry_baud() -> int:
    cfg = ffi.new("app_config_t *")
    lib.app_config_get(cfg)
    return int(cfg.telemetry_baud)


TELEMETRY_BAUD = _telemetry_baud()  # APP_TELEMETRY_BAUD of the build (firmware/options.h)
PERIOD_S = CONTROL_PERIOD_S  # one frame per control period

SPEED_RAD_S_PER_UNIT = motor.SPEED_UNIT_RAD_S  # MX-64 present speed (38): 0.114 rpm
COUNTS_PER_REV = motor.COUNTS_PER_REV  # MX-64 present position (36)

FLAG_STEP = int(lib.APP_FLAG_STEP)

STATE_NAMES = APP_STATE_NAMES
CORE_FAULT_NAMES = FAULT_NAMES

Reason = Literal["sync", "length", "schema", "version", "checksum", "truncated"]


class TelemetryError(ValueError):
    """A bad telemetry frame; ``reason`` says why (one of ``Reason``)."""

    def __init__(self, reason: Reason, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason: Reason = reason


def fletcher(data: bytes) -> int:
    """MIP's Fletcher checksum (omburo.protocol.mip.fletcher): (a << 8) | b, a sent first."""
    a, b = mip.fletcher(data)
    return (a << 8) | b


_TYPES = {"u8": cs.Int8ul, "u16": cs.Int16ul, "i16": cs.Int16sl, "u32": cs.Int32ul}


def _construct(typ: str, count: int, bits: tuple[tuple[str, int, int], ...]) -> cs.Construct:
    if bits:  # a byte of bit fields, most significant first (construct's BitStruct order)
        return cs.BitStruct(*(name / cs.BitsInteger(hi - lo + 1) for name, hi, lo in bits))
    return _TYPES[typ] if count == 1 else cs.Array(count, _TYPES[typ])


_COUNTERS = set(COUNTER_NAMES)
Payload = cs.Struct(
    *(n / _construct(t, c, b) for n, t, c, _, b in layout.FIELDS if n not in _COUNTERS),
    "counters" / cs.Array(len(COUNTER_NAMES), cs.Int16ul),
)
assert Payload.sizeof() == LENGTH

Frame = cs.Struct(
    "sync" / cs.Bytes(2),
    "length" / cs.Int8ul,
    "payload" / cs.Bytes(LENGTH),
    "checksum" / cs.Int16ub,  # a then b
)
assert Frame.sizeof() == FRAME_SIZE
_SCHEMA_AT = next(off for n, _, _, off, _ in layout.FIELDS if n == "schema")


@dataclass(frozen=True)
class TelemetryFrame:
    seq: int
    t_us: int
    theta: tuple[int, int]  # pitch, roll, Q2.13 rad, as the core saw them
    dtheta: tuple[int, int]  # Q4.11 rad/s
    enc_pos: tuple[int, int]  # MX-64 present position (36), 0..4095
    enc_speed: tuple[int, int]  # MX-64 present speed words (38), bit 10 = CW
    goal_torque: tuple[int, int]  # MX-64 goal torque words (71) sent, bit 10 = CW
    u: tuple[int, int]  # generalized forces, Q5.10 N m
    flags: int
    state: int
    imu_step: int
    dxl_step: int
    core_mode: int
    core_fault: int
    app_fault: int
    fault_id: int
    fault_info: int
    servo_error: tuple[int, int]  # last nonzero status error byte of servo 1, 2
    counters: dict[str, int]

    # --- names and SI values
    @property
    def state_name(self) -> str:
        return STATE_NAMES.get(self.state, f"unknown({self.state})")

    @property
    def app_fault_name(self) -> str:
        return APP_FAULT_NAMES.get(self.app_fault, f"unknown({self.app_fault})")

    @property
    def core_fault_name(self) -> str:
        return CORE_FAULT_NAMES.get(self.core_fault, f"unknown({self.core_fault})")

    @property
    def is_step(self) -> bool:
        return bool(self.flags & FLAG_STEP)

    @property
    def theta_rad(self) -> tuple[float, float]:
        return (self.theta[0] / (1 << ANGLE_FRAC), self.theta[1] / (1 << ANGLE_FRAC))

    @property
    def dtheta_rad_s(self) -> tuple[float, float]:
        return (self.dtheta[0] / (1 << BRATE_FRAC), self.dtheta[1] / (1 << BRATE_FRAC))

    @property
    def u_Nm(self) -> tuple[float, float]:
        return (self.u[0] / (1 << TORQUE_FRAC), self.u[1] / (1 << TORQUE_FRAC))

    @property
    def goal_torque_units(self) -> tuple[int, int]:
        """Signed goal-torque units (4.5 mA each), CCW positive."""
        g = self.goal_torque
        return (mx64.from_sign_magnitude(g[0]), mx64.from_sign_magnitude(g[1]))

    @property
    def enc_speed_rad_s(self) -> tuple[float, float]:
        """Motor speeds from the present-speed words, CCW positive."""
        a, b = self.enc_speed
        return (
            mx64.from_sign_magnitude(a) * SPEED_RAD_S_PER_UNIT,
            mx64.from_sign_magnitude(b) * SPEED_RAD_S_PER_UNIT,
        )


def _checksum_ok(frame: bytes) -> bool:
    return fletcher(frame[:-2]) == int.from_bytes(frame[-2:], "big")


def other_schema_error(frame: bytes) -> TelemetryError:
    """The error for a well-formed frame (good checksum) whose layout is not this decoder's."""
    n = frame[2]
    version = frame[3] if n >= 1 else None
    theirs = (
        f"{int.from_bytes(frame[_SCHEMA_AT : _SCHEMA_AT + 2], 'little'):04X}"
        if n >= _SCHEMA_AT
        else "none"
    )
    return TelemetryError(
        "schema",
        f"a frame of another telemetry schema (hash {theirs}, version {version}, {n} payload "
        f"bytes); this decoder reads schema {SCHEMA:04X} (version {VERSION}, {LENGTH} bytes): "
        "the firmware and the host were built from different firmware/app/telemetry.toml",
    )


def decode_frame(data: bytes) -> TelemetryFrame:
    """Exactly one frame (FRAME_SIZE bytes); raises TelemetryError if it is not a good one.

    Parameters
    ----------
    data : bytes
        The frame, from its first sync byte to its second checksum byte.

    Returns
    -------
    TelemetryFrame
        The decoded fields (raw firmware words; SI values as properties).

    Raises
    ------
    TelemetryError
        ``reason`` ``schema`` for a well-formed frame of another layout (its own length and
        checksum agree, or its schema hash differs), ``length``, ``sync``, ``checksum``,
        ``version`` or ``truncated`` otherwise.
    """
    data = bytes(data)
    if len(data) < 3:
        raise TelemetryError("truncated", f"{len(data)} bytes, a frame is {FRAME_SIZE}")
    if data[:2] != SYNC:
        raise TelemetryError("sync", f"starts {data[:2].hex()}, not {SYNC.hex()}")
    if data[2] != LENGTH:
        if len(data) == data[2] + 5 and _checksum_ok(data):
            raise other_schema_error(data)
        raise TelemetryError("length", f"length byte {data[2]}, expected {LENGTH}")
    if len(data) < FRAME_SIZE:
        raise TelemetryError("truncated", f"{len(data)} bytes, a frame is {FRAME_SIZE}")
    if len(data) != FRAME_SIZE:
        raise TelemetryError("length", f"{len(data)} bytes, a frame is {FRAME_SIZE}")
    raw = Frame.parse(data)
    expected = fletcher(data[: FRAME_SIZE - 2])
    if raw.checksum != expected:
        raise TelemetryError("checksum", f"got {raw.checksum:04X}, computed {expected:04X}")
    p = Payload.parse(raw.payload)
    if p.schema != SCHEMA:
        raise other_schema_error(data)
    if p.version != VERSION:
        raise TelemetryError("version", f"frame version {p.version}, decoder {VERSION}")
    return TelemetryFrame(
        seq=p.seq,
        t_us=p.t_us,
        theta=(p.theta[0], p.theta[1]),
        dtheta=(p.dtheta[0], p.dtheta[1]),
        enc_pos=(p.enc_pos[0], p.enc_pos[1]),
        enc_speed=(p.enc_speed[0], p.enc_speed[1]),
        goal_torque=(p.goal_torque[0], p.goal_torque[1]),
        u=(p.u[0], p.u[1]),
        flags=p.flags,
        state=p.state,
        imu_step=p.boot.imu_step,
        dxl_step=p.boot.dxl_step,
        core_mode=p.core_mode,
        core_fault=p.core_fault,
        app_fault=p.app_fault,
        fault_id=p.fault_id,
        fault_info=p.fault_info,
        servo_error=(p.servo_error[0], p.servo_error[1]),
        counters=dict(zip(COUNTER_NAMES, p.counters, strict=True)),
    )


def encode_frame(f: TelemetryFrame) -> bytes:
    """The frame's bytes (the firmware's layout): for tests, replays and tools."""
    payload = Payload.build(
        {
            "version": VERSION,
            "schema": SCHEMA,
            "seq": f.seq,
            "t_us": f.t_us,
            "theta": list(f.theta),
            "dtheta": list(f.dtheta),
            "enc_pos": list(f.enc_pos),
            "enc_speed": list(f.enc_speed),
            "goal_torque": list(f.goal_torque),
            "u": list(f.u),
            "flags": f.flags,
            "state": f.state,
            "boot": {"imu_step": f.imu_step, "dxl_step": f.dxl_step},
            "core_mode": f.core_mode,
            "core_fault": f.core_fault,
            "app_fault": f.app_fault,
            "fault_id": f.fault_id,
            "fault_info": f.fault_info,
            "servo_error": list(f.servo_error),
            "counters": [f.counters[name] for name in COUNTER_NAMES],
        }
    )
    head = SYNC + bytes((LENGTH,)) + payload
    return head + fletcher(head).to_bytes(2, "big")


def last_frame(stream: bytes) -> TelemetryFrame | None:
    """The last good frame of a byte stream (None: there is none), found from its end.

    Parameters
    ----------
    stream : bytes
        What the telemetry port sent, possibly cut or damaged anywhere.
    """
    i = len(stream) - FRAME_SIZE + 1
    while (i := stream.rfind(SYNC, 0, i + len(SYNC) - 1)) >= 0:
        try:
            return decode_frame(stream[i : i + FRAME_SIZE])
        except TelemetryError:
            continue
    return None


class TelemetryStream:
    """Frames out of a byte stream cut into arbitrary chunks (resynchronising)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.errors: dict[str, int] = {}
        self.skipped = 0  # bytes dropped outside frames (garbage, bad candidates' first byte)
        self.frames = 0
        self.other_schema: TelemetryError | None = None  # the last frame of another schema

    def feed(self, chunk: bytes) -> list[TelemetryFrame]:
        self._buf += chunk
        out: list[TelemetryFrame] = []
        buf = self._buf
        while True:
            start = buf.find(SYNC)
            if start < 0:
                # keep a trailing first sync byte: its partner may come in the next chunk
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                self.skipped += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.skipped += start
                del buf[:start]
            if len(buf) >= 3 and buf[2] != LENGTH:
                size = buf[2] + 5
                if len(buf) >= size and _checksum_ok(bytes(buf[:size])):
                    # a whole, well-formed frame of another layout: counted and dropped whole
                    self.other_schema = other_schema_error(bytes(buf[:size]))
                    self.errors["schema"] = self.errors.get("schema", 0) + 1
                    self.skipped += size
                    del buf[:size]
                    continue
                self._bad("length")
                continue
            if len(buf) < FRAME_SIZE:
                break
            try:
                out.append(decode_frame(bytes(buf[:FRAME_SIZE])))
            except TelemetryError as exc:
                self._bad(exc.reason)
                continue
            del buf[:FRAME_SIZE]
            self.frames += 1
        return out

    def _bad(self, reason: str) -> None:
        self.errors[reason] = self.errors.get(reason, 0) + 1
        self.skipped += 1
        del self._buf[:1]


# -- commands to the board (firmware/protocol/command.h) ----------------------------------
CMD_SYNC = layout.CMD_SYNC
CMD_SET_VELOCITY = layout.CMD_SET_VELOCITY
CMD_DISARM = layout.CMD_DISARM
VELOCITY_FRAC = VEL_FRAC  # Q3.12 m/s (fixed.h)


def encode_command(cmd: int, args: bytes = b"") -> bytes:
    """``A5 5B | LEN | CMD | args | CK_A CK_B`` (LEN = 1 + len(args), Fletcher as frames)."""
    if not 0 <= cmd <= 255 or len(args) > layout.CMD_MAX_ARGS:
        raise ValueError(f"command {cmd}: one byte, at most {layout.CMD_MAX_ARGS} argument bytes")
    body = CMD_SYNC + bytes([1 + len(args), cmd]) + bytes(args)
    ck = fletcher(body)
    return body + bytes([ck >> 8, ck & 0xFF])


def velocity_command(vx_mps: float, vy_mps: float) -> bytes:
    """SET_VELOCITY: the commanded velocity (m/s) as Q3.12, saturated to the format."""

    def q(v: float) -> bytes:
        if not math.isfinite(v):
            raise ValueError(f"velocity {v}: must be finite")
        n = max(-32768, min(32767, round(v * 2**VELOCITY_FRAC)))
        return n.to_bytes(2, "little", signed=True)

    return encode_command(CMD_SET_VELOCITY, q(vx_mps) + q(vy_mps))


def disarm_command() -> bytes:
    return encode_command(CMD_DISARM)
