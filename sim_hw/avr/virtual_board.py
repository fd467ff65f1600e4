"""A virtual Mega 2560: an ATmega2560 image in simavr, paced to the wall clock, each wired
USART on a pseudo-terminal of its own.

It stands in for a real board wherever one is expected: ``omburo monitor`` on its telemetry
port, ``omburo sim-hw --dxl-port --imu-port`` on its bus and IMU ports, ``omburo run
--target board``. The roles and USARTs come from a robot file (sim_hw/robot_file.py): the
``dynamixel`` pty is the servo USART, ``imu`` the IMU's, ``telemetry`` the command port.

Pacing: the simulation runs in slices of ``slice_s`` (default 0.2 ms) and never ahead of
the wall clock; bytes a client writes to a pty go into the USART's receiver at the
simulated instant they were read (at the USART's own byte rate, as a wire would deliver
them), and what the chip sent in a slice is written to the pty at the end of the slice.
A pty applies no baud rate of its own, so the slice is the only added latency each way.
When simavr cannot keep up (it runs a 125 Hz firmware at 3 to 9 simulated seconds per wall
second here, less on a loaded machine) it falls behind: the board says so on stderr, once
per second while behind, with how far.

Reset: a real Mega resets when the host drops DTR on its USB serial port (the auto-reset
capacitor on the ATmega's RESET line, what avrdude's DTR pulse uses). A pty has no modem
lines, but a client can set its port's speed to 0 baud, which on a real serial port is the
POSIX way to drop DTR (termios B0), and the pty's master sees the slave's settings. The
board watches its telemetry pty every ``RESET_POLL_S`` and restarts the image from its
reset vector when the speed becomes B0 (host/targets/board.py pulses both ways).
"""

from __future__ import annotations

import os
import pty
import select
import sys
import termios
import time
import tty
from collections.abc import Callable
from pathlib import Path

from ..robot_file import Robot
from .bridge import DirectionGate
from .chip import Mega2560

BEHIND_REPORT_S = 0.02  # more than this behind the wall clock is reported
SLICE_S = 200e-6
CATCH_UP_S = 0.002  # the longest run of simulation in one go when behind
# the EEPROM file is written once the firmware has programmed no byte for this long (a save
# of the parameter block takes about 0.25 s on the chip: 70 bytes of 3.4 ms)
EEPROM_QUIET_S = 0.5
RESET_POLL_S = 0.002  # how often the telemetry pty's speed is looked at (a B0 pulse: reset)


class RawPty:
    """A pseudo-terminal in raw mode: the master non-blocking (this process's end), the
    slave's path ``name`` for a client (pyserial opens it as it would /dev/ttyUSB0)."""

    def __init__(self) -> None:
        self.master, self.slave = pty.openpty()
        for fd in (self.master, self.slave):
            tty.setraw(fd, termios.TCSANOW)  # TCSANOW: setraw's default flushes input
        os.set_blocking(self.master, False)
        self.name = os.ttyname(self.slave)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


