"""``omburo montecarlo``: the firmware's unchanged gains against robots drawn around the paper's.

Every run is station keeping (host/experiments/scenarios.py) through software-in-the-loop
(or the host build, or the ELF in simavr: ``--target``) with plant parameters, IMU bias,
centre-of-mass offset and initial tilt drawn at random, and on host and simavr every
imperfection of the simulated hardware over its sourced range (docs/model.md;
host/campaigns/montecarlo.py says how, and what success means); runs are spread over local
processes (default), Dask (a LocalCluster, or ``--scheduler ADDRESS``) or run in this process
(``serial``). ``--replay I`` runs run I of the campaign alone, exactly as the campaign did.
See docs/campaigns.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from omburo.host.campaigns.executor import EXECUTORS, RunSeed
from omburo.host.campaigns.journal import Journal, atomic_path, atomic_write_text
from omburo.host.campaigns.montecarlo import (
    BOUNDABLE,
    CAMPAIGN_TARGETS,
    DEFAULT_COM_OFFSET_M,
    DEFAULT_DURATION_S,
    DEFAULT_IMU_BIAS_DEG,
    DEFAULT_TILT_DEG,
    DEVICE_TARGETS,
    EXTRA_NAMES,
    IMPERFECTION_MODES,
    Criterion,
    RunSpec,
    Spread,
    check_target,
    default_imperfections,
    parse_bounds,
    plot_campaign,
    replay,
    run_montecarlo,
    write_runs_csv,
)
from omburo.host.cli import (
    UsageError,
    count,
    emit,
    index,
    interrupt_name,
    interrupt_status,
    journaled,
    number,
    output_dir,
    output_file,
    scheduler_address,
    seconds,
    seed,
    to_jsonable,
)
from omburo.host.cli.run import PROFILE_HELP

JOURNAL = "runs.jsonl"
"""In ``--out``: every finished run, one JSON line each, written as the campaign goes."""


def _spread(args: argparse.Namespace) -> Spread:
    try:
        bounds = parse_bounds(args.bounds or [])
        com_offset_m = args.com_offset_mm / 1000  # the option in mm, as `omburo run` takes it
        imperfections = args.imperfections or default_imperfections(args.target)
        return Spread(bounds, args.imu_bias_deg, com_offset_m, args.tilt_deg, args.duration,
                      imperfections)  # fmt: skip
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{x * 100:.2f}"


def _text(s: dict[str, Any]) -> str:
    c = s["circle_diameter_m"]
    lines = [
        f"Monte Carlo, station keeping on {s['target']}: {s['runs']} runs, "
        f"seed {s['campaign_seed']}, "
        f"{s['executor']} x {s['workers']} ({s['wall_s']:.1f} s, {s['runs_per_s']:.1f} runs/s)",
        f"success: {s['criterion']['text']}",
        "",
        f"  success rate   {s['success_rate'] * 100:6.2f} %  ({s['successes']} of {s['runs']})",
        f"  falls          {s['falls']:6d}     (plant diverged: {s['diverged']})",
        f"  outside circle {s['outside_circle']:6d}",
        f"  over torque    {s['over_torque']:6d}",
    ]
    if "p50" in c:
        lines.append(
            f"  circle (cm)    p50 {_pct(c['p50'])}  p90 {_pct(c['p90'])}  p95 {_pct(c['p95'])}"
            f"  p99 {_pct(c['p99'])}  max {_pct(c['max'])}  ({c['over']})"
        )
    tq = s["torque_rms_Nm"]
    if "p50" in tq:
        lines.append(
            f"  torque (N m)   p50 {tq['p50']:.2f}  p90 {tq['p90']:.2f}  p95 {tq['p95']:.2f}"
            f"  p99 {tq['p99']:.2f}  max {tq['max']:.2f}  ({tq['over']} RMS)"
        )
    if s["influence"]:
        lines += ["", "  most influential (Spearman rho against badness; |x| in brackets)"]
        for e in s["influence"][:5]:
            lines.append(f"    {e['name']:20s} {e['rho']:+.2f}  [{e['rho_abs']:+.2f}]")
    lines += ["", "  worst runs", "    run  fell  circle cm  torque N m  max tilt  replay"]
    for r in s["worst"]:
        tilt = "-" if r["max_tilt_deg"] is None else f"{r['max_tilt_deg']:6.1f}"
        rms = r.get("torque_rms_Nm")
        load = "-" if rms is None else f"{max(rms):.2f}"
        lines.append(
            f"    {r['index']:4d}  {'yes' if r['fell'] else 'no ':4s}  {_pct(r['circle_m']):>8s}"
            f"  {load:>10s}  {tilt:>8s}  {r['replay']}"
        )
    for key in ("plot", "out"):
        if key in s:
            lines.append(f"{key}: {s[key]}")
    return "\n".join(lines)


def _write_out(out: Path, summary: dict[str, Any], records: list[dict[str, Any]]) -> None:
    """The summary files, each atomically (a temporary file, then a rename)."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        out / "montecarlo.json",
        json.dumps(to_jsonable({"summary": summary, "runs": records}), indent=1),
    )
    with atomic_path(out / "runs.csv") as tmp:
        write_runs_csv(tmp, summary, records)


