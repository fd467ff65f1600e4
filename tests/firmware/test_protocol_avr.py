"""Bit-identical protocol code on the host and on the ATmega2560 (simavr), and golden.

tests/c/protocol_vectors.c feeds byte streams into the firmware's stream parsers (dxl.c,
mip.c, command.c), calls the builders and the IMU float-to-fixed conversion
(core/imu_input.c) and prints every result: events, decoded packets and values, counters,
built bytes and return codes. It is built with gcc and with avr-gcc -mmcu=atmega2560
(16-bit int, software float) and run natively and under simavr (tests/firmware/avr_vectors.py);
the two outputs must agree line for line, and the host's must match the golden vectors of
tests/vectors/dynamixel.json and mip.json (from the reference sheets dynamixel-mx64.md and
mip-gx4-25.md) and the independent expectations written here, so that agreeing on a wrong
answer fails too. The record table is generated here into build/protocol-avr/.
"""

from __future__ import annotations

import json
import math
import random
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from avr_vectors import build_and_run, skip_without_tools

from omburo.host.firmware import facts
from omburo.protocol import dynamixel, mip

ROOT = Path(__file__).resolve().parents[2]
BUILD = ROOT / "build" / "protocol-avr"
SOURCES = [
    ROOT / "firmware" / "protocol" / "dxl.c",
    ROOT / "firmware" / "protocol" / "mip.c",
    ROOT / "firmware" / "protocol" / "command.c",
    ROOT / "firmware" / "core" / "imu_input.c",
]
DXL = json.loads((ROOT / "tests" / "vectors" / "dynamixel.json").read_text())["vectors"]
MIP = json.loads((ROOT / "tests" / "vectors" / "mip.json").read_text())["vectors"]

# record kinds of protocol_vectors.c
DXL_STREAM, MIP_STREAM, CMD_STREAM, FIX, DXL_BUILD, MIP_BUILD, CHECKSUM, SIGNMAG = range(1, 9)
MODES = (0, 1, 7, 64)  # byte at a time with every event, then feed_buf in chunks of 1, 7, 64
ANGLE_FRAC, RATE_FRAC = facts.ANGLE_FRAC, facts.BRATE_FRAC  # Q2.13 theta, Q4.11 dtheta
UNCHANGED = 0x5A5A  # what protocol_vectors.c puts in the output before a conversion


@dataclass
class Case:
    kind: int
    payload: bytes
    group: str
    name: str
    check: Callable[[list[str]], None]
    stream_key: str = ""  # the same stream in several modes: their results must agree
    lines: list[str] = field(default_factory=list)


CASES: list[Case] = []


def case(
    kind: int, payload: bytes, group: str, name: str, check: Callable[[list[str]], None]
) -> None:
    CASES.append(Case(kind, payload, group, name, check))


# ---------------------------------------------------------------- encoders

# Packets are built by the Python codecs (omburo.protocol, checked against the same golden
# vectors by test_protocol_vectors.py), a second implementation of the C's framing rules.
dxl_status = dynamixel.build_status
dxl_instruction = dynamixel.build_instruction
mip_packet = mip.build_packet
fletcher = mip.fletcher


def cmd_frame(cmd: int, args: bytes) -> bytes:
    head = bytes([0xA5, 0x5B, len(args) + 1, cmd]) + args
    return head + fletcher(head)


def be16(v: int) -> bytes:
    return (v & 0xFFFF).to_bytes(2, "big")


def hexs(data: bytes) -> str:
    return " ".join(f"{b:02x}" for b in data)


# ---------------------------------------------------------------- output parsing

SUB = ("V", "A", "G", "U", "FU", "FR", "K")  # lines that belong to the packet above them


@dataclass
class Stream:
    events: list[list[str]]  # each: the P or X line, then its value lines
    flush: list[list[str]]
    count: int | None  # feed_buf's packet total (chunk modes)
    summary: list[int]
    last: list[str]


def parse_stream(lines: list[str]) -> Stream:
    events: list[list[str]] = []
    flush: list[list[str]] = []
    count = None
    summary: list[int] = []
    last: list[str] = []
    cur: list[list[str]] = events
    for line in lines:
        tag, _, rest = line.partition(" ")
        if tag in SUB and cur:
            cur[-1].append(line)
        elif tag in ("P", "X"):
            cur = events
            events.append([line])
        elif tag == "F":
            cur = flush
            flush.append([rest])
        elif tag == "N":
            count = int(rest, 16)
        elif tag == "S":
            summary = [int(x, 16) for x in rest.split()]
        elif tag == "L":
            cur = []
            last = [rest]
            cur.append(last)
        else:
            raise AssertionError(f"unexpected line {line!r}")
    return Stream(events, flush, count, summary, last)


def packets(events: list[list[str]]) -> list[list[str]]:
    return [e for e in events if e[0].startswith("P ")]


def errors(events: list[list[str]]) -> list[int]:
    return [int(e[0].split()[1], 16) for e in events if e[0].startswith("X ")]


def dxl_p(id_: int, error: int, params: bytes) -> str:
    return f"P {id_:02x} {error:02x} {len(params):02x} {hexs(params)}".rstrip()


def mip_p(data: bytes) -> str:
    """The P line of a good MIP packet: set, payload length, then present/nonfinite."""
    return f"{data[2]:02x} {data[3]:02x}"


