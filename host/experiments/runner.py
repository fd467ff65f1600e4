"""The paper's experiments run on a target: metrics, the paper's figures beside them, logs.

What ``omburo run`` and ``omburo demo`` do, without the command line: ``run_experiment``
runs every scenario of an experiment (host/experiments/scenarios.py) on a ``Target``
(host/targets/), adds the target's own figures and writes the figure and the CSV log of each
run; ``paper_comparison`` puts a result beside Section V's numbers; ``write_report`` the
Markdown report of ``run all``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from omburo.host.experiments import logs
from omburo.host.experiments.criteria import CIRCLE_JUDGED_FROM_S
from omburo.host.experiments.criteria import criteria as criteria  # re-exported (docs/api.md)
from omburo.host.experiments.plots import (
    FIGURE_FILES,
    circle_window_s,
    plot_experiment,
)
from omburo.host.experiments.scenarios import PAPER, experiment
from omburo.host.targets import Target
from omburo.host.targets.metrics import TORQUE_RMS_LIMIT_NM
from omburo.host.targets.result import TILT_FELL_DEG, Run
from omburo.host.targets.scenario import Push, Scenario
from omburo.sim_hw.profile import Profile

ExperimentProgress = Callable[[str, float | None], None]
"""A ``Progress`` (host/targets) for each run of an experiment: called with the run's name and
its simulated time (s), then with the name and None when the run ends."""


def write_log(path: Path, run: Run) -> Path:
    """Write a run's log: MCAP for a ``.mcap`` path, else CSV in the layout of docs/logs.md
    (host/experiments/logs.py, shared with ``omburo monitor``).

    Returns
    -------
    Path
        ``path``, its folder created.
    """
    return logs.write_log(path, run)


def _suffix(path: Path, name: str, many: bool) -> Path:
    return path.with_name(f"{path.stem}-{name}{path.suffix}") if many else path


def passed(result: dict[str, Any]) -> bool:
    """Whether every criterion of a ``run_experiment`` result held."""
    return all(c["held"] for c in result.get("criteria", []))


def run_experiment(
    name: str,
    target: Target,
    seed: int = 0,
    duration: float | None = None,
    plot: Path | None = None,
    log: Path | None = None,
    progress: ExperimentProgress | None = None,
    profile: str | None = None,
    scenarios: list[Scenario] | None = None,
    animate: Path | None = None,
    hold_s: float | None = None,
    recorded: list[Run] | None = None,
) -> dict[str, Any]:
    """Run one of the paper's experiments (or scenarios of one's own) on a target.

    Parameters
    ----------
    name : str
        A key of ``EXPERIMENTS`` (``station-keeping``, ``disturbance``, ...), or any name
        when ``scenarios`` is given (it then selects the figure and the criteria).
    target : Target
        Where it runs (``make_target("host")``, ...).
    seed : int
        Seed of every run.
    duration : float, optional
        Seconds of robot time per run (default: each scenario's).
    plot : Path, optional
        The experiment's one PNG figure, in the paper's layout (``plots.FIGURE_FILES``).
    log : Path, optional
        A log per run, CSV or ``.mcap`` by the suffix (``NAME-RUN.csv`` when the experiment
        has several runs; docs/logs.md).
    progress : callable, optional
        See ``ExperimentProgress``.
    profile : str, optional
        The simulated hardware's imperfections (``Scenario.profile``: ``ideal``,
        ``realistic``, a profile file or a spec); default: each scenario's.
    scenarios : list of Scenario, optional
        Run these instead of the experiment's own (``omburo run --theta0-deg ...``).
    animate : Path, optional
        A GIF or MP4 of each run (host/experiments/animate.py; ``NAME-RUN.gif`` when several).
    hold_s : float, optional
        A held start (``Scenario.hold_s``) for every run; default: each scenario's.
    recorded : list of Run, optional
        Filled with the runs themselves, in order (for a caller's own figures).

    Returns
    -------
    dict
        JSON-ready: the metrics (of the one run, or per run under ``runs``, or per slope
        under ``slopes``), the target's figures, ``criteria`` (``{"name", "value", "limit",
        "held"}`` each, see ``criteria``), ``passed``, ``wall_s`` and ``speed_x_realtime``.

    Raises
    ------
    ValueError
        An unknown experiment or a duration that is not > 0 (the message names it).
    UnsupportedScenarioError
        A scenario field the target cannot honour.
    """
    if scenarios is None:
        scenarios = experiment(name)
    if duration is not None:
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"--duration: must be > 0, got {duration}")
        scenarios = [sc.with_(duration_s=duration) for sc in scenarios]
    if profile is not None:
        scenarios = [sc.with_(profile=profile) for sc in scenarios]
    if hold_s is not None:
        scenarios = [sc.with_(hold_s=hold_s) for sc in scenarios]
    for sc in scenarios:  # refused before the first run starts, not after it
        target.check(sc)
    many = len(scenarios) > 1
    runs: list[dict[str, Any]] = []
    if recorded is None:
        recorded = []
    wall = 0.0
    robot_s = 0.0
    for sc in scenarios:

        def on_time(t: float, name: str = sc.name) -> None:
            if progress is not None:
                progress(name, t)

        start = time.perf_counter()
        run = target.run(sc, seed, progress=on_time)
        if progress is not None:
            progress(sc.name, None)
        wall += time.perf_counter() - start  # the run alone, not its figure
        robot_s += float(run.t[-1])
        m = run.metrics()
        m["scenario"] = sc.name
        m["circle_window_s"] = circle_window_s(run)
        extra = {k: v for k, v in run.extra.items() if k not in ("tick_periods_s", "log")}
        for key in ("imu_to_torque_latency", "bus_time_per_period"):  # simavr: per period
            values = extra.pop(f"{key}_s", None)
            if values:
                extra[f"{key}_max_s"] = max(values)
                extra[f"{key}_median_s"] = float(np.median(values))
        m.update(extra)
        if run.firmware is not None:
            m["firmware"] = run.firmware.to_json()
        if log is not None:
            m["log"] = str(write_log(_suffix(log, sc.name, many), run))
        if animate is not None:
            from omburo.host.experiments.animate import animate_run

            m["animation"] = str(animate_run(_suffix(animate, sc.name, many), run))
        runs.append(m)
        recorded.append(run)
    out: dict[str, Any] = {
        "experiment": name,
        "target": target.name,
        "clock": target.clock,
        "seed": seed,
        "profile": Profile.named(scenarios[0].profile).to_dict(),
    }
    if name == "incline":
        keys = ("gamma_deg", "lean_deg", "lean_eq13_deg", "rolled_m", "held")
        out["slopes"] = [{k: r[k] for k in keys} | {"fell": r["fell"]} for r in runs]
        out["runs"] = runs
    elif many:
        out["runs"] = runs
        if name == "path-following":
            out["path_rms_error_m"] = max(r["path_rms_error_m"] for r in runs)
    else:
        out.update(runs[0])
    if plot is not None:
        where = f"{target.name} target, {out['profile']['name']} robot"
        out["plot"] = str(plot_experiment(plot, name, recorded, where, runs))
    out["criteria"] = criteria(name, runs, scenarios)
    out["passed"] = all(c["held"] for c in out["criteria"])
    out["wall_s"] = wall
    out["speed_x_realtime"] = robot_s / wall if wall > 0 else None
    return out


def figure_path(folder: Path, name: str) -> Path:
    """Where ``omburo run``/``demo`` write experiment ``name``'s figure in ``folder``."""
    return folder / FIGURE_FILES.get(name, f"{name}.png")