class VirtualBoard:
    """One simulated Mega with its wired USARTs on ptys.

    Parameters
    ----------
    image : path
        The ATmega2560 ELF (or Intel HEX) to run.
    robot : Robot
        Which USART plays which role.
    slice_s : float
        The simulation slice (s): the latency a byte sees each way, at most.
    """

    def __init__(
        self,
        image: str | os.PathLike[str],
        robot: Robot,
        slice_s: float = SLICE_S,
        prepare: Callable[[Mega2560], None] | None = None,
        eeprom_file: str | os.PathLike[str] | None = None,
    ):
        self.image = image
        self.prepare = prepare  # called on each fresh chip (the bench tools: gdb, traces)
        self.robot = robot
        self.usart = robot.roles()
        # The chip's EEPROM: kept over a reset, as a chip keeps it; with a file, loaded from
        # it at start (when it exists) and written back whenever the firmware programmed a
        # byte, so that the board keeps its saved parameters across restarts of this process.
        self.eeprom_file = Path(eeprom_file) if eeprom_file is not None else None
        self._eeprom = b""
        if self.eeprom_file is not None and self.eeprom_file.exists():
            self._eeprom = self.eeprom_file.read_bytes()[: Mega2560.EEPROM_SIZE]
        self.target = self._load()
        self.resets = 0  # B0 pulses seen on the telemetry pty
        self.slice_s = slice_s
        self._ptys = {role: RawPty() for role in self.usart}
        self._sent = {role: 0 for role in self.usart}
        self.behind_s = 0.0  # the largest lag seen
        self.bytes_in = {role: 0 for role in self.usart}
        self.bytes_out = {role: 0 for role in self.usart}
        self.dropped = {role: 0 for role in self.usart}  # output no reader took

    def _dtr_low(self) -> bool:
        """The telemetry pty's client set 0 baud (DTR dropped); False without telemetry."""
        p = self._ptys.get("telemetry")
        if p is None:
            return False
        try:
            return termios.tcgetattr(p.master)[4] == termios.B0
        except termios.error:
            return False

    def reset(self) -> None:
        """Restart the image from its reset vector, as the RESET pin does: a fresh chip (RAM,
        registers and USARTs as at power-on); bytes in flight are lost."""
        self._keep_eeprom()
        self.target.close()  # its gdb stub's port, if any, is free for the new chip's
        self.target = self._load()
        self._sent = dict.fromkeys(self.usart, 0)
        self.resets += 1

    def _keep_eeprom(self) -> None:
        """The chip's EEPROM into memory, and into the file when the firmware wrote it."""
        t = self.target
        if t.eeprom_writes == self._eeprom_writes_saved:
            return
        self._eeprom = t.eeprom()
        self._eeprom_writes_saved = t.eeprom_writes
        if self.eeprom_file is not None:  # whole or not at all: a signal mid-write loses nothing
            tmp = self.eeprom_file.with_name(self.eeprom_file.name + ".tmp")
            tmp.write_bytes(self._eeprom)
            os.replace(tmp, self.eeprom_file)

    def _load(self) -> Mega2560:
        target = Mega2560(self.image)
        if self._eeprom:
            target.load_eeprom(self._eeprom)
        self._eeprom_writes_saved = 0
        if self.prepare is not None:
            self.prepare(target)
        # the bus's half-duplex line, gated by the transceiver's direction pin
        pin = self.robot.board.servo_direction_pin
        self._gate = DirectionGate(target, self.usart["dynamixel"], (pin.port, pin.bit))
        return target

    def ports(self) -> dict[str, str]:
        """The pty path of each role ("telemetry", "dynamixel", "imu")."""
        return {role: p.name for role, p in self._ptys.items()}

    def run(
        self,
        duration_s: float | None = None,
        stop: Callable[[], bool] | None = None,
        log: Callable[[str], None] | None = None,
        tap: Callable[[str, bytes], None] | None = None,
    ) -> None:
        """Run paced to the wall clock until ``duration_s`` or ``stop()`` says so; ``tap``
        is handed (role, bytes) of what the chip sent on each role's USART, as it goes to
        the pty (the live view watches the telemetry port so; it must not block)."""
        say = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        t = self.target
        f = t.frequency
        start_wall = time.perf_counter()
        start_cycle = t.cycle
        last_report = -1.0
        by_fd = {p.master: role for role, p in self._ptys.items()}
        dtr_low = self._dtr_low()
        next_reset_poll = 0.0
        last_writes, writes_at = t.eeprom_writes, 0.0
        while True:
            now = time.perf_counter() - start_wall
            if now >= next_reset_poll:
                next_reset_poll = now + RESET_POLL_S
                low = self._dtr_low()
                if low and not dtr_low:  # the falling edge pulses RESET through the capacitor
                    self.reset()
                    t = self.target
                    last_writes = t.eeprom_writes
                    now = time.perf_counter() - start_wall  # loading the image took a while
                    start_cycle = t.cycle - int(now * f)
                    say(f"virtual-board: reset (DTR dropped on {self._ptys['telemetry'].name})")
                dtr_low = low
            writes = t.eeprom_writes
            if writes != last_writes:  # a save under way: keep it once it is quiet
                last_writes, writes_at = writes, now
            elif writes != self._eeprom_writes_saved and now - writes_at > EEPROM_QUIET_S:
                self._keep_eeprom()
            if (duration_s is not None and now >= duration_s) or (stop is not None and stop()):
                return
            sim = (t.cycle - start_cycle) / f
            lag = now - sim
            if lag > BEHIND_REPORT_S:
                self.behind_s = max(self.behind_s, lag)
                if now - last_report >= 1.0:
                    say(f"virtual-board: simavr is {lag * 1e3:.0f} ms behind the wall clock")
                    last_report = now
            wait = max(0.0, sim + self.slice_s - now)
            readable, _, _ = select.select(list(by_fd), [], [], wait)
            for fd in readable:
                try:
                    data = os.read(fd, 4096)
                except OSError:  # nobody has the other end open
                    data = b""
                if data:
                    role = by_fd[fd]
                    t.uart_send(self.usart[role], data)
                    self.bytes_in[role] += len(data)
            now = time.perf_counter() - start_wall
            goal = start_cycle + int(now * f)
            if goal > t.cycle:
                # behind: catch up in longer runs (each pass of this loop costs tens of
                # microseconds of Python, more than simavr needs for a slice)
                chunk = self.slice_s if lag <= self.slice_s else CATCH_UP_S
                t.run_until(min(goal, t.cycle + int(chunk * f)))
            for role, p in self._ptys.items():
                out = t.uart_received(self.usart[role], self._sent[role])
                if out:
                    self._sent[role] += len(out)
                    if role == "dynamixel":
                        out = self._gate.driven(out)
                    data = bytes(b for _, b in out)
                    if tap is not None:
                        tap(role, data)
                    try:
                        n = os.write(p.master, data)
                    except BlockingIOError:  # nobody reads: a serial line loses it too
                        n = 0
                    self.bytes_out[role] += n
                    self.dropped[role] += len(data) - n

    def close(self) -> None:
        self._keep_eeprom()
        for p in self._ptys.values():
            p.close()


