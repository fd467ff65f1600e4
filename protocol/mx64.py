"""The Dynamixel MX-64 control table (Protocol 1.0) as data: the one truth.

The simulated servo, docs/protocol.md and the firmware's address constants are all checked
against ``CONTROL_TABLE``. Source: the reference sheet
docs/reference/dynamixel-mx64.md ("MX-64 control table"), taken from the ROBOTIS
e-manual. Items the sheet does not state (access of some registers, ranges) come from the
e-manual's layout as remembered and are flagged ``uncertain`` with the reason in ``note``.

Multi-byte registers are little-endian. Addresses 0..23 are EEPROM (kept over power-off;
with Protocol 1.0 writable with the torque on too, unless Lock (47) is set:
sim_hw/devices/mx64_bus.py), 24 and up are RAM.

Run ``python -m omburo.protocol.mx64 docs/protocol.md`` to rewrite the table in the docs.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

Access = Literal["R", "RW"]
Area = Literal["EEPROM", "RAM"]

MODEL_NUMBER = 310  # reference sheet, golden vector "READ model number": 36 01 -> 310
EEPROM_END = 24  # first RAM address

# Sign-magnitude words: Goal Torque (71), Present Speed (38), Present Load (40) and, in wheel
# mode, Moving Speed (32) carry bits 0-9 magnitude and bit 10 direction, set = clockwise =
# negative (control table below; not two's complement). The one codec of them in Python;
# the C twin is firmware/protocol/signmag.h.
CW_BIT = 0x400  # bit 10: direction CW (negative)
MAGNITUDE_MASK = 0x3FF  # bits 0-9


def to_sign_magnitude(value: float, limit: int = MAGNITUDE_MASK) -> int:
    """The register word of a signed value in register units.

    Parameters
    ----------
    value : float
        The signed value (CCW positive), rounded to the nearest unit.
    limit : int, optional
        The largest magnitude (1023, the 10 bits, by default); larger ones saturate.

    Returns
    -------
    int
        Bits 0-9 the magnitude, bit 10 set when negative (never for a magnitude of 0).
    """
    mag = min(limit, round(abs(value)))
    return mag | (CW_BIT if value < 0 and mag else 0)


def from_sign_magnitude(raw: int) -> int:
    """The signed value (CW negative, -1023..1023) of a sign-magnitude register word."""
    mag = raw & MAGNITUDE_MASK
    return -mag if raw & CW_BIT else mag


@dataclass(frozen=True)
class Register:
    address: int
    name: str
    size: int
    access: Access
    initial: int | None  # None: no fixed initial value (set from other registers or live)
    low: int | None
    high: int | None
    unit: str
    description: str
    note: str = ""
    uncertain: bool = False

    @property
    def area(self) -> Area:
        return "EEPROM" if self.address < EEPROM_END else "RAM"

    @property
    def key(self) -> str:
        """snake_case name, for code (``goal_position``)."""
        return self.name.lower().replace(" ", "_").replace("-", "_")


_R = Register
CONTROL_TABLE: tuple[Register, ...] = (
    _R(0, "Model Number", 2, "R", MODEL_NUMBER, None, None, "", "model number (MX-64: 310)"),
    _R(2, "Firmware Version", 1, "R", None, None, None, "", "firmware version"),
    _R(3, "ID", 1, "RW", 1, 0, 253, "", "servo ID; 254 is broadcast"),
    _R(4, "Baud Rate", 1, "RW", 34, 0, 252, "", "bps = 2,000,000/(v+1); 250..252 = 2.25M..3M",
       "1 = 1 Mbps, 3 = 500k, 16 = 115200, 34 = 57600"),
    _R(5, "Return Delay Time", 1, "RW", 250, 0, 254, "2 us", "delay before a status packet"),
    _R(6, "CW Angle Limit", 2, "RW", 0, 0, 4095, "0.088 deg",
       "both limits 0: wheel mode; both 4095: multi-turn"),
    _R(8, "CCW Angle Limit", 2, "RW", 4095, 0, 4095, "0.088 deg", "see CW Angle Limit"),
    _R(11, "Temperature Limit", 1, "RW", 80, 0, 100, "deg C", "overheating threshold",
       "range 0..100 from the e-manual layout", True),
    _R(12, "Min Voltage Limit", 1, "RW", 60, 50, 160, "0.1 V", "input voltage error below"),
    _R(13, "Max Voltage Limit", 1, "RW", 240, 50, 160, "0.1 V", "input voltage error above",
       "the e-manual lists initial 240 although its range is 50..160", True),
    _R(14, "Max Torque", 2, "RW", 1023, 0, 1023, "0.1 %", "torque limit at power-on"),
    _R(16, "Status Return Level", 1, "RW", 2, 0, 2, "",
       "0: answer PING only, 1: PING and READ, 2: all"),
    _R(17, "Alarm LED", 1, "RW", 0x24, 0, 127, "", "error bits that blink the LED"),
    _R(18, "Shutdown", 1, "RW", 0x24, 0, 127, "", "error bits that cut the torque"),
    _R(20, "Multi Turn Offset", 2, "RW", 0, -26624, 26624, "0.088 deg",
       "offset in multi-turn mode", "signed; range from the e-manual layout", True),
    _R(22, "Resolution Divider", 1, "RW", 1, 1, 4, "", "position resolution divider",
       "range 1..4 from the e-manual layout", True),
    _R(24, "Torque Enable", 1, "RW", 0, 0, 1, "", "1: motor torque on"),
    _R(25, "LED", 1, "RW", 0, 0, 1, "", "1: LED on"),
    _R(26, "D Gain", 1, "RW", 0, 0, 254, "", "position PID D gain"),
    _R(27, "I Gain", 1, "RW", 0, 0, 254, "", "position PID I gain"),
    _R(28, "P Gain", 1, "RW", 32, 0, 254, "", "position PID P gain"),
    _R(30, "Goal Position", 2, "RW", None, 0, 4095, "0.088 deg", "target position",
       "initial: the present position"),
    _R(32, "Moving Speed", 2, "RW", None, 0, 2047, "0.114 rpm",
       "joint: 0..1023 (0 = max); wheel: bit 10 = CW, bits 0-9 magnitude",
       "initial value not in the sheet", True),
    _R(34, "Torque Limit", 2, "RW", None, 0, 1023, "0.1 %", "torque limit",
       "initial: Max Torque (14)"),
    _R(36, "Present Position", 2, "R", None, 0, 4095, "0.088 deg", "measured position"),
    _R(38, "Present Speed", 2, "R", None, 0, 2047, "0.114 rpm",
       "bit 10 = CW, bits 0-9 magnitude"),
    _R(40, "Present Load", 2, "R", None, 0, 2047, "0.1 %", "bit 10 = CW, bits 0-9 magnitude"),
    _R(42, "Present Voltage", 1, "R", None, None, None, "0.1 V", "input voltage"),
    _R(43, "Present Temperature", 1, "R", None, None, None, "deg C", "internal temperature"),
    _R(44, "Registered", 1, "R", 0, 0, 1, "", "1: a REG_WRITE is waiting for ACTION"),
    _R(46, "Moving", 1, "R", 0, 0, 1, "", "1: moving towards the goal"),
    _R(47, "Lock", 1, "RW", 0, 0, 1, "", "1: EEPROM locked until power-off"),
    _R(48, "Punch", 2, "RW", 0, 0, 1023, "", "minimum drive current"),
    _R(50, "Realtime Tick", 2, "R", 0, 0, 32767, "ms", "millisecond counter, wraps at 32767"),
    _R(68, "Current", 2, "RW", None, 0, 4095, "4.5 mA", "I = 4.5 mA x (v - 2048)",
       "access RW per the e-manual layout; initial not in the sheet", True),
    _R(70, "Torque Control Mode Enable", 1, "RW", 0, 0, 1, "",
       "1: drive Goal Torque instead of position"),
    _R(71, "Goal Torque", 2, "RW", 0, 0, 2047, "4.5 mA",
       "bits 0-9 magnitude, bit 10 = CW (not two's complement); limited by Torque Limit"),
    _R(73, "Goal Acceleration", 1, "RW", 0, 0, 254, "8.583 deg/s^2", "acceleration limit",
       "unit from the e-manual layout", True),
)  # fmt: skip

BY_ADDRESS: dict[int, Register] = {r.address: r for r in CONTROL_TABLE}
BY_KEY: dict[str, Register] = {r.key: r for r in CONTROL_TABLE}
TABLE_SIZE = max(r.address + r.size for r in CONTROL_TABLE)  # 74 bytes


def baud_rate_bps(value: int) -> float:
    """Baud Rate(4) to bits per second (reference sheet: 2,000,000/(v+1); 250..252 special)."""
    special = {250: 2_250_000.0, 251: 2_500_000.0, 252: 3_000_000.0}
    return special.get(value, 2_000_000 / (value + 1))


def initial_image() -> bytearray:
    """The table's bytes at power-on where the initial value is known (others 0)."""
    image = bytearray(TABLE_SIZE)
    for r in CONTROL_TABLE:
        if r.initial is not None:
            image[r.address : r.address + r.size] = r.initial.to_bytes(r.size, "little")
    return image