def written_paths(result: dict[str, Any]) -> list[str]:
    """Every file a ``run_experiment`` result names (figure, logs, animations)."""
    paths = [result[k] for k in ("plot", "log", "animation") if k in result]
    for r in result.get("runs", []):
        paths += [r[k] for k in ("log", "animation") if k in r and r[k] not in paths]
    return paths


# The options of a scenario, named as ``omburo sim-hw`` names them (sim_hw/runtime/cli.py), in the
# same units and orders: the command line's --OPTION and a scenario file's OPTION key.
SCENARIO_OPTIONS: dict[str, str] = {
    "name": "the run's name (figures, logs)",
    "duration_s": "seconds of robot time",
    "theta0_deg": "T1,T2: released at rest from this pitch,roll from the ground normal (deg)",
    "imu_bias_deg": "P,R: attitude bias added to the IMU's pitch,roll (deg)",
    "com_offset_mm": "X,Y: centre of mass off the body's axis (mm)",
    "push": "T,DURATION,FX,FY,FZ: a force on the centre of mass (N, ground frame); repeatable",
    "incline_deg": "ground slope gamma (deg, 0..89)",
    "incline_azimuth_deg": "direction the slope falls towards, from the X axis (deg)",
    "fault": "KIND[:ID]@T: a device fault, e.g. servo_overload:1@2; repeatable",
    "pi": "the firmware's PI bias compensator on (true) or off (false)",
    "hold_s": "T: the body held upright at theta0 until T s, then released (docs/fil.md)",
}


