"""The ATmega2560 firmware in libsimavr, cycle by cycle: the Python side of sim_hw/simavr.

``Mega2560(elf_path)`` loads an ELF (or an Intel HEX: a bootloader) into a simulated
ATmega2560 at 16 MHz and runs it deterministically, single-threaded, as fast as the host
allows. USARTs 0..3 are bridged byte by byte with cycle stamps, GPIOR0 writes are
markers, port pins can be watched, and the stack's deepest point is measured by painting.

The compiled part is ``omburo.sim_hw._simavr`` (sim_hw/ffi/simavr_build.py). When it is not
installed, :func:`load_ffi` builds it once into ``build/simavr`` of the checkout (or into
``OMBURO_SIMAVR_DIR``) and imports it from there. This module never imports omburo.host.
"""

from __future__ import annotations

import fcntl
import importlib.machinery
import importlib.util
import os
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

from omburo.sim_hw.ffi.extensions import OutOfTreeBuildError

F_CPU = 16_000_000
CPU_STATES = {
    0: "limbo",
    1: "stopped",
    2: "running",
    3: "sleeping",
    4: "step",
    5: "step-done",
    6: "done",
    7: "crashed",
}


_HERE = Path(__file__).resolve().parent  # sim_hw/avr
_SIM = _HERE.parent
_module: ModuleType | None = None


def _build_dir() -> Path:
    env = os.environ.get("OMBURO_SIMAVR_DIR")
    if env:
        return Path(env)
    return _SIM.parent / "build" / "simavr"


def load_ffi() -> ModuleType:
    """The compiled harness: installed, or built out of tree on first use."""
    global _module
    if _module is not None:
        return _module
    try:
        from omburo.sim_hw import _simavr  # type: ignore[attr-defined]

        _module = _simavr
        return _module
    except OutOfTreeBuildError:  # OMBURO_FFI_DIR names a folder without it: no other build
        raise
    except ImportError:
        pass
    outdir = _build_dir()
    sources = [
        _SIM / "simavr" / "harness.c",
        _SIM / "simavr" / "harness.h",
        _SIM / "ffi" / "simavr_build.py",
    ]
    outdir.mkdir(parents=True, exist_ok=True)
    with open(outdir / ".lock", "w") as lock:  # parallel test workers build it once
        fcntl.flock(lock, fcntl.LOCK_EX)
        found = sorted(outdir.glob("omburo/sim_hw/_simavr*.so"))
        newest = max(p.stat().st_mtime for p in sources)
        if not found or found[0].stat().st_mtime < newest:
            spec = importlib.util.spec_from_file_location(
                "_omb_simavr_ffi_build", _SIM / "ffi" / "simavr_build.py"
            )
            assert spec is not None and spec.loader is not None
            builder = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(builder)
            builder.make_builder(absolute=True).compile(tmpdir=str(outdir))
            found = sorted(outdir.glob("omburo/sim_hw/_simavr*.so"))
    name = "omburo.sim_hw._simavr"
    loader = importlib.machinery.ExtensionFileLoader(name, str(found[0]))
    spec2 = importlib.util.spec_from_file_location(name, found[0], loader=loader)
    assert spec2 is not None
    module = importlib.util.module_from_spec(spec2)
    loader.exec_module(module)
    sys.modules[name] = module
    _module = module
    return module


class AvrError(RuntimeError):
    """The harness could not load or run the firmware."""


# What an image must be to run as an ATmega2560's (checked before simavr loads it: issue 27,
# /bin/ls segfaulted the loader). ATmega2560 datasheet: 256 KB flash, 8 KB SRAM from 0x200 to
# RAMEND 0x21FF; avr-gcc's data addresses are offset by 0x800000 (binutils' avr linker
# scripts). ELF: e_machine EM_AVR 83, the architecture in e_flags' low 7 bits
# (binutils include/elf/avr.h: E_AVR_MACH_AVR6 = 6, the 256 KB parts; an ATmega328P is avr5).
FLASH_BYTES = 256 * 1024
RAM_END = 0x21FF
DATA_OFFSET = 0x800000
EM_AVR = 83
AVR_ARCH_MASK = 0x7F
AVR_ARCH_AVR6 = 6
IMAGE_MAX_BYTES = 16 * 1024 * 1024  # an ELF with its debug sections is < 1 MB; HEX < 1 MB


