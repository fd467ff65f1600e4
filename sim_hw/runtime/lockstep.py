"""The lockstep control protocol, server side: time moves only when a client says so.

The client (sim_hw/runtime/client.py, LockstepClient) talks over a Unix socket, printed as
"control" in the device process's JSON line. One JSON object per line each way:

    -> {"op": "advance", "t": T, "dxl": N or [[t_start, n], ..], "imu": ..., "times": false}
    <- {"ok": true, "t": T, "dxl": n_written, "imu": n_written, "state": {...}}

The sim first reads exactly the announced bytes from each pty (pty writes reach the other
side asynchronously: the counts make it deterministic), stamps them (a chunk [t_start, n]:
its first byte starts at t_start, the rest follow at wire speed; a bare N: the bytes
started at the previous command's time), advances to T, answers with the counts of output
bytes that have fully arrived by T and then writes them (with "times": true, also
"dxl_times" / "imu_times", each byte's arrival time). The answer's "quiet" is the earliest
time output can arrive if the host sends nothing more; a request with "state_at": T0 first
gets to T0 (no output may come before it) and answers the state there too
(docs/sim-hw.md). Other ops: {"op": "state"}, {"op": "fault", "kind": K, "id": ID, "t": T},
{"op": "reset"} (the robot upright where it lies, Engine.reset_upright), {"op": "stop"},
and {"op": "binary"}: from its answer on, an advance may come as a packed frame (b"A" +
ADVANCE, answered b"A" + REPLY + snapshots, or b"E" + length + message) and JSON lines
carry a b"J" in front; LockstepClient(path, binary=True) speaks it. Bad requests get
{"ok": false, "error": ...} and change nothing; requests are bounded (MAX_* below).

What each request does to the devices is ``LockstepCore``'s (bytes in, bytes out, no ptys):
the server here wraps it with the ptys and the socket, and the host target's in-process
lockstep (host/targets/fil.py, ``--link inproc``) calls it directly, so both give the same
run.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import socket
import stat
import struct
import sys
import tempfile
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

from ..devices.engine import DeviceFault, Engine
from .device_process import DeviceProcess, Devices
from .transport import wait_readable

LOCKSTEP_READ_TIMEOUT_S = 5.0  # for the announced bytes of a request to reach the pty
# Bounds on a request, so that every request is answered within about a second and a
# client cannot make the process hold gigabytes: a JSON line of at most 64 KiB (the
# longest a client sends is a fault or an advance with a few chunks, under 1 KiB), at most
# 60 s of simulated time per advance (about 0.6 s of CPU here with the IMU streaming, and
# its output queued meanwhile), at most 65536 announced bytes per link and request (the
# runner announces one packet, tens of bytes; more than the line holds is lost anyway,
# sim_hw/devices/wire.py RX_LINE_CAPACITY).
MAX_REQUEST_BYTES = 1 << 16
MAX_ADVANCE_S = 60.0
MAX_ANNOUNCED_BYTES = 1 << 16
# What a bad request raises on its way through _request: answered as an error reply
REQUEST_ERRORS = (ValueError, TypeError, KeyError, IndexError, AttributeError,
                  OverflowError, TimeoutError)  # fmt: skip

# Binary frames on the control socket, after {"op": "binary"} (docs/sim-hw.md): the
# lockstep runner's advances, two a period, without formatting and parsing JSON.
BINARY_ADVANCE, BINARY_JSON, BINARY_ERROR = b"A"[0], b"J"[0], b"E"[0]
# t, state_at (NaN: none), dxl chunk start and count, imu chunk start and count, flags
ADVANCE = struct.Struct("<dddIdIB")
ADVANCE_UNTIL_OUTPUT, ADVANCE_STATE_AT_T = 1, 2
REPLY = struct.Struct("<dIIdB")  # t, dxl count, imu count, quiet (NaN: none), flags
REPLY_STATE_AT, REPLY_STATE, REPLY_STOPPED = 1, 2, 4  # the snapshots follow in this order
SNAPSHOT = struct.Struct("<11d3?")  # Snapshot's fields: t, state (8), wheel_xy (2), 3 flags
U16 = struct.Struct("<H")
NOW = object()  # LockstepCore.fault's time when none is given: the present time


def check_control_path(path: str) -> None:
    """Refuse a control socket path that would destroy something or cannot work.

    Parameters
    ----------
    path : str
        The path ``--control`` names.

    Raises
    ------
    ValueError
        The path exists and is not a socket, a process listens on it, its folder does not
        exist, or it is longer than a Unix socket address allows. A socket left by a
        process that ended is fine (it is replaced).
    """
    if len(os.fsencode(path)) > 107:  # sun_path holds 108 bytes with the final NUL
        raise ValueError(f"--control {path}: longer than a Unix socket path may be (107 bytes)")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ValueError(f"--control {path}: folder {folder} does not exist")
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise ValueError(f"--control {path}: exists and is not a socket (left untouched)")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(path)
    except OSError:  # refused: nobody listens, a stale socket
        return
    finally:
        probe.close()
    raise ValueError(f"--control {path}: another process listens on it")


class Snapshot(NamedTuple):
    """The plant's state at one instant, as a lockstep answer carries it (SNAPSHOT's
    fields in this order: a binary answer packs and unpacks them as they stand).

    Attributes
    ----------
    t : float
        Simulated time (s).
    theta1, theta2, phi1, phi2 : float
        The generalized coordinates q (rad; sim_hw/plant/dynamics.py: pitch, roll, the wheel's and
        the rollers' angles).
    theta1_dot, theta2_dot, phi1_dot, phi2_dot : float
        Their rates (rad/s).
    wheel_x, wheel_y : float
        Where the wheel stands on the ground (m; Plant.wheel_xy: rolled plus slid).
    fallen : bool
        The body lies on the ground.
    lifted_off, slipped : bool
        What the last grid step saw at the contact.
    """

    t: float
    theta1: float
    theta2: float
    phi1: float
    phi2: float
    theta1_dot: float
    theta2_dot: float
    phi1_dot: float
    phi2_dot: float
    wheel_x: float
    wheel_y: float
    fallen: bool
    lifted_off: bool
    slipped: bool

    @property
    def state(self) -> list[float]:
        """The 8 numbers of the plant's state, q then its rates (Engine.state's order)."""
        return list(self[1:9])

    @property
    def wheel_xy(self) -> list[float]:
        """(wheel_x, wheel_y) (m)."""
        return [self.wheel_x, self.wheel_y]

    @classmethod
    def of(cls, snap: dict[str, Any]) -> Snapshot:
        """The snapshot within Engine.snapshot's dictionary (a "state" answer's)."""
        return cls(snap["t"], *snap["state"], *snap["wheel_xy"], snap["fallen"],
                   snap["lifted_off"], snap["slipped"])  # fmt: skip

    def as_dict(self) -> dict[str, Any]:
        """The JSON answer's form of these fields (Engine.snapshot's keys)."""
        return {
            "t": self.t,
            "state": self.state,
            "wheel_xy": self.wheel_xy,
            "fallen": self.fallen,
            "lifted_off": self.lifted_off,
            "slipped": self.slipped,
        }


def brief_snapshot(eng: Engine) -> Snapshot:
    """Engine.snapshot's t, state, wheel_xy, fallen, lifted_off and slipped as a
    ``Snapshot`` (a binary answer's, the in-process runner's): the same numbers, without
    the dictionary."""
    c = eng.contact
    s = eng.state.tolist()
    lifted, slipped = (bool(c.lifted_off), bool(c.slipped)) if c else (False, False)
    return Snapshot(eng.t, *s, *eng.plant.wheel_xy(s), eng.fallen, lifted, slipped)


class Advance(NamedTuple):
    """What an advance gives back (``LockstepCore.advance``).

    Attributes
    ----------
    t : float
        The time reached (s): the request's, or earlier with ADVANCE_UNTIL_OUTPUT.
    dxl, imu : bytes
        The output that has fully arrived by ``t`` on each link (taken off the link).
    dxl_times, imu_times : list of float
        Each of those bytes' arrival time (s).
    quiet : float
        The earliest time output can arrive if the host sends nothing more (NaN when the
        advance stopped at ``state_at``).
    state_at, state : Snapshot, dict, bytes or None
        The snapshot at ``state_at`` and at ``t`` (the snapshot function's), when taken.
    stopped : bool
        The robot had fallen at ``state_at``: nothing more happened.
    """

    t: float
    dxl: bytes
    imu: bytes
    dxl_times: list[float]
    imu_times: list[float]
    quiet: float
    state_at: Any
    state: Any
    stopped: bool


class LockstepCore:
    """What a lockstep request does to the devices, bytes in and bytes out: the one
    definition of an advance (state_at, until output, the snapshot, quiet, a fall) and of
    the other requests (state, fault, reset), whoever carries the bytes. The socket server
    (``LockstepServer``) reads the announced bytes from its ptys, calls this and writes the
    output back; a runner in its own process (host/targets/fil.py, ``--link inproc``) calls
    it directly with the bytes its firmware wrote.

    Parameters
    ----------
    devices : Devices
        The engine and its fall and reset bookkeeping (sim_hw/runtime/device_process.py).
    """

    def __init__(self, devices: Devices) -> None:
        self.devices = devices
        self.engine = devices.engine

    def check_advance(self, t: float, t_at: float = math.nan) -> None:
        """Refuse an advance to ``t`` (with ``state_at`` ``t_at``, NaN: none) before
        anything happens.

        Raises
        ------
        ValueError
            ``t`` not finite, before the present time or more than MAX_ADVANCE_S past it;
            ``t_at`` outside [now, t].
        """
        eng = self.engine
        if not (math.isfinite(t) and t >= eng.t):
            raise ValueError(f"t = {t}: must be >= the present time {eng.t}")
        if t - eng.t > MAX_ADVANCE_S:
            raise ValueError(f"t = {t}: at most {MAX_ADVANCE_S} s past the present time "
                             f"{eng.t} in one advance")  # fmt: skip
        if not (math.isnan(t_at) or eng.t <= t_at <= t):
            raise ValueError(f"state_at = {t_at}: must be in [{eng.t}, {t}]")

    def advance(
        self,
        t: float,
        t_at: float = math.nan,
        dxl: Sequence[tuple[float | None, bytes]] = (),
        imu: Sequence[tuple[float | None, bytes]] = (),
        flags: int = 0,
        snapshot: Callable[[Engine], Any] = brief_snapshot,
    ) -> Advance:
        """Feed the host's bytes, move time, take the output.

        Parameters
        ----------
        t : float
            Where to go (s).
        t_at : float
            NaN, or ``state_at``: the host ran its firmware at that time without asking
            first (an earlier answer's ``quiet`` said no output comes before it); get
            there first, as an advance until output to it would, and give the state there.
        dxl, imu : sequence of (float or None, bytes)
            The host's bytes of each link, in chunks: the first byte starts at the chunk's
            time, the rest follow at wire speed (None: at the present time, after
            ``state_at``).
        flags : int
            ADVANCE_UNTIL_OUTPUT: stop early, at the end of the first burst of device output
            (Engine.advance_until_output); ADVANCE_STATE_AT_T: the snapshot at ``t`` only
            when the advance reached ``t`` (a client that stops early for output does not
            need it then).
        snapshot : callable
            The snapshot taken (``brief_snapshot``, ``Engine.snapshot``, a packer).

        Returns
        -------
        Advance

        Raises
        ------
        ValueError
            ``check_advance``'s refusals; device output arrives before ``state_at``.
        """
        dev, eng = self.devices, self.engine
        dev.reset_if_requested()
        self.check_advance(t, t_at)
        got_at = None
        if t_at == t_at:  # not NaN
            if eng.advance_until_output(t_at) != t_at or eng.quiet_until() <= t_at:
                raise ValueError(f"state_at = {t_at}: device output arrives before it")
            got_at = snapshot(eng)
            if eng.fallen:  # the client stops there: nothing more happens
                dev.check_fall()
                return Advance(t_at, b"", b"", [], [], math.nan, got_at, None, True)
        for chunks, feed in ((dxl, eng.feed_dxl), (imu, eng.feed_imu)):
            for start, data in chunks:
                if data:
                    feed(data, start=eng.t if start is None else start)
        t_req = t
        if flags & ADVANCE_UNTIL_OUTPUT:
            t = eng.advance_until_output(t)
        else:
            eng.advance_to(t)
        out_dxl, times_dxl = eng.dxl_link.take_output(t)
        out_imu, times_imu = eng.imu_link.take_output(t)
        got = snapshot(eng) if not flags & ADVANCE_STATE_AT_T or t == t_req else None
        quiet = eng.quiet_until()
        dev.check_fall()
        return Advance(t, out_dxl, out_imu, times_dxl, times_imu, quiet, got_at, got, False)

    def state(self) -> dict[str, Any]:
        """The "state" request's answer: the time, Engine.snapshot and the devices' counts."""
        self.devices.reset_if_requested()
        eng = self.engine
        return {"ok": True, "t": eng.t, "state": eng.snapshot(), **self.stats()}

    def fault(self, kind: Any, sid: Any = None, t: Any = NOW) -> None:
        """Inject a device fault (Engine.inject) at ``t`` (``NOW``: the present time).

        Raises
        ------
        TypeError, ValueError
            A kind that is not a string, an ID that is not an integer, no servo with that
            ID, a time that is not a number, an unknown kind (DeviceFault).
        """
        eng = self.engine
        self.devices.reset_if_requested()
        if not isinstance(kind, str) or not (sid is None or type(sid) is int):
            raise TypeError(f"fault: kind is a string and id an integer, got {kind!r}, {sid!r}")
        fault = DeviceFault(_number(eng.t if t is NOW else t, "t"), kind, sid)  # type: ignore[arg-type]
        if sid is not None and sid not in eng.config.ids:
            raise ValueError(f"fault {kind}: no servo with ID {sid} (IDs {list(eng.config.ids)})")
        eng.inject(fault)

    def reset(self) -> dict[str, Any]:
        """The robot upright where it lies, at rest (Engine.reset_upright)."""
        self.devices.reset()
        eng = self.engine
        return {"ok": True, "t": eng.t, "state": eng.snapshot()}

    def stats(self) -> dict[str, Any]:
        """The devices' counts: the bus's and the IMU's, the byte faults per link and
        direction, when the fall was seen, host bytes lost to a full line, output nobody
        read."""
        eng = self.engine
        return {
            "dxl_bus": eng.bus.stats.as_dict(),
            "imu_stats": vars(eng.imu.stats),
            "faults": {
                "dxl_rx": eng.dxl_link.rx_faults.counts,
                "dxl_tx": eng.dxl_link.tx_faults.counts,
                "imu_rx": eng.imu_link.rx_faults.counts,
                "imu_tx": eng.imu_link.tx_faults.counts,
            },
            "fell_at": self.devices.fell_at,  # when the fall was seen (None: standing)
            # host bytes lost because the line was full (sim_hw/devices/wire.py)
            "overruns": {"dxl_rx": eng.dxl_link.rx_overruns, "imu_rx": eng.imu_link.rx_overruns},
            "dropped": dict(self.devices.dropped),  # output nobody read (its pty full)
        }


class LockstepServer:
    """The control socket of a ``--lockstep`` device process.

    Parameters
    ----------
    proc : DeviceProcess
        The engine and its ptys.
    control : str or None
        The socket's path (None: ``omburo-simhw-PID.sock`` in the temporary directory).
    """

    def __init__(self, proc: DeviceProcess, control: str | None = None) -> None:
        self.proc = proc
        self.engine = proc.engine
        self.core = LockstepCore(proc)  # what each request does (the same in-process)
        self.dxl, self.imu = proc.dxl, proc.imu
        self.path = control or os.path.join(
            tempfile.gettempdir(), f"omburo-simhw-{os.getpid()}.sock"
        )
        check_control_path(self.path)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)  # a socket nobody listens on (check_control_path)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.bind(self.path)
        self._sock.listen(1)
        proc.control_path, proc.mode = self.path, "lockstep"
        self._stop_r = proc.stop_fd
        self._unwritten: list[tuple[Any, bytes]] = []  # output not yet on its pty

    def close(self) -> None:
        """Close the socket and remove its file."""
        self._sock.close()
        with contextlib.suppress(OSError):
            os.unlink(self.path)

    def run(self) -> None:
        """Serve clients one after the other until "stop", SIGINT or SIGTERM."""
        while True:
            r, _, _ = select.select([self._sock, self._stop_r], [], [])
            if self._stop_r in r:
                return
            conn, _ = self._sock.accept()
            with conn:
                if self._serve_client(conn):
                    return

    def _serve_client(self, conn: socket.socket) -> bool:
        """Answer one client's requests; True when told to stop. A client that hangs up
        (or sends a request longer than MAX_REQUEST_BYTES) is left, and the next one
        served: the simulation keeps its state."""
        try:
            return self._requests(conn)
        except (BrokenPipeError, ConnectionResetError):
            self._unwritten.clear()
            print("sim-hw: the control client hung up", file=sys.stderr, flush=True)
            return False

    def _requests(self, conn: socket.socket) -> bool:
        buf = b""
        binary = False  # after {"op": "binary"}: frames (BINARY_* above)
        while True:
            r = wait_readable([conn.fileno(), self._stop_r], None)
            if self._stop_r in r:
                return True
            chunk = conn.recv(65536)
            if not chunk:
                return False
            buf += chunk
            while buf:
                if binary and buf[0] == BINARY_ADVANCE:
                    end = 1 + ADVANCE.size
                    if len(buf) < end:
                        break
                    self.proc.busy = True
                    try:
                        answer = self._binary_advance(buf[1:end])
                    finally:
                        self.proc.busy = False
                    self._send_then_write(conn, answer)
                    buf = buf[end:]
                    continue
                line, sep, rest = buf.partition(b"\n")
                if not sep:
                    if len(buf) > MAX_REQUEST_BYTES:
                        msg = f"a request is at most {MAX_REQUEST_BYTES} bytes up to its newline"
                        self._send(conn, _error(ValueError(msg + ": connection closed")), binary)
                        return False
                    break
                buf = rest
                req: Any = {}
                self.proc.busy = True
                try:
                    if binary and line[:1] != bytes((BINARY_JSON,)):
                        raise ValueError(f"binary frame {line[:1]!r}: expected A or J")
                    req = json.loads(line[1:] if binary else line)
                    if not isinstance(req, dict):
                        raise TypeError(f"a request is a JSON object, got {line[:40]!r}")
                    reply = self._request(req)
                except REQUEST_ERRORS as exc:
                    reply, req = _error(exc), {}
                finally:
                    self.proc.busy = False
                self._send(conn, reply, binary)
                if req.get("op") == "binary":
                    binary = True
                elif req.get("op") == "stop":
                    return True

    def _send(self, conn: socket.socket, reply: dict[str, Any], binary: bool) -> None:
        out = (json.dumps(reply) + "\n").encode()
        self._send_then_write(conn, bytes((BINARY_JSON,)) + out if binary else out)

    def _send_then_write(self, conn: socket.socket, answer: bytes) -> None:
        """The answer first, then the output bytes it counts on their ptys: the client
        reads the answer while the pty writes (~15 us a call here) and the kernel's
        delivery of their bytes go on; it then reads exactly the counts, as before."""
        try:
            conn.sendall(answer)
        finally:
            for end, data in self._unwritten:
                try:
                    end.write_all(data, LOCKSTEP_READ_TIMEOUT_S)
                except TimeoutError:  # nobody reads that pty: the bytes are lost on the line
                    self.proc.dropped["dxl" if end is self.dxl else "imu"] += len(data)
            self._unwritten.clear()

    def _binary_advance(self, frame: bytes) -> bytes:
        """A binary advance (BINARY_ADVANCE): the same request and answer as the JSON
        advance it stands for, packed (the floats are the same doubles: JSON's repr of a
        float reads back exactly), the snapshots without the dictionaries in between."""
        t, t_at, d_start, d_n, i_start, i_n, flags = ADVANCE.unpack(frame)
        try:  # _request's checks, in its order, before anything happens
            self.core.check_advance(t)
            for key, start, n in (("dxl", d_start, d_n), ("imu", i_start, i_n)):
                _chunks([[start, n]], 0.0, key)
            self.core.check_advance(t, t_at)
            rep = self.core.advance(
                t, t_at, self._read([(d_start, d_n)], self.dxl),
                self._read([(i_start, i_n)], self.imu), flags, self._snapshot,
            )  # fmt: skip
        except REQUEST_ERRORS as exc:
            msg = f"{type(exc).__name__}: {exc}".encode()[:0xFFFF]
            return bytes((BINARY_ERROR,)) + U16.pack(len(msg)) + msg
        self._write_later(rep)
        got = (REPLY_STATE_AT if rep.state_at is not None else 0) | (
            REPLY_STATE if rep.state is not None else 0
        )
        if rep.stopped:
            got |= REPLY_STOPPED
        head = REPLY.pack(rep.t, len(rep.dxl), len(rep.imu), rep.quiet, got)
        return b"".join((bytes((BINARY_ADVANCE,)), head, rep.state_at or b"", rep.state or b""))

    @staticmethod
    def _snapshot(eng: Engine) -> bytes:
        """brief_snapshot packed as SNAPSHOT."""
        return SNAPSHOT.pack(*brief_snapshot(eng))

    def _read(
        self, chunks: list[tuple[float | None, int]], end: Any
    ) -> list[tuple[float | None, bytes]]:
        """The announced bytes of each chunk, read from the link's pty."""
        return [
            (start, end.read_exactly(n, LOCKSTEP_READ_TIMEOUT_S)) for start, n in chunks if n > 0
        ]

    def _write_later(self, rep: Advance) -> None:
        """The output an answer counts, written to the ptys after it (_send_then_write)."""
        if rep.dxl:
            self._unwritten.append((self.dxl, rep.dxl))
        if rep.imu:
            self._unwritten.append((self.imu, rep.imu))

    def _request(self, req: dict[str, Any]) -> dict[str, Any]:
        core = self.core
        op = req.get("op")
        if op == "state":
            return core.state()
        if op in ("stop", "binary"):  # binary: _serve_client switches after the answer
            return {"ok": True}
        if op == "reset":  # upright where it lies, at rest (Engine.reset_upright)
            return core.reset()
        if op == "fault":
            core.fault(req["kind"], req.get("id"), req.get("t", NOW))
            return {"ok": True}
        if op != "advance":
            raise ValueError(f"unknown op {op!r}")
        t = _number(req["t"], "t")
        core.check_advance(t)  # every check before anything happens, in this order
        announced = {key: _chunks(req.get(key, 0), self.engine.t, key) for key in ("dxl", "imu")}
        t_at = math.nan
        if req.get("state_at") is not None:
            t_at = _number(req["state_at"], "state_at")
            core.check_advance(t, t_at)
        # a bare count: the bytes started at the present time (after state_at)
        feed = {
            key: self._read([(None, req.get(key, 0))] if chunks is None else list(chunks), end)
            for (key, chunks), end in zip(announced.items(), (self.dxl, self.imu), strict=True)
        }
        flags = (ADVANCE_UNTIL_OUTPUT if req.get("until_output") else 0) | (
            ADVANCE_STATE_AT_T if req.get("state", "always") == "at_t" else 0
        )
        rep = core.advance(t, t_at, feed["dxl"], feed["imu"], flags, Engine.snapshot)
        reply: dict[str, Any] = {"ok": True}
        if rep.state_at is not None:
            reply["state_at"] = rep.state_at
        if rep.stopped:  # the client stops there: nothing more happens
            return {**reply, "t": rep.t, "dxl": 0, "imu": 0, "stopped": True}
        reply["t"] = rep.t
        self._write_later(rep)
        reply["dxl"], reply["imu"] = len(rep.dxl), len(rep.imu)
        if req.get("times"):
            reply["dxl_times"], reply["imu_times"] = rep.dxl_times, rep.imu_times
        if rep.state is not None:
            reply["state"] = rep.state
        reply["quiet"] = rep.quiet
        return reply


def _error(exc: BaseException) -> dict[str, Any]:
    return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}


def _number(value: Any, name: str) -> float:
    """A request's number (JSON int or float; not a bool, a string or null)."""
    if type(value) not in (int, float):
        raise TypeError(f"{name}: a number, got {value!r}")
    return float(value)


def _chunks(spec: Any, now: float, key: str) -> list[tuple[float, int]] | None:
    """An advance's announced bytes of one link, checked before anything happens: None for
    a bare count (its bytes start at the present time, once state_at is reached), else
    the chunks [t_start, n]."""
    if type(spec) is int:
        if not 0 <= spec <= MAX_ANNOUNCED_BYTES:
            raise ValueError(f"{key}: 0..{MAX_ANNOUNCED_BYTES} bytes, got {spec}")
        return None
    if not isinstance(spec, list):
        raise TypeError(f"{key}: a byte count or [[t_start, n], ...], got {spec!r}"[:200])
    chunks: list[tuple[float, int]] = []
    total = 0
    for item in spec:
        if not (isinstance(item, list) and len(item) == 2 and type(item[1]) is int):
            raise TypeError(f"{key}: chunks are [t_start, n], got {item!r}"[:200])
        start = _number(item[0], f"{key} t_start")
        if not math.isfinite(start) or item[1] < 0:
            raise ValueError(f"{key}: chunk {item!r}: a finite start and n >= 0")
        total += item[1]
        chunks.append((start, item[1]))
    if total > MAX_ANNOUNCED_BYTES:
        raise ValueError(f"{key}: at most {MAX_ANNOUNCED_BYTES} bytes an advance, got {total}")
    return chunks