def render_markdown() -> str:
    """The control table as a Markdown table (docs/protocol.md holds this text verbatim)."""

    def cell(v: object) -> str:
        return "" if v is None else str(v)

    lines = [
        "| addr | name | size | access | area | initial | range | unit | description |",
        "|---:|---|---:|---|---|---:|---|---|---|",
    ]
    for r in CONTROL_TABLE:
        rng = "" if r.low is None else f"{r.low}..{r.high}"
        desc = r.description + (f" ({r.note})" if r.note else "") + (" [?]" if r.uncertain else "")
        initial = cell(r.initial) if r.initial is None or r.address not in (17, 18) else "0x24"
        lines.append(
            f"| {r.address} | {r.name} | {r.size} | {r.access} | {r.area} | {initial} | {rng} "
            f"| {r.unit} | {desc} |"
        )
    return "\n".join(lines) + "\n"


BEGIN = "<!-- mx64-control-table: begin (generated by python -m omburo.protocol.mx64) -->"
END = "<!-- mx64-control-table: end -->"


def update_doc(path: Path) -> bool:
    """Replace the table between BEGIN and END in ``path``; True if the file changed."""
    text = path.read_text()
    head, sep, rest = text.partition(BEGIN)
    _, sep2, tail = rest.partition(END)
    if not sep or not sep2:
        raise ValueError(f"{path} lacks the markers {BEGIN!r} ... {END!r}")
    new = f"{head}{BEGIN}\n{render_markdown()}{END}{tail}"
    if new != text:
        path.write_text(new)
    return new != text


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args:
        sys.stdout.write(render_markdown())
        return 0
    for p in args:
        changed = update_doc(Path(p))
        print(f"{p}: {'updated' if changed else 'up to date'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