def mip_payload(event: list[str]) -> bytes:
    t = event[0].split()
    return bytes(int(x, 16) for x in t[5:])


# DXL summary: bytes packets packet_bytes discarded checksum length overflow header truncated
# pending last_event
D_BYTES, D_PACKETS, D_PBYTES, D_DISC, D_CK, D_LEN, D_OVF, D_HDR, D_TRUNC, D_PEND = range(10)
# MIP summary: bytes packets packet_bytes discarded checksum overflow field truncated acks
# nacks nonfinite pending last_event
M_BYTES, M_PACKETS, M_PBYTES, M_DISC, M_CK, M_OVF, M_FIELD, M_TRUNC = range(8)
M_ACKS, M_NACKS, M_NONFINITE, M_PEND = range(8, 12)


def conserved(s: Stream, pbytes: int, disc: int, pend: int) -> bool:
    """Bytes conserved (dxl.h, mip.h): fed == in packets + discarded + pending."""
    return s.summary[0] == s.summary[pbytes] + s.summary[disc] + s.summary[pend]


# ---------------------------------------------------------------- float model


def f32_bits(x: float) -> int:
    return struct.unpack(">I", struct.pack(">f", x))[0]


def f32_of(bits: int) -> np.float32:
    return np.frombuffer(bits.to_bytes(4, "big"), dtype=">f4")[0].astype(np.float32)


def fix16_model(bits: int, frac: int) -> tuple[int, int]:
    """omb_fix16_from_float (imu_input.c): (status, value).

    The C works on the binary32 fields in integers and rounds the exact value v x 2^frac half
    away from zero; in a Python float (binary64) v x 2^frac is exact for every float32 and
    frac <= 14, and so is |x| + 0.5 below 2^52 (larger values saturate either way). So the
    result must be equal, not within a tolerance, on x86-64 and on the AVR.
    """
    v = float(f32_of(bits))
    if not math.isfinite(v):
        return 2, UNCHANGED
    x = v * 2 ** min(frac, 14)
    rounded = int(math.copysign(math.floor(abs(x) + 0.5), x))
    if rounded > 32767:
        return 1, 0x7FFF
    if rounded < -32768:
        return 1, 0x8000
    return 0, rounded & 0xFFFF


SPECIAL = [
    0x00000000, 0x80000000,  # +0, -0
    0x00000001, 0x807FFFFF, 0x00400000,  # denormals
    0x00800000, 0x7F7FFFFF, 0xFF7FFFFF,  # FLT_MIN, +-FLT_MAX
    0x7F800000, 0xFF800000,  # +-infinity
    0x7FC00000, 0xFFFFFFFF, 0x7F800001, 0x7FBFFFFF,  # quiet and signalling NaNs
    0x40490FDB, 0xC0490FDB, 0x3F000000, 0x501502F9,  # +-pi, 0.5, 1e10
]  # fmt: skip


def near_limits(frac: int) -> list[int]:
    """Floats whose scaled value v * 2^frac sits at the clamps and at rounding ties."""
    scaled = [32767.0, 32767.5, 32766.5, 16383.5, 2.5, 1.5, 0.5, -0.5, -2.5, -32767.5,
              -32768.0, -32768.5]  # fmt: skip
    out: list[int] = []
    for s in scaled:
        b = f32_bits(s / (1 << frac))
        out += [b - 1 if b & 0x7FFFFFFF else b, b, b + 1]  # the float below, at, above
    return out


# ---------------------------------------------------------------- Dynamixel cases


def stream_cases(kind: int, key: str, data: bytes, check: Callable[[Stream], None]) -> None:
    """The stream once per mode; check() on the byte-at-a-time run, all modes must agree."""
    for mode in MODES:
        c = Case(kind, bytes([mode]) + data, "stream", f"{key}/mode{mode}", lambda _l: None, key)
        if mode == 0:
            c.check = lambda lines: check(parse_stream(lines))
        CASES.append(c)


def dxl_vector_check(v: dict[str, Any]) -> Callable[[list[str]], None]:
    data = bytes.fromhex(v["hex"])

    def check(lines: list[str]) -> None:
        s = parse_stream(lines)
        assert conserved(s, D_PBYTES, D_DISC, D_PEND)
        if v["valid"]:
            f = v["fields"]
            assert [e[0] for e in s.events] == [dxl_p(f["id"], f["error"], bytes(f["params"]))]
            assert s.summary[D_PEND] == 0 and s.flush == []
            values = v.get("values", {})
            if "present_position" in values:
                raw = values["present_speed_raw"]
                spd = -(raw & 0x3FF) if raw & 0x400 else raw & 0x3FF  # bit 10 = CW
                pos = values["present_position"]
                want = f"V {pos:04x} {spd & 0xFFFF:04x} {(spd * 114) & 0xFFFFFFFF:08x}"
                assert s.events[0][1] == want
            return
        assert packets(s.events) == [] and packets(s.flush) == []
        reason = v["reason"]
        if reason == "truncated":  # nothing decided until the flush
            assert s.events == [] and s.summary[D_PEND] == 0
            assert s.summary[D_BYTES] == len(data)
        else:
            want = {"checksum": 2, "length": 3}[reason]
            assert errors(s.events)[:1] == [want]

    return check


