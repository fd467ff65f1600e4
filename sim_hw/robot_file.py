"""The robot file: how a Mega board is wired and how the devices come up at power-on.

A robot file is TOML (``robots/omburo.toml`` is this project's firmware's; docs/robot-file.md
lists every key). It is what the simulated robot needs to know of a board that is not ours:
which USART is on the RS-485 transceiver, which pin turns its driver on, where the IMU is,
and what the two MX-64s and the 3DM-GX4-25 hold in their non-volatile settings when the
power comes on (the servos' EEPROM area, addresses 0..23; the GX4-25's saved startup
settings, command 0x0C 0x30). ``load_robot`` refuses a bad file with one line that names
the key; nothing runs on a file it refused.

Facts used here, with their sources:

- ATmega2560 ports and USART pins (Atmel-2549 datasheet, "Pin Configurations" and
  "Alternate Port Functions"): ports A..L without I; port G has bits 0..5 only; RXD0/TXD0 =
  PE0/PE1, RXD1/TXD1 = PD2/PD3, RXD2/TXD2 = PH0/PH1, RXD3/TXD3 = PJ0/PJ1.
- MX-64 Baud Rate (4): bps = 2,000,000 / (value + 1) for 0..249, and 250, 251, 252 for
  2.25, 2.5 and 3 Mbps (ROBOTIS e-manual, MX-64 control table; ``omburo.protocol.mx64``).
  The e-manual's table lists the usual rates with their error, the largest -2.124 % for
  115200 at value 16; a rate further than 3 % from every value is not one the servo takes.
- MX-64 Return Delay Time (5): value x 2 us, 0..254 (e-manual): 0..508 us in steps of 2 us.
- MX-64 IDs 0..252 on a bus (253 is reserved, 254 broadcast; e-manual, Protocol 1.0).
- 3DM-GX4-25 serial rates 9600..921600 (``omburo.sim_hw.devices.gx4.BAUD_RATES``); the
  estimation filter's base rate is 500 Hz and a stream's rate is base / decimation
  (MIP, ``omburo.protocol.mip``), so a filter rate must divide 500 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from omburo.protocol import mip, mx64

from . import checks
from .devices.engine import EngineConfig
from .devices.gx4 import BAUD_RATES as IMU_BAUD_RATES
from .devices.gx4 import FILTER_BASE_RATE_HZ
from .devices.sensors import DEFAULT_MOUNTING, MOUNTINGS

# the highest ID a servo of the robot may have: 253 is reserved and 254 the broadcast ID
# (MX-64 e-manual, Protocol 1.0, ID (3)); one limit for the robot file and sim-hw --ids
SERVO_ID_MAX = 252


class RobotFileError(ValueError):
    """A robot file that cannot describe a real board: the message names the key."""


# ATmega2560 ports and the bits each has (datasheet "Pin Configurations").
PORT_BITS: dict[str, int] = {p: 8 for p in "ABCDEFHJKL"} | {"G": 6}
# USART n -> (RX pin, TX pin) (datasheet "Alternate Port Functions").
USART_PINS: dict[int, tuple[tuple[str, int], tuple[str, int]]] = {
    0: (("E", 0), ("E", 1)),
    1: (("D", 2), ("D", 3)),
    2: (("H", 0), ("H", 1)),
    3: (("J", 0), ("J", 1)),
}
# MX-64 baud: the e-manual's largest listed error is -2.124 % (115200 at value 16).
SERVO_BAUD_TOLERANCE = 0.03
SERVO_SPECIAL_BAUD_REGISTERS = (250, 251, 252)
# The GX4-25's estimation-filter fields a robot file may name, by their MIP descriptors
# (set 0x82; omburo.protocol.mip.FilterField).
FILTER_FIELDS: dict[str, int] = {
    "euler_angles": int(mip.FilterField.EULER_ANGLES),
    "compensated_angular_rate": int(mip.FilterField.COMP_ANGULAR_RATE),
}


@dataclass(frozen=True)
class Pin:
    """An ATmega2560 pin: port letter and bit."""

    port: str
    bit: int

    def __str__(self) -> str:
        return f"P{self.port}{self.bit}"


@dataclass(frozen=True)
class Board:
    """Which USART plays which role, and the RS-485 direction pin (high = board drives)."""

    servo_usart: int
    servo_direction_pin: Pin
    imu_usart: int
    telemetry_usart: int | None = None


@dataclass(frozen=True)
class Servos:
    """The MX-64s' EEPROM at power-on (Protocol 1.0 control table)."""

    ids: tuple[int, int]  # wheel, roller
    baud_register: int  # Baud Rate (4)
    mode: str  # "joint" or "wheel" (CW and CCW Angle Limit 6/8 both 0)
    return_delay_us: int  # Return Delay Time (5) x 2 us
    directions: tuple[int, int] = (1, 1)  # -1: mounted mirrored

    @property
    def baud(self) -> float:
        """The bus rate the servos run at (bps)."""
        return mx64.baud_rate_bps(self.baud_register)


