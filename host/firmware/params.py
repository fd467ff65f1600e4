"""The board's parameters (firmware/app/params.h, docs/parameters.md): their table, the
PARAM_* commands and their replies, a client over a serial port, parameter files.

Nothing is copied from the C here: the table (names, offsets, types, Q formats, ranges,
flags, defaults) is read from the host build of the same C through cffi
(``app_param_def``, ``app_param_default``), the command IDs come from the generated
telemetry layout (firmware/app/telemetry.toml) and the result and load codes from the C
enums (facts.enum_names).

- ``PARAMS``: the table, ``by_name(name)``.
- ``count_command()``, ``get_command(i)``, ``set_command(i, v)``, ``save_command()``,
  ``reset_command()``: the frames to send (telemetry.encode_command).
- ``ReplyStream``: replies (``A5 5C | LEN | CMD | result | data | CK``) out of the
  telemetry port's byte stream, telemetry frames and noise skipped.
- ``ParamClient``: request and reply over an open port (pyserial or anything with
  ``write``, ``flush`` and ``read``), with retries.
- ``read_param_file`` / ``format_param_file``: ``NAME VALUE`` lines (``#`` comments), the
  values as the board's words, as ArduPilot's ``.param`` files; ``params_from_header``: the
  same set from a gains header (``omburo design --params``).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from omburo.host.firmware import telemetry_layout as layout
from omburo.host.firmware.facts import enum_names
from omburo.host.firmware.loader import ffi, lib
from omburo.host.firmware.telemetry import encode_command, fletcher

REPLY_SYNC = bytes((layout.CMD_SYNC[0], int(lib.APP_REPLY_SYNC2)))
CMD_PARAM_COUNT = layout.CMD_PARAM_COUNT
CMD_PARAM_GET = layout.CMD_PARAM_GET
CMD_PARAM_SET = layout.CMD_PARAM_SET
CMD_PARAM_SAVE = layout.CMD_PARAM_SAVE
CMD_PARAM_RESET = layout.CMD_PARAM_RESET
PARAM_COMMANDS = (CMD_PARAM_COUNT, CMD_PARAM_GET, CMD_PARAM_SET, CMD_PARAM_SAVE, CMD_PARAM_RESET)

RESULT_NAMES: dict[int, str] = {
    k: v.removeprefix("err_") for k, v in enum_names("enum app_param_result", "APP_PARAM_").items()
}
LOAD_NAMES: dict[int, str] = enum_names("enum app_param_load", "APP_PARAM_")
OK = int(lib.APP_PARAM_OK)
SAFE_ARMED = int(lib.APP_PARAM_SAFE_ARMED)
NONZERO = int(lib.APP_PARAM_NONZERO)
TYPE_NAMES: dict[int, str] = enum_names("enum app_param_type", "APP_PARAM_")
BLOCK_BYTES = int(lib.APP_PARAM_BLOCK_BYTES)
EEPROM_ADDR = int(lib.APP_PARAM_EEPROM_ADDR)
VERSION = int(lib.APP_PARAM_VERSION)

# What a refusal means, for the one-line message (the names are the C enum's)
REASONS = {
    "index": "no parameter with that index",
    "range": "outside its range",
    "armed": "not while the core runs (armed): disarm first",
    "busy": "a set is waiting for the next control period",
}


@dataclass(frozen=True)
class ParamDef:
    """One parameter of the board's table (firmware/app/params.c)."""

    index: int
    name: str
    offset: int  # in omb_config_t
    type: str  # i16, u8, i8
    frac: int  # value = word / 2**frac in the field's unit
    flags: int
    min: int
    max: int
    default: int  # the compiled value (gains_generated.h, omb_config_default)

    @property
    def safe_armed(self) -> bool:
        return bool(self.flags & SAFE_ARMED)

    def word(self, text: str) -> int:
        """A value typed by a user: an integer is the word, a number with a point or an
        exponent the real value (word / 2**frac), rounded. Raises ValueError."""
        t = text.strip()
        if re.fullmatch(r"[+-]?\d+", t):
            return int(t)
        try:
            real = float(t)
        except ValueError:
            raise ValueError(f"{self.name}: {text!r} is not a number") from None
        if not math.isfinite(real):
            raise ValueError(f"{self.name}: {text!r} is not finite")
        return round(real * 2**self.frac)

    def real(self, word: int) -> float:
        return word / 2**self.frac