# Physical ranges of the options (issue 27: theta0_deg = 1e300 was taken): released beyond
# the engine's fall angle the body starts on the ground; an IMU bias beyond the fall limit
# would balance the robot lying down; a centre of mass half a metre off the axis is outside
# the body (0.25 m to the centre of mass, Table II) -- the last two are assumptions.
IMU_BIAS_MAX_DEG = TILT_FELL_DEG
COM_OFFSET_MAX_MM = 500.0


def _pair(key: str, value: Any, limit: float = math.inf) -> tuple[float, float]:
    from omburo.sim_hw import checks

    if isinstance(value, str):
        value = [p for p in value.split(",") if p.strip()]
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise ValueError(f"{key}: two numbers, got {checks.shown(value)}")
    a, b = (checks.number(key, v, -limit, limit) for v in value)
    return a, b


def _push(value: Any) -> Push:
    from omburo.sim_hw import checks

    numbers = isinstance(value, list) and all(
        isinstance(v, int | float | str) and not isinstance(v, bool) for v in value
    )
    if not (isinstance(value, str) or numbers):
        raise ValueError(f"push: T,DURATION,FX,FY,FZ, got {checks.shown(value)}")
    text = value if isinstance(value, str) else ",".join(str(v) for v in value)
    try:
        return Push.parse(text)
    except ValueError as exc:
        raise ValueError(f"push: {exc}") from None


