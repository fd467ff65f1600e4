"""The ATmega2560 in simavr and the simulated devices on one clock, met only at events.

``AvrDeviceBridge(target, engine, dxl_uart, imu_uart).run_to(t)`` runs the chip
(sim_hw/avr/chip.py) and the devices (sim_hw.devices.Engine) to simulated time ``t``. Every byte
the chip writes to a bridged USART goes to the devices stamped with the cycle of its UDRn
write; every byte the devices send is queued on the chip's USART at its exact cycle (its
start: one 8N1 byte time before its arrival), so the chip's cycle counter stays the one
clock and a run is deterministic.

Where the two meet (one round trip into Python each): the chip runs in C until the
earliest moment the devices could act (``Engine.next_output_start``: the IMU's next
packet, a fault, the arrival of a host byte that ends a bus packet), or until it writes
such a byte itself, which the harness recognises by its framing alone
(``Mega2560.run_until_event``: the last byte of a Dynamixel 1.0 packet on the bus; on the
IMU's USART a byte that may end a MIP packet, or any byte while the IMU holds a partial
packet or its rate differs from the chip's). Nothing the chip sends in between can make a
device answer, so the devices' output is queued on the chip before its first byte starts.
A control period is then about five meetings (the IMU packet, the torque write and the bulk
read with their arrivals, the period's end) instead of the ~70 fixed slices of 50 us to 1 ms
it took.

A USART the firmware set to another rate than its device's (a board at 115200, servos left
at 57600) does not pass the bytes as sent: each direction goes through a receiver at the
other rate (sim_hw/devices/uart_bits.py), so the far end gets garbage and framing errors
as on a real wire, not silence and not the right bytes.

``max_slice_s`` caps a stretch of the chip alone: should the harness's framing ever miss the
end of a packet (it does not check checksums), the servos' answer is queued at most that
late, never lost. This module never imports omburo.host.
"""

from __future__ import annotations

import math

from ..devices.engine import Engine
from ..devices.gx4 import packet_timeout_s
from ..devices.uart_bits import resample
from ..devices.wire import Link
from .chip import Mega2560

# A receiver further off the sender's rate than this decodes garbage (uart_bits.py; the
# ATmega2560 datasheet's "Asynchronous Operational Range": about +-4 % for 8N1 at double
# speed): beyond it every byte crosses through the bit-level model
BAUD_MATCH = 0.03


def chip_baud(target: Mega2560, uart: int) -> float:
    """The bit rate the firmware set on a USART (simavr times 11 bits a byte); 0 before."""
    cpb = target.uart_cycles_per_byte(uart)
    return 11.0 * target.frequency / cpb if cpb else 0.0


def mismatched(a: float, b: float) -> bool:
    """Two set rates too far apart for 8N1 frames to cross."""
    return a > 0 and b > 0 and abs(a - b) > BAUD_MATCH * b


# A stretch of the chip alone is at most this long (a control period): only a safety net,
# the events bound it first (a 30 s run is the same with 1 ms, tests/sim_hw/test_avr_bridge.py).
MAX_SLICE_S = 8e-3


class DirectionGate:
    """A half-duplex line behind a transceiver with DE and /RE tied to one pin of the chip
    (the robot file's ``servo_direction_pin``, high = the board drives the line): it drives
    the line from DI only while DE is high and gives RO only while /RE is low (Maxim
    MAX481/MAX485 datasheet, Function Tables; the 74LS241-style buffer of the Dynamixel TTL
    circuit in ROBOTIS's e-Manual likewise). The receive side is the harness's
    (``Mega2560.uart_direction_pin``); the transmit side is :meth:`driven`, by the pin's
    level at each byte's UDRn write. ASSUMPTION: a byte whose frame the pin cuts is lost whole.
    """

    def __init__(self, target: Mega2560, uart: int, pin: tuple[str, int]) -> None:
        self.target, self.pin = target, pin
        target.uart_direction_pin(uart, *pin, transmit_level=1)
        self._level = 0  # the pin's level as of the last change applied
        self._changes: list[tuple[int, int]] = []  # read but not yet applied
        self._read = 0

    def driven(self, out: list[tuple[int, int]]) -> list[tuple[int, int]]:
        """The bytes of ``out`` (cycle of the UDRn write, byte), in order and all written
        since the last call, that were written while the pin was high."""
        new = self.target.pin_changes(*self.pin, self._read)
        self._read += len(new)
        changes = self._changes + new
        kept, i = [], 0
        for cycle, b in out:
            while i < len(changes) and changes[i][0] <= cycle:
                self._level = changes[i][1]
                i += 1
            if self._level:
                kept.append((cycle, b))
        self._changes = changes[i:]
        return kept


