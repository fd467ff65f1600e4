"""Hardware in the loop: a board running this project's firmware against the simulated robot.

The board's servo USART and IMU USART reach this PC through serial adapters (docs/hil.md);
``omburo sim-hw --dxl-port --imu-port`` plays the servos, the IMU and the physics on them in
real time, as a child process of the run. The board's command port (its USB serial) carries
the references to it and its telemetry frames back. ``omburo virtual-board`` stands in for
the board (the same ELF in simavr, its USARTs on ptys).

A run:

1. the ports are checked (each must exist), sim-hw starts on the bus and IMU ports with the
   scenario's robot (``sim_hw_args``, the same options the host target gives) and a state
   log (``--state-log``: the engine's true state with ``time.monotonic()`` stamps);
2. the board is reset: DTR dropped for ``RESET_PULSE_S`` and raised again, as avrdude does
   before an upload (on a pty, which has no modem lines, the port's speed goes to 0 baud
   and back: termios B0 is POSIX's way to drop DTR, and the virtual board watches for it);
3. the first telemetry frame must come within ``ANSWER_TIMEOUT_S``: none is refused as a
   board that does not answer, a frame of another schema (the hash in the frame) as a board
   running other firmware;
4. for ``duration_s`` of wall clock: the scenario's velocity reference goes out as
   SET_VELOCITY commands whenever it changes (looked at once a control period), every
   frame is kept with its arrival time; then a DISARM leaves the board with torque off;
5. sim-hw stops; each frame gets the robot's true state interpolated at its arrival time.

The ``Run`` holds, per frame, the true state (``state``, ``xy``, ``attitude``: the metrics
and figures are those of the other targets) beside what the board saw (``imu_pitch_roll``,
the core's theta) and its telemetry (``extra["telemetry"]``).
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from omburo.host.firmware.facts import CONTROL_PERIOD_S
from omburo.host.firmware.faults import FirmwareFault
from omburo.host.firmware.telemetry import (
    TELEMETRY_BAUD,
    TelemetryFrame,
    TelemetryStream,
    disarm_command,
    velocity_command,
)
from omburo.host.targets.result import FirmwareRecord, Progress, Run, Watch, commanded_motor_torque
from omburo.host.targets.robot import robot_for, sim_hw_args
from omburo.host.targets.scenario import Scenario
from omburo.sim_hw.devices.sensors import true_euler
from omburo.sim_hw.plant.params import PAPER, PlantParams
from omburo.sim_hw.runtime.client import SimHwProcess
from omburo.sim_hw.runtime.device_process import STATE_LOG_FIELDS
from omburo.sim_hw.runtime.scheduling import realtime_scheduling

# avrdude's arduino/wiring programmers hold DTR low 50 ms, then wait 50 ms (ser_set_dtr_rts)
RESET_PULSE_S = 0.05
# A board's first frame: the bootloader (the Mega's stk500v2 waits about 1 s for an upload
# after a reset), then one frame per period from boot (docs/telemetry.md). 3 s covers both.
ANSWER_TIMEOUT_S = 3.0
APP_STATE_RUN = "run"  # the telemetry's name of APP_STATE_RUN (facts.APP_STATE_NAMES)
# sim-hw answers a servo request within the bus timeout only when it is scheduled at once:
# it and the runner take SCHED_FIFO where permitted, as the host target's real time does
RT_PRIORITY = 50


class BoardError(ValueError):
    """The board or one of its ports is refused; the message names the port and why."""


def check_port(option: str, path: str | None) -> str:
    """``path`` if it names an existing device, else a ``BoardError`` naming ``option``."""
    if not path:
        raise BoardError(f"{option}: required with --target board (docs/hil.md)")
    if not os.path.exists(path):
        raise BoardError(
            f"{option} {path}: no such device (plugged in? ls /dev/ttyACM* /dev/ttyUSB*)"
        )
    return path


def reset_board(link: Any, pulse_s: float = RESET_PULSE_S) -> str:
    """Reset the board on ``link`` (a pyserial port) as avrdude does: DTR low, then high.

    Returns how: ``"dtr"`` (modem lines), or ``"b0"`` (a pty: 0 baud and back).
    """
    import termios

    try:
        link.dtr = False
        link.rts = False
        time.sleep(pulse_s)
        link.dtr = True
        link.rts = True
        how = "dtr"
    except OSError:  # no modem lines (a pty): drop DTR the POSIX way, speed B0
        fd = link.fileno()
        attrs = termios.tcgetattr(fd)
        speed = attrs[4]
        attrs[4] = attrs[5] = termios.B0
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
        time.sleep(pulse_s)
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
        how = "b0"
    time.sleep(pulse_s)
    link.reset_input_buffer()  # what the board sent before its reset
    return how


def wait_for_answer(
    link: Any, port: str, timeout_s: float = ANSWER_TIMEOUT_S
) -> tuple[TelemetryStream, list[tuple[float, TelemetryFrame]]]:
    """The first telemetry frames of ``link`` within ``timeout_s``, each with its arrival.

    Raises
    ------
    BoardError
        No frame came (the message says what else came, if anything), or the frames are of
        another telemetry schema.
    """
    stream = TelemetryStream()
    deadline = time.monotonic() + timeout_s
    seen = 0
    while time.monotonic() < deadline:
        chunk = link.read(4096)
        seen += len(chunk)
        frames = stream.feed(chunk)
        if stream.other_schema is not None:
            raise BoardError(
                f"--board-port {port}: the board answers {stream.other_schema}: "
                "flash this checkout's firmware (make flash)"
            )
        if frames:
            now = time.monotonic()
            return stream, [(now, f) for f in frames]
    what = f"{seen} bytes that are no telemetry frame" if seen else "nothing"
    raise BoardError(
        f"--board-port {port}: the board does not answer (no telemetry frame "
        f"within {timeout_s:g} s, {what}): is it this project's firmware, "
        "running, on this port?"
    )


def read_state_log(path: str | Path) -> np.ndarray:
    """The records of sim-hw's ``--state-log`` (N x STATE_LOG_FIELDS float64)."""
    data = Path(path).read_bytes()
    n = len(data) // (8 * STATE_LOG_FIELDS)
    if n == 0:
        return np.zeros((0, STATE_LOG_FIELDS))
    return np.array(
        struct.unpack(f"<{n * STATE_LOG_FIELDS}d", data[: n * 8 * STATE_LOG_FIELDS]), dtype=float
    ).reshape(n, STATE_LOG_FIELDS)