def with_options(sc: Scenario, options: dict[str, Any]) -> Scenario:
    """A scenario with ``SCENARIO_OPTIONS`` applied (the ones given; None: unchanged).

    Parameters
    ----------
    sc : Scenario
        What the options change (an experiment's scenario, or ``Scenario("custom", 20.0)``).
    options : dict
        Keys of ``SCENARIO_OPTIONS``, values as the command line or a TOML file gives them
        (``"1,-1"`` or ``[1, -1]``; pushes and faults as lists).

    Returns
    -------
    Scenario

    Raises
    ------
    ValueError
        An unknown key or a bad value; the message names the option.
    """
    from omburo.sim_hw.devices.engine import DeviceFault
    from omburo.sim_hw.plant.dynamics import Incline

    unknown = sorted(set(options) - set(SCENARIO_OPTIONS))
    if unknown:
        raise ValueError(
            f"unknown scenario option {unknown[0]!r}; known: {', '.join(SCENARIO_OPTIONS)}"
        )
    from omburo.host.cli import DURATION_MAX_S, DURATION_MIN_S  # the command line's limits
    from omburo.sim_hw import checks
    from omburo.sim_hw.devices.engine import EngineConfig

    o = {k: v for k, v in options.items() if v is not None}
    changes: dict[str, Any] = {}
    if "name" in o:
        if not isinstance(o["name"], str) or not 0 < len(o["name"]) <= 100:
            raise ValueError(f"name: a text of 1 to 100 characters, got {checks.shown(o['name'])}")
        changes["name"] = o["name"]
    if "duration_s" in o:
        changes["duration_s"] = checks.number(
            "duration_s", o["duration_s"], DURATION_MIN_S, DURATION_MAX_S
        )
    if "theta0_deg" in o:
        fall_deg = math.degrees(EngineConfig.fall_angle_rad)
        changes["theta0_deg"] = _pair("theta0_deg", o["theta0_deg"], fall_deg)
    if "imu_bias_deg" in o:
        changes["imu_bias_deg"] = _pair("imu_bias_deg", o["imu_bias_deg"], IMU_BIAS_MAX_DEG)
    if "com_offset_mm" in o:
        x, y = _pair("com_offset_mm", o["com_offset_mm"], COM_OFFSET_MAX_MM)
        changes["com_offset_m"] = (x / 1000, y / 1000)
    if "push" in o:
        push = o["push"]
        nested = isinstance(push, list) and push and all(isinstance(p, list | str) for p in push)
        pushes = push if nested else [push]
        changes["pushes"] = tuple(_push(p) for p in pushes)
    if "incline_deg" in o or "incline_azimuth_deg" in o:
        gamma = o.get("incline_deg", math.degrees(sc.incline.gamma))
        g = checks.number("incline_deg", gamma, 0, 89)
        b = checks.number(
            "incline_azimuth_deg",
            o.get("incline_azimuth_deg", math.degrees(sc.incline.beta)),
            -360.0,
            360.0,
        )
        changes["incline"] = Incline.degrees(g, b)
    if "fault" in o:
        faults = o["fault"] if isinstance(o["fault"], list) else [o["fault"]]
        for f in faults:
            try:
                DeviceFault.parse(str(f))
            except ValueError as exc:
                raise ValueError(f"fault: {f!r}: {exc}") from None
        changes["device_faults"] = tuple(str(f) for f in faults)
    if "hold_s" in o:
        try:
            h = float(o["hold_s"])
        except (TypeError, ValueError):
            raise ValueError(f"hold_s: a time >= 0 (s), got {o['hold_s']!r}") from None
        if not (math.isfinite(h) and h >= 0):
            raise ValueError(f"hold_s: a time >= 0 (s), got {o['hold_s']!r}")
        changes["hold_s"] = h
    if "pi" in o:
        if not isinstance(o["pi"], bool):
            raise ValueError(f"pi: true or false, got {o['pi']!r}")
        changes["pi_enabled"] = o["pi"]
    return sc.with_(**changes)


def custom_scenario(options: dict[str, Any]) -> Scenario:
    """A run of one's own: released upright on flat ground for 20 s, with ``options``
    (``with_options``) applied."""
    return with_options(Scenario("custom", 20.0), options)


def load_scenario_file(path: Path) -> dict[str, Any]:
    """The options of a scenario file (TOML, keys of ``SCENARIO_OPTIONS``).

    Raises
    ------
    ValueError
        The file cannot be read or parsed (the message names it).
    """
    from omburo.sim_hw import checks

    try:
        data = checks.parse_toml(checks.read_text(path, "scenario file"), str(path))
    except ValueError as exc:
        raise ValueError(f"--scenario {exc}") from None
    unknown = sorted(set(data) - set(SCENARIO_OPTIONS))
    if unknown:
        raise ValueError(
            f"--scenario {path}: unknown key {unknown[0]!r}; known: {', '.join(SCENARIO_OPTIONS)}"
        )
    return data


