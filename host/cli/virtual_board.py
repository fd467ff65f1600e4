"""``omburo virtual-board``: a simulated Mega 2560 on pseudo-terminals, paced to the wall clock.

Runs an ATmega2560 image in simavr, each USART of the robot file (default
robots/omburo.toml) on a pty of its own, and prints one JSON line naming them:
``{"telemetry": PTY, "dynamixel": PTY, "imu": PTY}``. Then it runs until Ctrl-C, SIGTERM
or ``--duration``; ``--eeprom FILE`` keeps the chip's EEPROM (the firmware's saved
parameters) in a file across runs. The default image is this project's firmware built
for the robot file and for ptys, whose servo answers come later than on a board's wires
(``make firmware DXL_TIMEOUT_US=N``, N sim_hw/avr/virtual_board.py's PTY_DXL_TIMEOUT_US; made
when missing or stale). Point ``omburo sim-hw --dxl-port --imu-port`` at its bus and IMU
ptys and ``omburo monitor``, ``omburo param`` or ``omburo run --target board`` at its
telemetry pty (docs/hil.md).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

from omburo.host.cli import UsageError, output_file
from omburo.host.cli.chip_tools import (
    add_chip_tool_arguments,
    add_foxglove_argument,
    open_live_view,
)
from omburo.sim_hw.avr.virtual_board import PTY_DXL_TIMEOUT_US

ROOT = Path(__file__).resolve().parents[2]


def run(args: argparse.Namespace) -> int:
    from omburo.sim_hw.avr.chip import AvrError, Mega2560
    from omburo.sim_hw.avr.vcd import check_trace_options, watch_trace_pins, write_vcd
    from omburo.sim_hw.avr.virtual_board import VirtualBoard, pairing_note
    from omburo.sim_hw.robot_file import RobotFileError, load_robot

    if args.duration is not None and not (0 < args.duration < 1e7):
        raise UsageError(f"--duration {args.duration}: a positive number of seconds")
    if not 0 <= args.rt_priority <= 99:
        raise UsageError(f"--rt-priority {args.rt_priority}: 0 (normal) or 1..99")
    try:
        robot = load_robot(args.robot)
    except RobotFileError as exc:
        raise UsageError(f"--robot {exc}") from None
    if args.elf is None:  # this firmware for these ptys and this robot file (docs/hil.md)
        import subprocess

        from omburo.host.targets.simavr import build_elf

        try:
            image = build_elf(args.robot, PTY_DXL_TIMEOUT_US)
        except subprocess.CalledProcessError:
            raise UsageError("make firmware failed (its errors above)") from None
        print(f"omburo virtual-board: {image.relative_to(ROOT)}, this firmware for ptys (servo "
              f"bus timeout {PTY_DXL_TIMEOUT_US} us)", file=sys.stderr, flush=True)  # fmt: skip
    else:
        image = args.elf
        if not Path(image).is_file():
            raise UsageError(f"--elf {image}: no such file")
        note = pairing_note(image)
        if note is not None:
            print(f"omburo virtual-board: {note}", file=sys.stderr, flush=True)
    if args.vcd is not None or args.vcd_pin:
        if args.vcd is None:
            raise UsageError("--vcd-pin: only with --vcd FILE")
        try:
            check_trace_options(args.vcd, args.vcd_pin or ())
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    traced: dict[str, tuple[str, int]] = {}

    def prepare(target: Mega2560) -> None:  # each fresh chip: at start and at each reset
        if args.vcd is not None:
            traced.update(watch_trace_pins(target, robot, args.vcd_pin or ()))
        if args.gdb is not None:
            try:
                target.gdb(args.gdb)
            except AvrError as exc:
                raise UsageError(f"--gdb {args.gdb}: {exc}") from None
            print(f"omburo virtual-board: held at reset; avr-gdb {image} -ex 'target remote "
                  f":{args.gdb}' (docs/debugging.md)", file=sys.stderr, flush=True)  # fmt: skip

    try:
        board = VirtualBoard(image, robot, prepare=prepare, eeprom_file=args.eeprom)
    except AvrError as exc:
        raise UsageError(f"--elf {image}: {exc}") from None
    if args.rt_priority:
        import os

        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
            note = f"SCHED_FIFO {args.rt_priority}"
        except OSError as exc:  # EPERM without CAP_SYS_NICE
            note = f"SCHED_FIFO not permitted ({exc.strerror}): normal scheduling"
        print(f"omburo virtual-board: {note}", file=sys.stderr, flush=True)
    stopping = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(True))
    view = open_live_view(args.foxglove, "virtual-board")
    tap = None
    if view is not None:  # the firmware's telemetry, as it leaves the chip

        def tap(role: str, data: bytes) -> None:
            if role == "telemetry":
                view.offer_telemetry(data)

    print(json.dumps(board.ports()), flush=True)
    try:
        board.run(args.duration, stop=lambda: bool(stopping), tap=tap)
    except AvrError as exc:
        print(f"omburo virtual-board: {exc}", file=sys.stderr)
        return 1
    finally:
        if args.vcd is not None:  # the chip since its last reset
            write_vcd(args.vcd, board.target, traced, {u: r for r, u in robot.roles().items()})
        board.close()
        if view is not None:
            view.close()
    if board.behind_s > 0:
        print(
            f"omburo virtual-board: fell up to {board.behind_s * 1e3:.0f} ms behind the wall clock",
            file=sys.stderr,
        )
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "virtual-board",
        help="a simulated Mega 2560 running an image, its USARTs on ptys (real time)",
        description=__doc__,
    )
    p.add_argument("--elf", type=Path, help="the ATmega2560 ELF or HEX (default: this firmware, "
                   "built for the robot file and for ptys: make firmware DXL_TIMEOUT_US="
                   f"{PTY_DXL_TIMEOUT_US})")  # fmt: skip
    p.add_argument(
        "--robot",
        type=Path,
        default=ROOT / "robots" / "omburo.toml",
        help="the robot file: which USART is which (default robots/omburo.toml)",
    )
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--eeprom", type=output_file, metavar="FILE",
                   help="the chip's EEPROM (the saved parameters, docs/parameters.md) in FILE: "
                   "loaded at start when it exists, written after each save (default: erased "
                   "at start, kept over resets)")  # fmt: skip
    p.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="run under SCHED_FIFO priority N (1..99; root or CAP_SYS_NICE), so that a loaded "
        "machine does not leave simavr behind the wall clock (default 0: normal)",
    )
    add_chip_tool_arguments(p)
    add_foxglove_argument(p)
    p.set_defaults(func=run)
