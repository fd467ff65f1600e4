"""Firmware-in-the-loop: the whole firmware (host build) against the simulated robot, its
bytes handed to the simulated devices in this process or crossing pseudo-terminals.

The firmware application (firmware/app over firmware/board/host, through cffi) talks to the
devices of ``omburo sim-hw`` (the plant, two MX-64 on a 1 Mbps RS-485 bus, a 3DM-GX4-25 at
115200): every IMU sample and every torque command is Dynamixel 1.0 or MIP bytes. The
runner plays the rest of the board (its clock and its 125 Hz tick) and the engineer's PC on
the telemetry port (velocity commands in, telemetry frames out).

Two clocks:

- ``lockstep``: one simulated clock. The runner asks the devices to advance until their
  next burst of output has arrived (or to the next tick), hands those bytes to the
  firmware at that instant, and stamps what the firmware writes with the same instant, so
  byte timing, plant and firmware share one time line: a seed gives the same run every time,
  as fast as the machine allows. Two links (``LINKS``), one run: ``inproc`` (default) calls
  sim_hw/runtime/lockstep.py's LockstepCore on an Engine in this process; ``pty`` forks
  ``omburo sim-hw --lockstep`` and writes the bytes to its two ptys, opened with pyserial
  exactly as /dev/ttyUSB0 would be, each advance a frame on its control socket (the server
  there wraps the same core).
- ``realtime``: wall-clock 125 Hz, as a bench test against a real board would run; the
  device process runs in real time on its ptys and the runner polls the firmware
  continuously.
"""

from __future__ import annotations

import math
import os
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import serial

from omburo.host.firmware.app import FirmwareApp
from omburo.host.firmware.facts import (
    ANGLE_FRAC,
    CONTROL_PERIOD_US,
    CONTROL_RATE_HZ,
    TORQUE_FRAC,
)
from omburo.host.firmware.faults import (
    FirmwareFault,
    app_fault_name,
    app_state_name,
    core_fault_name,
)
from omburo.host.firmware.telemetry import (
    FRAME_SIZE,
    LENGTH,
    SYNC,
    VERSION,
    last_frame,
    velocity_command,
)
from omburo.host.targets.result import (
    TARGET_COLUMNS,
    FirmwareRecord,
    Progress,
    Run,
    Watch,
    commanded_motor_torque,
)
from omburo.host.targets.robot import (
    SimulatedRobot,
    engine_config,
    robot_for,
    sim_hw_args,
    switch_off_pi,
)
from omburo.host.targets.scenario import Scenario
from omburo.sim_hw.avr.virtual_board import RawPty
from omburo.sim_hw.devices.engine import EngineConfig
from omburo.sim_hw.devices.motor import COUNTS_PER_REV
from omburo.sim_hw.devices.sensors import true_euler
from omburo.sim_hw.plant import kinematics
from omburo.sim_hw.plant.params import PAPER, PlantParams
from omburo.sim_hw.runtime.client import LockstepClient, SimHwProcess, wait_readable
from omburo.sim_hw.runtime.device_process import Devices
from omburo.sim_hw.runtime.lockstep import (
    ADVANCE_STATE_AT_T,
    ADVANCE_UNTIL_OUTPUT,
    Advance,
    LockstepCore,
    Snapshot,
)
from omburo.sim_hw.runtime.scheduling import realtime_scheduling

ANGLE_LSB = 2.0**-ANGLE_FRAC  # the core's theta format, Q2.13 rad (host/firmware/facts.py)
TICKS_PER_S = round(CONTROL_RATE_HZ)  # progress is reported once a simulated second
READ_TIMEOUT_S = 5.0  # a pty read that waits longer means the device process is gone
# Real time: select() with a timeout wakes up to a millisecond late on this VM; the last
# stretch before a tick is polled instead (measured in tests/bench/bench_fil.py).
SPIN_BEFORE_TICK_S = 0.3e-3
RT_PRIORITY = 50  # SCHED_FIFO priority of the runner and the device process, if permitted
# How the firmware's bytes reach the simulated devices in lockstep (``omburo run --link``):
# the engine in this process, handed the bytes (the default: the same run as over ptys,
# tests/host/test_fil_links.py), or a forked ``omburo sim-hw`` over two ptys. Real time
# runs over ptys only.
LINKS = ("inproc", "pty")
DEFAULT_LINK = "inproc"


