"""For clients (tests, runners): the device process as a context manager, its control channel.

``SimHwProcess`` starts ``python -m omburo.sim_hw.runtime.cli`` (or forks the same program);
``LockstepClient`` speaks the control protocol of sim_hw/runtime/lockstep.py; ``wait_readable``
polls before it sleeps (sim_hw/runtime/transport.py).
"""

from __future__ import annotations

import contextlib
import functools
import gc
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

from .lockstep import (
    ADVANCE,
    ADVANCE_STATE_AT_T,
    ADVANCE_UNTIL_OUTPUT,
    BINARY_ADVANCE,
    BINARY_ERROR,
    BINARY_JSON,
    REPLY,
    REPLY_STATE,
    REPLY_STATE_AT,
    REPLY_STOPPED,
    SNAPSHOT,
    U16,
    Snapshot,
)
from .parent_death import end_with_parent
from .transport import wait_readable

__all__ = ["LockstepClient", "SimHwProcess", "wait_readable"]
_ADVANCE_HEAD = bytes((BINARY_ADVANCE,))


class _ForkedServer:
    """``main(args)`` in a child forked from this process: the modules it needs are
    already imported here, so it starts in milliseconds instead of the ~0.2 s a new
    interpreter takes to import numpy, construct and the models. What SimHwProcess uses of
    a Popen: pid, stdout (the JSON line), poll, wait, send_signal, kill, returncode."""

    def __init__(self, args: Sequence[str], stderr_fd: int) -> None:
        r, w = os.pipe()
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:  # the child never returns into the caller's code
            status = 1
            try:
                end_with_parent(parent)  # a parent killed outright: SIGTERM here
                os.close(r)
                os.dup2(stderr_fd, 2)
                sys.stderr = open(2, "w", buffering=1, closefd=False)  # until _exit
                gc.freeze()  # the parent's objects: never garbage here, never traversed
                with open(w, "w") as out:
                    from .cli import main

                    status = main(list(args), out=out)
            except BaseException:  # reported on stderr, status 1
                traceback.print_exc()
            finally:
                with contextlib.suppress(Exception):
                    sys.stderr.flush()
                os._exit(status)  # as ``python -m``'s ending below: no finalization
        os.close(w)
        self.pid = pid
        self.stdout = open(r, "rb")  # closed by SimHwProcess.close
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired("sim-hw (forked)", timeout or 0.0)
            time.sleep(0.0005)
        return code

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class SimHwStartError(RuntimeError):
    """The device process did not announce its ports (its stderr, or the wait, says why)."""