def board_sim_hw_args(
    sc: Scenario,
    seed: int,
    dxl_port: str,
    imu_port: str,
    state_log: str,
    robot_file: str | None = None,
    params: PlantParams = PAPER,
) -> list[str]:
    """The sim-hw options of a board run: the scenario's robot (as the host target gives
    it), on the given ports, with a state log and, optionally, a robot file."""
    args = sim_hw_args(robot_for(sc, seed, params))
    args += [f"--dxl-port={dxl_port}", f"--imu-port={imu_port}", f"--state-log={state_log}"]
    if robot_file is not None:
        args.append(f"--robot={robot_file}")
    return args


class _Commands:
    """The engineer's PC on the command port: the scenario's velocity, once per change."""

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.v = (0.0, 0.0)

    def due(self, t_s: float) -> bytes:
        if self.sc.velocity is None:
            return b""
        v = tuple(float(x) for x in self.sc.velocity(t_s))
        if v == self.v:
            return b""
        self.v = (v[0], v[1])
        return velocity_command(*self.v)


def run_board(
    sc: Scenario,
    seed: int = 0,
    board_port: str | None = None,
    dxl_port: str | None = None,
    imu_port: str | None = None,
    robot_file: str | None = None,
    params: PlantParams = PAPER,
    progress: Progress | None = None,
    answer_timeout_s: float = ANSWER_TIMEOUT_S,
    watch: Watch | None = None,
) -> Run:
    """Run one scenario on a board against sim-hw on its bus and IMU ports (real time).

    Parameters
    ----------
    sc : Scenario
        What to run, for ``sc.duration_s`` of wall clock after the board answered.
    seed : int
        Seed of the simulated robot's random choices.
    board_port, dxl_port, imu_port : str
        The board's command port, and the serial devices wired to its servo and IMU USARTs.
    robot_file : str or None
        A robot file for sim-hw (the servos' and IMU's power-on settings).
    params : PlantParams
        Table II's (sim-hw simulates the paper's robot).
    progress : callable, optional
        Called with the run's time (s) about once a second.
    answer_timeout_s : float
        How long the board has, after its reset, to send a telemetry frame.
    watch : Watch or None
        Handed the board's telemetry bytes as they arrive (the live view).

    Returns
    -------
    Run

    Raises
    ------
    BoardError
        A missing port, a board that does not answer or answers another schema, sim-hw
        that cannot use a port (each message names the port).
    """
    import serial

    board_port = check_port("--board-port", board_port)
    dxl_port = check_port("--dxl-port", dxl_port)
    imu_port = check_port("--imu-port", imu_port)
    if len({os.path.realpath(p) for p in (board_port, dxl_port, imu_port)}) != 3:
        raise BoardError("--board-port, --dxl-port, --imu-port: three different devices")
    try:
        link = serial.Serial(board_port, baudrate=TELEMETRY_BAUD, timeout=0.01, write_timeout=1.0)
    except (serial.SerialException, OSError) as exc:
        raise BoardError(f"--board-port {board_port}: cannot open it ({exc})") from None
    frames: list[tuple[float, TelemetryFrame]] = []
    sent: list[tuple[float, tuple[float, float]]] = [(0.0, (0.0, 0.0))]
    with tempfile.TemporaryDirectory(prefix="omburo-board-") as tmp:
        log_path = os.path.join(tmp, "state.bin")
        args = board_sim_hw_args(sc, seed, dxl_port, imu_port, log_path, robot_file, params)
        try:
            # Ctrl-C while sim-hw starts would leave it without an owner: held until the
            # process is ours (then it is stopped on the way out)
            # (sim-hw inherits the mask: it is stopped with SIGTERM by its owner)
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            try:
                proc = SimHwProcess(args)
            except RuntimeError as exc:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
                last = str(exc).strip().splitlines()[-1] if str(exc).strip() else str(exc)
                raise BoardError(last.removeprefix("sim-hw did not start: ")) from None
            sim_hw_pid = proc.proc.pid
            with proc, realtime_scheduling(proc.proc.pid, RT_PRIORITY) as notes:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # acts from here
                try:
                    how = reset_board(link)
                    reset_at = time.monotonic()
                    stream, first = wait_for_answer(link, board_port, answer_timeout_s)
                    frames += first
                    link.timeout = 0.002  # reads wait at most this long: commands on time
                    start = time.monotonic()
                    commands = _Commands(sc)
                    next_cmd = start
                    next_progress = start + 1.0
                    while (now := time.monotonic()) - start < sc.duration_s:
                        if now >= next_cmd:
                            cmd = commands.due(now - start)
                            if cmd:
                                link.write(cmd)
                                sent.append((now, commands.v))
                            next_cmd += CONTROL_PERIOD_S
                        chunk = link.read(link.in_waiting or 1)
                        if chunk:
                            t = time.monotonic()
                            frames += [(t, f) for f in stream.feed(chunk)]
                            if watch is not None:
                                watch.offer_telemetry(chunk)
                        if progress is not None and now >= next_progress:
                            progress(now - start)
                            next_progress += 1.0
                finally:  # done or Ctrl-C: the board leaves the run with torque off, before
                    # sim-hw stops (its servos would otherwise time out first)
                    with contextlib.suppress(Exception):
                        link.write(disarm_command())
                        link.flush()
                        time.sleep(2 * CONTROL_PERIOD_S)  # the board reads it
                sim_stderr = proc.stderr()
                latency = proc.info.get("latency")
                tuning = "; ".join(notes)
        except KeyboardInterrupt:  # Ctrl-C: the board was disarmed, sim-hw stopped
            print(
                "omburo run: interrupted: the board was sent DISARM and sim-hw stopped",
                file=sys.stderr,
            )
            raise SystemExit(130) from None
        finally:
            link.close()
        log = read_state_log(log_path)
    if len(log) < 2 or not frames:
        raise RuntimeError("board: no state from sim-hw or no frame from the board")
    run = _run(
        sc, params, frames, sent, log, start, stream, how, start - reset_at, sim_stderr, latency
    )
    run.extra["realtime_tuning"] = tuning
    run.extra["sim_hw_pid"] = sim_hw_pid
    return run


