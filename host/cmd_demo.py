"""``omburo demo``: the main job, what `make demo` runs.

Until the firmware-in-the-loop runner exists it runs the most complete end-to-end path the
project has: the firmware's C core (the source the board compiles) against the nonlinear
plant in lockstep, for station keeping with an IMU bias and a centre-of-mass offset, and for
disturbance rejection, and prints the metrics beside the paper's.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .cli import emit
from .cmd_sil import run_scenario

DEMO = ("station-keeping-bias", "disturbance")


def _cmd_demo(args: argparse.Namespace) -> int:
    runs = [
        run_scenario(name, args.seed, None, False, args.out / f"{name}.png", quiet=args.json)
        for name in DEMO
    ]
    result: dict[str, Any] = {
        "path": "software-in-the-loop (C core + nonlinear plant)",
        "runs": runs,
    }

    def text(r: dict[str, Any]) -> str:
        sk, dist = r["runs"]
        rec = ", ".join("never" if v is None else f"{v:.2f} s" for v in dist["recovery_times_s"])
        return "\n".join(
            [
                f"OmBURo demo: {r['path']}",
                "",
                "metric                              this run        paper (Section V)",
                f"station keeping circle, last 10 s   {sk['circle_diameter_m'] * 100:6.2f} cm"
                "       about 4.5 cm",
                f"station keeping max tilt            {sk['max_tilt_deg']:6.2f} deg      -",
                f"fell                                {sk['fell']!s:6}          no",
                f"recovery after pushes (+X, -Y)      {rec:15s} within 3 s",
                f"speed                               {sk['speed_x_realtime']:6.0f} x real time",
                "",
                "plots: " + ", ".join(run["plot"] for run in r["runs"]),
            ]
        )

    emit(result, args.json, text)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main job: balance the simulated robot, metrics, plots")
    p.add_argument("--out", type=Path, default=Path("out"), help="folder for the plots")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_demo)