class AvrDeviceBridge:
    """The chip's bus and IMU USARTs wired to an engine's links.

    Parameters
    ----------
    target : Mega2560
        The chip, at cycle 0 or wherever it is.
    engine : Engine
        The devices, at the chip's time.
    dxl_uart, imu_uart : int
        The USARTs of the Dynamixel bus and of the IMU.
    max_slice_s : float
        The longest the chip runs without meeting the devices.
    direction_pin : (port, bit), optional
        The bus transceiver's direction pin (the robot file's ``servo_direction_pin``, high
        = the board drives the line): the chip's bus bytes reach the servos only if it was
        high at their UDRn write, the servos' bytes reach the chip only while it is low.
    """

    def __init__(
        self,
        target: Mega2560,
        engine: Engine,
        dxl_uart: int,
        imu_uart: int,
        max_slice_s: float = MAX_SLICE_S,
        direction_pin: tuple[str, int] | None = None,
    ) -> None:
        if not (math.isfinite(max_slice_s) and max_slice_s > 0):
            raise ValueError(f"max_slice_s: > 0, got {max_slice_s}")
        self.target = target
        self.engine = engine
        self.max_slice_s = max_slice_s
        self._wires: tuple[tuple[int, Link], ...] = (
            (dxl_uart, engine.dxl_link),
            (imu_uart, engine.imu_link),
        )
        self.dxl_uart, self.imu_uart = dxl_uart, imu_uart
        self._sent = {dxl_uart: target.uart_count(dxl_uart), imu_uart: target.uart_count(imu_uart)}
        self._packet_ends: list[float] = []  # arrivals of bus bytes that end a packet
        self._gate = (
            None if direction_pin is None else DirectionGate(target, dxl_uart, direction_pin)
        )
        self.meetings = 0  # round trips between the chip and the devices

    @property
    def t(self) -> float:
        """The chip's time (s); the devices are there too after ``run_to``."""
        return self.target.cycle / self.target.frequency

    def run_to(self, t_end: float) -> None:
        """Run the chip and the devices to ``t_end`` (s), meeting at events only."""
        target, eng = self.target, self.engine
        f = target.frequency
        end_cycle = round(t_end * f)
        while target.cycle < end_cycle:
            self.meetings += 1
            ends = self._packet_ends
            horizon = eng.next_output_start(min(ends) if ends else math.inf)
            stop = min(t_end, eng.t + self.max_slice_s, max(horizon, eng.t))
            # The IMU's bytes: only where a MIP packet may end (harness.c mip_may_end), when
            # the device's parser starts the stretch with no partial packet and the stretch
            # is shorter than its timeout (no stale start can be dropped inside it); every
            # byte otherwise, or when the rates differ (it parses other bytes than sent).
            imu_link = self._wires[1][1]
            framed = not eng.imu.partial_packet and not mismatched(
                chip_baud(target, self.imu_uart), imu_link.baud
            )
            if framed:
                stop = min(stop, eng.t + 0.5 * packet_timeout_s(imu_link.baud))
            stop_cycle = min(end_cycle, max(round(stop * f), target.cycle + 1))
            imu = (self.imu_uart,)
            if framed:
                stopped = target.run_until_event(stop_cycle, (self.dxl_uart,), mip_uarts=imu)
            else:
                stopped = target.run_until_event(stop_cycle, (self.dxl_uart,), imu)
            # the devices go to where the chip is (or to the planned stop, which the chip
            # reached within an instruction): the chip's bytes first, then the clock
            now = stop if stopped is None and stop_cycle == round(stop * f) else self.t
            self._feed_chip_bytes(stopped)
            eng.advance_to(max(now, eng.t))
            if ends:
                self._packet_ends = [e for e in ends if e > eng.t]
            self._queue_device_output()

    def _feed_chip_bytes(self, stopped: int | None) -> None:
        target, eng, f = self.target, self.engine, self.target.frequency
        for uart, link in self._wires:
            count = target.uart_count(uart)
            if count == self._sent[uart]:
                continue
            out = target.uart_received(uart, self._sent[uart])
            self._sent[uart] = count
            if uart == self.dxl_uart and self._gate is not None:
                out = self._gate.driven(out)
            tx = chip_baud(target, uart)
            if mismatched(tx, link.baud):  # what the device's receiver makes of the frames
                ends, prev = [], -math.inf
                for cycle, _ in out:
                    prev = max(cycle / f + 10.0 / tx, prev + 10.0 / tx)
                    ends.append(prev)
                heard = resample([b for _, b in out], ends, tx, link.baud)
                out = [(round((r.t_end - 9.5 / link.baud) * f), r.value) for r in heard]
            for cycle, b in out:
                link.receive(bytes((b,)), start=max(cycle / f, eng.t))
            if stopped == uart == self.dxl_uart:  # its last byte ended a packet
                self._packet_ends.append(link.last_input_time)

    def _queue_device_output(self) -> None:
        """All the output the devices have queued goes onto the chip's USARTs now: once
        queued on a link it no longer changes (faults are applied as it is sent)."""
        target, f = self.target, self.target.frequency
        for uart, link in self._wires:
            data, times = link.take_output(math.inf)
            if not data:
                continue
            start = link.byte_time  # a byte starts one byte time before it has arrived
            rx = chip_baud(target, uart)
            if mismatched(rx, link.baud):  # what the chip's receiver makes of the frames
                heard = resample(data, times, link.baud, rx)
                data, times = bytes(r.value for r in heard), [r.t_end + 0.5 / rx for r in heard]
                start = 10.0 / rx
            cycle = target.cycle
            target.uart_send_each(uart, data, [max(cycle, round((t - start) * f)) for t in times])
