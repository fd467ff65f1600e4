"""``omburo identify``: the model's uncertain values fitted to observations.

Without ``--log``: the realistic profile's uncertain values (docs/model.md, "Every value:
its source or its range"), within their ranges, fitted to the paper's station keeping (the
circle of about 4.5 cm, theta2 at twice theta1's frequency) with a controller (``--elf``
and ``--robot``: the paper's, in simavr; without: this project's firmware on the host
target), then validated on the experiments it was not fitted to (push recovery, slopes,
and where the controller takes a velocity reference the triangle and the retrograde
start); both are printed. ``--write`` stores the result as the profile ``identified``
(sim_hw/identified.py; ``--profile identified`` elsewhere).

With ``--log FILE``: the servo model (friction, backlash, armature, the wheel-mode speed
loop) fitted to a bench log of one MX-64 (sim_hw/devices/bench.py's format: goal and present
values over time, docs/model.md); ``--write-bench-log FILE`` writes such a log from the
simulated servo (``--profile``'s servo values), to try it.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from omburo.host.cli import UsageError, count, emit, output_file, seed
from omburo.sim_hw.runtime.cli import HOLD_HELP, hold_seconds


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return "-" if v is None else str(v)


def _text(r: dict[str, Any]) -> str:
    if "bench" in r:
        lines = [f"bench log {r['bench']['log']}: servo model fitted "
                 f"({r['bench']['evaluations']} simulations)"]  # fmt: skip
        for k, v in r["bench"]["values"].items():
            lines.append(f"  {k:<24} {_fmt(v)}")
        lines.append(f"  rms angle {r['bench']['rms_angle_rad']:.3g} rad, "
                     f"rms Present Speed {r['bench']['rms_speed_rad_s']:.3g} rad/s")  # fmt: skip
        return "\n".join(lines)
    f = r["fit"]
    lines = [f"controller: {r['controller']}", f"fitted to: {r['fitted_to']}",
             f"  circle {f['circle_cm']:.2f} cm (paper about 4.5), theta2/theta1 "
             f"{f['frequency_ratio']:.2f} (paper 2), cost {_fmt(f['cost'])}, "
             f"{len(f['evaluated'])} points tried", "values:"]  # fmt: skip
    for k, v in r["values"].items():
        lines.append(f"  {k:<36} {_fmt(v)}")
    lines.append("validation (not fitted to):")
    lines.append(f"  {'experiment':<18} {'metric':<40} {'paper':>12} {'simulation':>12}")
    for row in r["validation"]:
        lines.append(f"  {row['experiment']:<18} {row['metric']:<40} {_fmt(row['paper']):>12} "
                     f"{_fmt(row['sim']):>12}")  # fmt: skip
    for nv in r["not_validated"]:
        lines.append(f"  not run: {nv['experiment']}: {nv['reason']}")
    if r.get("written"):
        lines.append(f"written: {r['written']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.write_bench_log is not None:
        from omburo.sim_hw.devices import bench
        from omburo.sim_hw.devices.engine import EngineConfig
        from omburo.sim_hw.profile import Profile, apply_profile

        try:
            servo = apply_profile(Profile.named(args.profile), EngineConfig()).servo
            log = bench.simulate(servo, bench.goal_steps())
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        bench.write_log(log, args.write_bench_log)
        out = {"written": str(args.write_bench_log)}
        emit(out, args.json, lambda r: f"written: {r['written']}")
        return 0
    if args.log is not None:
        from omburo.sim_hw.devices import bench

        try:
            log = bench.read_log(args.log)
            result = bench.fit(log)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        emit({"bench": {"log": str(args.log), **result}}, args.json, _text)
        return 0
    from omburo.host.campaigns.executor import make_executor
    from omburo.host.experiments import identify

    if args.elf is not None and not args.elf.is_file():
        raise UsageError(f"--elf {args.elf}: no such file")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= 10):
        raise UsageError(f"--duration {args.duration}: at least 10 s (half of it is judged)")
    try:
        ex = make_executor(args.executor, args.workers)
        with ex:
            r = identify.identify(
                args.points, args.refine, args.seed,
                str(args.elf) if args.elf else None, str(args.robot) if args.robot else None,
                args.duration, ex, validate=not args.no_validation, hold_s=args.hold_s,
            )  # fmt: skip
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.write:
        from omburo.sim_hw import identified

        path = Path(identified.__file__)
        identify.write_identified(r, path)
        r["written"] = str(path)
    emit(r, args.json, _text)
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser(
        "identify",
        help="fit the uncertain model values to the paper's station keeping, or the servo "
        "model to a bench log",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--elf", type=Path, help="the controller's ELF (simavr); default: ours")
    p.add_argument("--robot", type=Path, help="the ELF's robot file")
    p.add_argument("--points", type=count, default=8, help="Latin hypercube points")
    p.add_argument("--refine", type=int, default=4, help="refinement points around the best")
    p.add_argument(
        "--duration",
        type=float,
        default=20.0,
        help="seconds of station keeping per point (its second half is judged)",
    )
    p.add_argument("--hold-s", type=hold_seconds, default=0.0, metavar="T", help=HOLD_HELP)
    p.add_argument("--no-validation", action="store_true", help="fit only")
    p.add_argument(
        "--write",
        action="store_true",
        help="store the result as the profile 'identified' (sim_hw/identified.py)",
    )
    p.add_argument("--log", type=Path, help="a servo bench log to fit the servo model to")
    p.add_argument(
        "--write-bench-log",
        type=output_file,
        help="write a simulated bench log (the --profile's servo) and stop",
    )
    p.add_argument("--profile", default="realistic", help="--write-bench-log: whose servo")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--executor", choices=("process", "serial", "dask"), default="process")
    p.add_argument("--workers", type=count, help="local workers (default: CPU count)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=run)
