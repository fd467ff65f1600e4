"""``omburo run <experiment>``: the paper's experiments (Section V) with metrics and figures.

Targets: ``sil`` (the C core against the plant in lockstep, fastest), ``host`` (the whole
firmware, host build, against the simulated devices: the main job; in lockstep in one
process, or over pseudo-terminals with ``--link pty``),
``simavr`` (the AVR binary in simavr; see docs/avr.md).

Exit status: 0 when every criterion of the run held, 1 when one did not (the JSON's
``criteria`` says which; host/experiments/runner.py ``criteria``), 2 for a usage error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from omburo.host.cli import UsageError, emit, output_dir, output_file, seconds, seed
from omburo.host.cli.chip_tools import (
    add_chip_tool_arguments,
    add_foxglove_argument,
    open_live_view,
)
from omburo.host.experiments.runner import (
    SCENARIO_OPTIONS,
    ExperimentProgress,
    criterion_text,
    custom_scenario,
    figure_path,
    load_scenario_file,
    paper_comparison,
    run_experiment,
    run_header,
    with_options,
    write_report,
    written_paths,
)
from omburo.host.experiments.scenarios import EXPERIMENTS, Scenario, experiment
from omburo.host.targets import TARGETS, Target, make_target
from omburo.sim_hw.runtime.cli import HOLD_HELP, hold_seconds

PROFILE_HELP = (
    "the simulated hardware's imperfections (docs/model.md): realistic (default where the "
    "target has device models; sil: ideal), ideal, a TOML profile file, or changes such as "
    "realistic,-battery or ideal,+backlash*0.5"
)

# The options of the targets that take them (make_target's keyword arguments).
TARGET_OPTIONS = {
    "host": ("link", "telemetry_pty"),
    "simavr": ("elf", "robot", "gdb", "vcd", "vcd_pin"),
    "board": ("board_port", "dxl_port", "imu_port", "robot"),
}


CUSTOM = "custom"  # a scenario of one's own, from the options or --scenario FILE.toml


def target_from_args(name: str, clock: str | None, **options: Any) -> Target:
    """The target of ``--target``/``--clock`` (and its options, e.g. the simavr target's
    ``elf`` and ``robot``); a bad pair is a usage error naming them."""
    given = {k: v for k, v in options.items() if v is not None}
    for key in given:
        if name not in TARGET_OPTIONS or key not in TARGET_OPTIONS[name]:
            users = " or ".join(f"--target {t}" for t, ks in TARGET_OPTIONS.items() if key in ks)
            raise UsageError(f"--{key.replace('_', '-')}: only with {users}")
    for key in ("elf", "robot"):
        if key in given and not Path(given[key]).is_file():
            raise UsageError(f"--{key} {given[key]}: no such file")
    try:
        return make_target(name, clock, **given)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def stderr_progress(target: Target) -> ExperimentProgress | None:
    """A progress line on stderr while a run goes, where someone watches (a terminal)."""
    if not sys.stderr.isatty():
        return None

    def progress(name: str, t: float | None) -> None:
        if t is None:
            print(file=sys.stderr)
        else:
            print(f"\r{name} on {target.name}: {t:5.1f} s", end="", file=sys.stderr)

    return progress


def experiment_result(
    name: str,
    target: Target,
    seed: int,
    duration: float | None,
    plot: Path | None,
    log: Path | None,
    quiet: bool,
    scenarios: list[Scenario] | None = None,
    animate: Path | None = None,
    profile: str | None = None,
    hold_s: float | None = None,
) -> dict[str, Any]:
    """``run_experiment`` with its refusals turned into usage errors (exit 2, one line);
    ``profile`` None: the target's default (realistic where it has devices)."""
    progress = None if quiet else stderr_progress(target)
    try:
        return run_experiment(
            name,
            target,
            seed,
            duration,
            plot,
            log,
            progress=progress,
            scenarios=scenarios,
            animate=animate,
            profile=profile or target.default_profile,
            hold_s=hold_s,
        )
    except ValueError as exc:  # UnsupportedScenarioError included
        raise UsageError(str(exc)) from None


def failed_criteria(r: dict[str, Any]) -> list[str]:
    """One line per criterion that did not hold."""
    return [f"FAILED {criterion_text(c)}" for c in r.get("criteria", []) if not c["held"]]


