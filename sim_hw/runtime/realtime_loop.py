"""The real-time clock of the device process: the engine follows time.monotonic().

A loop reads what the host wrote (each chunk stamped with its last byte arriving at the
read time), calls ``advance_to(now)`` and writes the bytes whose wire time has come.
"""

from __future__ import annotations

import gc
import os
import select
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from omburo.protocol import dynamixel as dxl
from omburo.protocol import mip

from .transport import PtyEnd

if TYPE_CHECKING:
    from .device_process import DeviceProcess

MAX_PENDING = 1 << 16  # bytes kept for a host that does not read (then dropped)
REALTIME_MAX_SLEEP_S = 0.005  # the real-time loop looks at least this often
PROBE_RESEND_S = 0.1  # a probe's request unanswered this long is sent again
PROBE_GIVE_UP_S = 10.0  # then the ports are announced anyway, with a note (faults, a mute)


class FirstAnswers:
    """Asks each device once, on the client ends of its ptys (the slaves the process holds,
    sim_hw/runtime/transport.py): a PING to each servo in turn (one at a time: the bus is half
    duplex) and a MIP ping to the IMU. ``poll`` is True once every one answered, so that the
    ports are announced only when a client's first request will be answered (the first
    answer came 0.1-0.4 s after start-up, and DynamixelSDK waits 34 ms for a status).
    """

    def __init__(self, proc: DeviceProcess) -> None:
        assert isinstance(proc.dxl, PtyEnd) and isinstance(proc.imu, PtyEnd)
        self.fds = {"dxl": proc.dxl.slave, "imu": proc.imu.slave}
        for fd in self.fds.values():
            os.set_blocking(fd, False)
        self.servos = list(proc.engine.config.ids)  # still to answer, in order
        self.imu = True  # still to answer
        self.decoders = (dxl.StreamDecoder("status"), mip.StreamDecoder())
        self.sent = {"dxl": -1.0, "imu": -1.0}
        self.start = time.monotonic()

    def _read(self, fd: int) -> bytes:
        try:
            return os.read(fd, 4096)
        except (BlockingIOError, OSError):
            return b""

    def poll(self) -> bool:
        """Send what is due, read what came; True once every device answered."""
        now = time.monotonic()
        if self.servos and now - self.sent["dxl"] >= PROBE_RESEND_S:
            os.write(self.fds["dxl"], dxl.ping(self.servos[0]))
            self.sent["dxl"] = now
        if self.imu and now - self.sent["imu"] >= PROBE_RESEND_S:
            os.write(self.fds["imu"], mip.ping())
            self.sent["imu"] = now
        for status in self.decoders[0].feed(self._read(self.fds["dxl"])):
            if self.servos and status.id == self.servos[0]:
                self.servos.pop(0)
                self.sent["dxl"] = -1.0  # the next servo at once
        for packet in self.decoders[1].feed(self._read(self.fds["imu"])):
            self.imu = self.imu and packet.descriptor_set != 0x01  # the base command set's ACK
        return not (self.servos or self.imu)

    def gave_up(self) -> bool:
        return time.monotonic() - self.start > PROBE_GIVE_UP_S

    def close(self) -> None:
        """Leave the client ends as they were: blocking, nothing of the probe's unread."""
        for fd in self.fds.values():
            while self._read(fd):
                pass
            os.set_blocking(fd, True)


def run_realtime(proc: DeviceProcess, ready: Callable[[str | None], None] | None = None) -> None:
    """Run the devices of ``proc`` in real time until ``proc.stop()``.

    Parameters
    ----------
    proc : DeviceProcess
        The engine and its ptys.
    ready : callable, optional
        Called once, when every device has answered a first request (``FirstAnswers``; at
        once for an existing tty, whose other end is not ours to ask), with None, or with a
        note when they had not after ``PROBE_GIVE_UP_S``.
    """
    probe = None
    if ready is not None:
        if isinstance(proc.dxl, PtyEnd) and isinstance(proc.imu, PtyEnd):
            probe = FirstAnswers(proc)
        else:
            ready(None)
    eng = proc.engine
    # what exists now (modules, the engine) is never garbage: collections then only
    # look at what the loop makes, a few objects, so they stay short
    gc.collect()
    gc.freeze()
    t0 = time.monotonic()
    pending = {"dxl": bytearray(), "imu": bytearray()}
    ends = {"dxl": proc.dxl, "imu": proc.imu}
    while True:
        now = time.monotonic() - t0
        # sleep until a burst of output has fully arrived (then it goes out at once,
        # not a wake-up per byte), the next packet can begin, or a host byte comes
        wait = max(0.0, min(eng.next_release_time(), now + REALTIME_MAX_SLEEP_S) - now)
        want_w = [ends[k].master for k in ends if pending[k]]
        r, _, _ = select.select([proc.dxl.master, proc.imu.master, proc.stop_fd], want_w, [], wait)
        if proc.stop_fd in r:
            return
        now = time.monotonic() - t0
        proc.reset_if_requested()
        if proc.dxl.master in r:
            data = proc.dxl.read_available()
            proc.trace_bytes(now, "dxl <-", data)
            eng.feed_dxl(data, end=now)
        if proc.imu.master in r:
            data = proc.imu.read_available()
            proc.trace_bytes(now, "imu <-", data)
            eng.feed_imu(data, end=now)
        eng.advance_to(max(now, eng.t))
        proc.log_state(now + t0)
        proc.check_fall()
        for k, take in (("dxl", eng.take_dxl), ("imu", eng.take_imu)):
            data = take()
            pending[k] += data
            if k == "dxl":
                proc.trace_bytes(now, "dxl ->", data)
        if probe is not None and ready is not None:
            answered = probe.poll()
            if answered or probe.gave_up():
                probe.close()
                probe = None
                ready(None if answered else f"the devices had not all answered a first request "
                      f"after {PROBE_GIVE_UP_S:g} s (a fault from power-on?)")  # fmt: skip
        for k, end in ends.items():
            buf = pending[k]
            if buf:
                n = end.write_some(bytes(buf))
                if n == 0:  # nobody reads: the bytes are lost on the line
                    proc.dropped[k] += len(buf)
                    buf.clear()
                else:
                    del buf[:n]
            if len(buf) > MAX_PENDING:
                proc.dropped[k] += len(buf) - MAX_PENDING
                del buf[: len(buf) - MAX_PENDING]
