"""A serial link in simulated time: baud pacing, arrival stamps, seeded byte faults.

A byte takes 10 bit times on the wire (8N1: start, 8 data, stop). Times are the moment a
byte has fully arrived (its stop bit ended). Output bytes queue behind each other: a packet
handed over at time t starts at max(t, end of the previous byte) and its k-th byte
(k = 0, 1, ..) ends at start + (k + 1) * 10 / baud.

Faults (``ByteFaults``) act on one direction of one link, each from its own seeded numpy
Generator: a byte is corrupted (one random bit flipped), dropped, preceded by an inserted
random byte, or delayed (a gap of ``delay_s`` before it; later bytes keep their order, as
on a real line) at the given per-byte rates. sim_hw/csrc/link.c applies them, each byte
taking six uniforms of its direction's generator (``FaultInjector``) whatever happens to
it, so the damage does not depend on how the bytes are sliced.

The line holds a bounded number of bytes on their way (``RX_LINE_CAPACITY``): a host that
writes faster than the baud carries fills it, and what does not fit is lost and counted
(``Link.rx_overruns``), as on a UART that overruns.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .._plant import ffi, lib

BITS_PER_BYTE = 10  # 8N1
# Host bytes the line holds on their way to the device: written, not yet arrived at wire
# speed. A pty takes whatever is written at once, so a host writing faster than the baud
# (a megabyte of garbage) would otherwise queue seconds of input, all heard in turn, and
# the device would answer nothing meanwhile. On real hardware the bytes wait in the host's
# driver until the line takes them; the device side drains at wire speed and never
# overruns here (its receiver is not modelled as slower than the line). ASSUMPTION: one
# page, 4096 bytes, the transmit buffer of Linux's serial core (UART_XMIT_SIZE) and of
# its usb-serial drivers; plausible range 256 B (a bare UART's FIFO plus a small ring) to
# 64 KiB (a pty). A real port would make the writer wait; a pty cannot, so what does not
# fit is dropped and counted as an overrun. At 1 Mbps 4096 bytes are 41 ms of wire time,
# at 115200 baud 0.36 s.
RX_LINE_CAPACITY = 4096
# The C queues' first sizes (bytes); they grow as needed (Link.make_in_room, make_out_room)
_IN_START = 8192
OUT_START = 65536


def byte_time(baud: float) -> float:
    """Seconds one 8N1 byte occupies the wire."""
    return BITS_PER_BYTE / baud


@dataclass(frozen=True)
class ByteFaults:
    """Per-byte fault rates (probabilities in [0, 1]) of one direction of a link."""

    corrupt: float = 0.0
    drop: float = 0.0
    insert: float = 0.0
    delay: float = 0.0
    delay_s: float = 0.002

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ValueError(f"fault {f.name}: must be a finite number >= 0, got {v!r}")
            if f.name != "delay_s" and v > 1:
                raise ValueError(f"fault {f.name}: a rate is at most 1, got {v}")

    @functools.cached_property
    def active(self) -> bool:  # (frozen: worked out once; Link.receive asks every chunk)
        return any((self.corrupt, self.drop, self.insert, self.delay))

    @classmethod
    def parse(cls, text: str) -> ByteFaults:
        """``corrupt=0.01,drop=0.001,insert=0,delay=0.01,delay_s=0.002`` (any subset)."""
        values: dict[str, float] = {}
        known = {f.name for f in fields(cls)}
        for item in filter(None, (s.strip() for s in text.split(","))):
            name, sep, value = item.partition("=")
            if not sep or name.strip() not in known:
                raise ValueError(f"fault {item!r}: expected one of {sorted(known)} as NAME=VALUE")
            try:
                values[name.strip()] = float(value)
            except ValueError:
                raise ValueError(f"fault {name}: {value!r} is not a number") from None
        return cls(**values)


FAULT_KINDS = ("corrupt", "drop", "insert", "delay")  # link_faults_t.counts' order
# Uniforms drawn at a time for a direction's faults (each byte takes LINK_FAULT_DRAWS of
# them): the same numbers however they are batched, as a numpy Generator's draws are.
FAULT_BLOCK_BYTES = 1 << 16


class FaultInjector:
    """One direction's byte faults: their rates and counts in the C link (link_faults_t,
    sim_hw/csrc/link.c applies them), the uniforms drawn here in blocks from ``rng``."""

    def __init__(self, faults: ByteFaults, rng: np.random.Generator, c: Any) -> None:
        self.faults = faults
        self.rng = rng
        self.c = c
        c.active = int(faults.active)
        c.corrupt, c.drop, c.insert = faults.corrupt, faults.drop, faults.insert
        c.delay, c.delay_s = faults.delay, faults.delay_s
        self._u = np.empty(0)

    @property
    def counts(self) -> dict[str, int]:
        """What the faults did so far: bytes corrupted, dropped, inserted, delayed."""
        return dict(zip(FAULT_KINDS, self.c.counts, strict=True))

    def make_room(self, n: int) -> None:
        """Uniforms for n more bytes in the C's block (the unused ones kept first)."""
        c = self.c
        if lib.link_faults_room(c, n):
            return
        need = lib.LINK_FAULT_DRAWS * max(n, FAULT_BLOCK_BYTES)
        left = self._u[c.u_at : c.u_len]
        self._u = np.concatenate((left, self.rng.random(need)))
        c.u, c.u_len, c.u_at = ffi.from_buffer("double[]", self._u), len(self._u), 0