def _identity(args: argparse.Namespace, spread: Spread, criterion: Criterion) -> dict[str, Any]:
    """What makes two campaigns the same (a resume must not mix two): every option that
    changes a run, the target and the profile's settings included (issue 27: a sil campaign
    resumed on host or simavr, or with another profile, into one summary)."""
    from omburo.sim_hw.profile import Profile

    try:
        profile = Profile.named(_profile(args)).to_dict()
    except ValueError as exc:
        raise UsageError(f"--profile {exc}") from None
    return to_jsonable({"command": "montecarlo", "runs": args.runs, "seed": args.seed,
                        "spread": spread.options(args.target), "circle_m": criterion.circle_m,
                        "torque_rms_Nm": criterion.torque_rms_Nm, "target": args.target,
                        "profile": profile})  # fmt: skip


def _resume_hint(args: argparse.Namespace) -> str:
    argv = sys.argv[1:] if sys.argv and "omburo" in Path(sys.argv[0]).name else []
    if "montecarlo" not in argv:
        argv = ["montecarlo", "--runs", str(args.runs), "--seed", str(args.seed),
                "--out", str(args.out)]  # fmt: skip
    if "--resume" not in argv:
        argv = [*argv, "--resume"]
    return "omburo " + " ".join(argv)


def _replay(args: argparse.Namespace, spread: Spread, criterion: Criterion) -> int:
    if args.replay < 0:
        raise UsageError(f"--replay: a run index >= 0, got {args.replay}")
    spec = RunSpec(RunSeed(args.seed, args.replay), spread, criterion, args.target, _profile(args))
    record = replay(spec, args.plot)

    def text(r: dict[str, Any]) -> str:
        lines = [f"run {r['index']} of the campaign seeded {r['campaign_seed']}"]
        for k in (
            "success",
            "fell",
            "diverged",
            "circle_m",
            "torque_rms_Nm",
            "max_tilt_deg",
            "final_distance_m",
        ):
            lines.append(f"  {k:18s} {r[k]}")
        for k, v in r["params"].items():
            lines.append(f"  {k:18s} {v:.6g}  ({r['relative'][k] * 100:+.1f} %)")
        for k in (*EXTRA_NAMES, "noise_seed"):
            lines.append(f"  {k:18s} {r[k]:.6g}")
        for k, v in r["imperfections"].items():
            lines.append(f"  {k:18s} {v:.6g}")
        if "plot" in r:
            lines.append(f"plot: {r['plot']}")
        return "\n".join(lines)

    emit(record, args.json, text)
    return 0


def _profile(args: argparse.Namespace) -> str:
    """--profile, or the target's default (realistic where it has devices; sil: ideal)."""
    from omburo.host.targets import TARGETS

    return args.profile or TARGETS[args.target].default_profile


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    spread = _spread(args)
    criterion = Criterion(circle_m=args.circle_cm / 100, torque_rms_Nm=args.torque_rms_nm)
    try:
        check_target(args.target, spread)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.replay is not None:
        return _replay(args, spread, criterion)
    if args.runs is None:
        raise UsageError("--runs N is required (or --replay I to rerun one run)")
    if args.scheduler is not None and args.executor != "dask":
        raise UsageError("--scheduler needs --executor dask")
    if not (math.isfinite(args.min_success) and 0 <= args.min_success <= 1):
        raise UsageError(f"--min-success: a fraction in [0, 1], got {args.min_success}")
    return journaled(args.out, JOURNAL, _identity(args, spread, criterion), args.resume,
                     lambda journal: _campaign(args, spread, criterion, journal))  # fmt: skip