def _text(r: dict[str, Any]) -> str:
    lines = [f"{r['experiment']}: {run_header(r)}"]
    for metric, ours, paper in paper_comparison(r["experiment"], r):
        lines.append(f"  {metric:38s} {ours:30s} paper: {paper}")
    if "slopes" in r:
        lines.append("  slope     lean    eq.(13)   rolled   held")
        for s in r["slopes"]:
            lines.append(
                f"  {s['gamma_deg']:4.1f} deg {s['lean_deg']:5.2f} deg "
                f"{s['lean_eq13_deg']:5.2f} deg"
                f"  {s['rolled_m'] * 100:5.1f} cm  {'yes' if s['held'] else 'no'}"
            )
    lines.append(f"  speed {r['speed_x_realtime']:.1f} x real time")
    lines += [f"  {line}" for line in failed_criteria(r)]
    lines += [f"  wrote {p}" for p in written_paths(r)]
    return "\n".join(lines)


def _scenario_options(args: argparse.Namespace) -> dict[str, Any]:
    options: dict[str, Any] = {}
    if args.scenario is not None:
        try:
            options = load_scenario_file(args.scenario)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    typed = set()
    for key in SCENARIO_OPTIONS:
        value = getattr(args, f"opt_{key}", None)
        if value not in (None, []):
            options[key] = value
            typed.add(key)
    args.options_typed = typed  # the others came from the file: named as its keys
    if args.no_pi:
        options["pi"] = False
    return options


def _scenarios(
    name: str, options: dict[str, Any], typed: set[str] | None = None, source: Path | None = None
) -> list[Scenario] | None:
    """The scenarios the options make: a custom one, or the experiment's with them applied
    (None: the experiment's own, unchanged)."""
    try:
        if name == CUSTOM:
            return [custom_scenario(options)]
        if not options:
            return None
        return [with_options(sc, options) for sc in experiment(name)]
    except ValueError as exc:
        key, sep, rest = str(exc).partition(":")
        if sep and key in SCENARIO_OPTIONS and source is not None and key not in (typed or ()):
            key = f"--scenario {source}: {key}"  # the file's key
        elif sep and key in SCENARIO_OPTIONS:  # named as the option the user typed
            key = "--duration" if key == "duration_s" else "--" + key.replace("_", "-")
        raise UsageError(f"{key}{sep}{rest}") from None


def _check_outputs(args: argparse.Namespace, names: list[str]) -> None:
    if args.animate is not None:
        from omburo.host.experiments.animate import check_path

        try:
            check_path(args.animate)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if len(names) > 1:
            raise UsageError("--animate: one experiment at a time, not `all`")
    if args.log is not None and args.log.suffix.lower() not in (".csv", ".mcap"):
        raise UsageError(f"--log: a .csv or .mcap file, got {args.log.name!r}")


FIGURE_SUFFIXES = (".png", ".pdf", ".svg")
"""The figure files ``--plot`` writes (matplotlib picks the format by the suffix)."""


def _is_figure_file(path: Path) -> bool:
    return path.suffix.lower() in FIGURE_SUFFIXES and not path.is_dir()


def plot_target(text: str) -> Path:
    """An option type: ``--plot``'s folder (made if missing) or figure file (.png, .pdf,
    .svg); any other suffix is refused rather than taken for a folder's name."""
    path = Path(text)
    if text and _is_figure_file(path):
        return output_file(text)
    if text and path.suffix and not path.is_dir():
        raise argparse.ArgumentTypeError(
            f"{path}: a folder or a {', '.join(FIGURE_SUFFIXES)} file, not {path.suffix!r}"
        )
    return output_dir(text)


def _plot_path(plot: Path | None, name: str) -> Path | None:
    """``--plot``: a folder (the figure gets its paper name) or a figure file."""
    if plot is None:
        return None
    return plot if _is_figure_file(plot) else figure_path(plot, name)


def _log_path(log: Path | None, out_dir: Path, name: str, every: bool) -> Path | None:
    """``--log``'s file for experiment ``name``: FILE itself for one experiment; for `all`
    one file per experiment, FILE's name with the experiment's (``run-incline.csv`` of
    ``--log run.csv``), or ``out/NAME.csv`` without the option."""
    if not every:
        return log
    if log is None:
        return out_dir / f"{name}.csv"
    return log.with_name(f"{log.stem}-{name}{log.suffix}")


