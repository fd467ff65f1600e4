"""``omburo plant``: the plant model on the command line (linearize, incline, release)."""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from omburo.host.cli import UsageError, emit, number
from omburo.sim_hw.plant.dynamics import Incline
from omburo.sim_hw.plant.incline import eq13_lean, static_balance
from omburo.sim_hw.plant.linear import INPUT_NAMES, STATE_NAMES, linearize
from omburo.sim_hw.plant.params import PAPER, PlantParams


def parse_param_overrides(items: list[str] | None) -> PlantParams:
    """``NAME=VALUE`` pairs over the paper's parameters; bad names and values are refused."""
    changes: dict[str, float] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        if not sep:
            raise UsageError(f"--param {item!r}: expected NAME=VALUE, e.g. m_b=1.2")
        try:
            changes[name.strip()] = float(text)
        except (ValueError, OverflowError):
            raise UsageError(f"--param {name}: {text!r} is not a number") from None
    try:
        return PAPER.with_changes(**changes)
    except (ValueError, TypeError) as exc:  # an unknown name, a value out of its range
        raise UsageError(f"--param: {exc}") from None


def _add_param_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--param",
        action="append",
        metavar="NAME=VALUE",
        help="override a plant parameter (SI units, names as in Table II), repeatable",
    )


def linearize_result(params: PlantParams) -> dict[str, Any]:
    A, B = linearize(params)
    eig = np.linalg.eigvals(A)
    eig = eig[np.lexsort((eig.imag, eig.real))]
    return {
        "state": list(STATE_NAMES),
        "input": list(INPUT_NAMES),
        "units": "SI: rad, rad/s, N m",
        "A": A,
        "B": B,
        "eigenvalues": [{"re": float(e.real), "im": float(e.imag)} for e in eig],
        "unstable": [float(e.real) for e in eig if e.real > 0],
    }


def _cmd_linearize(args: argparse.Namespace) -> int:
    result = linearize_result(parse_param_overrides(args.param))

    def text(r: dict[str, Any]) -> str:
        np.set_printoptions(precision=4, suppress=True, linewidth=120)
        eigs = ", ".join(f"{e['re']:.4g}{e['im']:+.4g}j" for e in r["eigenvalues"])
        return (
            f"x = [{', '.join(r['state'])}], u = [{', '.join(r['input'])}]\n"
            f"A =\n{np.array(r['A'])}\nB =\n{np.array(r['B'])}\neigenvalues: {eigs}"
        )

    emit(result, args.json, text)
    return 0


def incline_result(params: PlantParams, max_deg: float, step_deg: float) -> dict[str, Any]:
    if not (math.isfinite(max_deg) and 0 <= max_deg < 90):
        raise UsageError(f"--max-deg: must be in [0, 90), got {max_deg}")
    if not (math.isfinite(step_deg) and step_deg > 0):
        raise UsageError(f"--step-deg: must be > 0, got {step_deg}")
    rows = []
    for gamma_deg in np.arange(0.0, max_deg + 1e-9, step_deg):
        incline = Incline.degrees(float(gamma_deg))
        balance = static_balance(params, incline)
        rows.append(
            {
                "gamma_deg": float(gamma_deg),
                "theta1_model_deg": math.degrees(balance.theta1),
                "lean_deg": math.degrees(-balance.pitch_from_vertical),
                "lean_eq13_deg": math.degrees(eq13_lean(params, incline.gamma)),
                "holding_u1_Nm": balance.u[0],
            }
        )
    return {
        "note": "lean_deg: lean from the gravity vertical (uphill), as eq. (13) and an IMU "
        "measure it; theta1_model_deg: the model's theta1, from the ground normal",
        "slopes": rows,
    }


def _cmd_incline(args: argparse.Namespace) -> int:
    result = incline_result(parse_param_overrides(args.param), args.max_deg, args.step_deg)

    def text(r: dict[str, Any]) -> str:
        lines = ["gamma   lean (model)   lean eq.(13)   model theta1   holding u1"]
        for s in r["slopes"]:
            lines.append(
                f"{s['gamma_deg']:5.1f}   {s['lean_deg']:9.4f} deg  {s['lean_eq13_deg']:9.4f}"
                f" deg  {s['theta1_model_deg']:9.4f} deg  {s['holding_u1_Nm']:8.4f} N m"
            )
        return "\n".join(lines)

    emit(result, args.json, text)
    return 0


def register(sub: Any) -> None:
    plant = sub.add_parser("plant", help="the plant model: linearization, incline balance")
    plant_sub = plant.add_subparsers(dest="plant_command", metavar="WHAT", required=True)

    p = plant_sub.add_parser("linearize", help="A, B at upright (eq. 8) from the nonlinear model")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _add_param_option(p)
    p.set_defaults(func=_cmd_linearize)

    p = plant_sub.add_parser("incline", help="static lean on slopes: model vs eq. (13)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--max-deg", type=number(0.0, 89.9), default=30.0, help="largest slope (default 30)"
    )
    p.add_argument(
        "--step-deg",
        type=number(0.0, 90.0, low_open=True),
        default=5.0,
        help="slope step (default 5)",
    )
    _add_param_option(p)
    p.set_defaults(func=_cmd_incline)