def good_frames(stream: bytes) -> int:
    """The telemetry frames in a byte stream with the right sync, length, version and
    checksum: what TelemetryStream decodes, scanned the way it scans (a bad candidate
    skips one byte), without building each frame with construct (~90 us a frame).

    Every candidate's checks are worked out at once with numpy: MIP's Fletcher sums over
    the m bytes from i are a = sum x_k and b = sum (m - (k - i)) x_k = (m + i) sum x_k -
    sum k x_k, both from running sums, in uint64 (wrapping modulo 2^64 keeps them right
    modulo 256; the sums of protocol/mip.py fletcher)."""
    end = len(stream) - FRAME_SIZE
    if end < 0:
        return 0
    x = np.frombuffer(stream, dtype=np.uint8)
    m = FRAME_SIZE - 2  # the checksummed bytes: sync to the last payload byte
    i = np.flatnonzero((x[: end + 1] == SYNC[0]) & (x[1 : end + 2] == SYNC[1]))
    if not len(i):
        return 0
    x64 = x.astype(np.uint64)
    s1 = np.concatenate((np.zeros(1, np.uint64), np.cumsum(x64)))
    s2 = np.concatenate(
        (np.zeros(1, np.uint64), np.cumsum(x64 * np.arange(len(x), dtype=np.uint64)))
    )
    i64 = i.astype(np.uint64)
    total = s1[i + m] - s1[i]
    a = total & np.uint64(0xFF)
    b = ((np.uint64(m) + i64) * total - (s2[i + m] - s2[i])) & np.uint64(0xFF)
    ok = (x[i + 2] == LENGTH) & (x[i + 3] == VERSION) & (a == x[i + m]) & (b == x[i + m + 1])
    # the scan accepts a good candidate unless it lies inside the frame accepted before
    good = i[ok]
    if len(good) < 2 or bool(np.all(np.diff(good) >= FRAME_SIZE)):
        return len(good)  # none inside another: the usual stream
    n, next_free = 0, 0
    for k in good.tolist():
        if k >= next_free:
            n += 1
            next_free = k + FRAME_SIZE
    return n


@dataclass
class _Log:
    t: list[float]
    state: list[list[float]]
    imu: list[tuple[float, float]]
    v_cmd: list[tuple[float, float]]
    attitude: list[tuple[float, float]]
    cmd: list[tuple[float, ...]]  # host/experiments/logs.py TARGET_COLUMNS, per tick
    xy: list[list[float]] = field(default_factory=list)  # wheel_xy: rolled plus slid (m)
    lifted: bool = False  # the wheel left the ground at a tick
    slip_periods: int = 0  # ticks at which the contact slipped

    @classmethod
    def empty(cls) -> _Log:
        return cls([], [], [], [], [], [])


def _open_port(path: str) -> serial.Serial:
    # A pty has no baud rate of its own; the device process paces the bytes.
    return serial.Serial(path, baudrate=115200, timeout=READ_TIMEOUT_S, write_timeout=5.0)


def _read_exactly(port: serial.Serial, n: int) -> bytes:
    """n bytes the device process announced, read from the port's descriptor (pyserial
    keeps it non-blocking) as they come; polls before it sleeps (server.wait_readable)."""
    if n == 0:
        return b""
    fd = port.fileno()
    data = b""
    deadline = 0.0
    while True:
        try:
            data += os.read(fd, n - len(data))
        except BlockingIOError:
            pass
        if len(data) >= n:
            return data
        if not deadline:
            deadline = time.monotonic() + READ_TIMEOUT_S
        left = deadline - time.monotonic()
        if left <= 0 or not wait_readable([fd], left):
            raise TimeoutError(f"{port.port}: {len(data)} of {n} bytes from the device process")


def _write_all(port: serial.Serial, data: bytes) -> None:
    """What the firmware sent, written to the port's descriptor (as Serial.write does,
    without its per-call bookkeeping)."""
    fd = port.fileno()
    view = memoryview(data)
    while view:
        try:
            view = view[os.write(fd, view) :]
        except BlockingIOError:
            if not select.select([], [fd], [], READ_TIMEOUT_S)[1]:
                raise TimeoutError(f"{port.port}: the device process does not read") from None