class SimHwProcess:
    """``python -m omburo.sim_hw.runtime.cli ARGS`` in a child process; ``.info`` is its line.

    ``fork=True``: the same program in a child forked from this one (``_ForkedServer``),
    without a new interpreter's start-up; the lockstep runner (host/targets/fil.py) uses it."""

    def __init__(self, args: Sequence[str] = (), timeout: float = 20.0, fork: bool = False):
        self._stderr = tempfile.TemporaryFile()
        self.proc: subprocess.Popen[bytes] | _ForkedServer
        if fork:
            self.proc = _ForkedServer(args, self._stderr.fileno())
        else:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "omburo.sim_hw.runtime.cli", *args],
                stdout=subprocess.PIPE,
                stderr=self._stderr,
                # a parent killed outright (e.g. `run --clock realtime`): SIGTERM to the child
                preexec_fn=functools.partial(end_with_parent, os.getpid()),
            )
        assert self.proc.stdout is not None
        r, _, _ = select.select([self.proc.stdout], [], [], timeout)
        line = self.proc.stdout.readline() if r else b""
        if not line:
            self.proc.kill()
            self.proc.wait(timeout)
            text = self.stderr().strip()
            self.close()
            if not text:  # alive but slow (a loaded machine), or silent
                text = f"no ports line within {timeout:g} s"
            raise SimHwStartError(f"sim-hw did not start: {text}")
        self.info: dict[str, Any] = json.loads(line)

    def stderr(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace")

    def close(self, timeout: float = 5.0) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._stderr.close()
        return self.proc.returncode

    def __enter__(self) -> SimHwProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _one_chunk(spec: Any) -> tuple[float, int] | None:
    """An advance's bytes of one link as the single chunk a binary frame carries (no
    bytes: any start), or None (several chunks, or a count stamped at the sim's time)."""
    if spec == 0 or spec == []:
        return 0.0, 0
    if isinstance(spec, list | tuple) and len(spec) == 1:
        return float(spec[0][0]), int(spec[0][1])
    return None


class LockstepClient:
    """The control channel of a ``--lockstep`` device process."""

    def __init__(self, path: str, timeout: float = 10.0, binary: bool = False) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout)
        self.sock.connect(path)
        self._buf = b""
        self.binary = False
        if binary:  # advances as binary frames from now on (other requests stay JSON)
            self.request(op="binary")
            self.binary = True

    def _fill(self, done: Callable[[bytes], bool]) -> None:
        while not done(self._buf):
            if not wait_readable([self.sock.fileno()], self.sock.gettimeout()):
                raise TimeoutError("sim-hw did not answer on the control channel")
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("sim-hw closed the control channel")
            self._buf += chunk

    def _take(self, n: int) -> bytes:
        buf = self._buf
        while len(buf) < n:  # _fill, without a predicate call per chunk
            if not wait_readable([self.sock.fileno()], self.sock.gettimeout()):
                raise TimeoutError("sim-hw did not answer on the control channel")
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("sim-hw closed the control channel")
            buf += chunk
        self._buf = buf[n:]
        return buf[:n]

    def request(self, **req: Any) -> dict[str, Any]:
        line = (json.dumps(req) + "\n").encode()
        self.sock.sendall(bytes((BINARY_JSON,)) + line if self.binary else line)
        self._fill(lambda buf: b"\n" in buf)
        line, self._buf = self._buf.split(b"\n", 1)
        reply = json.loads(line[1:] if self.binary else line)
        if not reply.get("ok"):
            raise RuntimeError(f"sim-hw: {reply.get('error')}")
        return reply

    def _advance_binary(
        self, t: float, t_at: float, dxl: tuple[float, int], imu: tuple[float, int], flags: int
    ) -> dict[str, Any]:
        self.send_advance(t, t_at, dxl, imu, flags)
        return self.read_advance()

    def send_advance(
        self, t: float, t_at: float, dxl: tuple[float, int], imu: tuple[float, int], flags: int
    ) -> None:
        """Send a binary advance frame without waiting for its answer (``read_advance``):
        a runner does its own bookkeeping meanwhile, while the device process works.

        Parameters
        ----------
        t, t_at : float
            The advance's time and its ``state_at`` (NaN: none), s.
        dxl, imu : tuple of (float, int)
            Each link's one chunk: its first byte's start (s) and its byte count.
        flags : int
            ``ADVANCE_UNTIL_OUTPUT`` | ``ADVANCE_STATE_AT_T`` (sim_hw/runtime/lockstep.py).
        """
        self.sock.sendall(_ADVANCE_HEAD + ADVANCE.pack(t, t_at, *dxl, *imu, flags))

    def read_advance_raw(
        self,
    ) -> tuple[float, int, int, float, Snapshot | None, Snapshot | None, bool]:
        """The answer to the advance ``send_advance`` sent, as it came: a runner's loop
        takes its fields without a dictionary.

        Returns
        -------
        tuple
            ``t``, the dxl and imu counts, ``quiet`` (NaN: none), the ``state_at`` and
            ``state`` snapshots (None when not sent), ``stopped``.

        Raises
        ------
        RuntimeError
            The device process refused the advance (its message).
        """
        kind = self._take(1)[0]
        if kind == BINARY_ERROR:
            (n,) = U16.unpack(self._take(2))
            raise RuntimeError(f"sim-hw: {self._take(n).decode(errors='replace')}")
        t, n_dxl, n_imu, quiet, got = REPLY.unpack(self._take(REPLY.size))
        size, make = SNAPSHOT.size, Snapshot._make
        snap_at = make(SNAPSHOT.unpack(self._take(size))) if got & REPLY_STATE_AT else None
        snap = make(SNAPSHOT.unpack(self._take(size))) if got & REPLY_STATE else None
        return t, n_dxl, n_imu, quiet, snap_at, snap, bool(got & REPLY_STOPPED)

    def read_advance(self) -> dict[str, Any]:
        """The answer to the advance ``send_advance`` sent, as ``advance`` returns it.

        Returns
        -------
        dict
            ``t``, ``dxl``, ``imu`` (counts), ``quiet`` (when given), ``state_at`` and
            ``state`` (snapshots, when sent), ``stopped``.
        """
        t, n_dxl, n_imu, quiet, snap_at, snap, stopped = self.read_advance_raw()
        reply: dict[str, Any] = {"ok": True, "t": t, "dxl": n_dxl, "imu": n_imu}
        for key, v in (("state_at", snap_at), ("state", snap)):
            if v is not None:
                reply[key] = v.as_dict()
        if stopped:
            reply["stopped"] = True
        if quiet == quiet:  # not NaN
            reply["quiet"] = quiet
        return reply

    def advance(
        self,
        t: float,
        dxl: Any = 0,
        imu: Any = 0,
        times: bool = False,
        until_output: bool = False,
        state: str = "always",
        state_at: float | None = None,
    ):
        """Move time to t (or, with until_output, to the end of the first burst of device
        output before t); dxl/imu: bytes written since the last call, as a count (stamped
        at the present time) or [[t_start, n], ...]. state "at_t": the answer holds the
        plant's state only when time reached t. state_at: first get to that time (no
        output may arrive before it: see the answers' "quiet") and answer its state too.

        On a binary connection an advance with at most one chunk a link goes as a frame;
        its snapshots then hold t, state, wheel_xy, fallen, lifted_off and slipped only."""
        d, i = _one_chunk(dxl), _one_chunk(imu)
        if self.binary and not times and d is not None and i is not None:
            flags = (ADVANCE_UNTIL_OUTPUT if until_output else 0) | (
                ADVANCE_STATE_AT_T if state == "at_t" else 0
            )
            t_at = math.nan if state_at is None else state_at
            return self._advance_binary(t, t_at, d, i, flags)
        req: dict[str, Any] = {"op": "advance", "t": t, "dxl": dxl, "imu": imu}
        if state_at is not None:
            req["state_at"] = state_at
        if times:
            req["times"] = True
        if until_output:
            req["until_output"] = True
        if state != "always":
            req["state"] = state
        return self.request(**req)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> LockstepClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
