"""``omburo design``: LQR / PI gain design from host/gains.toml into the firmware's header."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from omburo.host.cli import UsageError, emit, existing_file, output_file
from omburo.host.design.inputs import DEFAULT_TOML, HEADER_PATH


def _text(result: dict[str, Any]) -> str:
    lines = [
        f"method: {result['method']} at {result['rate_hz']:g} Hz",
        f"K (continuous):\n{np.array2string(np.asarray(result['K']), precision=5)}",
        f"K (discrete):\n{np.array2string(np.asarray(result['K_discrete']), precision=5)}",
        f"H (continuous):\n{np.array2string(np.asarray(result['H']), precision=5)}",
        f"H (discrete):\n{np.array2string(np.asarray(result['H_discrete']), precision=5)}",
        "closed-loop |eig| max (sampled): "
        f"{np.max(np.abs(result['eig_closed_loop_discrete'])):.6f}, "
        f"with PI {np.max(np.abs(result['eig_closed_loop_discrete_with_pi'])):.6f}",
        f"peak |tau| from 3 deg: {result['peak_torque_from_3deg_Nm']} N m "
        f"(stall {result['stall_torque_Nm']:.2f} N m)",
    ]
    if "header" in result:
        state = {True: " (matches the design)", False: " (differs from the design)"}
        lines.append(f"header: {result['header']}{state.get(result.get('header_matches'), '')}")
    if "params" in result:
        lines.append(f"parameters: {result['params']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.write and args.check:
        raise UsageError("--write and --check exclude each other")
    if not Path(args.config).is_file():
        raise UsageError(f"--config: no file {args.config}")
    # the design imports python-control, scipy.signal and matplotlib (about 1 s of CPU):
    # here, not at the top, since every omburo command registers this one
    from omburo.host.design import gains as _design

    # a refused key: ValueError naming it, exit 2
    inputs = _design.load_inputs(args.config, mode=args.mode)
    d = _design.design(inputs)
    header = _design.render_header(d)
    result = _design.to_json(d)
    target = Path(args.header)
    if target.is_dir():
        raise UsageError(f"--header: {target} is a folder, not a header file")
    if (args.check or args.write) and not target.parent.is_dir():
        raise UsageError(
            f"--header: no folder {target.parent} (the firmware's sources are in a checkout)"
        )
    if args.check:
        current = target.read_text() if target.exists() else ""
        result["header"] = str(target)
        result["header_matches"] = current == header
        emit(result, args.json, _text)
        if current != header:
            print(
                f"omburo design: {target} differs from the design: run `omburo design --write`",
                file=sys.stderr,
            )
            return 1
        return 0
    if args.write:
        target.write_text(header)
        result["header"] = str(target)
    if args.params is not None:  # the same set as the board's parameters (docs/parameters.md)
        from omburo.host.firmware.params import (
            format_param_file,
            out_of_range,
            params_from_header,
        )

        values = params_from_header(header)
        refused = out_of_range(values)  # the board would refuse these: no file of them
        if refused:
            for line in refused:
                print(f"omburo design: --params: the board refuses {line}", file=sys.stderr)
            return 1
        note = f"the gain design of {args.config} (omburo design --params)"
        args.params.write_text(format_param_file(values, note))
        result["params"] = str(args.params)
    emit(result, args.json, _text)
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "design",
        help="LQR + PI gain design; writes/checks firmware/core/gains_generated.h",
        description=__doc__,
    )
    p.add_argument("--config", type=existing_file, default=DEFAULT_TOML, help="design TOML")
    p.add_argument(
        "--header", type=output_file, default=str(HEADER_PATH), help="generated C header"
    )
    p.add_argument("--mode", choices=("torque", "wheel"),
                   help="motor.mode in place of the file's (the other mode's variant: "
                   "host/design/variant.py)")  # fmt: skip
    p.add_argument("--write", action="store_true", help="write the header")
    p.add_argument("--check", action="store_true", help="exit 1 if the header differs")
    p.add_argument("--params", type=output_file, metavar="FILE",
                   help="also write the design as the board's parameters (omburo param load "
                   "PORT FILE: tried without a rebuild, docs/parameters.md)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=run)