def _cmd_run(args: argparse.Namespace) -> int:
    if args.experiment is None:
        if args.scenario is None:
            raise UsageError(
                "EXPERIMENT: one of the experiments, `all`, or `custom` (or --scenario FILE.toml)"
            )
        args.experiment = CUSTOM
    names = sorted(EXPERIMENTS) if args.experiment == "all" else [args.experiment]
    target = target_from_args(
        args.target, args.clock, elf=args.elf, robot=args.robot, board_port=args.board_port,
        dxl_port=args.dxl_port, imu_port=args.imu_port, link=args.link, gdb=args.gdb,
        telemetry_pty=args.telemetry_pty or None,
        vcd=args.vcd, vcd_pin=tuple(args.vcd_pin) if args.vcd_pin else None,
    )  # fmt: skip
    if args.foxglove is not None and target.clock != "realtime":
        raise UsageError("--foxglove: real time only (--clock realtime, or --target board)")
    options = _scenario_options(args)
    if args.experiment == "all" and options:
        raise UsageError("scenario options: for one experiment or `custom`, not `all`")
    _check_outputs(args, names)
    scenarios = (
        _scenarios(args.experiment, options, args.options_typed, args.scenario)
        if args.experiment != "all"
        else None
    )
    out_dir = Path(args.out)
    if args.experiment == "all" and args.plot is not None and _is_figure_file(args.plot):
        raise UsageError("--plot: a folder for `all` (one figure per experiment)")
    view = target.watch = open_live_view(args.foxglove, "run")
    try:
        return _run_all(args, names, target, scenarios, out_dir)
    finally:
        if view is not None:
            view.close()


def _run_all(args: argparse.Namespace, names: list[str], target: Target,
             scenarios: list[Scenario] | None, out_dir: Path) -> int:  # fmt: skip
    results = []
    use_bar = not args.json and sys.stderr.isatty()
    bar = None
    if args.experiment == "all":
        from tqdm import tqdm

        bar = tqdm(total=len(names), desc="experiments", disable=not use_bar, file=sys.stderr)
    for name in names:
        every = args.experiment == "all"
        plot = _plot_path(args.plot or (out_dir if every else None), name)
        log = _log_path(args.log, out_dir, name, every)
        if bar is not None:
            bar.set_postfix_str(name)
        results.append(
            experiment_result(
                name,
                target,
                args.seed,
                args.duration,
                plot,
                log,
                args.json,
                scenarios,
                args.animate,
                args.profile,
                args.hold_s,
            )
        )
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    ok = all(r["passed"] for r in results)
    if args.experiment != "all":
        emit(results[0], args.json, _text)
        return 0 if ok else 1
    report = write_report(out_dir / "report.md", results)
    summary = {"experiments": results, "report": str(report), "passed": ok}
    emit(
        summary,
        args.json,
        lambda s: "\n\n".join(_text(r) for r in s["experiments"]) + f"\n\nwrote {s['report']}",
    )
    return 0 if ok else 1


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """The scenario's options, named as ``omburo sim-hw`` names them."""
    g = p.add_argument_group(
        "scenario (applied to every run of the experiment, or to `custom`: upright, flat, 20 s)"
    )
    g.add_argument(
        "--scenario",
        type=Path,
        metavar="FILE.toml",
        help="options from a TOML file, keys as below with _ (docs/api.md)",
    )
    g.add_argument(
        "--theta0-deg",
        dest="opt_theta0_deg",
        metavar="T1,T2",
        help=SCENARIO_OPTIONS["theta0_deg"].split(": ", 1)[1],
    )
    g.add_argument(
        "--imu-bias-deg",
        dest="opt_imu_bias_deg",
        metavar="P,R",
        help=SCENARIO_OPTIONS["imu_bias_deg"].split(": ", 1)[1],
    )
    g.add_argument(
        "--com-offset-mm",
        dest="opt_com_offset_mm",
        metavar="X,Y",
        help=SCENARIO_OPTIONS["com_offset_mm"].split(": ", 1)[1],
    )
    g.add_argument(
        "--push",
        dest="opt_push",
        action="append",
        default=[],
        metavar="T,DURATION,FX,FY,FZ",
        help=SCENARIO_OPTIONS["push"].split(": ", 1)[1],
    )
    g.add_argument(
        "--incline-deg",
        dest="opt_incline_deg",
        type=float,
        metavar="G",
        help=SCENARIO_OPTIONS["incline_deg"],
    )
    g.add_argument(
        "--incline-azimuth-deg",
        dest="opt_incline_azimuth_deg",
        type=float,
        metavar="B",
        help=SCENARIO_OPTIONS["incline_azimuth_deg"],
    )
    g.add_argument(
        "--no-pi",
        action="store_true",
        help="the firmware's PI bias compensator off (Section IV-B: the biased robot drifts; "
        "sil and host; a scenario file's pi = false)",
    )
    g.add_argument(
        "--fault",
        dest="opt_fault",
        action="append",
        default=[],
        metavar="KIND[:ID]@T",
        help=SCENARIO_OPTIONS["fault"].split(": ", 1)[1],
    )