def dxl_status_cases() -> None:
    status = [v for v in DXL if v["direction"] == "status"]
    for v in status:
        data = bytes.fromhex(v["hex"])
        case(DXL_STREAM, b"\x00" + data, "golden", f"dxl/{v['name']}", dxl_vector_check(v))
    valid = [v for v in status if v["valid"]]
    invalid = [v for v in status if not v["valid"] and v["reason"] != "truncated"]
    noise = bytes([0x00, 0xFF, 0x13, 0xFF, 0xFE, 0xFF])
    stream = noise + b"".join(bytes.fromhex(v["hex"]) for v in valid + invalid + valid)
    want = [
        dxl_p(v["fields"]["id"], v["fields"]["error"], bytes(v["fields"]["params"])) for v in valid
    ] * 2

    def check(s: Stream) -> None:
        assert [e[0] for e in packets(s.events)] == want
        assert s.summary[D_PACKETS] == len(want)
        assert s.summary[D_CK] == sum(v["reason"] == "checksum" for v in invalid)

    stream_cases(DXL_STREAM, "dxl/golden-stream", stream, check)


def dxl_stress_cases() -> None:
    full = dxl_status(0xFD, 0x7F, b"\xff" * 74)  # DXL_MAX_PARAMS: sums wrap many times
    inner = dxl_status(2, 0, b"")

    def longest(s: Stream) -> None:
        assert [e[0] for e in s.events] == [dxl_p(0xFD, 0x7F, b"\xff" * 74)]

    stream_cases(DXL_STREAM, "dxl/74-params", full, longest)
    # LEN just over the limit, far over, and below 2; ID 0xFE; error bit 7; FF FF FF
    bad = [
        (b"\xff\xff\x01\x4d\x00", 4),
        (b"\xff\xff\x01\xff\x00", 4),
        (b"\xff\xff\x01\x00", 3),
        (b"\xff\xff\x01\x01", 3),
        (b"\xff\xff\xfe\x02\x00\x00", 5),
        (b"\xff\xff\x01\x02\x80\x7c", 5),
    ]
    good = dxl_status(1, 0x24, b"\x10\x20")
    stream = b"".join(b + good for b, _ in bad) + b"\xff" + good

    def limits(s: Stream) -> None:
        got = [e[0] for e in s.events]
        want = []
        for _, ev in bad:
            want += [f"X {ev:02x}", dxl_p(1, 0x24, b"\x10\x20")]
        assert got == [*want, dxl_p(1, 0x24, b"\x10\x20")]
        assert s.summary[D_OVF] == 2 and s.summary[D_LEN] == 2 and s.summary[D_HDR] == 2

    stream_cases(DXL_STREAM, "dxl/limits", stream, limits)
    # a candidate with a wrong checksum that holds a good packet: resync finds it
    outer = b"\xff\xff\x01\x0a\x00" + inner + b"\x00\x00" + b"\x00"
    assert outer[-1] != dxl_status(1, 0, inner + b"\x00\x00")[-1]

    def resync(s: Stream) -> None:
        assert [e[0] for e in s.events] == ["X 02", dxl_p(2, 0, b"")]
        assert conserved(s, D_PBYTES, D_DISC, D_PEND) and s.summary[D_PEND] == 0

    stream_cases(DXL_STREAM, "dxl/resync", b"\x55\xff" + outer, resync)
    # bulk-read replies: present position, present speed with bit 10 (CW) and high bits
    speeds = [0x0000, 0x03FF, 0x0400, 0x0401, 0x07FF, 0xFC05]
    replies = b"".join(
        dxl_status(1 + k % 2, 0, (k * 0x333).to_bytes(2, "little") + w.to_bytes(2, "little"))
        for k, w in enumerate(speeds)
    )

    def present(s: Stream) -> None:
        got = [e[1] for e in s.events]
        want = []
        for k, w in enumerate(speeds):
            spd = -(w & 0x3FF) if w & 0x400 else w & 0x3FF
            want.append(f"V {k * 0x333:04x} {spd & 0xFFFF:04x} {(spd * 114) & 0xFFFFFFFF:08x}")
        assert got == want

    stream_cases(DXL_STREAM, "dxl/present-speed", replies, present)

    def truncated(s: Stream) -> None:
        assert [e[0] for e in s.events] == [dxl_p(1, 0, b"")]
        assert s.flush == [["X 06"]] and s.summary[D_TRUNC] == 1 and s.summary[D_PEND] == 0

    cut = dxl_status(3, 0, bytes(range(10)))[:9]  # no FF FF after its header
    stream_cases(DXL_STREAM, "dxl/truncated", dxl_status(1, 0, b"") + cut, truncated)


def builder(kind: int, which: int, cap: int, args: bytes, name: str, want: bytes | int) -> None:
    """One builder call; want: the packet, or the negative return code (nothing written)."""

    def check(lines: list[str]) -> None:
        text = " ".join(lines)
        assert text.startswith("B "), text
        t = text.split()
        rc = int(t[1], 16) - (0x10000 if int(t[1], 16) & 0x8000 else 0)
        assert t[2] == "1", "wrote past the packet"
        if isinstance(want, int):
            assert rc == want and len(t) == 3
        else:
            assert rc == len(want) and " ".join(t[3:]) == hexs(want)

    case(kind, bytes([which]) + be16(cap) + args, "build", name, check)