@dataclass(frozen=True)
class Imu:
    """The GX4-25's saved startup settings and its mounting."""

    baud: int
    stream_at_startup: bool
    filter_fields: tuple[str, ...]
    filter_rate_hz: float
    mounting: str

    @property
    def filter_decimation(self) -> int:
        """The decimation of the filter base rate (500 Hz) that gives ``filter_rate_hz``."""
        return round(FILTER_BASE_RATE_HZ / self.filter_rate_hz)

    @property
    def r_body_imu(self) -> np.ndarray:
        """The IMU's axes in body axes (3 x 3 rotation)."""
        return MOUNTINGS[self.mounting].copy()


@dataclass(frozen=True)
class Robot:
    """A whole robot file."""

    board: Board
    servos: Servos
    imu: Imu
    source: str = field(default="", compare=False)

    def roles(self) -> dict[str, int]:
        """USART number per role ("dynamixel", "imu", and "telemetry" when wired)."""
        out = {"dynamixel": self.board.servo_usart, "imu": self.board.imu_usart}
        if self.board.telemetry_usart is not None:
            out["telemetry"] = self.board.telemetry_usart
        return out


_KEYS: dict[str, dict[str, tuple[type, ...]]] = {
    "board": {
        "servo_usart": (int,),
        "servo_direction_pin": (str,),
        "imu_usart": (int,),
        "telemetry_usart": (int,),
    },
    "servos": {
        "ids": (list,),
        "baud": (int, float),
        "baud_register": (int,),
        "mode": (str,),
        "return_delay_us": (int,),
        "directions": (list,),
    },
    "imu": {
        "baud": (int,),
        "stream_at_startup": (bool,),
        "filter_fields": (list,),
        "filter_rate_hz": (int, float),
        "mounting": (str,),
    },
}
_REQUIRED = {
    "board": ("servo_usart", "servo_direction_pin", "imu_usart"),
    "servos": ("ids", "mode"),
    "imu": ("baud", "filter_fields", "filter_rate_hz", "mounting"),
}


def _check_types(doc: dict[str, Any]) -> None:
    for section, body in doc.items():
        if section not in _KEYS:
            raise RobotFileError(f"[{section}]: unknown section (known: {', '.join(_KEYS)})")
        if not isinstance(body, dict):
            raise RobotFileError(f"{section}: must be a table [{section}]")
        for key, value in body.items():
            if key not in _KEYS[section]:
                known = ", ".join(_KEYS[section])
                raise RobotFileError(f"{section}.{key}: unknown key (known: {known})")
            types = _KEYS[section][key]
            if isinstance(value, bool) and bool not in types:
                raise RobotFileError(f"{section}.{key}: expected {types[0].__name__}, got bool")
            if not isinstance(value, types):
                raise RobotFileError(
                    f"{section}.{key}: expected {types[0].__name__}, got {type(value).__name__}"
                )
    for section, keys in _REQUIRED.items():
        for key in keys:
            if key not in doc.get(section, {}):
                raise RobotFileError(f"{section}.{key}: missing")


def _number(key: str, value: Any, lo: float, hi: float) -> float:
    """A number of the file in [lo, hi] (sim_hw/checks.py), refused by ``key``."""
    try:
        return checks.number(key, value, lo, hi, open_lo=lo == 0)
    except ValueError as exc:
        raise RobotFileError(str(exc)) from None


def _usart(key: str, value: int) -> int:
    if not 0 <= value <= 3:
        raise RobotFileError(f"{key}: USART {value} out of range 0..3 (the ATmega2560 has four)")
    return value


def parse_pin(key: str, text: str) -> Pin:
    """``"PA0"`` (or ``"A0"``) to a :class:`Pin`; refused by ``key`` if the chip has none."""
    t = text.strip().upper()
    t = t[1:] if t.startswith("P") and len(t) == 3 else t
    # ASCII digits only: "PG٣" (an Arabic-Indic three) and "A²" are not pins
    if len(t) != 2 or t[1] not in "01234567" or t[0] not in PORT_BITS:
        ports = ", ".join(f"P{p}" for p in PORT_BITS)
        raise RobotFileError(f"{key}: {text!r} is not an ATmega2560 pin (ports {ports}, bit 0..7)")
    port, bit = t[0], int(t[1])
    if bit >= PORT_BITS[port]:
        raise RobotFileError(f"{key}: {text!r}: port {port} has bits 0..{PORT_BITS[port] - 1}")
    return Pin(port, bit)


