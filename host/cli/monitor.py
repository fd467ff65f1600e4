"""``omburo monitor PORT``: the telemetry of a real board (or of a simulated one), live,
and commands to it.

Reads the firmware's telemetry frames (docs/telemetry.md) from a serial port with pyserial
(the Mega's USB serial is /dev/ttyACM0; any pty works the same), shows a compact text
dashboard (state, body angles, encoders, goal torques, u, faults, error counters) and writes
every frame to a CSV log in the layout simulated runs use (docs/logs.md). Bad frames are
counted, never fatal.

Commands (docs/telemetry.md, "Commands to the board"): ``--reset`` restarts the board first
(DTR pulse, host/targets/board.py: the only way back from FAULT to an armed run),
``--velocity VX,VY`` sends a velocity reference, ``--disarm`` turns the torque off;
``--stdin`` takes the same as lines on standard input while it runs (``velocity VX VY``,
``disarm``, ``reset``). ``--json`` prints one JSON line per frame (``{"frame": {...}}``) and
per command sent (``{"sent": ...}``) and, last, the summary object.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omburo.host.cli import UsageError, baud, emit, number, output_file
from omburo.host.cli.chip_tools import add_foxglove_argument, open_live_view
from omburo.host.experiments.logs import FRAME_COLUMNS, CsvLog, frame_row
from omburo.host.firmware.telemetry import (
    TELEMETRY_BAUD,
    TelemetryFrame,
    TelemetryStream,
    disarm_command,
    velocity_command,
)

Command = tuple[str, tuple[float, ...]]  # ("velocity", (vx, vy)), ("disarm", ()), ("reset", ())


def parse_command(text: str) -> Command:
    """One command line: ``velocity VX VY`` (m/s), ``disarm`` or ``reset``.

    Raises
    ------
    ValueError
        Naming what is wrong with the line.
    """
    words = text.replace(",", " ").split()
    if not words:
        raise ValueError("an empty command")
    name, rest = words[0].lower(), words[1:]
    if name in ("disarm", "reset") and not rest:
        return name, ()
    if name == "velocity" and len(rest) == 2:
        try:
            v = tuple(float(w) for w in rest)
        except ValueError:
            raise ValueError(f"{text.strip()!r}: velocity takes two numbers (m/s)") from None
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"{text.strip()!r}: velocity takes finite numbers")
        return name, v
    raise ValueError(f"{text.strip()!r}: one of 'velocity VX VY', 'disarm', 'reset'")


def send_command(link: Any, cmd: Command) -> None:
    """Send one command on an open port (``reset``: the DTR pulse)."""
    name, args = cmd
    if name == "reset":
        from omburo.host.targets.board import reset_board

        reset_board(link)
    elif name == "disarm":
        link.write(disarm_command())
    else:
        link.write(velocity_command(*args))
    link.flush()


def dashboard(f: TelemetryFrame, frames: int, errors: dict[str, int], lost: int) -> str:
    th = [math.degrees(v) for v in f.theta_rad]
    g = f.goal_torque_units
    counters = " ".join(f"{k}={v}" for k, v in f.counters.items() if v)
    return (
        f"#{f.seq:5d} t={f.t_us / 1e6:8.3f}s {f.state_name:5s} core={f.core_fault_name:9s} "
        f"app={f.app_fault_name:13s} pitch={th[0]:+7.2f} roll={th[1]:+7.2f} deg "
        f"enc={f.enc_pos[0]:4d},{f.enc_pos[1]:4d} goal={g[0]:+5d},{g[1]:+5d} "
        f"| frames={frames} lost={lost} bad={sum(errors.values())} {counters}"
    )


def monitor(
    port: str,
    baud: int,
    duration: float | None,
    log: Path | None,
    out=None,
    commands: list[Command] | None = None,
    stdin: Any = None,
    json_lines: Any = None,
    watch: Callable[[bytes], None] | None = None,
) -> dict[str, Any]:
    """Read (and command) the board on ``port`` until ``duration`` or Ctrl-C.

    Parameters
    ----------
    port, baud : str, int
        The serial port and its rate.
    duration : float or None
        Seconds to run (None: until Ctrl-C).
    log : Path or None
        CSV of every frame.
    out : text stream or None
        Where the dashboard goes.
    commands : list of Command
        Sent once the port is open, in order.
    stdin : text stream or None
        More command lines, read while it runs.
    json_lines : text stream or None
        Where a JSON line per frame and per command goes.
    watch : callable or None
        Handed the port's bytes as they are read (the live view); it must not block.

    Returns
    -------
    dict
        The summary: frames, lost, bad frames, the last frame, commands sent.
    """
    import serial  # pyserial: the same on /dev/ttyACM0 and on a pty

    try:
        link = serial.Serial(port, baudrate=baud, timeout=0.05)
    except (serial.SerialException, OSError) as exc:
        raise UsageError(f"cannot open {port}: {exc}") from None
    # pyserial flushes the port's input when it opens it: say when it is ready to listen
    print(f"omburo monitor: reading {port} at {baud} baud", file=sys.stderr, flush=True)
    stream = TelemetryStream()
    sent: list[dict[str, Any]] = []
    t_open = time.monotonic()

    def send(cmd: Command) -> None:
        send_command(link, cmd)
        rec = {"sent": cmd[0], "args": list(cmd[1]), "t_s": round(time.monotonic() - t_open, 4)}
        sent.append(rec)
        if json_lines is not None:
            json_lines.write(json.dumps(rec) + "\n")
            json_lines.flush()

    for cmd in commands or []:
        send(cmd)
    frames = lost = 0
    warned = False
    last: TelemetryFrame | None = None
    show = out is not None and out.isatty()
    start = time.monotonic()
    next_print = start
    writer = None if log is None else CsvLog(log, FRAME_COLUMNS)  # docs/logs.md
    try:
        while duration is None or time.monotonic() - start < duration:
            if stdin is not None and select.select([stdin], [], [], 0)[0]:
                line = stdin.readline()
                if not line:
                    stdin = None  # end of input: keep reading the board
                elif line.strip():
                    try:
                        send(parse_command(line))
                    except ValueError as exc:
                        print(f"omburo monitor: stdin: {exc}", file=sys.stderr, flush=True)
            chunk = link.read(4096)
            if watch is not None and chunk:
                watch(chunk)
            decoded = stream.feed(chunk)
            if stream.other_schema is not None and not warned:
                # once: every frame of the board is refused, and the dashboard stays empty
                print(f"omburo monitor: {port}: {stream.other_schema}; flash the firmware of "
                      "this checkout (make flash) or monitor with the firmware's own checkout",
                      file=sys.stderr, flush=True)  # fmt: skip
                warned = True
            for f in decoded:
                if last is not None:
                    lost += (f.seq - last.seq - 1) % 65536  # a gap in the sequence
                last = f
                frames += 1
                if writer is not None:
                    writer.write(frame_row(f))
                if json_lines is not None:
                    json_lines.write(json.dumps({"frame": {"seq": f.seq, **frame_row(f)}}) + "\n")
            now = time.monotonic()
            if out is not None and last is not None and now >= next_print:
                line = dashboard(last, frames, stream.errors, lost)
                out.write(("\r" + line) if show else (line + "\n"))
                out.flush()
                next_print = now + (0.1 if show else 1.0)
    except KeyboardInterrupt:
        pass
    finally:
        link.close()
        if writer is not None:
            writer.close()
        if show:
            out.write("\n")
    return {
        "port": port,
        "frames": frames,
        "lost": lost,
        "bad_frames": dict(stream.errors),
        "skipped_bytes": stream.skipped,
        "other_schema": None if stream.other_schema is None else str(stream.other_schema),
        "last": None if last is None else frame_row(last),
        "log": None if log is None else str(log),
        "sent": sent,
    }


def _cmd_monitor(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration: must be > 0, got {args.duration}")
    commands: list[Command] = []
    if args.reset:
        commands.append(("reset", ()))
    if args.velocity is not None:
        commands.append(("velocity", args.velocity))
    if args.disarm:
        commands.append(("disarm", ()))
    view = open_live_view(args.foxglove, "monitor")
    try:
        result = monitor(args.port, args.baud, args.duration, args.log,
                         out=None if args.json else sys.stderr, commands=commands,
                         stdin=sys.stdin if args.stdin else None,
                         json_lines=sys.stdout if args.json else None,
                         watch=None if view is None else view.offer_telemetry)  # fmt: skip
    finally:
        if view is not None:
            view.close()

    def text(r: dict[str, Any]) -> str:
        return f"{r['frames']} frames, {r['lost']} lost, bad frames {r['bad_frames'] or 'none'}" + (
            f", log {r['log']}" if r["log"] else ""
        )

    emit(result, args.json, text)
    return 0


def _velocity(text: str) -> tuple[float, float]:
    try:
        _, v = parse_command("velocity " + text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: two numbers VX,VY (m/s)") from None
    return v[0], v[1]


def register(sub: Any) -> None:
    p = sub.add_parser("monitor", help="decode a board's telemetry live (dashboard + CSV log)")
    p.add_argument("port", help="serial port, e.g. /dev/ttyACM0 (the Mega's USB serial)")
    p.add_argument("--baud", type=baud, default=TELEMETRY_BAUD, help="default 115200")
    p.add_argument(
        "--duration",
        type=number(0.0, 1e7, low_open=True),
        help="stop after this many seconds (default: ^C)",
    )
    p.add_argument("--log", type=output_file, help="CSV of every frame")
    p.add_argument("--json", action="store_true",
                   help="JSON lines: a frame or a command sent each, the summary last")  # fmt: skip
    p.add_argument("--velocity", type=_velocity, metavar="VX,VY",
                   help="send this velocity reference (m/s) once the port is open")  # fmt: skip
    p.add_argument("--disarm", action="store_true", help="send DISARM (torque off) at start")
    p.add_argument("--reset", action="store_true",
                   help="reset the board first (DTR pulse; re-arms a board in FAULT)")  # fmt: skip
    p.add_argument("--stdin", action="store_true",
                   help="read commands from stdin while running: 'velocity VX VY', "
                   "'disarm', 'reset'")  # fmt: skip
    add_foxglove_argument(p)
    p.set_defaults(func=_cmd_monitor)