def dxl_builder_cases() -> None:
    for v in DXL:
        if v["direction"] != "instruction" or not v["valid"]:
            continue
        want = bytes.fromhex(v["hex"])
        f = v["fields"]
        id_, inst, p = f["id"], f["instruction"], bytes(f["params"])
        n = f"dxl/{v['name']}"
        builder(DXL_BUILD, 0, 300, bytes([id_, inst]) + be16(len(p)) + p, n, want)
        if inst == 1:
            builder(DXL_BUILD, 1, 300, bytes([id_]), n + "/ping", want)
        elif inst == 2:
            builder(DXL_BUILD, 2, 300, bytes([id_, p[0], p[1]]), n + "/read", want)
        elif inst in (3, 4):
            data = p[1:]
            which = 3 if inst == 3 else 6
            builder(DXL_BUILD, which, 300, bytes([id_, p[0]]) + be16(len(data)) + data, n, want)
            if inst == 3 and len(data) == 1:
                builder(DXL_BUILD, 4, 300, bytes([id_, p[0], data[0]]), n + "/u8", want)
            if inst == 3 and len(data) == 2:
                u16 = int.from_bytes(data, "little")
                builder(DXL_BUILD, 5, 300, bytes([id_, p[0]]) + be16(u16), n + "/u16", want)
        elif inst == 5:
            builder(DXL_BUILD, 7, 300, bytes([id_]), n + "/action", want)
        elif inst == 0x83:
            length = p[1]
            blocks = [p[i : i + length + 1] for i in range(2, len(p), length + 1)]
            ids = bytes(b[0] for b in blocks)
            data = b"".join(b[1:] for b in blocks)
            args = bytes([p[0], length, len(ids)]) + ids + data
            builder(DXL_BUILD, 8, 300, args, n + "/sync", want)
        elif inst == 0x92:
            builder(DXL_BUILD, 10, 300, bytes([len(p) // 3]) + p[1:], n + "/bulk", want)
    by = {v["name"]: bytes.fromhex(v["hex"]) for v in DXL}
    # the controller's helpers (goal torque +100 CCW and 100 CW: 0x0464, bit 10 | 100)
    torque = b"\x02\x01\x02" + be16(100) + be16(-100)
    builder(DXL_BUILD, 9, 300, torque, "dxl/goal-torque", by["sync_write_goal_torque"])
    builder(DXL_BUILD, 11, 300, b"\x02\x01\x02", "dxl/present", by["bulk_read_position_speed"])
    builder(DXL_BUILD, 16, 300, b"\x02\x01", "dxl/enable", by["write_torque_enable_id2"])
    builder(DXL_BUILD, 5, 300, b"\x01\x47\x07\xff", "dxl/torque-cw", by["write_goal_torque_id1"])
    # limits against the independent encoder: 253 params is the most LEN can count
    p253 = bytes(range(253))
    big = bytes([1, 0x03]) + be16(253) + p253
    builder(DXL_BUILD, 0, 259, big, "dxl/253", dxl_instruction(1, 3, p253))
    builder(DXL_BUILD, 0, 258, big, "dxl/253-cap", -1)
    builder(DXL_BUILD, 0, 300, bytes([1, 3]) + be16(254) + p253 + b"\x00", "dxl/254", -2)
    builder(DXL_BUILD, 1, 300, b"\xff", "dxl/id-ff", -2)
    # SYNC_WRITE (L + 1) N + 2: 255 x 255 is 65,282 (a 16-bit product), 1 x 126 is 254
    builder(DXL_BUILD, 8, 300, bytes([30, 255, 255]) + bytes(255), "dxl/sync-16bit", -2)
    builder(DXL_BUILD, 8, 300, bytes([30, 1, 126]) + bytes(252), "dxl/sync-254", -2)
    ids = bytes(range(125))
    sync = bytes([30, 1]) + b"".join(bytes([i, 0x80]) for i in ids)
    builder(DXL_BUILD, 8, 300, bytes([30, 1, 125]) + ids + b"\x80" * 125, "dxl/sync-252",
            dxl_instruction(0xFE, 0x83, sync))  # fmt: skip
    # goal torque saturation and the sign without negating INT16_MIN
    tq = [-32768, -1024, -1023, -1]
    raw = [0x7FF, 0x7FF, 0x7FF, 0x401]
    args = bytes([4, 1, 2, 3, 4]) + b"".join(be16(t) for t in tq)
    body = bytes([71, 2]) + b"".join(
        bytes([i + 1]) + r.to_bytes(2, "little") for i, r in enumerate(raw)
    )
    builder(DXL_BUILD, 9, 300, args, "dxl/torque-neg", dxl_instruction(0xFE, 0x83, body))
    tq = [0, 1, 1023, 32767]
    args = bytes([4, 1, 2, 3, 4]) + b"".join(be16(t) for t in tq)
    body = bytes([71, 2]) + b"".join(
        bytes([i + 1]) + min(t, 1023).to_bytes(2, "little") for i, t in enumerate(tq)
    )
    builder(DXL_BUILD, 9, 300, args, "dxl/torque-pos", dxl_instruction(0xFE, 0x83, body))
    builder(DXL_BUILD, 9, 300, bytes([84]) + bytes(84), "dxl/torque-84", -2)
    # BULK_READ 3 N + 1: 84 items is 253 params, 85 is too many
    items = b"".join(bytes([4, i, 36]) for i in range(84))
    builder(DXL_BUILD, 10, 300, bytes([84]) + items, "dxl/bulk-84",
            dxl_instruction(0xFE, 0x92, b"\x00" + items))  # fmt: skip
    builder(DXL_BUILD, 10, 300, bytes([85]) + items + bytes(3), "dxl/bulk-85", -2)
    builder(DXL_BUILD, 11, 300, bytes([84, *range(84)]), "dxl/present-84",
            dxl_instruction(0xFE, 0x92, b"\x00" + items))  # fmt: skip
    builder(DXL_BUILD, 11, 12, b"\x02\x01\x02", "dxl/present-cap", -1)
    builder(DXL_BUILD, 15, 300, b"\x01" + be16(1023), "dxl/limit-1023",
            dxl_instruction(1, 3, bytes([34, 0xFF, 0x03])))  # fmt: skip
    builder(DXL_BUILD, 15, 300, b"\x01" + be16(1024), "dxl/limit-1024", -2)
    builder(DXL_BUILD, 14, 300, b"\x01\x03", "dxl/level-3", -2)
    builder(DXL_BUILD, 12, 300, b"\x01\x05", "dxl/mode-on", dxl_instruction(1, 3, bytes([70, 1])))
    builder(DXL_BUILD, 13, 300, b"\x01\xfa", "dxl/delay", dxl_instruction(1, 3, bytes([5, 250])))


# ---------------------------------------------------------------- MIP cases

VALUE_TAGS = {  # mip.json values key -> (line tag, angle conversion)
    "scaled_accel_g": "A",
    "scaled_gyro_rad_s": "G",
    "euler_rpy_rad": "U",
    "filter_euler_rpy_rad": "FU",
    "filter_comp_angular_rate_rad_s": "FR",
}
ANGLE_TAGS = {"U", "FU"}


def value_line_ok(line: str, bits: list[int]) -> None:
    """A value line: the three float bits as decoded, then the firmware's conversions."""
    t = line.split()
    assert [int(x, 16) for x in t[1:4]] == bits, line
    frac = ANGLE_FRAC if t[0] in ANGLE_TAGS else RATE_FRAC
    for k, b in enumerate(bits):
        st, q = fix16_model(b, frac)
        assert (int(t[4 + 2 * k], 16), int(t[5 + 2 * k], 16)) == (st, q), (line, k)


def mip_vector_check(v: dict[str, Any]) -> Callable[[list[str]], None]:
    data = bytes.fromhex(v["hex"])

    def check(lines: list[str]) -> None:
        s = parse_stream(lines)
        assert conserved(s, M_PBYTES, M_DISC, M_PEND)
        if not v["valid"]:
            assert packets(s.events) == [] and packets(s.flush) == []
            reason = v["reason"]
            if reason == "checksum":
                assert errors(s.events) == [2]
            elif reason == "length":
                assert errors(s.events) == [4]
            elif reason == "header":  # no sync pair: noise, dropped without an event
                assert s.events == [] and s.summary[M_DISC] >= 1
            else:
                assert reason == "truncated" and s.events == []
                assert s.summary[M_BYTES] == len(data)
            return
        assert len(s.events) == 1 and s.flush == [] and s.summary[M_PEND] == 0
        ev = s.events[0]
        assert ev[0].startswith("P " + mip_p(data))
        assert mip_payload(ev) == data[4:-2]
        subs = {line.split()[0]: line for line in ev[1:]}
        values = v.get("values", {})
        for key, tag in VALUE_TAGS.items():
            if key in values:
                value_line_ok(subs[tag], [f32_bits(x) for x in values[key]])
        if "filter_euler_valid" in values:
            assert int(subs["FU"].split()[-1], 16) == values["filter_euler_valid"]
        if "filter_comp_angular_rate_valid" in values:
            assert int(subs["FR"].split()[-1], 16) == values["filter_comp_angular_rate_valid"]
        if "ack" in values:
            a = values["ack"]
            assert subs["K"] == f"K {data[2]:02x} {a['command']:02x} {a['error']:02x}"
        assert set(subs) <= {VALUE_TAGS[k] for k in values if k in VALUE_TAGS} | {"K"}

    return check


def mip_golden_cases() -> None:
    for v in MIP:
        data = bytes.fromhex(v["hex"])
        case(MIP_STREAM, b"\x00" + data, "golden", f"mip/{v['name']}", mip_vector_check(v))
    valid = [bytes.fromhex(v["hex"]) for v in MIP if v["valid"]]
    invalid = [
        bytes.fromhex(v["hex"])
        for v in MIP
        if not v["valid"] and v["reason"] not in ("truncated", "header")
    ]
    # 75 65 before the first packet: a false candidate (set 0x75, payload 0x65) that holds
    # the first packets back until its checksum fails
    stream = b"\x00\x75\x75\x65" + b"".join(valid + invalid + valid)

    def check(s: Stream) -> None:
        got = [(e[0].split()[1:3], mip_payload(e)) for e in packets(s.events)]
        want = [([f"{d[2]:02x}", f"{d[3]:02x}"], d[4:-2]) for d in valid] * 2
        assert got == want and s.summary[M_PACKETS] == len(want)

    stream_cases(MIP_STREAM, "mip/golden-stream", stream, check)
    by = {v["name"]: bytes.fromhex(v["hex"]) for v in MIP}
    for name, which, args in [
        ("ping", 1, b""),
        ("set_idle", 2, b""),
        ("resume", 3, b""),
        ("stream_imu_on", 6, b"\x01\x01"),
        ("stream_imu_off", 6, b"\x01\x00"),
        ("stream_filter_on", 6, b"\x03\x07"),
        ("save_startup_settings", 8, b""),
        ("baud_115200", 7, (115200).to_bytes(4, "big")),
        ("imu_message_format_accel_gyro_euler_dec10", 4, b"\x03\x04\x05\x0c" + be16(10) * 3),
        ("filter_message_format_euler_dec10", 5, b"\x01\x05" + be16(10)),
        ("filter_message_format_euler_rate_dec4", 5, b"\x02\x05\x0e" + be16(4) * 2),
    ]:
        builder(MIP_BUILD, which, 300, args, f"mip/{name}", by[name])
    for v in MIP:  # every one-field command packet through the generic builder
        d = bytes.fromhex(v["hex"])
        if v["valid"] and d[2] in (0x01, 0x0C) and len(v["fields"]["fields"]) == 1:
            f = v["fields"]["fields"][0]
            data = bytes.fromhex(f["data"])
            args = bytes([d[2], f["descriptor"], len(data)]) + data
            builder(MIP_BUILD, 0, 300, args, f"mip/{v['name']}/command", d)


def filter_packet(euler: list[int], rate: list[int], valid: tuple[int, int]) -> bytes:
    def f3(bits: list[int]) -> bytes:
        return b"".join(b.to_bytes(4, "big") for b in bits)

    return mip_packet(0x82, [(0x05, f3(euler) + be16(valid[0])), (0x0E, f3(rate) + be16(valid[1]))])


def mip_stress_cases() -> None:
    # 128 payload bytes (MIP_MAX_PAYLOAD) of 0xFF in one unknown field: the sums wrap
    big = mip_packet(0x80, [(0x7E, b"\xff" * 126)])
    good = filter_packet([0x3DCCCCCD] * 3, [0xBE4CCCCD] * 3, (1, 1))
    bad_ck = bytearray(good)
    bad_ck[-1] ^= 0x01
    wrapper = bytearray(mip_packet(0x80, [(0x7F, good + b"\x00")]))  # a field holding it
    wrapper[-2] ^= 0x40  # wrong checksum: resync must find the packet inside

    def stress(s: Stream) -> None:
        got = [e[0].split()[0] + " " + " ".join(e[0].split()[1:3]) for e in s.events]
        assert got == ["P 80 80", "X 03", "P 82 20", "X 03", "P 82 20", "X 02",
                       "P 82 20", "X 02", "P 82 20"]  # fmt: skip
        assert s.summary[M_OVF] == 2 and s.summary[M_CK] == 2

    stream = (big + b"\x75\x65\x80\x81" + good + b"\x75\x65\x80\xff" + good
              + bytes(bad_ck) + good + bytes(wrapper))  # fmt: skip
    stream_cases(MIP_STREAM, "mip/stress", stream, stress)
    # the builder's largest packet: payload 255 (one field of length 255); the parser
    # refuses it (more than MIP_MAX_PAYLOAD), then finds the packet after it
    p255 = mip_packet(0x0C, [(0x42, bytes(range(253)))])
    assert p255[3] == 255
    args = b"\x0c\x42\xfd" + bytes(range(253))
    builder(MIP_BUILD, 0, 261, args, "mip/payload-255", p255)
    builder(MIP_BUILD, 0, 260, args, "mip/payload-255-cap", -1)
    builder(MIP_BUILD, 0, 300, b"\x0c\x42\xfe" + bytes(254), "mip/payload-256", -2)

    def refused(s: Stream) -> None:
        assert errors(s.events)[:1] == [3]
        assert [e[0].split()[1] for e in packets(s.events)] == ["82"]

    stream_cases(MIP_STREAM, "mip/payload-255", p255 + good, refused)
    # formats, baud and selector bytes at their extremes
    dec = [0xFFFF, 0x8000, 0x0001, 0x0000]
    fmt = b"\x04\x04\x05\x0c\x0e" + b"".join(be16(d) for d in dec)
    body = b"\x01\x04" + b"".join(bytes([x]) + be16(d) for x, d in zip(fmt[1:5], dec, strict=True))
    builder(MIP_BUILD, 4, 300, fmt, "mip/format-dec", mip_packet(0x0C, [(0x08, body)]))
    builder(MIP_BUILD, 5, 300, bytes([84]) + bytes(84), "mip/format-84", -2)
    builder(MIP_BUILD, 7, 300, b"\xff\xff\xff\xff", "mip/baud-max",
            mip_packet(0x0C, [(0x40, b"\x01\xff\xff\xff\xff")]))  # fmt: skip
    builder(MIP_BUILD, 1, 7, b"", "mip/ping-cap", -1)


def mip_float_cases() -> None:
    """Filter packets (what the firmware receives at 125 Hz) carrying edge floats."""
    rng = random.Random(2560)
    floats = SPECIAL + near_limits(ANGLE_FRAC) + near_limits(RATE_FRAC)
    floats += [f32_bits(rng.uniform(-5.0, 5.0)) for _ in range(24)]
    while len(floats) % 6:
        floats.append(0)
    for i in range(0, len(floats), 6):
        e, r = floats[i : i + 3], floats[i + 3 : i + 6]
        valid = (0xFFFF, 0x8001) if i % 12 else (1, 0)
        data = filter_packet(e, r, valid)

        def check(lines: list[str], e: list[int] = e, r: list[int] = r, data: bytes = data,
                  valid: tuple[int, int] = valid) -> None:  # fmt: skip
            s = parse_stream(lines)
            assert len(s.events) == 1, lines
            ev = s.events[0]
            nonfinite = any(not np.isfinite(f32_of(b)) for b in e + r)
            assert ev[0].startswith(f"P 82 20 18 {int(nonfinite):02x} ")
            assert mip_payload(ev) == data[4:-2]
            value_line_ok(ev[1], e)
            value_line_ok(ev[2], r)
            assert int(ev[1].split()[-1], 16) == valid[0]
            assert int(ev[2].split()[-1], 16) == valid[1]
            assert s.summary[M_NONFINITE] == int(nonfinite)

        case(MIP_STREAM, b"\x00" + data, "float", f"mip/floats-{i // 6}", check)
    # omb_fix16_from_float directly, at every frac the format allows and one beyond
    for frac in (0, 5, RATE_FRAC, ANGLE_FRAC, 14, 15):
        every = SPECIAL + near_limits(frac) + near_limits(max(min(frac, 14) - 1, 0))
        for k in range(0, len(every), 60):  # 300 bytes: the program's argument buffer
            entries = every[k : k + 60]
            payload = b"".join(bytes([frac]) + b.to_bytes(4, "big") for b in entries)

            def fix_check(lines: list[str], entries: list[int] = entries, frac: int = frac) -> None:
                assert len(lines) == len(entries)
                for line, b in zip(lines, entries, strict=True):
                    st, q = fix16_model(b, frac)
                    nonfinite = int(not np.isfinite(f32_of(b)))
                    assert line == f"Q {b:08x} {frac:02x} {st:x} {q:04x} {b:08x} {nonfinite:x}"

            case(FIX, payload, "float", f"fix/frac{frac}/{k}", fix_check)


# ---------------------------------------------------------------- commands, checksums, words


# a command ID the board does not know (firmware/app/telemetry.toml's [commands] has none)
UNKNOWN_CMD = 0x7F


def command_cases() -> None:
    from omburo.host.firmware.telemetry_layout import COMMANDS

    assert UNKNOWN_CMD not in {cid for cid, _ in COMMANDS.values()}

    def vel(vx: int, vy: int) -> bytes:
        return cmd_frame(
            1, vx.to_bytes(2, "little", signed=True) + vy.to_bytes(2, "little", signed=True)
        )

    bad_ck = bytearray(vel(100, -100))
    bad_ck[-2] ^= 0x10
    assert bad_ck[-1] != 0xA5  # the dropped frame's last byte must not start a new one
    frames = [
        (b"\x00\xa5\x00\x5b", None),
        (vel(-32768, 32767), (1, -32768, 32767)), (vel(-1, 0), (1, -1, 0)),
        (cmd_frame(2, b""), (2,)), (b"\xa5" + cmd_frame(2, b""), (2,)),
        (bytes(bad_ck), None), (b"\xa5\x5b\x00", None), (b"\xa5\x5b\x0a", None),
        (cmd_frame(UNKNOWN_CMD, b""), None), (cmd_frame(1, b"\x01\x02"), None),
        (cmd_frame(2, b"\x00"), None), (vel(0x1234, -0x1234), (1, 0x1234, -0x1234)),
    ]  # fmt: skip
    stream = b"".join(f for f, _ in frames)
    n_bad = sum(want is None for f, want in frames[1:])

    def check(lines: list[str]) -> None:
        want = []
        for f, w in frames:
            if w is None:
                continue
            if w[0] == 1:
                want.append(f"P 01 04 {w[1] & 0xFFFF:04x} {w[2] & 0xFFFF:04x} {hexs(f[4:8])}")
            else:
                want.append("P 02 00")
        assert lines[:-1] == want
        assert lines[-1] == f"S {len(want):04x} {n_bad:04x} 00"

    case(CMD_STREAM, stream, "misc", "cmd/stream", check)

    # issue 18: a DISARM right after a partial frame is found (the resync), on both chips
    partials = [b"\xa5\x5b", b"\xa5\x5b\x01", b"\xa5\x5b\x09"] + [
        vel(77, -77)[:k] for k in range(1, 10)
    ]
    resync = b"".join(p + cmd_frame(2, b"") for p in partials)

    def resync_check(lines: list[str]) -> None:
        assert lines[:-1] == ["P 02 00"] * len(partials)
        assert lines[-1].startswith(f"S {len(partials):04x} ") and lines[-1].endswith(" 00")

    case(CMD_STREAM, resync, "misc", "cmd/resync", resync_check)


def checksum_cases() -> None:
    rng = random.Random(7)
    for name, data in [
        ("ff-300", b"\xff" * 300),
        ("80-257", b"\x80" * 257),
        ("ramp", bytes(range(256)) * 1),
        ("random", bytes(rng.randrange(256) for _ in range(300))),
        ("one", b"\x01"),
    ]:
        want = f"K {~sum(data) & 0xFF:02x} {fletcher(data).hex()}"
        case(CHECKSUM, data, "misc", f"checksum/{name}",
             lambda lines, want=want: assert_equal(lines, [want]))  # fmt: skip
    words = [0x0000, 0x0001, 0x03FF, 0x0400, 0x0401, 0x07FF, 0x0800, 0x0BFF, 0xFBFF, 0xFC00,
             0xFC01, 0xFFFF, 0x8000, 0x8001, 0x7FFF, 0x1234]  # fmt: skip
    want = []
    for w in words:
        s = w - 0x10000 if w & 0x8000 else w
        enc = min(s, 1023) if s >= 0 else 0x400 | min(-s, 1023)
        dec = -(w & 0x3FF) if w & 0x400 else w & 0x3FF
        want.append(f"G {w:04x} {enc:04x} {dec & 0xFFFF:04x} {(s * 114) & 0xFFFFFFFF:08x}")
    payload = b"".join(be16(w) for w in words)
    case(SIGNMAG, payload, "misc", "signmag", lambda lines: assert_equal(lines, want))


def assert_equal(got: list[str], want: list[str]) -> None:
    assert got == want


# ---------------------------------------------------------------- the table and the runs


def make_cases() -> list[Case]:
    CASES.clear()
    dxl_status_cases()
    dxl_stress_cases()
    dxl_builder_cases()
    mip_golden_cases()
    mip_stress_cases()
    mip_float_cases()
    command_cases()
    checksum_cases()
    return list(CASES)


def write_header(cases: list[Case]) -> None:
    data = bytearray()
    for c in cases:
        assert c.kind < FIX or len(c.payload) <= 320, c.name  # ARG_MAX of the program
        data += bytes([c.kind]) + len(c.payload).to_bytes(2, "big") + c.payload
    data += b"\x00\x00\x00"
    assert len(data) < 60_000  # 16-bit indices, and the near pgm_read_byte's 64 KB
    rows = ",\n".join(
        "    " + ", ".join(f"0x{b:02x}" for b in data[i : i + 16]) for i in range(0, len(data), 16)
    )
    BUILD.mkdir(parents=True, exist_ok=True)
    (BUILD / "protocol_vectors_data.h").write_text(
        "/* generated by tests/firmware/test_protocol_avr.py */\n"
        f"static const uint8_t PV_DATA[{len(data)}] PV_FLASH = {{\n{rows}\n}};\n"
    )


def split_cases(lines: list[str], cases: list[Case]) -> None:
    """Give each case its output lines (continuation rows joined to their line)."""
    assert lines and lines[-1] == "E", lines[-3:]
    cur: list[str] | None = None
    index = 0
    for line in lines[:-1]:
        if line.startswith("C "):
            assert int(line[2:], 16) == index
            cur = cases[index].lines
            index += 1
        elif line.startswith("+ "):
            assert cur
            cur[-1] += " " + line[2:]
        else:
            assert cur is not None
            cur.append(line)
    assert index == len(cases)


@pytest.fixture(scope="module")
def run() -> tuple[list[str], list[str], list[Case]]:
    skip_without_tools()
    cases = make_cases()
    write_header(cases)
    host, avr = build_and_run("protocol_vectors", SOURCES, BUILD, timeout=60)
    split_cases(host, cases)
    return host, avr, cases


def test_host_and_avr_outputs_identical(run: tuple[list[str], list[str], list[Case]]) -> None:
    host, avr, cases = run
    assert len(host) > 2 * len(cases)  # every case printed its C line and more
    first = next((i for i, (h, a) in enumerate(zip(host, avr, strict=False)) if h != a), None)
    assert first is None and len(avr) == len(host), (first, host[first or 0], avr[first or 0])


@pytest.mark.parametrize("group", ["golden", "stream", "build", "float", "misc"])
def test_host_output_is_right(run: tuple[list[str], list[str], list[Case]], group: str) -> None:
    _, _, cases = run
    chosen = [c for c in cases if c.group == group]
    assert len(chosen) >= 5
    for c in chosen:
        try:
            c.check(c.lines)
        except AssertionError as e:
            raise AssertionError(f"{c.name}: {e}\n" + "\n".join(c.lines)) from e


def test_split_feeds_agree(run: tuple[list[str], list[str], list[Case]]) -> None:
    """Byte at a time and feed_buf in chunks of 1, 7 and 64: the same parser state."""
    _, _, cases = run
    keys = {c.stream_key for c in cases if c.stream_key}
    assert len(keys) >= 8
    for key in keys:
        runs = [parse_stream(c.lines) for c in cases if c.stream_key == key]
        assert len(runs) == len(MODES)
        byte = runs[0]
        for r in runs[1:]:
            assert r.count == len(packets(byte.events)), key
            assert (r.flush, r.summary, r.last) == (byte.flush, byte.summary, byte.last), key