def link_for(clock: str, link: str | None) -> str:
    """The link a run on ``clock`` takes: ``link`` (one of ``LINKS``), or with None the
    clock's own (``DEFAULT_LINK`` in lockstep, ``pty`` in real time, its only link).

    Raises
    ------
    ValueError
        An unknown clock or link, or a link other than ``pty`` in real time.
    """
    if clock not in ("lockstep", "realtime"):
        raise ValueError(f"--clock {clock!r}: lockstep or realtime")
    if link is not None and link not in LINKS:
        raise ValueError(f"--link {link!r}: one of {', '.join(LINKS)}")
    if clock == "realtime" and link not in (None, "pty"):
        raise ValueError(f"--link {link}: lockstep only (real time runs over ptys)")
    return link or (DEFAULT_LINK if clock == "lockstep" else "pty")


def run_fil(
    sc: Scenario,
    seed: int = 0,
    clock: str = "lockstep",
    params: PlantParams = PAPER,
    progress: Progress | None = None,
    link: str | None = None,
    watch: Watch | None = None,
    telemetry_port: Callable[[str], None] | None = None,
) -> Run:
    """Run one scenario with the whole firmware; deterministic for a seed in lockstep.

    The body of ``HostTarget`` (host/targets/__init__.py), whose ``run`` checks the scenario
    once, before it calls this: called directly, nothing is refused (a field the host
    target refuses, ``HostTarget.refuses``, is then not honoured either).

    Parameters
    ----------
    sc : Scenario
        What to run; its simulated robot is ``robot_for(sc, seed, params)``, given to the
        devices as ``engine_config(robot)`` (to a device process as its options,
        ``sim_hw_args``).
    seed : int
        Seed of the devices' random choices.
    clock : {"lockstep", "realtime"}
        One simulated clock, or the wall clock at 125 Hz.
    params : PlantParams
        Must be Table II's (the device process simulates the paper's robot).
    progress : callable, optional
        Called with the simulated time (s) once a simulated second.
    link : {"inproc", "pty"} or None
        How the firmware's bytes reach the devices (``LINKS``; None: ``inproc`` in
        lockstep, ``pty`` in real time, its only link).
    watch : Watch or None
        Real time: handed each tick's state (as the firmware measured it) and the
        firmware's telemetry bytes (the live view); ignored in lockstep.
    telemetry_port : callable, optional
        Real time: put the firmware's telemetry port on a pty (commands and parameter
        requests in, telemetry and replies out) and call this with its path first.

    Returns
    -------
    Run

    Raises
    ------
    ValueError
        An unknown clock or link, ``inproc`` in real time (``link_for``).
    """
    link = link_for(clock, link)
    if clock == "lockstep":
        return run_lockstep(sc, seed, params, progress, link)[0]
    robot = robot_for(sc, seed, params)
    # real time: a process of its own, as it then gets a CPU and a scheduling policy of
    # its own
    with SimHwProcess(sim_hw_args(robot)) as proc:
        dxl = _open_port(proc.info["dynamixel"])
        imu = _open_port(proc.info["imu"])
        try:
            port = RawPty() if telemetry_port is not None else None
            if port is not None and telemetry_port is not None:
                telemetry_port(port.name)
            with realtime_scheduling(proc.proc.pid, RT_PRIORITY) as notes:
                try:
                    run = _realtime(sc, dxl, imu, robot, progress, watch, port)
                finally:
                    if port is not None:
                        port.close()
            run.extra["realtime_tuning"] = "; ".join(notes)
            return run
        finally:
            dxl.close()
            imu.close()