def servo_baud_register(key: str, bps: float) -> int:
    """The Baud Rate (4) value that gives ``bps`` within the servo's tolerance."""
    if not math.isfinite(bps) or bps <= 0:
        raise RobotFileError(f"{key}: {bps!r} is not a baud rate")
    values = [*range(250), *SERVO_SPECIAL_BAUD_REGISTERS]
    best = min(values, key=lambda v: abs(mx64.baud_rate_bps(v) - bps) / bps)
    err = abs(mx64.baud_rate_bps(best) - bps) / bps
    if err > SERVO_BAUD_TOLERANCE:
        near = sorted(values, key=lambda v: abs(mx64.baud_rate_bps(v) - bps))[:2]
        rates = " or ".join(f"{mx64.baud_rate_bps(v):.0f} (register {v})" for v in near)
        raise RobotFileError(f"{key}: an MX-64 cannot run at {bps:g} bps; nearest: {rates}")
    return best


def parse_robot(doc: dict[str, Any], source: str = "") -> Robot:
    """A robot from the parsed TOML ``doc``; :class:`RobotFileError` names a bad key."""
    _check_types(doc)
    b, s, i = doc["board"], doc["servos"], doc["imu"]

    servo_usart = _usart("board.servo_usart", b["servo_usart"])
    imu_usart = _usart("board.imu_usart", b["imu_usart"])
    telemetry = b.get("telemetry_usart")
    if telemetry is not None:
        telemetry = _usart("board.telemetry_usart", telemetry)
    used: dict[int, str] = {}
    for key, n in (
        ("board.servo_usart", servo_usart),
        ("board.imu_usart", imu_usart),
        ("board.telemetry_usart", telemetry),
    ):
        if n is None:
            continue
        if n in used:
            raise RobotFileError(f"{key}: USART {n} is already {used[n]}")
        used[n] = key
    pin = parse_pin("board.servo_direction_pin", b["servo_direction_pin"])
    for n, key in used.items():
        if (pin.port, pin.bit) in USART_PINS[n]:
            raise RobotFileError(f"board.servo_direction_pin: {pin} is a pin of USART {n} ({key})")
    board = Board(servo_usart, pin, imu_usart, telemetry)

    ids = s["ids"]
    if len(ids) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in ids):
        raise RobotFileError("servos.ids: two integer IDs, [wheel, roller]")
    for v in ids:
        if not 0 <= v <= SERVO_ID_MAX:
            raise RobotFileError(
                f"servos.ids: {checks.shown(v)} out of range 0..{SERVO_ID_MAX}"
                " (253, 254 are reserved)"
            )
    if ids[0] == ids[1]:
        raise RobotFileError(f"servos.ids: both servos have ID {ids[0]}")
    if ("baud" in s) == ("baud_register" in s):
        raise RobotFileError("servos.baud: give either baud (bps) or baud_register, not both")
    if "baud_register" in s:
        reg = s["baud_register"]
        if not (0 <= reg <= 249 or reg in SERVO_SPECIAL_BAUD_REGISTERS):
            raise RobotFileError(f"servos.baud_register: {reg} out of range 0..249, 250..252")
    else:
        reg = servo_baud_register("servos.baud", _number("servos.baud", s["baud"], 0, 1e8))
    mode = s["mode"]
    if mode not in ("joint", "wheel"):
        raise RobotFileError(f"servos.mode: {mode!r}: one of 'joint', 'wheel'")
    delay = s.get("return_delay_us", 500)  # e-manual: Return Delay Time initial 250 x 2 us
    if not 0 <= delay <= 508 or delay % 2:
        raise RobotFileError(f"servos.return_delay_us: {delay}: 0..508 in steps of 2 us")
    directions = s.get("directions", [1, 1])
    if len(directions) != 2 or any(d not in (1, -1) or isinstance(d, bool) for d in directions):
        raise RobotFileError("servos.directions: two of 1 or -1 ([wheel, roller]; -1 = mirrored)")
    servos = Servos((ids[0], ids[1]), reg, mode, delay, (directions[0], directions[1]))

    if i["baud"] not in IMU_BAUD_RATES:
        rates = ", ".join(str(r) for r in IMU_BAUD_RATES)
        raise RobotFileError(f"imu.baud: {i['baud']}: the GX4-25 takes {rates}")
    fields = i["filter_fields"]
    for f in fields:
        if not isinstance(f, str) or f not in FILTER_FIELDS:
            raise RobotFileError(f"imu.filter_fields: {f!r}: known {', '.join(FILTER_FIELDS)}")
    if not fields or len(set(fields)) != len(fields):
        raise RobotFileError("imu.filter_fields: one or more distinct fields")
    # the decimation of the 500 Hz base rate is a u16 of the message format command (DCP
    # manual, 0x0C 0x0A: "Rate Decimation" U16): 500 / 65535 Hz is the slowest rate
    rate = _number(
        "imu.filter_rate_hz", i["filter_rate_hz"], FILTER_BASE_RATE_HZ / 0xFFFF, FILTER_BASE_RATE_HZ
    )
    dec = FILTER_BASE_RATE_HZ / rate
    if abs(dec - round(dec)) > 1e-9:
        raise RobotFileError(
            f"imu.filter_rate_hz: {rate:g} Hz does not divide the 500 Hz filter base rate"
        )
    if i["mounting"] not in MOUNTINGS:
        raise RobotFileError(
            f"imu.mounting: {i['mounting']!r}: 'z-<d>-x-<d>', where the sensor's z and x axes"
            " point in the body, d one of forward, back, left, right, up, down (x not along z)"
        )
    imu = Imu(
        i["baud"], bool(i.get("stream_at_startup", False)), tuple(fields), rate, i["mounting"]
    )
    return Robot(board, servos, imu, source)