def paper_comparison(name: str, r: dict[str, Any]) -> list[tuple[str, str, str]]:
    """The result of ``run_experiment`` beside Section V's figures.

    Returns
    -------
    list of (str, str, str)
        (metric, this run, the paper) rows, formatted for a table.
    """
    rows: list[tuple[str, str, str]] = []
    if name == "station-keeping":
        window = r.get("circle_window_s", 10.0)
        label = f"circle, last {round(window, 1):g} s"
        ours = f"{r['circle_diameter_m'] * 100:.2f} cm"
        if not any(c["name"] == "circle_diameter_m" for c in r.get("criteria", [])):
            ours += f", not judged (< {CIRCLE_JUDGED_FROM_S:g} s)"
        rows.append((label, ours, f"about {PAPER['circle_diameter_m'] * 100:.1f} cm"))
        if (rms := r.get("torque_rms_Nm")) is not None:
            rows.append(
                (
                    f"motor torque RMS 1, 2, last {round(window, 1):g} s",
                    f"{rms[0]:.2f}, {rms[1]:.2f} N m",
                    f"- (limit {TORQUE_RMS_LIMIT_NM:.2f} N m: a fifth of stall)",
                )
            )
    elif name == "disturbance":
        rec = ", ".join("never" if v is None else f"{v:.2f} s" for v in r["recovery_times_s"])
        rows.append(("recovery after +X, -Y pushes", rec, "within 3 s"))
    elif name == "velocity-tracking":
        rows.append(
            (
                "velocity RMS error on the plateaus",
                f"{r['velocity_rms_error_mps']:.4f} m/s",
                "- (Fig. 7: tracks)",
            )
        )
    elif name == "path-following":
        rows.append(
            (
                "path RMS error (triangle, circle, the paper's triangle)",
                ", ".join(
                    f"{x['path_rms_error_m'] * 100:.1f} cm" + (" (fell)" if x.get("fell") else "")
                    for x in r["runs"]
                ),
                "- (Fig. 8: follows)",
            )
        )
    elif name == "incline":
        held = [s["gamma_deg"] for s in r["slopes"] if s["held"]]
        # the lean of eq. (13) is a standing robot's: a slope it fell on has none to compare
        standing = [abs(s["lean_deg"] - s["lean_eq13_deg"]) for s in r["slopes"] if not s["fell"]]
        rows.append(("largest slope held", f"{max(held) if held else 0:g} deg", "about 30 deg"))
        worst = f"{max(standing):.2f} deg" if standing else "fell on every slope"
        rows.append(("lean vs eq. (13), worst where it stood", worst, "- (Fig. 9d: agrees)"))
    if "fell" in r:
        rows.append(("fell", "yes" if r["fell"] else "no", "no"))
    return rows


def run_header(r: dict[str, Any]) -> str:
    """What a result ran on, as a report's first line: target, clock, seed and the simulated
    robot (its profile; the sil target's ideal one said to be its only one)."""
    profile = r["profile"]["name"] if isinstance(r.get("profile"), dict) else r.get("profile")
    robot = f"{profile} robot"
    if r["target"] == "sil":
        robot += " (sil has no device models to make imperfect: --target host for the real one)"
    return f"{r['target']} target, {r['clock']}, seed {r['seed']}, {robot}"


def write_report(path: Path, results: list[dict[str, Any]]) -> Path:
    """Write a short Markdown report (and report.json beside it) of ``run_experiment``
    results: the metrics beside the paper's, and the figures.

    Returns
    -------
    Path
        ``path``.
    """
    lines = ["# OmBURo experiments (Section V)", ""]
    if results:
        r0 = results[0]
        lines += [f"{run_header(r0)}.", ""]
    lines += ["| experiment | metric | this run | paper |", "|---|---|---|---|"]
    for r in results:
        for metric, ours, paper in paper_comparison(r["experiment"], r):
            lines.append(f"| {r['experiment']} | {metric} | {ours} | {paper} |")
    lines.append("")
    failed = [c for r in results for c in r.get("criteria", []) if not c["held"]]
    if failed:
        lines += ["Criteria that did not hold:", ""]
        lines += [f"- {criterion_text(c)}" for c in failed]
        lines.append("")
    for r in results:
        if r.get("plot"):
            rel = Path(r["plot"]).name
            lines.append(f"![{r['experiment']}]({rel})")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    (path.parent / "report.json").write_text(json.dumps(results, default=str, indent=1))
    return path


def criterion_text(c: dict[str, Any]) -> str:
    """A criterion as a person reads it: ``name: value (limit L)``, numbers to 4 digits.

    Parameters
    ----------
    c : dict
        One of a result's ``criteria`` (``name``, ``value``, ``limit``).

    Returns
    -------
    str
        The line's text, e.g. ``recovery_time_s (push 1): 3.352 (limit 3)``.
    """

    def num(v: Any) -> Any:
        if isinstance(v, list) and all(isinstance(x, float) for x in v):
            return ", ".join(f"{x:.4g}" for x in v)
        return f"{v:.4g}" if isinstance(v, float) else v

    return f"{c['name']}: {num(c['value'])} (limit {num(c['limit'])})"
