"""``omburo fidelity``: the realistic robot's behaviour beside the paper's statements.

Runs the paper's five experiments on the host firmware (over ptys, lockstep) against the
simulated robot with an imperfection profile (default ``realistic``: every imperfection of
docs/model.md at its sourced value) and prints each experiment's measure beside what Section V
says: the station-keeping circle (about 4.5 cm) and its shape (theta2 at twice theta1's
frequency, the "infinity"), recovery from pushes (within 3 s), the retrograde start of
velocity tracking, how far the paths deviate ("jagged"), how far the robot rolls on a slope
and its lean against eq. (13). Then an ablation in station keeping: each imperfection alone
on the ideal robot, and the profile with all but it (docs/fidelity.md).
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path
from typing import Any

from omburo.host.cli import UsageError, count, emit, output_dir, seed
from omburo.sim_hw.runtime.cli import HOLD_HELP, hold_seconds


def _fmt(v: Any, scale: float = 1.0) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if v is None or isinstance(v, str):
        return "-" if v is None else str(v)
    if isinstance(v, float | int):
        return "nan" if math.isnan(v) else f"{v * scale:.4g}"
    return str(v)


# a metric's unit suffix in the JSON (SI) -> its unit in the text, and the scale between
_UNITS = {"m": ("cm", 100.0), "s": ("s", 1.0), "hz": ("Hz", 1.0), "deg": ("deg", 1.0)}
_METRIC = re.compile(r"^(?P<name>[a-z0-9_]+?)(?:_(?P<unit>m|s|hz|deg))?(?P<index>\[\d+\])?"
                     r"(?P<rest> .*)?$")  # fmt: skip


def metric_text(metric: str) -> tuple[str, float]:
    """A row's JSON metric as a person reads it, and the scale of its values:
    ``circle_diameter_m`` -> ("circle diameter, cm", 100), ``recovery_time_s[1]`` ->
    ("recovery time 2, s", 1), ``held (slope 10 deg)`` -> ("held (slope 10 deg)", 1)."""
    m = _METRIC.match(metric)
    if m is None:
        return metric, 1.0
    words = m["name"].replace("_", " ")
    if m["index"]:
        words += f" {int(m['index'][1:-1]) + 1}"
    words += m["rest"] or ""
    if m["unit"] is None:
        return words, 1.0
    unit, scale = _UNITS[m["unit"]]
    return f"{words}, {unit}", scale


def _text(r: dict[str, Any]) -> str:
    lines = [f"profile {r['profile']['name']}, target {r['target']}, seed {r['seed']}", ""]
    lines.append(f"{'experiment':<18} {'metric':<44} {'paper':>14} {'simulation':>12}")
    for row in r["experiments"]:
        name, scale = metric_text(row["metric"])
        lines.append(f"{row['experiment']:<18} {name:<44} {_fmt(row['paper'], scale):>14} "
                     f"{_fmt(row['sim'], scale):>12}")  # fmt: skip
    fell = [row["metric"][6:-1] for row in r["experiments"]
            if row["metric"].startswith("fell (") and row["sim"]]  # fmt: skip
    if fell:
        lines.append(f"fell: {', '.join(fell)} (its run's other rows describe a fall)")
    if r["ablation"]:
        lines += ["", "ablation (station keeping): circle (cm), theta2/theta1 frequency ratio"]
        lines.append(f"{'imperfection':<22} {'alone':>16} {'all but it':>16}")
        by: dict[str, dict[str, Any]] = {}
        for a in r["ablation"]:
            by.setdefault(a["imperfection"], {})[a["mode"]] = a
        for name, modes in by.items():
            cells = []
            for mode in ("alone", "all_but"):
                a = modes.get(mode)
                cells.append(
                    ""
                    if a is None
                    else f"{a['circle_diameter_m'] * 100:.2f}, {_fmt(a['frequency_ratio'])}"
                )
            lines.append(f"{name:<22} {cells[0]:>16} {cells[1]:>16}")
    for p in r.get("plots", []):
        lines.append(f"figure: {p}")
    return "\n".join(lines)


def _envelope_text(results: list[dict[str, Any]]) -> str:
    from omburo.host.experiments.envelope import MEASURES

    lines: list[str] = []
    for r in results:
        env = r["envelope"]
        lines.append(f"envelope: {r['controller']}, {env['points']} points "
                     f"({r['trajectories']} Morris trajectories), {env['fell']} fell")  # fmt: skip
        lines.append(f"{'measure':<18} {'min':>8} {'median':>8} {'max':>8}  paper")
        paper = {"circle_cm": env["paper"]["circle_cm"],
                 "frequency_ratio": env["paper"]["frequency_ratio"],
                 "recovery_x_s": env["paper"]["recovery_s"],
                 "recovery_y_s": env["paper"]["recovery_s"]}  # fmt: skip
        for m in MEASURES:
            e = env[m]
            lines.append(f"{m:<18} {_fmt(e['min']):>8} {_fmt(e['median']):>8} "
                         f"{_fmt(e['max']):>8}  {_fmt(paper[m])}")  # fmt: skip
        ins = env["inside"]
        lines.append(f"inside the paper's bands: circle {ins['circle']}, ratio {ins['ratio']}, "
                     f"both {ins['circle_and_ratio']}, recoveries {ins['recovery']}, "
                     f"all {ins['all']} of {env['points']}")  # fmt: skip
        lines.append("Morris mu* (per the whole range):  " + "  ".join(MEASURES))
        for key in r["morris"]["circle_cm"]:
            cells = "  ".join(f"{_fmt(r['morris'][m][key]['mu_star']):>10}" for m in MEASURES)
            lines.append(f"  {key:<36} {cells}")
        lines.append("")
    for p in results[0].get("plots", []):
        lines.append(f"figure: {p}")
    return "\n".join(lines)


def _run_envelope(args: argparse.Namespace) -> int:
    from omburo.host.campaigns.executor import make_executor
    from omburo.host.experiments import envelope

    for opt, v in (("--trajectories", args.trajectories),
                   ("--elf-trajectories", args.elf_trajectories)):  # fmt: skip
        if v is not None and v < 1:
            raise UsageError(f"{opt} {v}: at least 1")
    runs: list[tuple[str | None, str | None, bool, float]] = []
    if not args.elf_only:
        runs.append((None, None, True, args.hold_s))
    if args.elf is not None:
        if not args.elf.is_file():
            raise UsageError(f"--elf {args.elf}: no such file")
        robot = str(args.robot) if args.robot else None
        runs.append((str(args.elf), robot, not args.elf_no_pushes, args.elf_hold_s))
    trajectories = [args.trajectories] * len(runs)
    if args.elf is not None and args.elf_trajectories is not None:
        trajectories[-1] = args.elf_trajectories
    if not runs:
        raise UsageError("--elf-only needs --elf")
    results = []
    try:
        ex = make_executor(args.executor, args.workers)
        with ex:
            for (elf, robot, pushes, hold), r in zip(runs, trajectories, strict=True):
                results.append(envelope.run_envelope(
                    r, args.seed, elf, robot, ex, base=args.profile,
                    duration=args.duration, pushes=pushes, hold_s=hold))  # fmt: skip
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.plot is not None:
        args.plot.mkdir(parents=True, exist_ok=True)
        path = envelope.plot_envelope(results, args.plot / "fidelity-envelope.png")
        results[0]["plots"] = [str(path)]
    emit({"envelopes": results}, args.json, lambda r: _envelope_text(r["envelopes"]))
    return 0


def run(args: argparse.Namespace) -> int:
    from omburo.host.campaigns.executor import make_executor
    from omburo.host.experiments import fidelity

    if args.envelope:
        return _run_envelope(args)

    exps = tuple(e for e in args.experiments.split(",") if e)
    for e in exps:
        if e not in fidelity.FIDELITY_EXPERIMENTS:
            known = ", ".join(fidelity.FIDELITY_EXPERIMENTS)
            raise UsageError(f"--experiments {e!r}: one of {known}")
    if args.ablation == "none":
        ablation: tuple[str, ...] | None = ()
    elif args.ablation == "all":
        ablation = None
    else:
        ablation = tuple(a for a in args.ablation.split(",") if a)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= 5):
        raise UsageError(f"--duration {args.duration}: at least 5 s (the measures need a window)")
    if args.plot is not None and args.plot.exists() and not args.plot.is_dir():
        raise UsageError(f"--plot {args.plot}: not a folder")
    try:
        ex = make_executor(args.executor, args.workers)
        with ex:
            r = fidelity.run_fidelity(args.profile, args.seed, args.duration, exps, ablation, ex,
                                      hold_s=args.hold_s)  # fmt: skip
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.plot is not None and "trace" in r:
        args.plot.mkdir(parents=True, exist_ok=True)
        r["plots"] = [
            str(fidelity.plot_station_keeping(r, args.plot / "fidelity-station-keeping.png"))
        ]
    r.pop("trace", None)
    emit(r, args.json, _text)
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser(
        "fidelity",
        help="the realistic robot beside the paper's statements, and an ablation",
        description=__doc__,
    )
    p.add_argument("--profile", default="realistic", help="imperfection profile (docs/model.md)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--duration", type=float, help="seconds per run (default: the scenario's)")
    p.add_argument("--experiments", default=",".join(
        ("station-keeping", "disturbance", "velocity-tracking", "path-following", "incline")),
        help="comma-separated subset of the five experiments")  # fmt: skip
    p.add_argument("--ablation", default="all",
                   help="all, none, or comma-separated imperfections to ablate")  # fmt: skip
    p.add_argument("--executor", choices=("process", "serial", "dask"), default="process")
    p.add_argument("--workers", type=count, help="local workers (default: CPU count)")
    p.add_argument("--plot", type=output_dir, help="folder for the figure (Fig. 5's layout)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--hold-s", type=hold_seconds, default=0.0, metavar="T", help=HOLD_HELP)
    p.add_argument(
        "--envelope",
        action="store_true",
        help="sample the uncertain values over their ranges (docs/model.md) and "
        "show where the paper's observations fall (docs/fidelity.md)",
    )
    p.add_argument(
        "--trajectories",
        type=int,
        default=4,
        help="--envelope: Morris trajectories (11 points each, 2 runs a point)",
    )
    p.add_argument("--elf", type=Path, help="--envelope: a controller's ELF too, in simavr")
    p.add_argument(
        "--elf-trajectories",
        type=int,
        help="--envelope: the ELF's Morris trajectories (default --trajectories)",
    )
    p.add_argument("--robot", type=Path, help="--envelope: the ELF's robot file")
    p.add_argument("--elf-only", action="store_true", help="--envelope: only the ELF's")
    p.add_argument("--elf-hold-s", type=hold_seconds, default=0.0, metavar="T",
                   help="--envelope: the ELF's held start (--hold-s is this project's "
                   "firmware's; the paper's sketch boots for 0.26 s: 0.3)")  # fmt: skip
    p.add_argument(
        "--elf-no-pushes",
        action="store_true",
        help="--envelope: the ELF's station keeping only (simavr is slow)",
    )
    p.set_defaults(func=run)