def load_robot(path: str | Path) -> Robot:
    """Read and check a robot file.

    Parameters
    ----------
    path : str or Path
        The TOML file.

    Returns
    -------
    Robot
        The board's wiring and the devices' power-on settings.

    Raises
    ------
    RobotFileError
        One line naming the file and the key at fault (a missing or unreadable file, bad
        TOML, an unknown key, a USART out of range, two roles on one USART, an unknown pin,
        a baud the servo or the IMU cannot take).
    """
    p = Path(path)
    try:
        doc = checks.parse_toml(checks.read_text(p, "robot file"), str(p))
    except ValueError as exc:
        raise RobotFileError(str(exc)) from None
    try:
        return parse_robot(doc, str(p))
    except RobotFileError as exc:
        raise RobotFileError(f"{p}: {exc}") from None


def render_wiring_header(robot: Robot) -> str:
    """The C header of a board's wiring (firmware/board/avr/wiring_generated.h's text).

    firmware/board/avr/pins.h includes it: the USART of each hal port, the RX pins that get
    their pull-up, and the RS-485 direction pin. Generated from the robot file, never
    edited by hand (``python -m omburo.sim_hw.robot_file --header FILE``).
    """
    b = robot.board
    if b.telemetry_usart is None:
        raise RobotFileError("board.telemetry_usart: this project's firmware needs it")
    check_for_this_firmware(robot)
    lines = [
        "/* GENERATED from a robot file by sim_hw/robot_file.py (render_wiring_header): do not",
        " * edit.",
        f" * Source: {Path(robot.source).name or 'a robot file'}; docs/robot-file.md. */",
        "#ifndef OMBURO_BOARD_AVR_WIRING_GENERATED_H",
        "#define OMBURO_BOARD_AVR_WIRING_GENERATED_H",
        "",
    ]
    for role, n in (("TELEMETRY", b.telemetry_usart), ("DXL", b.servo_usart), ("IMU", b.imu_usart)):
        rx = USART_PINS[n][0]
        lines += [
            f"#define AVR_{role}_USART {n}",
            f"#define AVR_{role}_RX_PORT PORT{rx[0]}",
            f"#define AVR_{role}_RX_BIT {rx[1]} /* P{rx[0]}{rx[1]} = RXD{n} */",
        ]
    pin = b.servo_direction_pin
    lines += [
        f"#define AVR_DXL_DIR_DDR DDR{pin.port}",
        f"#define AVR_DXL_DIR_PORT PORT{pin.port}",
        f"#define AVR_DXL_DIR_BIT {pin.bit} /* {pin} */",
        f"#define AVR_DXL_BAUD {round(robot.servos.baud)}UL",
        f"#define AVR_IMU_BAUD {robot.imu.baud}UL",
        "",
        "#endif",
        "",
    ]
    return "\n".join(lines)