def _table() -> tuple[ParamDef, ...]:
    out = []
    d = ffi.new("app_param_def_t *")
    for i in range(int(lib.APP_PARAM_COUNT)):
        assert lib.app_param_def(i, d) == 1
        out.append(
            ParamDef(
                index=i,
                name=ffi.string(d.name).decode("ascii"),
                offset=int(d.offset),
                type=TYPE_NAMES[int(d.type)],
                frac=int(d.frac),
                flags=int(d.flags),
                min=int(d.min),
                max=int(d.max),
                default=int(lib.app_param_default(i)),
            )
        )
    return tuple(out)


PARAMS: tuple[ParamDef, ...] = _table()
_BY_NAME = {p.name: p for p in PARAMS}


def by_name(name: str) -> ParamDef:
    """The parameter called ``name`` (case-insensitive); ValueError naming the choices."""
    p = _BY_NAME.get(name.upper())
    if p is None:
        raise ValueError(f"no parameter {name!r}: one of {', '.join(_BY_NAME)}")
    return p


# -- commands ------------------------------------------------------------------------------
def count_command() -> bytes:
    return encode_command(CMD_PARAM_COUNT)


def get_command(index: int) -> bytes:
    return encode_command(CMD_PARAM_GET, bytes((index,)))


def set_command(index: int, value: int) -> bytes:
    if not -32768 <= value <= 32767:
        raise ValueError(f"value {value}: parameters are int16 words (-32768..32767)")
    return encode_command(CMD_PARAM_SET, bytes((index,)) + value.to_bytes(2, "little", signed=True))


def save_command() -> bytes:
    return encode_command(CMD_PARAM_SAVE)


def reset_command() -> bytes:
    return encode_command(CMD_PARAM_RESET)


# -- replies -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Reply:
    """One reply frame: the command it answers, its result code and its data bytes."""

    cmd: int
    result: int
    data: bytes

    @property
    def result_name(self) -> str:
        return RESULT_NAMES.get(self.result, f"unknown({self.result})")

    @property
    def ok(self) -> bool:
        return self.result == OK


@dataclass(frozen=True)
class ParamValue:
    """A GET or SET reply's parameter: its value in force and its description."""

    index: int
    value: int
    min: int
    max: int
    default: int
    type: str
    frac: int
    flags: int
    name: str


def decode_value(reply: Reply) -> ParamValue:
    """The parameter of a GET / SET reply (ValueError for a short one: a bad index)."""
    d = reply.data
    if len(d) < 12:
        raise ValueError(f"reply of {len(d)} data bytes: no parameter ({reply.result_name})")

    def i16(k: int) -> int:
        return int.from_bytes(d[k : k + 2], "little", signed=True)

    return ParamValue(
        index=d[0], value=i16(1), min=i16(3), max=i16(5), default=i16(7),
        type=TYPE_NAMES.get(d[9], str(d[9])), frac=d[10], flags=d[11],
        name=d[12:].decode("ascii", "replace"),
    )  # fmt: skip


def encode_reply(cmd: int, result: int, data: bytes = b"") -> bytes:
    """A reply frame's bytes (for tests; the board builds them in app.c send_reply)."""
    body = REPLY_SYNC + bytes((2 + len(data), cmd, result)) + data
    ck = fletcher(body)
    return body + bytes((ck >> 8, ck & 0xFF))