def run_lockstep(
    sc: Scenario,
    seed: int = 0,
    params: PlantParams = PAPER,
    progress: Progress | None = None,
    link: str = DEFAULT_LINK,
) -> tuple[Run, dict[str, Any]]:
    """``run_fil`` in lockstep, with the devices' own
    account at the end: the "state" request's answer (sim_hw/runtime/lockstep.py
    ``LockstepCore.state``: the plant's snapshot, the bus's and the IMU's counts, the byte
    faults per link, overruns, output nobody read, when the fall was seen), the same on
    either link (tests/host/test_fil_links.py).

    Parameters
    ----------
    sc, seed, params, progress
        As ``run_fil``'s.
    link : {"inproc", "pty"}
        ``LINKS``.

    Returns
    -------
    tuple of (Run, dict)
    """
    robot = robot_for(sc, seed, params)
    if link == "inproc":
        return _lockstep(sc, _InProcess(engine_config(robot)), robot, progress)
    if link != "pty":
        raise ValueError(f"--link {link!r}: one of {', '.join(LINKS)}")
    # the same EngineConfig as options (sim-hw's parser gives it back to the bit); forked,
    # no interpreter start-up (0.2 s, a fifth of a 10 s run)
    args = [*sim_hw_args(robot), "--lockstep"]
    with SimHwProcess(args, fork=True) as proc, _OverPtys(proc) as dev:
        return _lockstep(sc, dev, robot, progress)


_FLAGS = ADVANCE_UNTIL_OUTPUT | ADVANCE_STATE_AT_T  # state "at_t": the log needs it at ticks


class _InProcess:
    """The devices in the runner's own process: LockstepCore on an Engine of the robot's
    EngineConfig; ``advance`` is the core's, handed the firmware's bytes as they are."""

    def __init__(self, config: EngineConfig) -> None:
        self.core = LockstepCore(Devices(config, quiet=True))
        self.advance = self.core.advance

    def state(self) -> dict[str, Any]:
        return self.core.state()

    def stop(self) -> None:
        pass


class _OverPtys:
    """The forked device process: the firmware's bytes over two ptys, each advance as a
    binary frame on the control socket (sim_hw/runtime/lockstep.py's server around the same core);
    ``advance`` takes and gives what LockstepCore.advance does (no byte times)."""

    def __init__(self, proc: SimHwProcess) -> None:
        self.dxl = _open_port(proc.info["dynamixel"])
        self.imu = _open_port(proc.info["imu"])
        self.client = LockstepClient(proc.info["control"], binary=True)

    def advance(
        self,
        t: float,
        t_at: float,
        dxl: tuple[tuple[float, bytes], ...],
        imu: tuple[tuple[float, bytes], ...],
        flags: int,
    ) -> Advance:
        # at most one chunk a link (the runner's): its start and its count go in the frame
        d_start, d = dxl[0] if dxl else (0.0, b"")
        i_start, i = imu[0] if imu else (0.0, b"")
        if d:
            _write_all(self.dxl, d)
        if i:
            _write_all(self.imu, i)
        client = self.client
        client.send_advance(t, t_at, (d_start, len(d)), (i_start, len(i)), flags)
        t, n_dxl, n_imu, quiet, snap_at, snap, stopped = client.read_advance_raw()
        got_dxl, got_imu = _read_exactly(self.dxl, n_dxl), _read_exactly(self.imu, n_imu)
        return Advance(t, got_dxl, got_imu, [], [], quiet, snap_at, snap, stopped)

    def state(self) -> dict[str, Any]:
        return self.client.request(op="state")

    def stop(self) -> None:
        self.client.request(op="stop")

    def __enter__(self) -> _OverPtys:
        return self

    def __exit__(self, *exc: object) -> None:
        self.client.close()
        self.dxl.close()
        self.imu.close()


