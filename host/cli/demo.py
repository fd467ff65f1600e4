"""``omburo demo``: the main job, what `make demo` runs.

The firmware (the host build of the same C the Mega runs) balances the simulated robot while
every IMU sample and every torque command is MIP and Dynamixel 1.0 bytes at their wire
times, in lockstep (handed over in one process; ``--link pty`` of ``omburo run`` puts them
on pseudo-terminals): station keeping with an IMU bias and a centre-of-mass offset, then
disturbance rejection. It prints the metrics beside the paper's and where the plots are, and
exits 1 when a criterion did not hold (host/experiments/runner.py ``criteria``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from omburo.host.cli import emit, output_dir, seed
from omburo.host.cli.run import PROFILE_HELP, experiment_result, failed_criteria, target_from_args
from omburo.host.experiments.runner import figure_path, paper_comparison, run_header
from omburo.sim_hw.runtime.cli import HOLD_HELP, hold_seconds

DEMO = ("station-keeping", "disturbance")


def _cmd_demo(args: argparse.Namespace) -> int:
    out = Path(args.out)
    target = target_from_args(args.target, "lockstep")
    runs = []
    for name in DEMO:
        if not args.json:
            print(f"running {name} (on {target.name}, lockstep) ...", file=sys.stderr, flush=True)
        plot, log = figure_path(out, name), out / f"{name}.csv"
        runs.append(
            experiment_result(
                name,
                target,
                args.seed,
                None,
                plot,
                log,
                args.json,
                profile=args.profile,
                hold_s=args.hold_s,
            )
        )
    result: dict[str, Any] = {"runs": runs, "passed": all(r["passed"] for r in runs)}

    def text(r: dict[str, Any]) -> str:
        lines = [
            "OmBURo demo: the firmware balancing the simulated robot",
            run_header(r["runs"][0]),
            "",
            f"{'experiment':18s} {'metric':34s} {'this run':22s} paper (Section V)",
        ]
        for run in r["runs"]:
            for metric, ours, paper in paper_comparison(run["experiment"], run):
                lines.append(f"{run['experiment']:18s} {metric:34s} {ours:22s} {paper}")
        lines.append("")
        for run in r["runs"]:
            fw = run.get("firmware", {})
            c = fw.get("counters", {})
            lines.append(
                f"{run['experiment']}: {run['speed_x_realtime']:.1f} x real time, "
                f"app {fw.get('app_state', '?')}, protocol errors "
                f"dxl {c.get('dxl_checksum', 0)} imu {c.get('imu_checksum', 0)}"
            )
        for run in r["runs"]:
            lines += [f"{run['experiment']}: {line}" for line in failed_criteria(run)]
        lines.append("every criterion held" if r["passed"] else "a criterion did not hold")
        lines.append("logs:    " + ", ".join(run["log"] for run in r["runs"]))
        lines.append("figures: " + ", ".join(run["plot"] for run in r["runs"]))
        return "\n".join(lines)

    emit(result, args.json, text)
    return 0 if result["passed"] else 1


def register(sub: Any) -> None:
    p = sub.add_parser(
        "demo",
        help="the main job: the firmware balancing the simulated robot",
        description="The firmware (host build) balancing the simulated robot in lockstep, "
        "its IMU samples and torque commands real MIP and Dynamixel bytes at their wire "
        "times: station keeping, then pushes. Prints the metrics beside "
        "the paper's and the paths of the logs and figures. Exit status 0 when every criterion "
        "held, 1 when one did not.",
    )
    p.add_argument("--out", type=output_dir, default="out", help="folder for plots and logs")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--target", choices=("host", "sil"), default="host",
                   help="host: the whole firmware (default); sil: the core alone")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--profile", help=PROFILE_HELP)
    p.add_argument("--hold-s", type=hold_seconds, metavar="T", help=HOLD_HELP)
    p.set_defaults(func=_cmd_demo)