class ReplyStream:
    """Reply frames out of the telemetry port's bytes cut anywhere; everything else (the
    telemetry frames, noise, a bad candidate's first byte) is skipped."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, chunk: bytes) -> list[Reply]:
        buf = self._buf
        buf += chunk
        out: list[Reply] = []
        while True:
            start = buf.find(REPLY_SYNC)
            if start < 0:
                del buf[: len(buf) - (1 if buf[-1:] == REPLY_SYNC[:1] else 0)]
                return out
            del buf[:start]
            if len(buf) < 3:
                return out
            n = buf[2]
            if not 2 <= n <= 2 + int(lib.APP_REPLY_MAX):
                del buf[:1]
                continue
            size = 3 + n + 2
            if len(buf) < size:
                return out
            frame = bytes(buf[:size])
            if fletcher(frame[:-2]) != int.from_bytes(frame[-2:], "big"):
                del buf[:1]
                continue
            out.append(Reply(cmd=frame[3], result=frame[4], data=frame[5:-2]))
            del buf[:size]


class Port(Protocol):
    def write(self, data: bytes, /) -> Any: ...
    def flush(self) -> None: ...
    def read(self, size: int = 1, /) -> bytes: ...


class ParamError(RuntimeError):
    """The board did not answer, or answered with a refusal (``reply`` then)."""

    def __init__(self, message: str, reply: Reply | None = None) -> None:
        super().__init__(message)
        self.reply = reply


class ParamClient:
    """Parameters of a board on an open port: one request, one reply, retried on silence
    (a reply lost to a full transmit ring or a noisy line) and when the board is busy."""

    def __init__(self, port: Port, timeout_s: float = 0.5, retries: int = 4) -> None:
        self.port = port
        self.timeout_s = timeout_s
        self.retries = retries
        self._stream = ReplyStream()

    def request(self, frame: bytes, cmd: int, index: int | None = None) -> Reply:
        """Send ``frame`` and return the reply to ``cmd`` (for ``index``, if given)."""
        for _ in range(self.retries + 1):
            self.port.write(frame)
            self.port.flush()
            reply = self._wait(cmd, index)
            if reply is not None and RESULT_NAMES.get(reply.result) != "busy":
                return reply
        raise ParamError(f"no reply from the board to command 0x{cmd:02X} "
                         f"({self.retries + 1} tries of {self.timeout_s:g} s)")  # fmt: skip

    def _wait(self, cmd: int, index: int | None) -> Reply | None:
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            for r in self._stream.feed(self.port.read(256)):
                if r.cmd == cmd and (index is None or r.data[:1] == bytes((index,))):
                    return r
        return None

    def count(self) -> tuple[int, str]:
        """(number of parameters, what boot found in the EEPROM)."""
        r = self.request(count_command(), CMD_PARAM_COUNT)
        return r.data[0], LOAD_NAMES.get(r.data[1], f"unknown({r.data[1]})")

    def get(self, index: int) -> ParamValue:
        r = self.request(get_command(index), CMD_PARAM_GET, index)
        if not r.ok:
            raise ParamError(f"parameter {index}: {REASONS.get(r.result_name, r.result_name)}", r)
        return decode_value(r)

    def set(self, index: int, value: int) -> ParamValue:
        """Set and return what is in force; ParamError with the board's reason if refused."""
        r = self.request(set_command(index, value), CMD_PARAM_SET, index)
        if r.ok:
            return decode_value(r)
        why = REASONS.get(r.result_name, r.result_name)
        try:
            v = decode_value(r)
        except ValueError:
            raise ParamError(f"parameter {index}: refused: {why}", r) from None
        extra = f" [{v.min}, {v.max}]" if r.result_name == "range" else ""
        raise ParamError(f"{v.name} = {value}: refused by the board: {why}{extra}", r)

    def save(self) -> int:
        """Write the EEPROM; the bytes it programmed."""
        r = self.request(save_command(), CMD_PARAM_SAVE)
        if not r.ok:
            raise ParamError(f"save refused by the board: {REASONS.get(r.result_name)}", r)
        return r.data[0]

    def reset(self) -> None:
        r = self.request(reset_command(), CMD_PARAM_RESET)
        if not r.ok:
            raise ParamError(f"reset refused by the board: {REASONS.get(r.result_name)}", r)