class _Board:
    """The firmware plus what the runner does for it every instant it is called."""

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.fw = FirmwareApp()
        if not sc.pi_enabled:
            switch_off_pi(self.fw.app.core)
        self.telemetry = bytearray()  # what the engineer's PC received, counted at the end
        self.v_cmd = (0.0, 0.0)
        self.next_tick_us = CONTROL_PERIOD_US
        self.faults: set[FirmwareFault] = set()
        # (t_us, app state, app fault, core fault) at the ticks where one of them changed
        self.status: list[tuple[int, int, int, int]] = [(0, -1, -1, -1)]
        self.torque_off_us: int | None = None  # when the firmware first left RUN
        self.velocity = sc.velocity
        self.app = self.fw.app

    def run(
        self, t_us: int, from_dxl: bytes, from_imu: bytes, from_pc: bytes = b""
    ) -> tuple[bytes, bytes, bool]:
        """Deliver bytes (``from_pc``: what a client on the telemetry port sent), move the
        clock, tick when due, poll; returns what it sent and whether this instant was a
        tick."""
        ticked = t_us >= self.next_tick_us
        command = from_pc
        if ticked:
            self.next_tick_us += CONTROL_PERIOD_US
            if self.velocity is not None:
                v = self.velocity(t_us * 1e-6)
                if v != self.v_cmd:  # the engineer's PC sends a new command
                    command = velocity_command(*v)
                    self.v_cmd = v
        telemetry, out_dxl, out_imu = self.fw.instant(t_us, from_dxl, from_imu, ticked, command)
        if telemetry:
            self.telemetry += telemetry
        app = self.app
        if ticked and (now := (app.state, app.fault, app.core.fault)) != self.status[-1][1:]:
            self.status.append((t_us, *now))
        if app.fault:
            self.faults.add(FirmwareFault.of(app.fault, app.core.fault))
            if self.torque_off_us is None:
                self.torque_off_us = t_us
        return out_dxl, out_imu, ticked

    def commands(self, applied: tuple[float, float]) -> tuple[float, ...]:
        """The last step's goal words and u (N m), and the torques the servos applied."""
        out = self.fw.app.out
        lsb = 1.0 / (1 << TORQUE_FRAC)
        return (out.goal_torque[0], out.goal_torque[1], out.u[0] * lsb, out.u[1] * lsb,
                float(applied[0]), float(applied[1]))  # fmt: skip

    def imu_seen(self) -> tuple[float, float]:
        s = self.fw.app.sens
        return s.theta[0] * ANGLE_LSB, s.theta[1] * ANGLE_LSB


def _lockstep(
    sc: Scenario,
    dev: _InProcess | _OverPtys,
    robot: SimulatedRobot,
    progress: Progress | None,
) -> tuple[Run, dict[str, Any]]:
    board = _Board(sc)
    # per logged tick: the time, the brief snapshot there, what the firmware saw (raw
    # theta words), the velocity command, the goal words and u (raw), the servos' torques
    ticks: list[tuple[Any, ...]] = []
    end_us = round(sc.duration_s * 1e6)
    t_us = 0
    out_dxl = out_imu = b""
    # A tick the runner ran before the devices got there: when an answer's "quiet" says
    # no output arrives before the next tick and the firmware sent nothing, the advance
    # to the tick would only bring the plant's state there. The firmware ticks at once;
    # the next advance asks for that state on its way (state_at): one advance a period
    # fewer, the same run.
    ahead: tuple[Any, ...] | None = None
    nan = math.nan
    nan2 = (nan, nan)
    app = board.fw.app
    # views into the app's structs (cdata): read at each tick, no lookup on the way
    th, goal, u = app.sens.theta, app.out.goal_torque, app.out.u
    per_second = progress is not None
    advance = dev.advance
    run = board.run
    none = ()

    while t_us < end_us:
        target = min(board.next_tick_us, end_us)
        start = t_us * 1e-6
        t, got_dxl, got_imu, _, _, quiet, snap_at, snap, _ = advance(
            target * 1e-6,
            nan if ahead is None else ahead[0],
            ((start, out_dxl),) if out_dxl else none,
            ((start, out_imu),) if out_imu else none,
            _FLAGS,
        )
        if ahead is not None:
            ticks.append((ahead[0], snap_at, *ahead[1:]))
            if per_second and len(ticks) % TICKS_PER_S == 0:
                progress(ahead[0])  # type: ignore[misc]
            if snap_at.fallen:
                break
            ahead = None
        # the devices' clock is exact; the firmware's is in whole microseconds
        t_us = max(t_us, math.ceil(t * 1e6 - 1e-3))
        out_dxl, out_imu, ticked = run(t_us, got_dxl, got_imu)
        if ticked:
            tau = nan2
            if snap is None:  # stopped for output within a microsecond of t
                full = dev.state()["state"]
                snap = Snapshot.of(full)
                tau = (float(full["tau"][0]), float(full["tau"][1]))
            t_s = t_us * 1e-6
            ticks.append((t_s, snap, th[0], th[1], board.v_cmd, goal[0], goal[1], u[0], u[1], tau))
            if per_second and len(ticks) % TICKS_PER_S == 0:
                progress(t_s)  # type: ignore[misc]
            if snap.fallen:
                break
        elif (
            not (out_dxl or out_imu)
            and target < end_us
            and quiet > target * 1e-6
            and math.ceil(target * 1e-6 * 1e6 - 1e-3) == target
        ):
            t_us = target
            out_dxl, out_imu, ticked = run(t_us, b"", b"")
            assert ticked
            ahead = (t_us * 1e-6, th[0], th[1], board.v_cmd, goal[0], goal[1], u[0], u[1], nan2)
    final = dev.state()
    dev.stop()
    result = _run(sc, _log_of(ticks, sc), board, robot.params)
    result.extra["servo_tau_end_Nm"] = final["state"]["tau"]  # what the motors apply at the end
    return result, final