PTY_DXL_TIMEOUT_US = 7000
"""The servo bus timeout of this firmware's build for the virtual board (``make firmware
DXL_TIMEOUT_US=7000``): measured on this two-core VM under load, the default build's 1.6 ms
(3 ms at boot) timed out in every try, 7000 armed and held the robot (docs/hil.md, "Measured
here"). Below the 8 ms period, as firmware/options.h requires."""


def image_dxl_timeout_us(image: Path) -> int | None:
    """The servo bus timeout an image of this firmware was built with, read off the folder
    mk/firmware.mk puts it in (``build/avr[-ROBOT]-dxlN/``: N us); None for the default
    build (1.6 ms: servos wired to the board) or an image from anywhere else."""
    folder = Path(image).parent.name
    if not folder.startswith("avr"):
        return None
    _, sep, n = folder.rpartition("-dxl")
    return int(n) if sep and n.isdigit() else None


def pairing_note(image: Path) -> str | None:
    """Why an image of this firmware will not hold the robot over ptys, or None: a build of
    this repository's (build/avr...) whose servo timeout is shorter than
    ``PTY_DXL_TIMEOUT_US`` stops on ``servo_timeout`` within seconds."""
    image = Path(image)
    if image.parent.parent.name != "build" or not image.parent.name.startswith("avr"):
        return None  # another firmware: its timing is its own
    n = image_dxl_timeout_us(image)
    if n is not None and n >= PTY_DXL_TIMEOUT_US:
        return None
    what = "the default build's 1.6 ms" if n is None else f"{n} us"
    return (
        f"{image}: its servo bus timeout ({what}) is for servos wired to a board; over "
        f"ptys their answers come later and the firmware stops on servo_timeout within "
        f"seconds: leave --elf out (the board's own build, DXL_TIMEOUT_US="
        f"{PTY_DXL_TIMEOUT_US}) or make firmware DXL_TIMEOUT_US={PTY_DXL_TIMEOUT_US}"
    )