def check_image(path: str | os.PathLike[str]) -> str:
    """Check that ``path`` is an ATmega2560 program before it is loaded: an AVR ELF for
    the avr6 architecture whose flash and RAM fit the chip, or an Intel HEX (``.hex``)
    whose every record parses and lies within the flash.

    Returns
    -------
    str
        ``"elf"`` or ``"hex"``.

    Raises
    ------
    AvrError
        One line saying what the file is not.
    """
    import struct

    p = Path(path)
    try:
        size = p.stat().st_size
        if size > IMAGE_MAX_BYTES:
            raise AvrError(f"{size} bytes: too large for an ATmega2560 image")
        data = p.read_bytes()
    except OSError as exc:
        raise AvrError(f"cannot read it ({exc.strerror or exc})") from None
    if data[:4] == b"\x7fELF":
        if len(data) < 52 or data[4] != 1 or data[5] != 1:
            raise AvrError("not a 32-bit little-endian ELF (AVR ELFs are)")
        # Elf32_Ehdr from e_machine: version, entry, phoff, shoff, flags, ehsize, phentsize, phnum
        machine, _, _, phoff, _, flags, _, phentsize, phnum = struct.unpack_from(
            "<HIIIIIHHH", data, 18
        )
        if machine != EM_AVR:
            raise AvrError(f"an ELF for machine {machine}, not AVR ({EM_AVR})")
        if flags & AVR_ARCH_MASK != AVR_ARCH_AVR6:
            raise AvrError(
                f"an AVR ELF for architecture avr{flags & AVR_ARCH_MASK}, not the ATmega2560's"
                " avr6 (built for another MCU, e.g. -mmcu=atmega328p: avr5)"
            )
        if phentsize < 32 or phoff + phnum * phentsize > len(data):
            raise AvrError("an AVR ELF whose program headers are cut off")
        flash_end, ram_end = 0, 0
        for k in range(phnum):
            ptype, _, vaddr, paddr, filesz, memsz = struct.unpack_from(
                "<IIIIII", data, phoff + k * phentsize
            )
            if ptype != 1:  # PT_LOAD
                continue
            if filesz:
                flash_end = max(flash_end, paddr + filesz)
            if DATA_OFFSET <= vaddr < DATA_OFFSET + 0x10000:  # RAM (0x810000: EEPROM)
                ram_end = max(ram_end, vaddr - DATA_OFFSET + memsz)
        if flash_end > FLASH_BYTES:
            raise AvrError(f"{flash_end} bytes of flash: the ATmega2560 has {FLASH_BYTES}")
        if ram_end > RAM_END + 1:
            raise AvrError(f"RAM up to 0x{ram_end:X}: the ATmega2560's ends at 0x{RAM_END:X}")
        return "elf"
    if p.suffix.lower() == ".hex":
        _check_hex(data)
        return "hex"
    raise AvrError("neither an AVR ELF nor an Intel HEX file (.hex)")


def _check_hex(data: bytes) -> None:
    """Every record of an Intel HEX image: its checksum, its type, within the flash."""
    try:
        lines = data.decode("ascii").split()
    except UnicodeDecodeError:
        raise AvrError("an Intel HEX file is ASCII text") from None
    base, ended = 0, False
    for n, line in enumerate(lines, 1):
        try:
            rec = bytes.fromhex(line[1:]) if line.startswith(":") else b""
        except ValueError:
            rec = b""
        if len(rec) < 5 or len(rec) != rec[0] + 5 or sum(rec) & 0xFF:
            raise AvrError(f"Intel HEX line {n}: not a record (':' count addr type data sum)")
        count, addr, kind, body = rec[0], rec[1] << 8 | rec[2], rec[3], rec[4:-1]
        if ended:
            raise AvrError(f"Intel HEX line {n}: a record after the end-of-file record")
        if kind == 0:
            if base + addr + count > FLASH_BYTES:
                raise AvrError(f"Intel HEX line {n}: data beyond the {FLASH_BYTES}-byte flash")
        elif kind == 1:
            ended = True
        elif kind in (2, 4) and len(body) == 2:
            base = (body[0] << 8 | body[1]) << (4 if kind == 2 else 16)
        elif kind not in (3, 5):
            raise AvrError(f"Intel HEX line {n}: record type {kind} unknown")
    if not ended:
        raise AvrError("Intel HEX without its end-of-file record (cut short?)")