# -- parameter files -----------------------------------------------------------------------
def format_param_file(values: dict[str, int], note: str = "") -> str:
    """``NAME VALUE`` lines in the table's order (the board's words)."""
    head = [f"# {line}" for line in note.splitlines()]
    head.append("# omburo parameters (docs/parameters.md): NAME WORD, word = value * 2^frac")
    body = [f"{p.name} {values[p.name]}" for p in PARAMS if p.name in values]
    return "\n".join(head + body) + "\n"


def read_param_file(path: str | Path) -> dict[str, int]:
    """The values of a parameter file; ValueError naming the line of a bad one."""
    out: dict[str, int] = {}
    for k, line in enumerate(Path(path).read_text().splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        words = text.replace(",", " ").split()
        if len(words) != 2:
            raise ValueError(f"{path}:{k}: 'NAME VALUE', got {line.strip()!r}")
        try:
            p = by_name(words[0])
            out[p.name] = p.word(words[1])
        except ValueError as exc:
            raise ValueError(f"{path}:{k}: {exc}") from None
    return out


def out_of_range(values: dict[str, int]) -> list[str]:
    """The values of a parameter set the board would refuse (each outside its range in the
    table, as app_param_write's range check), one line per parameter naming it and the
    range; empty when the board takes every one.

    Parameters
    ----------
    values
        Words by parameter name (the names of the table).

    Returns
    -------
    list of str
        ``"NAME WORD: outside its range [MIN, MAX]"`` in the table's order.
    """
    return [
        f"{p.name} {values[p.name]}: {REASONS['range']} [{p.min}, {p.max}]"
        for p in PARAMS
        if p.name in values and not p.min <= values[p.name] <= p.max
    ]


# The gains header's macro of each omb_config_t field (controller.c OMB_CONFIG_INIT).
_FIELD_MACROS = {
    "gain": "OMB_GAIN_INIT", "pi_kp": "OMB_PI_KP_INIT", "pi_ki": "OMB_PI_KI_INIT",
    "corr_max": "OMB_CORR_MAX", "vel_max": "OMB_VEL_MAX_INIT", "acc_step": "OMB_ACC_STEP_INIT",
    "torque_limit": "OMB_TORQUE_LIMIT", "fall_limit": "OMB_FALL_LIMIT",
    "imu_stale_limit": "OMB_IMU_STALE_LIMIT", "enc_stale_limit": "OMB_ENC_STALE_LIMIT",
    "motor_dir": "OMB_MOTOR_DIR_INIT", "speed_from_servo": "OMB_SPEED_FROM_SERVO",
}  # fmt: skip


def params_from_header(text: str) -> dict[str, int]:
    """The parameter set of a gains header (firmware/core/gains_generated.h's text): each
    field's macro put into an omb_config_t, each parameter read at its offset."""
    macros = dict(re.findall(r"^#define (OMB_\w+) ([^/\n]+)", text, re.M))
    cfg = ffi.new("omb_config_t *")
    for field, macro in _FIELD_MACROS.items():
        if macro not in macros:
            raise ValueError(f"the gains header has no {macro}")
        values = [int(v) for v in re.findall(r"-?\d+", macros[macro])]
        target = getattr(cfg, field)
        if isinstance(target, int):
            setattr(cfg, field, values[0])
        elif field == "gain":
            for r in range(2):
                for c in range(8):
                    cfg.gain[r][c] = values[8 * r + c]
        else:
            for k, v in enumerate(values):
                target[k] = v
    return {p.name: int(lib.app_param_read(cfg, p.index)) for p in PARAMS}