def _log_of(ticks: list[tuple[Any, ...]], sc: Scenario) -> _Log:
    """The log of the ticks' rows, worked out once at the end: the true attitudes from the
    logged states, the raw words in their units (powers of two: the same numbers as
    scaling each as it came)."""
    log = _Log.empty()
    lsb = 1.0 / (1 << TORQUE_FRAC)
    for t_s, snap, th0, th1, v_cmd, g0, g1, u0, u1, tau in ticks:
        state = snap.state
        log.t.append(t_s)
        log.state.append(state)
        log.xy.append(snap.wheel_xy)
        log.imu.append((th0 * ANGLE_LSB, th1 * ANGLE_LSB))
        log.v_cmd.append(v_cmd)
        roll, pitch, _ = true_euler(state, sc.incline)  # type: ignore[arg-type]
        log.attitude.append((pitch, roll))
        log.cmd.append((g0, g1, u0 * lsb, u1 * lsb, float(tau[0]), float(tau[1])))
        log.lifted |= bool(snap.lifted_off)
        log.slip_periods += bool(snap.slipped)
    return log


def _realtime(
    sc: Scenario,
    dxl: serial.Serial,
    imu: serial.Serial,
    robot: SimulatedRobot,
    progress: Progress | None,
    watch: Watch | None = None,
    port: RawPty | None = None,
) -> Run:
    """Wall-clock 125 Hz. The plant's state is not visible from here (as on a bench): the
    log holds what the firmware saw (IMU angles, bias removed as the scenario states it;
    wheel position from the encoders by eq. 2). ``port``: the telemetry port on a pty, as
    a board's USB serial (``omburo monitor``, ``omburo param`` on its ``name``): what a
    client writes reaches the firmware's command parser, the firmware's telemetry and
    replies go out on it."""
    board = _Board(sc)
    log = _Log.empty()
    periods: list[float] = []
    dxl.timeout = imu.timeout = 0  # non-blocking reads
    start = time.monotonic()
    end = sc.duration_s
    offsets = robot.imu_angle_offset_rad
    params = robot.params
    last_tick = None
    watched = 0  # telemetry bytes handed to the watcher
    while True:
        now = time.monotonic() - start
        if now >= end:
            break
        got_dxl = dxl.read(dxl.in_waiting or 0) if dxl.in_waiting else b""
        got_imu = imu.read(imu.in_waiting or 0) if imu.in_waiting else b""
        from_pc = _pty_read(port)
        sent = len(board.telemetry)
        out_dxl, out_imu, ticked = board.run(int(now * 1e6), got_dxl, got_imu, from_pc)
        _pty_write(port, board.telemetry[sent:])
        if out_dxl:
            dxl.write(out_dxl)
        if out_imu:
            imu.write(out_imu)
        if ticked:
            if last_tick is not None:
                periods.append(now - last_tick)
            last_tick = now
            pitch, roll = board.imu_seen()
            core = board.fw.app.core
            beta = [2 * math.pi * core.enc_count[k] / COUNTS_PER_REV for k in range(2)]
            x, y = kinematics.position_from_motor_angles(params, beta)  # eq. (2): p = J beta
            tilt = (pitch - offsets[0], roll - offsets[1])
            log.t.append(now)
            # a state whose wheel position (R psi1, r psi2) is the encoders' eq. (2) position
            log.state.append([tilt[0], tilt[1], x / params.R - tilt[0], y / params.r - tilt[1],
                              0.0, 0.0, 0.0, 0.0])  # fmt: skip
            log.xy.append([x, y])  # no snapshot in real time: the encoders' position
            log.imu.append((pitch, roll))
            log.v_cmd.append(board.v_cmd)
            log.attitude.append(tilt)
            log.cmd.append(board.commands((math.nan, math.nan)))
            if watch is not None:  # appends to the watcher's queue, nothing more
                watch.offer_state(now, log.state[-1], log.xy[-1])
                watch.offer_telemetry(bytes(board.telemetry[watched:]))
                watched = len(board.telemetry)
            if progress is not None and len(log.t) % TICKS_PER_S == 0:
                progress(now)
        # wait for bytes from either device or for the next tick, whichever is first: a
        # servo's answer then reaches the firmware as soon as the pty delivers it. The
        # last SPIN_BEFORE_TICK_S before a tick is polled: select() wakes late here
        left = board.next_tick_us * 1e-6 - (time.monotonic() - start)
        timeout = min(left - SPIN_BEFORE_TICK_S, 2e-3) if left > SPIN_BEFORE_TICK_S else 0.0
        fds = [dxl.fileno(), imu.fileno()] + ([port.master] if port is not None else [])
        select.select(fds, [], [], timeout)
    run = _run(sc, log, board, robot.params)
    run.extra["tick_periods_s"] = periods
    return run


