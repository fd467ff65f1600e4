"""The options of the simulated chip's bench tools (docs/debugging.md): ``--gdb PORT``
(simavr's gdb stub), ``--vcd FILE`` and ``--vcd-pin PIN`` (a value-change dump,
sim_hw/avr/vcd.py), shared by ``omburo run --target simavr``, ``omburo virtual-board`` and
``omburo compare`` (``--gdb``); and ``--foxglove [PORT]`` (the live view, host/live.py), which
every real-time path shares (sim-hw, run, virtual-board, monitor)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from omburo.host.cli import UsageError, integer

if TYPE_CHECKING:
    from omburo.host.live import LiveView


def add_gdb_argument(p: argparse.ArgumentParser, only: str = "") -> None:
    """Add ``--gdb PORT`` to ``p`` (``omburo compare`` has it alone)."""
    p.add_argument(
        "--gdb",
        type=integer(1, 65535),
        metavar="PORT",
        help=f"{only}start simavr's gdb stub on TCP PORT and hold the chip at reset until "
        "avr-gdb connects (target remote :PORT) and continues; simulated time stops while "
        "the debugger holds the chip (docs/debugging.md)",
    )


def add_chip_tool_arguments(p: argparse.ArgumentParser, only: str = "") -> None:
    """Add ``--gdb``, ``--vcd`` and ``--vcd-pin`` to ``p``; ``only`` prefixes their help
    (e.g. "--target simavr: ")."""
    add_gdb_argument(p, only)
    p.add_argument(
        "--vcd",
        type=Path,
        metavar="FILE",
        help=f"{only}write a value-change dump of the chip's pins and USART bytes to FILE "
        "(GTKWave, PulseView; docs/debugging.md)",
    )
    p.add_argument(
        "--vcd-pin",
        action="append",
        metavar="PIN",
        help="with --vcd: a pin to add to the dump, e.g. PH5 (repeatable; the robot file's "
        "RS-485 direction pin is always in it)",
    )


def add_foxglove_argument(p: argparse.ArgumentParser, only: str = "") -> None:
    """Add ``--foxglove [PORT]`` (the live view, host/live.py) to ``p``."""
    from omburo.host.live import DEFAULT_PORT, HELP

    p.add_argument("--foxglove", type=integer(0, 65535), nargs="?", const=DEFAULT_PORT,
                   metavar="PORT", help=only + HELP)  # fmt: skip


def open_live_view(port: int | None, who: str) -> LiveView | None:
    """The live view of ``--foxglove PORT`` (None without the option), its address said on
    stderr; a port that cannot be bound is a usage error naming it."""
    if port is None:
        return None
    from omburo.host.live import LiveView

    try:
        view = LiveView(port)
    except OSError as exc:
        raise UsageError(str(exc)) from None
    print(f"omburo {who}: live view on {view.url} (Foxglove: Open connection, Foxglove "
          "WebSocket; docs/live-view.md)", file=sys.stderr, flush=True)  # fmt: skip
    return view
