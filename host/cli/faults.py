"""``omburo faults``: the fault campaign (host/campaigns/faults.py).

A table, JSON and a heat-map.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from omburo.host.campaigns.executor import EXECUTORS, make_executor, run_campaign, run_seeds
from omburo.host.campaigns.faults import (
    FAULT_AT,
    FAULT_TARGETS,
    CellSpec,
    default_cells,
    heatmap,
    run_cell,
    summarize,
    table,
)
from omburo.host.campaigns.journal import Journal, atomic_write_text
from omburo.host.cli import (
    DURATION_MAX_S,
    UsageError,
    count,
    emit,
    interrupt_name,
    interrupt_status,
    journaled,
    number,
    output_dir,
    output_file,
    scheduler_address,
    seed,
)

JOURNAL = "cells.jsonl"
"""In ``--out``: every finished cell, one JSON line each, written as the campaign goes."""


def _cmd_faults(args: argparse.Namespace) -> int:
    if args.target not in FAULT_TARGETS:
        raise UsageError(f"--target {args.target}: software-in-the-loop has no simulated servos, "
                         "IMU or serial links to fault; use host or simavr")  # fmt: skip
    if args.scheduler is not None and args.executor != "dask":
        raise UsageError("--scheduler needs --executor dask")
    identity = {"command": "faults", "duration_s": args.duration, "seed": args.seed,
                "only": sorted(args.only or []), "target": args.target}  # fmt: skip
    return journaled(args.out, JOURNAL, identity, args.resume,
                     lambda journal: _campaign(args, journal))  # fmt: skip


def _resume_hint(args: argparse.Namespace) -> str:
    argv = ["faults", "--duration", f"{args.duration:g}", "--seed", str(args.seed)]
    if args.only:
        argv += ["--only", *args.only]
    return "omburo " + " ".join([*argv, "--out", str(args.out), "--resume"])


def _campaign(args: argparse.Namespace, journal: Journal | None) -> int:
    cells = default_cells()
    if args.only:
        cells = [c for c in cells if c.fault in args.only]
        if not cells:
            raise UsageError(f"--only {args.only}: no such fault kind")
    seeds = run_seeds(args.seed, len(cells))
    specs = [CellSpec(c, s, args.duration, args.target) for c, s in zip(cells, seeds, strict=True)]
    if args.target == "simavr":  # built here once, so that the workers' make is a no-op
        from omburo.host.targets.simavr import build_elf

        build_elf()
    done = {} if journal is None else dict(journal.done)
    if done and not args.json:
        print(f"omburo faults: resuming, {len(done)} of {len(specs)} cells already in "
              f"{journal.path}", file=sys.stderr)  # fmt: skip
    try:
        executor = make_executor(args.executor, args.workers, args.scheduler)
        with executor:
            results = run_campaign(run_cell, specs, executor, desc="fault cells", done=done,
                                   on_result=None if journal is None else journal.add)  # fmt: skip
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:  # an unreachable Dask scheduler (a full disk: main's one line, 1)
        if args.scheduler is None or exc.errno is not None:
            raise
        what = f"--scheduler {args.scheduler}" if args.scheduler else "faults"
        raise UsageError(f"{what}: {exc}") from None
    except KeyboardInterrupt as exc:
        where = (
            f"{len(journal.done)} of {len(specs)} cells kept in {journal.path}; resume with: "
            f"{_resume_hint(args)}"
            if journal is not None
            else "no cells kept (give --out DIR to keep finished cells and --resume them)"
        )
        print(f"omburo faults: stopped by {interrupt_name(exc)}: {where}", file=sys.stderr)
        return interrupt_status(exc)
    result: dict[str, Any] = summarize(results) | {"target": args.target}
    if args.plot is not None:
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        heatmap(result, args.plot)
        result["plot"] = str(args.plot)
    if args.out is not None:
        atomic_write_text(args.out / "faults.json", json.dumps(result, indent=1))
    emit(result, args.json, table)
    return 0 if result["all_rules_met"] else 1


def register(sub: Any) -> None:
    p = sub.add_parser("faults", help="fault campaign: kind x rate, the firmware against faults")
    # the fault comes at 2 s (host/campaigns/faults.py FAULT_AT) and needs time to act
    p.add_argument("--duration", type=number(FAULT_AT + 1.0, DURATION_MAX_S, low_open=True),
                   default=10.0,
                   help="seconds per cell, > 3 (default 10)")  # fmt: skip
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--only", nargs="+", choices=("byte_error", "dropout", "servo_error"))
    p.add_argument("--target", choices=("sil", *FAULT_TARGETS), default="host",
                   help="where the firmware runs: host (the host build) or simavr "
                        "(the AVR ELF); sil has no devices to fault")  # fmt: skip
    p.add_argument("--executor", choices=EXECUTORS, default="process")
    p.add_argument("--workers", type=count, help="local workers (default: CPU count)")
    p.add_argument(
        "--scheduler",
        type=scheduler_address,
        help="a Dask scheduler address (with --executor dask)",
    )
    p.add_argument("--plot", type=output_file, help="heat-map PNG")
    p.add_argument("--out", type=output_dir,
                   help="folder: cells.jsonl (as cells finish) and faults.json")  # fmt: skip
    p.add_argument("--resume", action="store_true",
                   help="finish the campaign in --out: only the cells it lacks")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_faults)