class Mega2560:
    """One simulated ATmega2560 running one firmware image."""

    def __init__(
        self, elf_path: str | os.PathLike[str], frequency: int = F_CPU, fast_forward: bool = True
    ) -> None:
        """``fast_forward``: jump over the passes of a busy-wait loop whose whole state comes
        round again with nothing but the CPU acting, up to the next cycle timer (harness.c
        says when); cycle-exact, the same bytes at the same cycles as without it."""
        self.image_kind = check_image(elf_path)  # before simavr's loader sees it
        mod = load_ffi()
        self._ffi: Any = mod.ffi
        self._lib: Any = mod.lib
        err = self._ffi.new("char[]", 512)
        h = self._lib.omb_avr_new(os.fsencode(elf_path), frequency, err, 512)
        if h == self._ffi.NULL:
            raise AvrError(self._ffi.string(err).decode(errors="replace"))
        self._h = self._ffi.gc(h, self._lib.omb_avr_free)
        self.frequency = frequency
        self._pins: dict[tuple[str, int], int] = {}
        self._stopped = self._ffi.new("int *")
        self._lib.omb_avr_fast_forward(self._h, int(fast_forward))

    def close(self) -> None:
        """Free the chip now (and its gdb stub's port) rather than when it is collected; the
        target is unusable after."""
        self._ffi.release(self._h)

    # -- time ---------------------------------------------------------------------------
    @property
    def cycle(self) -> int:
        return int(self._lib.omb_avr_cycle(self._h))

    @property
    def slept_cycles(self) -> int:
        """Cycles the CPU has spent asleep (SLEEP until an interrupt) since load: simavr
        jumps over them to its next timer or UART event, so they cost almost no wall time."""
        return int(self._lib.omb_avr_slept_cycles(self._h))

    @property
    def skipped_cycles(self) -> int:
        """Cycles the fast-forward jumped over since load (busy-wait passes, not run one by
        one: the same state and timing as if they had been)."""
        return int(self._lib.omb_avr_skipped_cycles(self._h))

    @property
    def state(self) -> str:
        return CPU_STATES.get(int(self._lib.omb_avr_state(self._h)), "unknown")

    def gdb(self, port: int) -> None:
        """Start simavr's gdb stub on TCP ``port`` and hold the CPU at its reset vector until
        ``avr-gdb`` connects and continues (docs/debugging.md). While the debugger holds the
        CPU no cycle passes: a lockstep run's simulated time stops with it."""
        if not 0 < port < 65536 or self._lib.omb_avr_gdb_start(self._h, port) != 0:
            raise AvrError(f"cannot start the gdb stub on port {port} (in use, or on already)")

    def run_until(self, cycles: int) -> str:
        """Run until the cycle counter reaches ``cycles`` (a few cycles past: instructions
        are not divisible); returns the CPU state. Raises if the firmware crashed. While
        gdb holds the CPU (:meth:`gdb`) it returns "stopped" short of ``cycles`` after one
        wait for the debugger (10 ms), so that a real-time loop can see its signals."""
        state = CPU_STATES.get(int(self._lib.omb_avr_run_until(self._h, cycles)), "unknown")
        if state in ("crashed", "done"):
            raise AvrError(f"firmware stopped ({state}) at cycle {self.cycle}")
        return state

    def run_until_event(
        self,
        cycles: int,
        packet_uarts: tuple[int, ...] = (),
        byte_uarts: tuple[int, ...] = (),
        mip_uarts: tuple[int, ...] = (),
    ) -> int | None:
        """Run until the cycle counter reaches ``cycles``, or stop right after the firmware
        writes a byte that is an event: on a USART of ``packet_uarts`` the last byte of a
        Dynamixel 1.0 packet by its framing (FF FF ID LEN and LEN bytes), on one of
        ``mip_uarts`` a byte that may end a MIP packet (length + 6 bytes from a 75 65), on
        one of ``byte_uarts`` any byte. Returns the USART that stopped it, or None (the
        cycle was reached). Raises if the firmware crashed. While gdb holds the CPU it waits
        for it, letting Python's signal handlers run every 10 ms."""
        packet = sum(1 << n for n in packet_uarts)
        every = sum(1 << n for n in byte_uarts)
        mip = sum(1 << n for n in mip_uarts)
        stopped, lib, h = self._stopped, self._lib, self._h
        code = int(lib.omb_avr_run_until_event(h, cycles, packet, every, mip, stopped))
        while CPU_STATES.get(code) == "stopped" and stopped[0] < 0 and self.cycle < cycles:
            code = int(lib.omb_avr_run_until_event(h, cycles, packet, every, mip, stopped))
        state = CPU_STATES.get(code, "unknown")
        if state in ("crashed", "done"):
            raise AvrError(f"firmware stopped ({state}) at cycle {self.cycle}")
        return None if stopped[0] < 0 else int(stopped[0])

    def uart_count(self, n: int) -> int:
        """How many bytes the firmware has transmitted on USART ``n`` so far."""
        return int(self._lib.omb_avr_uart_count(self._h, n))

    def run_for(self, cycles: int) -> str:
        return self.run_until(self.cycle + cycles)

    def seconds(self, cycle: int | None = None) -> float:
        """Simulated seconds at ``cycle`` (default: now)."""
        return (self.cycle if cycle is None else cycle) / self.frequency

    # -- UARTs --------------------------------------------------------------------------
    def uart_send(self, n: int, data: bytes, at_cycle: int | None = None) -> None:
        """Bytes for USART ``n`` to receive: the first starts on the wire at ``at_cycle``
        (default: now), the rest back to back at simavr's byte time for that USART. A byte
        becomes readable one byte time after it starts (its stop bit has arrived)."""
        at = self.cycle if at_cycle is None else at_cycle
        if self._lib.omb_avr_uart_send(self._h, n, data, len(data), at) != 0:
            raise AvrError(f"cannot queue bytes for USART{n}")

    def uart_send_each(self, n: int, data: bytes, at_cycles: list[int]) -> None:
        """Bytes for USART ``n`` to receive, byte ``i`` starting on the wire at
        ``at_cycles[i]`` at the earliest (and after the previous one has arrived): a device's
        whole output in one call, as ``uart_send`` byte by byte would queue it."""
        if len(at_cycles) != len(data):
            raise ValueError(f"{len(data)} bytes but {len(at_cycles)} start cycles")
        if not data:
            return
        cycles = self._ffi.new("uint64_t[]", at_cycles)
        if self._lib.omb_avr_uart_send_each(self._h, n, data, cycles, len(data)) != 0:
            raise AvrError(f"cannot queue bytes for USART{n}")

    def uart_queued(self, n: int) -> int:
        return int(self._lib.omb_avr_uart_queued(self._h, n))

    def uart_cycles_per_byte(self, n: int) -> int:
        """simavr's byte time of USART ``n`` as the firmware configured it: 11 bit times
        for 8N1 (simavr always counts a parity bit), the real chip sends 10."""
        return int(self._lib.omb_avr_uart_cycles_per_byte(self._h, n))

    def uart_received(self, n: int, start: int = 0) -> list[tuple[int, int]]:
        """Bytes the firmware transmitted on USART ``n`` as (cycle of the UDRn write, byte)."""
        count = int(self._lib.omb_avr_uart_count(self._h, n))
        return self._copy(count - start, lambda c, v, m: self._lib.omb_avr_uart_copy(
            self._h, n, start, c, v, m))  # fmt: skip

    def uart_delivered(self, n: int, start: int = 0) -> list[tuple[int, int]]:
        """Bytes handed to USART ``n``'s receiver as (cycle simavr received it, byte): when
        they arrived at the chip, after the feed spaced them by simavr's byte time."""
        count = int(self._lib.omb_avr_uart_in_count(self._h, n))
        return self._copy(count - start, lambda c, v, m: self._lib.omb_avr_uart_in_copy(
            self._h, n, start, c, v, m))  # fmt: skip

    def uart_bytes(self, n: int) -> bytes:
        return bytes(b for _, b in self.uart_received(n))

    # -- markers, pins, memory ----------------------------------------------------------
    def markers(self, start: int = 0) -> list[tuple[int, int]]:
        """GPIOR0 writes as (cycle, value)."""
        count = int(self._lib.omb_avr_marker_count(self._h))
        return self._copy(count - start, lambda c, v, m: self._lib.omb_avr_marker_copy(
            self._h, start, c, v, m))  # fmt: skip

    def watch_pin(self, port: str, bit: int) -> None:
        """Record level changes of pin P<port><bit> (e.g. "A", 0 for PA0) from now on."""
        idx = int(self._lib.omb_avr_watch_pin(self._h, port.upper().encode(), bit))
        if idx < 0:
            raise AvrError(f"cannot watch pin P{port}{bit}")
        self._pins[(port.upper(), bit)] = idx

    def pin_changes(self, port: str, bit: int, start: int = 0) -> list[tuple[int, int]]:
        """(cycle, level) for a watched pin: its level when the watch began, then changes
        (from entry ``start``)."""
        idx = self._pins[(port.upper(), bit)]
        count = int(self._lib.omb_avr_pin_count(self._h, idx))
        lib = self._lib
        return self._copy(count - start, lambda c, v, m: lib.omb_avr_pin_copy(
            self._h, idx, start, c, v, m))  # fmt: skip

    def uart_direction_pin(self, n: int, port: str, bit: int, transmit_level: int = 1) -> None:
        """USART ``n`` is a half-duplex line behind a transceiver whose direction pin is
        P<port><bit>: bytes sent to the chip reach its receiver only while the pin is not at
        ``transmit_level`` (the receiver is off while the board drives the line). The pin is
        watched from now; what the chip transmits is for the caller to gate by its changes
        (:meth:`pin_changes`)."""
        idx = int(self._lib.omb_avr_uart_direction_pin(
            self._h, n, port.upper().encode(), bit, transmit_level))  # fmt: skip
        if idx < 0:
            raise AvrError(f"cannot gate USART{n} by pin P{port}{bit}")
        self._pins[(port.upper(), bit)] = idx

    def uart_gated_in(self, n: int) -> int:
        """Bytes the direction pin of USART ``n`` kept from its receiver so far."""
        return int(self._lib.omb_avr_uart_gated_in(self._h, n))

    def symbol(self, name: str) -> int:
        """Address of an ELF symbol (data space for RAM symbols, byte address for code)."""
        addr = int(self._lib.omb_avr_symbol(self._h, name.encode()))
        if addr < 0:
            raise KeyError(name)
        return addr

    def read_data(self, addr: int, n: int) -> bytes:
        buf = self._ffi.new("uint8_t[]", n)
        got = int(self._lib.omb_avr_read_data(self._h, addr, buf, n))
        return bytes(self._ffi.buffer(buf, got))

    def read_symbol(self, name: str, n: int) -> bytes:
        return self.read_data(self.symbol(name), n)

    def read_flash(self, addr: int, n: int) -> bytes:
        buf = self._ffi.new("uint8_t[]", n)
        got = int(self._lib.omb_avr_read_flash(self._h, addr, buf, n))
        return bytes(self._ffi.buffer(buf, got))

    def stack_high_water(self) -> int:
        """Deepest stack use so far in bytes (painted RAM between __heap_start and RAMEND)."""
        value = int(self._lib.omb_avr_stack_high_water(self._h))
        if value < 0:
            raise AvrError("the image has no __heap_start symbol (not an avr-libc ELF)")
        return value

    @property
    def ramend(self) -> int:
        return int(self._lib.omb_avr_ramend(self._h))

    # -- EEPROM (the firmware's parameters: firmware/app/params.h) -----------------------
    EEPROM_SIZE = 4096  # the ATmega2560's (datasheet, Features: 4 Kbytes EEPROM)

    def eeprom(self, addr: int = 0, n: int = EEPROM_SIZE) -> bytes:
        """n bytes of the chip's EEPROM from addr (erased: 0xFF)."""
        buf = self._ffi.new("uint8_t[]", n)
        if self._lib.omb_avr_eeprom_read(self._h, addr, buf, n) != 0:
            raise AvrError(f"EEPROM bytes {addr}..{addr + n - 1}: outside the chip's")
        return bytes(self._ffi.buffer(buf, n))

    def load_eeprom(self, data: bytes, addr: int = 0) -> None:
        """Put bytes into the EEPROM as a programmer does (not counted as the firmware's
        writes); call before the firmware reads them (at load or after a reset)."""
        if self._lib.omb_avr_eeprom_write(self._h, addr, data, len(data)) != 0:
            raise AvrError(f"EEPROM bytes {addr}..{addr + len(data) - 1}: outside the chip's")

    @property
    def eeprom_writes(self) -> int:
        """Bytes the firmware has programmed into the EEPROM since load (EEPE set in EECR)."""
        return int(self._lib.omb_avr_eeprom_writes(self._h))

    def _copy(self, count: int, fill: Any) -> list[tuple[int, int]]:
        if count <= 0:
            return []
        cycles = self._ffi.new("uint64_t[]", count)
        values = self._ffi.new("uint8_t[]", count)
        got = int(fill(cycles, values, count))
        ffi = self._ffi
        return list(zip(ffi.unpack(cycles, got), ffi.buffer(values, got)[:], strict=True))