def _room(q: Any, n: int) -> tuple[Any, Any] | None:
    """Room for n more entries behind a C queue's (link_queue_t) tail: its live entries moved
    to the start, or to arrays twice as large; the new arrays (kept alive by the caller),
    or None if the old ones still serve."""
    if q.tail + n <= q.cap:
        return None
    live = q.tail - q.head
    if live + n <= q.cap:
        lib.link_compact(ffi.addressof(q), ffi.NULL, ffi.NULL, 0)
        return None
    cap = max(2 * q.cap, 2 * (live + n))
    arrays = (ffi.new("double[]", cap), ffi.new("unsigned char[]", cap))
    lib.link_compact(ffi.addressof(q), arrays[0], arrays[1], cap)
    return arrays


class Link:
    """One serial link between a host and a device, in simulated time (seconds).

    ``receive`` stamps the host's bytes (device input); ``send`` schedules device output;
    ``take_output(t)`` hands over the output bytes that have fully arrived by ``t``.

    The queues live in C (``link_t``, sim_hw/csrc/link.c) so that the engine's C loop
    (sim_hw/csrc/engine.c) works on them directly; this class is their Python view. The
    faults are the C's too; their uniforms are drawn here (``FaultInjector``).
    """

    def __init__(
        self,
        name: str,
        baud: float,
        rx_faults: ByteFaults | None = None,
        tx_faults: ByteFaults | None = None,
        rng: np.random.Generator | None = None,
        rx_capacity: int = RX_LINE_CAPACITY,
    ) -> None:
        if not (math.isfinite(baud) and baud > 0):
            raise ValueError(f"{name} baud: must be > 0, got {baud}")
        if rx_capacity < 1:
            raise ValueError(f"{name} rx_capacity: at least one byte, got {rx_capacity}")
        self.name = name
        self.rx_capacity = rx_capacity
        rng = rng if rng is not None else np.random.default_rng(0)
        rx_rng, tx_rng = rng.spawn(2)
        self.c = c = ffi.new("link_t *")
        self.rx_faults = FaultInjector(
            rx_faults or ByteFaults(), rx_rng, ffi.addressof(c, "rx_faults")
        )
        self.tx_faults = FaultInjector(
            tx_faults or ByteFaults(), tx_rng, ffi.addressof(c, "tx_faults")
        )
        c.rx_capacity = rx_capacity
        c.in_end = -math.inf
        self._in_arrays = (ffi.new("double[]", _IN_START), ffi.new("unsigned char[]", _IN_START))
        c.rx.t, c.rx.b = self._in_arrays
        c.rx.cap = _IN_START
        self._out_arrays = (
            ffi.new("double[]", OUT_START), ffi.new("unsigned char[]", OUT_START)
        )  # fmt: skip
        c.tx.t, c.tx.b = self._out_arrays
        c.tx.cap = OUT_START
        self.baud = float(baud)

    # the link's figures, held in the C struct
    @property
    def baud(self) -> float:
        return self.c.baud

    @baud.setter
    def baud(self, value: float) -> None:
        self.c.baud = value
        self.c.byte_time = byte_time(value)

    @property
    def byte_time(self) -> float:
        return self.c.byte_time

    @property
    def tx_free(self) -> float:
        """When the device's transmitter is free again."""
        return self.c.tx_free

    @tx_free.setter
    def tx_free(self, value: float) -> None:
        self.c.tx_free = value

    @property
    def bytes_in(self) -> int:
        return self.c.bytes_in

    @property
    def bytes_out(self) -> int:
        return self.c.bytes_out

    @property
    def rx_overruns(self) -> int:
        """Host bytes lost because the line was full."""
        return self.c.rx_overruns

    # -- room in the C arrays (grown here: the C never allocates)
    def make_in_room(self, n: int) -> None:
        """Room for n more host bytes behind the input queue's tail."""
        if (arrays := _room(self.c.rx, n)) is not None:
            self._in_arrays = arrays

    def make_out_room(self, n: int) -> None:
        """Room for n more output bytes (and their faults) behind the output queue's tail."""
        if (arrays := _room(self.c.tx, lib.link_room_needed(n))) is not None:
            self._out_arrays = arrays
        self.tx_faults.make_room(n)

    # -- host -> device
    def receive(self, data: bytes, start: float | None = None, end: float | None = None) -> None:
        """Stamp host bytes: a chunk whose first byte started at ``start`` (each byte then
        takes its wire time after the previous one), or whose last byte arrived at ``end``
        (the earlier bytes one byte time apart before it). Never earlier than the last
        byte already received.

        Bytes that arrive later than the chunk would have ended on an idle line wait for
        the line; at most ``rx_capacity`` of them wait at once, the rest of the chunk is
        lost (``rx_overruns``), so a host that floods the line is heard again within
        ``rx_capacity`` byte times."""
        if not data:
            return
        if start is None and end is None:
            raise ValueError("receive needs start or end")
        n = len(data)
        self.make_in_room(lib.link_room_needed(n))
        self.rx_faults.make_room(n)
        lib.link_receive(self.c, bytes(data), n, math.nan if start is None else start,
                         math.nan if end is None else end)  # fmt: skip

    def next_input_time(self) -> float:
        return lib.link_next_input_time(self.c)

    @property
    def last_input_time(self) -> float:
        """Arrival time of the last host byte received so far (-inf: none yet)."""
        return self.c.in_end

    def pop_input(self, until: float) -> tuple[float, int] | None:
        c = self.c
        h = c.rx.head
        if h < c.rx.tail and c.rx.t[h] <= until:
            c.rx.head = h + 1
            return c.rx.t[h], c.rx.b[h]
        return None

    def peek_input(self, n: int) -> list[tuple[float, int]]:
        """The next n (or fewer) received bytes, (arrival time, byte), left in place."""
        c = self.c
        h = c.rx.head
        m = min(n, c.rx.tail - h)
        if m <= 0:
            return []
        return list(zip(ffi.unpack(c.rx.t + h, m), ffi.unpack(c.rx.b + h, m), strict=True))

    def drop_input(self, n: int) -> None:
        c = self.c
        if n > c.rx.tail - c.rx.head:
            raise IndexError("drop_input: fewer bytes queued")
        c.rx.head += n

    # -- device -> host
    def send(self, data: bytes, earliest: float) -> float:
        """Queue ``data`` to start no earlier than ``earliest``; returns its end time."""
        self.make_out_room(len(data))
        # the transmitter is busy for the bytes it meant to send (drops are line losses)
        return lib.link_send(self.c, bytes(data), len(data), earliest)

    def backlog(self, now: float) -> float:
        """Seconds of output still to go out after ``now``."""
        return max(0.0, self.c.tx_free - now)

    def next_output_time(self) -> float:
        return lib.link_next_output_time(self.c)

    def burst_end(self) -> float:
        """Arrival time of the last byte of the run of output that starts with the next
        byte and goes on back to back (each byte ends within 1.5 byte times of the one
        before: the line idles less than half a byte between them)."""
        return lib.link_burst_end(self.c)

    def take_output(self, until: float) -> tuple[bytes, list[float]]:
        """The output bytes that have fully arrived by ``until``, and their arrival times."""
        c = self.c
        n = lib.link_arrived(c, until)
        if not n:
            return b"", []
        h = c.tx.head
        data, arrived = bytes(ffi.buffer(c.tx.b + h, n)), ffi.unpack(c.tx.t + h, n)
        lib.link_consume(c, n)
        return data, arrived