def _campaign(
    args: argparse.Namespace, spread: Spread, criterion: Criterion, journal: Journal | None
) -> int:
    done = dict(journal.done) if journal is not None else {}
    if done and not args.json:
        print(f"omburo montecarlo: resuming, {len(done)} of {args.runs} runs already in "
              f"{journal.path}", file=sys.stderr)  # fmt: skip
    try:
        summary, records = run_montecarlo(
            args.runs, args.seed, spread, criterion, args.executor, args.workers,
            args.scheduler, worst=args.worst, progress=None, target=args.target,
            profile=_profile(args), on_result=None if journal is None else journal.add,
            done=done,
        )  # fmt: skip
    except OSError as exc:  # an unreachable Dask scheduler (a full disk: main's one line, 1)
        if args.scheduler is None or exc.errno is not None:
            raise
        what = f"--scheduler {args.scheduler}" if args.scheduler else "montecarlo"
        raise UsageError(f"{what}: {exc}") from None
    except KeyboardInterrupt as exc:
        kept = 0 if journal is None else len(journal.done)
        where = (
            f"{kept} of {args.runs} runs kept in {journal.path}; resume with: {_resume_hint(args)}"
            if journal is not None
            else "no runs kept (give --out DIR to keep finished runs and --resume them)"
        )
        print(f"omburo montecarlo: stopped by {interrupt_name(exc)}: {where}", file=sys.stderr)
        return interrupt_status(exc)
    plot = args.plot or (args.out / "montecarlo.png" if args.out else None)
    if plot is not None:
        summary["plot"] = str(plot_campaign(plot, summary, records))
    if args.out is not None:
        summary["out"] = str(args.out)
        _write_out(args.out, summary, records)
    summary["min_success"] = args.min_success
    summary["passed"] = bool(summary["success_rate"] >= args.min_success)
    emit(summary, args.json, _text)
    return 0 if summary["passed"] else 1  # a success rate under --min-success: exit 1


def register(sub: Any) -> None:
    p = sub.add_parser(
        "montecarlo",
        help="station keeping with the firmware's gains against randomly perturbed robots",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--runs", type=count, help="number of runs")
    p.add_argument("--seed", type=seed, default=0, help="campaign seed (run i: SeedSequence(S, i))")
    p.add_argument("--replay", type=index, metavar="I", help="rerun run I of the campaign alone")
    p.add_argument("--bounds", nargs="+", action="extend", metavar="NAME=FRAC",
                   help="relative half-width of a parameter's uniform draw (default 0.2 for "
                        f"each of masses, inertias, l, mu_g, mu_1, mu_2; all=FRAC sets them; "
                        f"boundable: {', '.join(BOUNDABLE)})")  # fmt: skip
    p.add_argument("--imu-bias-deg", type=number(0.0), default=DEFAULT_IMU_BIAS_DEG,
                   help="IMU bias, uniform in +-B degrees per axis")  # fmt: skip
    p.add_argument("--com-offset-mm", type=number(0.0), default=DEFAULT_COM_OFFSET_M * 1000,
                   metavar="D", help="centre-of-mass offset, uniform in +-D mm per axis "
                   f"(default {DEFAULT_COM_OFFSET_M * 1000:g})")  # fmt: skip
    p.add_argument("--tilt-deg", type=number(0.0), default=DEFAULT_TILT_DEG,
                   help="initial tilt, uniform in +-T degrees per axis")  # fmt: skip
    p.add_argument("--duration", type=seconds, default=DEFAULT_DURATION_S,
                   help="seconds of robot time per run")  # fmt: skip
    p.add_argument("--circle-cm", type=number(0.0, low_open=True), default=4.5,
                   help="success circle diameter (paper, Fig. 5: 4.5 cm)")  # fmt: skip
    p.add_argument("--torque-rms-nm", type=number(0.0, low_open=True),
                   default=Criterion().torque_rms_Nm, metavar="T",
                   help="success limit on each motor's RMS torque over the circle's window "
                        f"(default {Criterion().torque_rms_Nm:.3g} N m: a fifth of the "
                        "MX-64's stall torque, docs/fil.md)")  # fmt: skip
    p.add_argument("--target", choices=CAMPAIGN_TARGETS, default="sil",
                   help="where each run's firmware runs: sil (the C core), host (the "
                        "whole firmware) or simavr (the ELF)")  # fmt: skip
    p.add_argument("--imperfections", choices=IMPERFECTION_MODES,
                   help="sourced: each imperfection of the simulated hardware drawn over its "
                        "sourced range (docs/model.md) on top of --profile; fixed: --profile "
                        f"as it is (default: sourced on {' and '.join(DEVICE_TARGETS)}, "
                        "fixed on sil)")  # fmt: skip
    p.add_argument("--executor", choices=EXECUTORS, default="process")
    p.add_argument("--workers", type=count, help="local workers (default: CPU count)")
    p.add_argument("--scheduler", type=scheduler_address, metavar="ADDRESS",
                   help="Dask scheduler, e.g. tcp://10.0.0.5:8786 (--executor dask)")  # fmt: skip
    p.add_argument("--worst", type=index, default=5, help="how many worst runs to list")
    p.add_argument("--plot", type=output_file, help="PNG: circle histogram, success vs. parameters")
    p.add_argument("--out", type=output_dir,
                   help="folder: runs.jsonl (as runs finish), montecarlo.json, runs.csv, "
                   "montecarlo.png")  # fmt: skip
    p.add_argument("--resume", action="store_true",
                   help="finish the campaign in --out: only the runs runs.jsonl lacks")  # fmt: skip
    p.add_argument("--min-success", type=float, default=0.99, metavar="FRACTION",
                   help="exit 1 when the success rate is under this (default 0.99)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--profile", help=PROFILE_HELP)
    p.set_defaults(func=_cmd_montecarlo)
