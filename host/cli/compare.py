"""``omburo compare``: firmware side by side on the same simulated robot.

Runs the paper's experiments on each ATmega2560 image in simavr (``--elf``, each with its
own ``--robot`` file, paired in order; this project's firmware first unless
``--without-ours``), with the same imperfection profile, seed and scenarios (each held
upright until its own ``--hold-s``, as each is held until it has booted), and prints one
table: a row per metric, a column per firmware, the paper's figure beside. ``--out``
writes one figure per experiment. ``--gdb PORT`` holds each run's chip for avr-gdb
(docs/debugging.md). An image without a command port cannot take a velocity
reference: its cells say so (docs/foreign-firmware.md).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from omburo.host.cli import UsageError, emit, existing_path, output_dir, seconds, seed
from omburo.host.cli.chip_tools import add_gdb_argument
from omburo.sim_hw.runtime.cli import HOLD_HELP, hold_seconds


def run(args: argparse.Namespace) -> int:
    from omburo.host.experiments import compare

    exps = tuple(e for e in args.experiments.split(",") if e)
    try:
        fws = compare.firmwares(args.elf, args.robot, args.hold_s, ours=not args.without_ours)
        for e in exps:
            if e not in compare.COMPARE_EXPERIMENTS:
                known = ", ".join(compare.COMPARE_EXPERIMENTS)
                raise ValueError(f"--experiments {e!r}: one of {known}")

        def say(name: str, label: str) -> None:
            if not args.json:
                print(f"running {name} on {label} ...", file=sys.stderr, flush=True)
            if args.gdb is not None:  # each run waits for its own session
                print(f"omburo compare: {name} on {label} held at reset; avr-gdb IMAGE -ex "
                      f"'target remote :{args.gdb}' (docs/debugging.md)", file=sys.stderr,
                      flush=True)  # fmt: skip

        r = compare.compare(fws, exps, args.seed, args.profile, args.duration, args.out, say,
                            args.gdb)  # fmt: skip
    except ValueError as exc:  # UnsupportedScenarioError is caught per cell inside
        raise UsageError(str(exc)) from None
    r["table"] = compare.table(r)

    def text(res: dict[str, Any]) -> str:
        plots = [e["plot"] for e in res["experiments"] if "plot" in e]
        return res["table"] + ("\n\nfigures:\n" + "\n".join(plots) if plots else "")

    emit(r, args.json, text)
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser(
        "compare",
        help="firmware side by side: the paper's experiments on each image in simavr",
        description=__doc__,
    )
    p.add_argument("--elf", type=existing_path, action="append", default=[],
                   help="an ATmega2560 image, ELF or HEX (repeatable)")  # fmt: skip
    p.add_argument("--robot", type=existing_path, action="append", default=[],
                   help="the robot file of the --elf at the same place (repeatable)")  # fmt: skip
    p.add_argument("--without-ours", action="store_true",
                   help="leave this project's firmware out")  # fmt: skip
    p.add_argument("--experiments", default=",".join(
        ("station-keeping", "disturbance", "velocity-tracking", "path-following", "incline")),
        help="comma-separated subset of the five experiments")  # fmt: skip
    p.add_argument("--profile", default="realistic", help="imperfection profile (docs/model.md)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--duration", type=seconds, help="seconds per run (default: the scenario's)")
    p.add_argument("--hold-s", type=hold_seconds, action="append", default=[], metavar="T",
                   help=HOLD_HELP + "; once for all, or once per firmware in order (this "
                   "project's first), as each is held until it has booted")  # fmt: skip
    p.add_argument("--out", type=output_dir, help="folder for one figure per experiment")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_gdb_argument(p, "each run in turn: ")
    p.set_defaults(func=run)