def _pty_read(port: RawPty | None) -> bytes:
    if port is None:
        return b""
    try:
        return os.read(port.master, 4096)
    except (BlockingIOError, OSError):  # nothing waiting, or no client has it open
        return b""


def _pty_write(port: RawPty | None, data: bytes) -> None:
    if port is not None and data:
        try:
            os.write(port.master, bytes(data))
        except (BlockingIOError, OSError):  # nobody reads: a serial line loses it too
            pass


def _run(
    sc: Scenario,
    log: _Log,
    board: _Board,
    params: PlantParams,
) -> Run:
    if not log.t:
        raise RuntimeError("firmware-in-the-loop: the run ended before the first tick")
    state = np.array(log.state, dtype=float)
    xy = np.array(log.xy, dtype=float)  # the plant's: R psi1, r psi2 plus what the contact slid
    app = board.fw.app
    status = np.array(board.status[1:], dtype=np.int64).reshape(-1, 4)
    row = np.searchsorted(status[:, 0], np.round(np.array(log.t) * 1e6), side="right") - 1
    names = {
        "app_state_name": (1, app_state_name),
        "app_fault_name": (2, app_fault_name),
        "core_fault_name": (3, core_fault_name),
    }
    recorded: dict[str, Any] = dict(
        zip(TARGET_COLUMNS, np.array(log.cmd, dtype=float).T, strict=True)
    )
    # the firmware's u through the gear: what it commanded of each motor
    u = np.array([recorded["u1_Nm"], recorded["u2_Nm"]], dtype=float)
    torque = commanded_motor_torque(params, u)
    for column, (j, name) in names.items():  # before the first tick: unknown (empty)
        recorded[column] = [name(int(status[k, j])) if k >= 0 else None for k in row]
    return Run(
        scenario=sc,
        t=np.array(log.t),
        state=state,
        xy=xy,
        v_cmd=np.array(log.v_cmd, dtype=float),
        imu_pitch_roll=np.array(log.imu, dtype=float),
        attitude=np.array(log.attitude, dtype=float),
        faults=board.faults,
        lifted_off=log.lifted,
        slip_time_s=log.slip_periods * CONTROL_PERIOD_US * 1e-6,
        motor_torque=torque,
        extra={
            # the telemetry bytes are decoded when a log is written
            "log": recorded | {"telemetry": bytes(board.telemetry)},
        },
        firmware=FirmwareRecord(
            state=board.fw.state,
            fault=FirmwareFault.of(app.fault, app.core.fault) if app.fault else None,
            fault_id=int(app.fault_id),
            fault_info=int(app.fault_info),
            counters=dict(last.counters) if (last := last_frame(board.telemetry)) else {},
            torque_off_s=None if board.torque_off_us is None else board.torque_off_us * 1e-6,
            telemetry_frames=good_frames(board.telemetry),
        ),
    )