class UartPty:
    """One USART of a :class:`Mega2560` on a pseudo-terminal (``name``), for tools that
    want a serial port (avrdude, pyserial clients). Single-threaded: call :meth:`pump`
    in a loop; it moves bytes both ways and runs the simulation, never ahead of the wall
    clock when ``realtime`` (the other end times out in wall-clock seconds), and not at
    all until the first byte arrives when ``wait_for_input``.
    """

    def __init__(self, target: Mega2560, uart: int, wait_for_input: bool = True) -> None:
        import pty
        import termios
        import tty

        self.target = target
        self.uart = uart
        self._master, self._slave = pty.openpty()
        for fd in (self._master, self._slave):
            tty.setraw(fd, termios.TCSANOW)  # TCSANOW: setraw's default flushes input
        os.set_blocking(self._master, False)
        self.name = os.ttyname(self._slave)
        self._sent = len(target.uart_received(uart))
        self._started: float | None = None if wait_for_input else time.perf_counter()
        self._base = target.cycle

    def pump(self, timeout: float = 0.002, realtime: bool = True) -> None:
        import select

        readable, _, _ = select.select([self._master], [], [], timeout)
        if readable:
            try:
                data = os.read(self._master, 4096)
            except OSError:  # the other end closed
                data = b""
            if data:
                if self._started is None:
                    self._started = time.perf_counter()
                    self._base = self.target.cycle
                self.target.uart_send(self.uart, data)
        if self._started is None:
            return
        t = self.target
        goal = t.cycle + t.frequency // 100
        if realtime:
            goal = min(goal, self._base + int((time.perf_counter() - self._started) * t.frequency))
        if goal > t.cycle:
            t.run_until(goal)
        out = t.uart_received(self.uart, self._sent)
        if out:
            os.write(self._master, bytes(b for _, b in out))
            self._sent += len(out)

    def close(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
