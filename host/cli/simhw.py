"""``omburo sim-hw``: the simulated servos and IMU on pseudo-terminals
(sim_hw/runtime/device_process.py)."""

from __future__ import annotations

import argparse
from typing import Any

from omburo.host.cli import UsageError
from omburo.host.cli.chip_tools import add_foxglove_argument, open_live_view
from omburo.sim_hw.runtime import cli


def _run(args: argparse.Namespace) -> int:
    try:
        config = cli.config_from_args(args)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.foxglove is not None and args.lockstep:
        raise UsageError("--foxglove: real time only (lockstep time is its client's)")
    view = open_live_view(args.foxglove, "sim-hw")
    try:
        return cli.serve(config, args.lockstep, args.control, trace=args.trace,
                         dxl_port=args.dxl_port, imu_port=args.imu_port,
                         state_log=args.state_log,
                         watch=None if view is None else view.offer_state)  # fmt: skip
    finally:
        if view is not None:
            view.close()


def register(sub: Any) -> None:
    p = sub.add_parser(
        "sim-hw",
        help="two MX-64 servos and a 3DM-GX4-25 on ptys, moved by the simulated robot",
        description="Open a pty for the MX-64 bus and one for the IMU, print one JSON line "
        '{"dynamixel": PATH, "imu": PATH, "control": PATH or null} and run until SIGINT or '
        "SIGTERM. Real time unless --lockstep (docs/sim-hw.md).",
    )
    cli.add_arguments(p)
    add_foxglove_argument(p)
    p.set_defaults(func=_run)
