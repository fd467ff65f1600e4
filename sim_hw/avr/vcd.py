"""Value change dumps of a simulated ATmega2560: its pins and the bytes on its USARTs.

:func:`write_vcd` writes what an :class:`~omburo.sim_hw.avr.chip.Mega2560` recorded since it
was loaded as a four-state VCD file (IEEE 1364-2005, section 18.2: the declaration commands,
then ``#time`` lines and value changes; ``$timescale 1 ps``), which GTKWave and PulseView
open. docs/debugging.md shows it.

Per watched pin a 1-bit wire (its level as the firmware drives it, simavr's IOPORT pin
IRQ). Per USART a scope ``usartN`` with:

- ``tx`` and ``rx``: 8-bit wires holding each byte the chip sent (``tx``) or received
  (``rx``) while its eight data bits are on the line, ``z`` between bytes, so that every byte,
  repeated ones too, is one change to a value;
- ``txd`` and ``rxd``: the serial lines drawn from those bytes as 8N1 frames (idle high,
  a start bit low, eight data bits LSB first, a stop bit high; ATmega2560 datasheet,
  "USART Frame Formats"), for a logic analyser's UART decoder. simavr moves whole bytes and
  drives no TXD/RXD pin, so these lines are drawn, not measured: a frame starts when the
  firmware writes UDRn, or when the previous frame ends if that is later (the chip's
  transmit buffer and shift register), a received one when the harness hands the byte to
  the chip, and the bit time is simavr's byte time over the 11 bits it counts per byte
  (sim_hw/avr/chip.py, ``uart_cycles_per_byte``). The transmit complete interrupt (TXC), and
  with it the RS-485 direction pin's fall, comes on simavr's own transmitter clock, which
  ticks a byte time from a burst's first byte and not from each frame: it can come before
  the end of the burst's last drawn frame (by up to a byte time).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from omburo.sim_hw.avr.chip import Mega2560
from omburo.sim_hw.robot_file import Robot, parse_pin

MAX_PINS = 8  # OMB_AVR_MAX_PINS, sim_hw/simavr/harness.h
PS_PER_S = 10**12  # $timescale 1 ps
SIMAVR_BITS_PER_BYTE = 11  # simavr counts a parity bit for 8N1 (sim_hw/avr/chip.py)
FRAME_BITS = 10  # 8N1 on the wire: start, 8 data, stop
IDLE, START, STOP = 1, 0, 1  # line levels (an idle UART line is high)


@dataclass
class _Signal:
    name: str
    width: int
    changes: list[tuple[int, str]] = field(default_factory=list)  # (ps, value)


def _code(i: int) -> str:
    """The identifier code of signal ``i``: printable ASCII 33..126, base 94."""
    out = ""
    i += 1
    while i:
        i, r = divmod(i - 1, 94)
        out = chr(33 + r) + out
    return out


def _value(sig: _Signal, v: str, code: str) -> str:
    return f"{v}{code}" if sig.width == 1 else f"b{v} {code}"


def _frames(
    bytes_at: Iterable[tuple[int, int]], bit_ps: float, ps_of: int, chained: bool
) -> tuple[list[tuple[int, str]], list[tuple[int, str]]]:
    """(byte-wire changes, line changes) of bytes starting at their cycles; ``chained``: a
    frame does not start before the previous one ends (a transmitter's shift register)."""
    wire: list[tuple[int, str]] = []
    line: list[tuple[int, str]] = [(0, str(IDLE))]
    end = 0.0
    for cycle, byte in bytes_at:
        start = cycle * ps_of / 1.0
        if chained:
            start = max(start, end)
        bits = [START] + [(byte >> k) & 1 for k in range(8)] + [STOP]
        for k, b in enumerate(bits):
            line.append((round(start + k * bit_ps), str(b)))
        wire.append((round(start + bit_ps), format(byte, "08b")))
        wire.append((round(start + 9 * bit_ps), "z" * 8))
        end = start + FRAME_BITS * bit_ps
    return wire, line


def check_trace_options(path: Path, names: Iterable[str]) -> None:
    """Refuse, naming the option, a ``--vcd`` file in no folder and ``--vcd-pin`` names that
    are no pins or more than the harness watches beside the direction pin.

    Raises
    ------
    ValueError
        The first bad option, in one line.
    """
    if not path.parent.is_dir():
        raise ValueError(f"--vcd {path}: no folder {path.parent}")
    names = list(names)
    for name in names:
        parse_pin("--vcd-pin", name)  # RobotFileError, a ValueError
    if len(names) > MAX_PINS - 1:
        raise ValueError(f"--vcd-pin: at most {MAX_PINS - 1} pins (and the direction pin)")


def watch_trace_pins(
    target: Mega2560, robot: Robot, names: Iterable[str] = ()
) -> dict[str, tuple[str, int]]:
    """Watch the RS-485 direction pin of ``robot`` and the pins ``names`` (e.g. "PH5") on
    ``target`` from now on; returns them as :func:`write_vcd`'s ``pins``.

    Raises
    ------
    RobotFileError
        A name that is not an ATmega2560 pin, naming ``--vcd-pin``.
    AvrError
        More pins than the harness watches (OMB_AVR_MAX_PINS, sim_hw/simavr/harness.h).
    """
    d = robot.board.servo_direction_pin
    pins = {f"{d}_servo_direction": (d.port, d.bit)}
    for name in names:
        pin = parse_pin("--vcd-pin", name)
        if (pin.port, pin.bit) not in pins.values():
            pins[str(pin)] = (pin.port, pin.bit)
    for port, bit in pins.values():
        target.watch_pin(port, bit)
    return pins


def write_vcd(
    path: str | os.PathLike[str],
    target: Mega2560,
    pins: dict[str, tuple[str, int]],
    usarts: dict[int, str],
) -> Path:
    """Write the pins and USART bytes ``target`` recorded since its load as a VCD file.

    Parameters
    ----------
    path : path-like
        The file to write.
    target : Mega2560
        The chip; each pin of ``pins`` must be watched (``watch_pin``) from its load on.
    pins : dict
        Wire name -> (port letter, bit), e.g. ``{"PA0_servo_direction": ("A", 0)}``.
    usarts : dict
        USART index -> its role in the robot file (a comment in the scope's name), e.g.
        ``{1: "dynamixel"}``.

    Returns
    -------
    Path
        The file written.
    """
    ps_per_cycle, rest = divmod(PS_PER_S, target.frequency)
    if rest:
        raise ValueError(f"{target.frequency} Hz is not a whole number of ps per cycle")
    top: list[_Signal] = []
    for name, (port, bit) in pins.items():
        sig = _Signal(name, 1)
        sig.changes = [(c * ps_per_cycle, str(v)) for c, v in target.pin_changes(port, bit)]
        top.append(sig)
    scopes: list[tuple[str, list[_Signal]]] = []
    for n, role in sorted(usarts.items()):
        bit_ps = target.uart_cycles_per_byte(n) * ps_per_cycle / SIMAVR_BITS_PER_BYTE
        tx, txd = _frames(target.uart_received(n), bit_ps, ps_per_cycle, chained=True)
        rx, rxd = _frames(target.uart_delivered(n), bit_ps, ps_per_cycle, chained=False)
        sigs = [_Signal("tx", 8, tx), _Signal("rx", 8, rx), _Signal("txd", 1, txd),
                _Signal("rxd", 1, rxd)]  # fmt: skip
        scopes.append((f"usart{n}_{role}", sigs))
    every = top + [s for _, group in scopes for s in group]
    codes = {id(s): _code(i) for i, s in enumerate(every)}
    head = ["$version omburo sim_hw/avr/vcd.py $end", "$timescale 1 ps $end",
            "$scope module atmega2560 $end"]  # fmt: skip

    def declare(sig: _Signal) -> str:
        ref = sig.name if sig.width == 1 else f"{sig.name} [{sig.width - 1}:0]"
        return f"$var wire {sig.width} {codes[id(sig)]} {ref} $end"

    head += [declare(s) for s in top]
    for name, group in scopes:
        head += [f"$scope module {name} $end", *map(declare, group), "$upscope $end"]
    head += ["$upscope $end", "$enddefinitions $end"]
    # initial values, then every change in time order (the last at one instant wins)
    at: dict[int, dict[str, str]] = {}
    initial: dict[str, str] = {}
    for sig in every:
        code = codes[id(sig)]
        initial[code] = _value(sig, "x" if sig.width == 1 else "z" * 8, code)
        for t, v in sig.changes:
            if t == 0:
                initial[code] = _value(sig, v, code)
            else:
                at.setdefault(t, {})[code] = _value(sig, v, code)
    body = ["#0", "$dumpvars", *initial.values(), "$end"]
    last = {code: text for code, text in initial.items()}
    for t in sorted(at):
        changed = [text for code, text in at[t].items() if last[code] != text]
        last.update(at[t])
        if changed:
            body += [f"#{t}", *changed]
    out = Path(path)
    out.write_text("\n".join(head + body) + "\n")
    return out