def check_for_this_firmware(robot: Robot, motor_dir: tuple[int, int] | None = None) -> None:
    """Refuse a robot file this project's firmware cannot balance.

    The firmware reads the IMU as it sits on OmBURo (``z-down-x-back``: the controller's
    angles are the GX4's roll and pitch, sim_hw/devices/sensors.py) and has no other mounting; it
    takes the servos' directions from its design (host/gains.toml ``motor.dir``, compiled
    into firmware/core/gains_generated.h), not from the wiring header.

    Parameters
    ----------
    robot : Robot
        The robot file.
    motor_dir : tuple of int, optional
        The directions the firmware was built with; None: not checked.

    Raises
    ------
    RobotFileError
        One line naming the key (imu.mounting, servos.directions).
    """
    if robot.imu.mounting != DEFAULT_MOUNTING:
        raise RobotFileError(
            f"imu.mounting: {robot.imu.mounting!r}: this project's firmware reads the IMU "
            f"mounted {DEFAULT_MOUNTING} only (a firmware of your own may read it otherwise)"
        )
    if motor_dir is not None and tuple(motor_dir) != robot.servos.directions:
        raise RobotFileError(
            f"servos.directions: {list(robot.servos.directions)}: this project's firmware is "
            f"built with motor.dir = {list(motor_dir)} (host/gains.toml); set the same there "
            "and rebuild"
        )


def main(argv: list[str] | None = None) -> int:
    """``python -m omburo.sim_hw.robot_file FILE [--header OUT]``: check a robot file."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(
        prog="python -m omburo.sim_hw.robot_file", description=main.__doc__
    )
    ap.add_argument("robot", help="the robot file (TOML)")
    ap.add_argument("--header", help="write the firmware's wiring header here")
    args = ap.parse_args(argv)
    try:
        robot = load_robot(args.robot)
        if args.header:
            Path(args.header).write_text(render_wiring_header(robot))
    except (RobotFileError, OSError) as exc:
        print(f"robot file: {exc}", file=sys.stderr)
        return 2
    print(f"{args.robot}: a valid robot file")
    print(describe(robot))
    if args.header:
        print(f"wrote {args.header}")
    return 0


def describe(robot: Robot) -> str:
    """What a robot file describes, a line per part, as ``main`` prints it."""
    b, sv, imu = robot.board, robot.servos, robot.imu
    telemetry = "none" if b.telemetry_usart is None else f"USART{b.telemetry_usart}"
    dirs = "/".join("mirrored" if d < 0 else "as built" for d in sv.directions)
    rate = "streaming" if imu.stream_at_startup else "idle"
    return "\n".join(
        [
            f"  board:  servo bus on USART{b.servo_usart} (RS-485 direction pin "
            f"{b.servo_direction_pin}), IMU on USART{b.imu_usart}, telemetry {telemetry}",
            f"  servos: IDs {sv.ids[0]} (wheel) and {sv.ids[1]} (roller), {sv.baud:,.0f} bps, "
            f"{sv.mode} mode, return delay {sv.return_delay_us} us, mounted {dirs}",
            f"  IMU:    {imu.baud} bps, {', '.join(imu.filter_fields)} at "
            f"{imu.filter_rate_hz:g} Hz, {rate} at power-on, mounted {imu.mounting}",
        ]
    )


if __name__ == "__main__":
    raise SystemExit(main())


def power_on(robot: Robot, config: EngineConfig) -> EngineConfig:
    """The simulated devices of ``config`` as the robot file says they come up.

    The servos: their IDs, Baud Rate (4), Return Delay Time (5) and, for wheel mode, both
    Angle Limits (6, 8) at 0. The GX4-25: its saved baud, its saved filter format (the
    fields at the filter rate) and whether the saved settings stream at power-on.

    The mountings: each servo's direction (``Mx64Servo.direction``) and the IMU's
    mounting (``Gx4Config.mounting``).
    """
    eeprom: tuple[tuple[str, int], ...] = ()
    if robot.servos.mode == "wheel":
        eeprom = (("cw_angle_limit", 0), ("ccw_angle_limit", 0))
    fmt = tuple((FILTER_FIELDS[f], robot.imu.filter_decimation) for f in robot.imu.filter_fields)
    return replace(
        config,
        ids=robot.servos.ids,
        dxl_baud=robot.servos.baud,
        imu_baud=robot.imu.baud,
        return_delay_value=robot.servos.return_delay_us // 2,
        servo_eeprom=eeprom,
        imu_filter_format=fmt,
        imu_stream_at_startup=robot.imu.stream_at_startup,
        servo_directions=robot.servos.directions,
        imu_mounting=robot.imu.mounting,
    )


DEFAULT_ROBOT = Path(__file__).resolve().parent.parent / "robots" / "omburo.toml"
"""This project's board (robots/omburo.toml)."""
