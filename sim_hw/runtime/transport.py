"""The device end of the serial lines: pseudo-terminals or existing serial devices, and
waiting for their bytes.

The device end of each pty is put in raw mode with ``tty.setraw(fd, termios.TCSANOW)``
(plain setraw would flush input) and the slave is kept open, so reads on the master never
give EIO when a client closes its end. A pty applies no baud timing: the links of
sim_hw/devices/wire.py stamp the bytes with their wire times.

``TtyEnd`` is an existing serial device instead (a USB-serial adapter wired to a real
board, or any tty): opened raw at the line's baud rate, with what decides a USB adapter's
latency read and, where permitted, lowered (``tune_latency``; docs/hil.md).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import select
import struct
import termios
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass

# Lockstep waits poll this long before they sleep (OMBURO_SPIN_S overrides; 0: never).
# The two processes take turns, each waiting a few hundred microseconds for the other's
# answer: on a virtual machine whose idle vCPUs halt (this one idles with haltpoll and
# guest_halt_poll_ns=0), waking a process that slept in select(), and the kernel worker
# that carries pty bytes, costs 40-60 us each time; polling keeps the vCPUs awake and a
# pty write reaches the reader in ~10 us. The poll yields the CPU between tries: with
# both processes polling on two vCPUs the pty's worker would otherwise wait for a slice.
SPIN_S = float(os.environ.get("OMBURO_SPIN_S", "0.002"))


def wait_readable(
    fds: Sequence[int], timeout: float | None, spin_s: float | None = None
) -> list[int]:
    """The fds of ``fds`` ready to read, as select() gives them; it polls (no sleep) for
    up to ``spin_s`` before it sleeps for the rest of ``timeout`` (None: no limit)."""
    spin_s = SPIN_S if spin_s is None else spin_s
    start = time.monotonic()
    while True:
        r, _, _ = select.select(fds, [], [], 0)
        if r:
            return r
        now = time.monotonic()
        if now - start >= spin_s:
            break
        os.sched_yield()  # whatever else waits for this CPU (the pty's kernel worker) runs
    left = None if timeout is None else max(0.0, timeout - (now - start))
    r, _, _ = select.select(fds, [], [], left)
    return r


@dataclass
class PtyEnd:
    """The device end of one pseudo-terminal: its master fd (non-blocking, raw), the slave
    kept open, and the slave's path for clients (``open()`` makes one)."""

    master: int
    slave: int
    path: str

    @classmethod
    def open(cls) -> PtyEnd:
        master, slave = os.openpty()
        for fd in (master, slave):
            tty.setraw(fd, termios.TCSANOW)
        os.set_blocking(master, False)
        return cls(master, slave, os.ttyname(slave))

    def close(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def read_available(self) -> bytes:
        try:
            return os.read(self.master, 65536)
        except BlockingIOError:
            return b""
        except OSError as exc:  # EIO: no slave open (cannot happen while we hold it)
            if exc.errno == errno.EIO:
                return b""
            raise

    def read_exactly(self, n: int, timeout: float) -> bytes:
        buf = bytearray()
        deadline = time.monotonic() + timeout
        while len(buf) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{self.path}: {len(buf)} of {n} announced bytes arrived")
            if wait_readable([self.master], left):
                try:
                    buf += os.read(self.master, n - len(buf))
                except BlockingIOError:
                    pass
        return bytes(buf)

    def write_all(self, data: bytes, timeout: float) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + timeout
        while view:
            try:
                k = os.write(self.master, view)
                view = view[k:]
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{self.path}: the host does not read") from None
                select.select([], [self.master], [], left)

    def write_some(self, data: bytes) -> int:
        """Write without blocking; a full pty (nobody reading) loses what it cannot take,
        and its stale input is flushed, as a line nobody listens to keeps nothing."""
        try:
            return os.write(self.master, data)
        except BlockingIOError:
            termios.tcflush(self.slave, termios.TCIFLUSH)
            return 0


# -- existing serial devices (a USB-serial adapter, or any tty) ----------------------------
# Linux's serial ioctls (include/uapi/asm-generic/ioctls.h) and the flag of
# include/uapi/linux/tty_flags.h: ASYNC_LOW_LATENCY asks the driver to push received bytes
# to the reader at once instead of from a deferred work item.
TIOCGSERIAL = 0x541E
TIOCSSERIAL = 0x541F
ASYNC_LOW_LATENCY = 1 << 13
_SERIAL_FLAGS_AT = 16  # struct serial_struct: int type, line; unsigned port; int irq, flags
_SERIAL_STRUCT_BYTES = 128  # >= sizeof(struct serial_struct) (72 on x86-64)
USB_FRAME_S = 1e-3  # full-speed USB: the host polls a bulk endpoint once a 1 ms frame


def _speed(baud: int) -> int:
    name = f"B{baud}"
    if not hasattr(termios, name):
        raise OSError(errno.EINVAL, f"{baud} baud: not a standard rate this system's termios sets")
    return int(getattr(termios, name))


@dataclass
class LatencyReport:
    """What decides a USB-serial adapter's latency, as found (and set) on one tty.

    Attributes
    ----------
    path : str
        The device.
    driver : str or None
        The kernel driver behind it (``ftdi_sio``, ``ch341``, ``cp210x``, ``cdc_acm``), from
        sysfs; None: not a USB serial device (a pty, a built-in UART).
    latency_timer_ms : int or None
        The FTDI latency timer after any change (None: the driver has none).
    latency_timer_was_ms : int or None
        Its value before.
    low_latency : bool or None
        ASYNC_LOW_LATENCY after any change (None: the device has no serial_struct: a pty).
    notes : list of str
        What was found, changed or refused, and what it costs, one sentence each.
    """

    path: str
    driver: str | None = None
    latency_timer_ms: int | None = None
    latency_timer_was_ms: int | None = None
    low_latency: bool | None = None
    notes: list[str] | None = None

    def worst_added_s(self) -> float:
        """The latency the adapter may add to one short packet, each way, as configured:
        the latency timer (FTDI) or one USB frame (others); 0 for a pty."""
        if self.driver is None:
            return 0.0
        if self.latency_timer_ms is not None:
            return max(self.latency_timer_ms * 1e-3, USB_FRAME_S)
        return USB_FRAME_S

    def as_dict(self) -> dict[str, object]:
        return {
            "path": self.path,
            "driver": self.driver,
            "latency_timer_ms": self.latency_timer_ms,
            "latency_timer_was_ms": self.latency_timer_was_ms,
            "low_latency": self.low_latency,
            "worst_added_ms": round(self.worst_added_s() * 1e3, 3),
            "notes": list(self.notes or []),
        }


def _sysfs_device(path: str, sysfs: str) -> str | None:
    """The sysfs folder of a tty's device (``/sys/class/tty/NAME/device``), if any."""
    name = os.path.basename(os.path.realpath(path))
    dev = os.path.join(sysfs, "class", "tty", name, "device")
    return dev if os.path.isdir(dev) else None


def tune_latency(fd: int, path: str, sysfs: str = "/sys", set_low: bool = True) -> LatencyReport:
    """Read, and where permitted set, what decides a serial device's latency.

    The FTDI latency timer is set to 1 ms when it is writable (root, or a udev rule); the
    ASYNC_LOW_LATENCY flag is set where the driver takes TIOCSSERIAL. Nothing here raises:
    a refusal becomes a note saying what it costs.

    Parameters
    ----------
    fd : int
        The open device.
    path : str
        Its path (for sysfs and the notes).
    sysfs : str
        Where sysfs is mounted (a test points it at a folder of its own).
    set_low : bool
        Try to lower the latency (False: only report).
    """
    rep = LatencyReport(path=path, notes=[])
    notes = rep.notes
    assert notes is not None
    dev = _sysfs_device(path, sysfs)
    if dev is not None:
        drv = os.path.join(dev, "driver")
        if os.path.islink(drv):
            rep.driver = os.path.basename(os.readlink(drv))
        timer = os.path.join(dev, "latency_timer")
        if os.path.exists(timer):
            with contextlib.suppress(OSError, ValueError):
                with open(timer) as fh:
                    rep.latency_timer_ms = rep.latency_timer_was_ms = int(fh.read().strip())
            if set_low and rep.latency_timer_ms not in (None, 1):
                try:
                    with open(timer, "w") as fh:
                        fh.write("1")
                    rep.latency_timer_ms = 1
                    notes.append(f"{path}: latency_timer {rep.latency_timer_was_ms} -> 1 ms")
                except OSError as exc:
                    notes.append(
                        f"{path}: latency_timer is {rep.latency_timer_ms} ms and cannot be set "
                        f"({exc.strerror}): a short packet may wait {rep.latency_timer_ms} ms "
                        f"each way (as root: echo 1 > {timer})"
                    )
            elif rep.latency_timer_ms is not None:
                notes.append(f"{path}: latency_timer {rep.latency_timer_ms} ms")
    buf = bytearray(_SERIAL_STRUCT_BYTES)
    try:
        fcntl.ioctl(fd, TIOCGSERIAL, buf, True)
    except OSError:
        notes.append(f"{path}: no serial driver settings (a pty?): no added latency")
        return rep
    (flags,) = struct.unpack_from("i", buf, _SERIAL_FLAGS_AT)
    rep.low_latency = bool(flags & ASYNC_LOW_LATENCY)
    if set_low and not rep.low_latency:
        struct.pack_into("i", buf, _SERIAL_FLAGS_AT, flags | ASYNC_LOW_LATENCY)
        try:
            fcntl.ioctl(fd, TIOCSSERIAL, buf)
            fcntl.ioctl(fd, TIOCGSERIAL, buf, True)
            rep.low_latency = bool(struct.unpack_from("i", buf, _SERIAL_FLAGS_AT)[0]
                                   & ASYNC_LOW_LATENCY)  # fmt: skip
        except OSError as exc:
            notes.append(f"{path}: ASYNC_LOW_LATENCY refused ({exc.strerror}): received "
                         "bytes reach the reader from a work item, ~1 ms later")  # fmt: skip
    notes.append(f"{path}: driver {rep.driver or 'unknown'}, ASYNC_LOW_LATENCY "
                 f"{'on' if rep.low_latency else 'off'}, worst added latency "
                 f"{rep.worst_added_s() * 1e3:.0f} ms each way")  # fmt: skip
    return rep


@dataclass
class TtyEnd:
    """An existing serial device as the device end of a line (same interface as PtyEnd:
    ``master`` is the device's fd, ``slave`` the same fd). Raw, non-blocking, at ``baud``;
    a real line applies its baud timing itself."""

    master: int
    slave: int
    path: str
    latency: LatencyReport

    @classmethod
    def open(cls, path: str, baud: int, sysfs: str = "/sys") -> TtyEnd:
        """Open ``path`` raw at ``baud``.

        Raises
        ------
        OSError
            The device does not exist, is not a tty or cannot be opened (the message names it).
        """
        try:
            speed = _speed(baud)
        except OSError as exc:
            raise OSError(exc.errno, f"{path}: {exc.strerror}") from None
        try:
            fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise OSError(exc.errno, f"{path}: {exc.strerror}") from None
        try:
            if not os.isatty(fd):
                raise OSError(errno.ENOTTY, f"{path}: not a serial device (a tty)")
            tty.setraw(fd, termios.TCSANOW)
            attrs = termios.tcgetattr(fd)
            attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
            termios.tcflush(fd, termios.TCIOFLUSH)
            latency = tune_latency(fd, path, sysfs)
        except OSError:
            os.close(fd)
            raise
        return cls(fd, fd, path, latency)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.master)

    read_available = PtyEnd.read_available
    read_exactly = PtyEnd.read_exactly
    write_all = PtyEnd.write_all

    def write_some(self, data: bytes) -> int:
        """Write without blocking; what the driver cannot take now is lost (a full output
        buffer on a line that sends at its baud rate: the host asked for more than fits)."""
        try:
            return os.write(self.master, data)
        except BlockingIOError:
            return 0
