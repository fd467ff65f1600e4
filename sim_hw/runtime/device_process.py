"""The simulated-hardware process: the devices on pseudo-terminals, driven by the plant.

``python -m omburo.sim_hw.runtime.cli [options]`` (or ``omburo sim-hw``) opens two ptys, one for
the MX-64 bus and one for the IMU, prints one JSON line

    {"dynamixel": PATH, "imu": PATH, "control": PATH or null, "mode": ..., "pid": ...}

on stdout and runs until SIGINT or SIGTERM (then it closes the ptys and the socket).

Clocks (the engine is omburo.sim_hw.devices.engine.Engine, the same in both):

- real time (default, sim_hw/runtime/realtime_loop.py): the engine follows time.monotonic();
- lockstep (``--lockstep``, sim_hw/runtime/lockstep.py): time moves only when a client says so
  over a Unix socket (docs/sim-hw.md; the client side is sim_hw/runtime/client.py).

Here: the engine with its bookkeeping (``Devices``) and its ports (``DeviceProcess``);
sim_hw/runtime/cli.py's ``serve`` runs it with either clock.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
from collections.abc import Callable
from typing import Any, TextIO

from ..devices.engine import Engine, EngineConfig
from .transport import PtyEnd, TtyEnd

# ``--state-log``: one record every STATE_LOG_S of the engine's true state (the robot's
# truth beside a real board's telemetry, host/targets/board.py): float64
# [time.monotonic(), engine time, 8 state values, fallen, wheel x, wheel y], little-endian;
# the wheel's position is Plant.wheel_xy's (the rolling constraint plus the slid distance).
STATE_LOG_S = 0.002
# How often the real-time loop hands the true state to a watcher (the live view): the
# firmware's control period, 8 ms (125 Hz), so a live plot has a point per control step.
WATCH_S = 0.008
STATE_LOG_FIELDS = 13

# The signal that stands the robot up again (docs/sim-hw.md); the control socket's
# {"op": "reset"} does the same in lockstep.
RESET_SIGNAL = signal.SIGUSR1


class Devices:
    """The engine and what a driver keeps beside it, without ports: when the robot fell, a
    reset asked for, output nobody read. The lockstep core (sim_hw/runtime/lockstep.py
    ``LockstepCore``) runs on it, in the device process (``DeviceProcess`` adds the ptys)
    or in a runner's own process (host/targets/fil.py, ``--link inproc``).

    Parameters
    ----------
    config : EngineConfig
        The simulated robot and its devices.
    quiet : bool
        Keep the notes (the robot fell, a reset) off stderr: a runner in its own process
        would otherwise print what the device process's stderr holds.
    """

    def __init__(self, config: EngineConfig, quiet: bool = False) -> None:
        self.engine = Engine(config)
        self.quiet = quiet
        self.dropped = {"dxl": 0, "imu": 0}  # output nobody read
        self.fell_at: float | None = None  # when the fall was seen (s, simulated)
        self.reset_requested = False  # RESET_SIGNAL came: reset before the next step

    def note(self, text: str) -> None:
        """One line on stderr (unless ``quiet``)."""
        if not self.quiet:
            print(text, file=sys.stderr, flush=True)

    def check_fall(self) -> None:
        """Say once on stderr that the robot fell (it then lies still until a reset)."""
        eng = self.engine
        if eng.fallen and self.fell_at is None:
            self.fell_at = eng.t
            pitch, roll = (math.degrees(float(v)) for v in eng.state[:2])
            self.note(f"sim-hw: the robot fell at t = {eng.t:.3f} s (pitch {pitch:.1f} deg, "
                      f"roll {roll:.1f} deg); it lies still until a reset "
                      f'({{"op": "reset"}} in lockstep, or kill -USR1 {os.getpid()})')  # fmt: skip

    def reset(self) -> None:
        """Stand the robot up where it lies (Engine.reset_upright) and say so on stderr."""
        self.reset_requested = False
        self.engine.reset_upright()
        if self.fell_at is not None:
            self.note(f"sim-hw: reset: upright again at t = {self.engine.t:.3f} s")
        self.fell_at = None

    def reset_if_requested(self) -> None:
        """Apply a reset that RESET_SIGNAL asked for (between steps, never inside one)."""
        if self.reset_requested:
            self.reset()


class DeviceProcess(Devices):
    """The engine and the two ptys it speaks on (the MX-64 bus, the IMU).

    Parameters
    ----------
    config : EngineConfig
        The simulated robot and its devices.
    trace : TextIO or None
        Where to print the host's bytes and the servos' replies (None: nowhere).
    """

    def __init__(
        self,
        config: EngineConfig,
        trace: TextIO | None = None,
        dxl_port: str | None = None,
        imu_port: str | None = None,
        state_log: str | None = None,
    ) -> None:
        super().__init__(config)
        self.trace = trace
        # an existing tty (a USB-serial adapter) where given, else a pty of our own
        self.dxl: PtyEnd | TtyEnd = (
            PtyEnd.open() if dxl_port is None else TtyEnd.open(dxl_port, config.dxl_baud)
        )
        try:
            self.imu: PtyEnd | TtyEnd = (
                PtyEnd.open() if imu_port is None else TtyEnd.open(imu_port, config.imu_baud)
            )
        except OSError:
            self.dxl.close()
            raise
        self._state_log = None if state_log is None else open(state_log, "wb")
        self._next_state_log = 0.0
        # called with (engine time s, state, wheel (x, y) m) every WATCH_S in real time
        self.watch: Callable[[float, list[float], tuple[float, float]], None] | None = None
        self._next_watch = 0.0
        self.control_path: str | None = None  # set by a lockstep server
        self.mode = "realtime"
        self._stop_r, self._stop_w = os.pipe()
        os.set_blocking(self._stop_w, False)
        self.busy = False  # a lockstep request is being answered: a signal interrupts it

    @property
    def stop_fd(self) -> int:
        """A file descriptor that becomes readable once ``stop`` was called."""
        return self._stop_r

    def info(self) -> dict[str, Any]:
        """The JSON line printed at start-up: pty paths, control socket, mode, pid, seed,
        and for an existing tty what was found about its latency (``latency``)."""
        out: dict[str, Any] = {
            "dynamixel": self.dxl.path,
            "imu": self.imu.path,
            "control": self.control_path,
            "mode": self.mode,
            "pid": os.getpid(),
            "seed": self.engine.config.seed,
            "ids": list(self.engine.config.ids),
        }
        latency = {k: e.latency.as_dict() for k, e in (("dynamixel", self.dxl), ("imu", self.imu))
                   if isinstance(e, TtyEnd)}  # fmt: skip
        if latency:
            out["latency"] = latency
        return out

    def log_state(self, t_monotonic: float) -> None:
        """Append the engine's true state to ``--state-log``, once every STATE_LOG_S, and
        hand it to ``watch`` once every WATCH_S."""
        if self.watch is not None and t_monotonic >= self._next_watch:
            self._next_watch = t_monotonic + WATCH_S
            eng = self.engine
            state = [float(v) for v in eng.state]
            x, y = eng.plant.wheel_xy(state)
            self.watch(eng.t, state, (float(x), float(y)))
        if self._state_log is None or t_monotonic < self._next_state_log:
            return
        import struct

        self._next_state_log = t_monotonic + STATE_LOG_S
        eng = self.engine
        state = [float(v) for v in eng.state]
        rec = [t_monotonic, eng.t, *state, float(eng.fallen), *eng.plant.wheel_xy(state)]
        self._state_log.write(struct.pack(f"<{STATE_LOG_FIELDS}d", *rec))

    def trace_bytes(self, t: float, what: str, data: bytes) -> None:
        """Print ``data`` as hex on the trace stream, stamped with time ``t`` (s)."""
        if self.trace is not None and data:
            self.trace.write(f"{t:10.6f} {what} {data.hex(' ')}\n")
            self.trace.flush()

    def stop(self) -> None:
        """Ask the running loop to return (safe from a signal handler)."""
        with contextlib.suppress(OSError):
            os.write(self._stop_w, b"x")

    def close(self) -> None:
        """Close the ptys (or ttys), the state log and the stop pipe."""
        self.dxl.close()
        self.imu.close()
        if self._state_log is not None:
            self._state_log.close()
            self._state_log = None
        for fd in (self._stop_r, self._stop_w):
            with contextlib.suppress(OSError):
                os.close(fd)