def register(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="run one of the paper's experiments (or all, or a scenario of one's own)",
        description="Run one of the paper's experiments (Section V) on a target and compare "
        "it with the paper. Exit status 0 when every criterion held (upright, no firmware "
        "fault, the paper's circle and recovery), 1 when one did not, 2 for bad options.",
    )
    add_run_arguments(p)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """Every option of ``omburo run`` (``omburo sil`` is the same with ``--target sil``)."""
    p.add_argument(
        "experiment",
        nargs="?",
        choices=[*sorted(EXPERIMENTS), "all", CUSTOM],
        help="what to run (custom: a scenario from the options below)",
    )
    p.add_argument(
        "--target",
        choices=list(TARGETS),
        default=next(iter(TARGETS)),
        help="host: the whole firmware, host build (default); sil: the core alone; "
        "simavr: the AVR binary in simavr",
    )
    p.add_argument(
        "--clock",
        choices=("lockstep", "realtime"),
        help="lockstep (default) or realtime (host only)",
    )
    p.add_argument(
        "--telemetry-pty",
        action="store_true",
        help="--target host --clock realtime: the firmware's telemetry port on a pty (its "
        "path on stderr), for omburo monitor and omburo param (docs/parameters.md)",
    )
    p.add_argument(
        "--link",
        choices=("inproc", "pty"),  # host/targets/fil.py LINKS
        help="--target host, lockstep: inproc (default: the simulated devices in this "
        "process, handed the firmware's bytes) or pty (a forked sim-hw over two ptys, "
        "the same run; real time always runs over ptys)",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of every run (default 0)")
    p.add_argument("--duration", type=seconds, help="seconds of robot time per run")
    p.add_argument(
        "--plot",
        type=plot_target,
        nargs="?",
        const=Path("out"),
        metavar="DIR|FILE",
        help="the experiment's figure in the paper's layout: into DIR (default out/) as "
        "fig5-station-keeping.png ... fig9-incline.png, or as FILE (.png, .pdf or .svg)",
    )
    p.add_argument(
        "--log",
        type=Path,
        metavar="FILE.csv|FILE.mcap",
        help="log per run (FILE-RUN.csv when several; with `all`, FILE-EXPERIMENT.csv per "
        "experiment; columns in docs/logs.md)",
    )
    p.add_argument(
        "--animate",
        type=Path,
        metavar="FILE.gif|FILE.mp4",
        help="an animation of each run: side and front views, the trace, the time",
    )
    p.add_argument("--out", type=output_dir, default="out",
                   help="folder for `run all` (figures, logs, report)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--profile", help=PROFILE_HELP)
    p.add_argument("--hold-s", type=hold_seconds, metavar="T", help=HOLD_HELP)
    p.add_argument(
        "--elf",
        type=Path,
        help="--target simavr: any ATmega2560 image, ELF or HEX (docs/foreign-firmware.md)",
    )
    p.add_argument(
        "--robot",
        type=Path,
        help="--target simavr or board: the robot file (default robots/omburo.toml)",
    )
    add_chip_tool_arguments(p, "--target simavr: ")
    add_foxglove_argument(p, "--clock realtime or --target board: ")
    for opt, what in (
        ("--board-port", "the board's command port (its USB serial)"),
        ("--dxl-port", "the serial device wired to the board's servo USART"),
        ("--imu-port", "the serial device wired to the board's IMU USART"),
    ):
        p.add_argument(opt, metavar="PATH", help=f"--target board: {what} (docs/hil.md)")

    add_scenario_arguments(p)
    p.set_defaults(func=_cmd_run)