def _run(
    sc: Scenario,
    params: PlantParams,
    frames: list[tuple[float, TelemetryFrame]],
    sent: list[tuple[float, tuple[float, float]]],
    log: np.ndarray,
    start: float,
    stream: TelemetryStream,
    reset_how: str,
    answer_s: float,
    sim_stderr: str,
    latency: Any,
) -> Run:
    # the run's time 0 is the release of the simulated robot (sim-hw's engine time 0)
    t0 = float(log[0, 0] - log[0, 1])
    arrival = np.array([a for a, _ in frames])
    keep = (arrival >= log[0, 0]) & (arrival <= log[-1, 0])
    arrival = arrival[keep]
    kept = [f for (_, f), k in zip(frames, keep, strict=True) if k]
    state = np.column_stack([np.interp(arrival, log[:, 0], log[:, 2 + j]) for j in range(8)])
    # the plant's own position (rolling plus slid distance), logged beside the state
    xy = np.column_stack([np.interp(arrival, log[:, 0], log[:, 11 + j]) for j in range(2)])
    att = []
    for s in state:
        roll, pitch, _ = true_euler(s, sc.incline)
        att.append((pitch, roll))
    sent_t = np.array([t for t, _ in sent])
    idx = np.searchsorted(sent_t, arrival, side="right") - 1
    v_cmd = np.array([sent[max(0, i)][1] for i in idx], dtype=float)
    faults = {FirmwareFault.of(f.app_fault, f.core_fault) for f in kept if f.app_fault}
    first_fault = next((a for a, f in zip(arrival, kept, strict=True) if f.app_fault), None)
    run_at = next(
        (a for a, f in zip(arrival, kept, strict=True) if f.state_name == APP_STATE_RUN), None
    )
    last = kept[-1]
    return Run(
        scenario=sc,
        t=arrival - t0,
        state=state,
        xy=xy,
        v_cmd=v_cmd,
        imu_pitch_roll=np.array([f.theta_rad for f in kept], dtype=float),
        attitude=np.array(att, dtype=float),
        faults=faults,
        # what the board's firmware commanded of each motor, as its frames say (its u
        # through the gear)
        motor_torque=commanded_motor_torque(
            params, np.array([f.u_Nm for f in kept], dtype=float).T
        ),
        firmware=FirmwareRecord(
            state=last.state_name,
            fault=FirmwareFault.of(last.app_fault, last.core_fault) if last.app_fault else None,
            fault_id=last.fault_id,
            fault_info=last.fault_info,
            counters=dict(last.counters),
            torque_off_s=None if first_fault is None else float(first_fault - t0),
            telemetry_frames=len(kept),
        ),
        extra={
            "log": {"frames": kept},  # a frame per row: what the board said of itself
            "lost_frames": int(
                sum((b.seq - a.seq - 1) % 65536 for a, b in itertools.pairwise(kept))
            ),
            "bad_frames": dict(stream.errors),
            "armed_s": None if run_at is None else float(run_at - t0),
            "answered_after_reset_s": answer_s,
            "reset": reset_how,
            "sim_hw_fell": "fell" in sim_stderr,
            "adapter_latency": latency,
            "run_start_s": float(start - t0),
        },
    )
