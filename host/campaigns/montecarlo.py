"""Monte Carlo over model error: the firmware's unchanged gains against perturbed robots.

Each run draws a robot and a start, then runs the station-keeping scenario (Section V-A,
host/experiments/scenarios.py) through software-in-the-loop (host/targets/sil.py: the
compiled-in C core, its gains untouched, against the nonlinear plant):

- plant parameters, each uniform in nominal * (1 +- bound): masses, inertias, l, the viscous
  frictions (default +-20 % each). I_wz is not drawn: the model uses I_wx for it (the wheel's
  symmetry, Appendix A), so it follows I_wx;
- an IMU bias, uniform in +-2 degrees on pitch and on roll;
- a centre-of-mass offset, uniform in +-5 mm along X and along Y;
- the initial tilt, uniform in +-3 degrees on each axis (released at rest);
- the sensor noise of the scenario, from its own seed;
- with ``Spread.imperfections == "sourced"`` (the default of ``omburo montecarlo`` on the
  targets with simulated devices, host and simavr): every imperfection over the range its
  sources allow, uniform (in the logarithm where the range spans more than a decade), on top
  of the run's profile. The ranges are the model envelope's (``uncertain_values`` in
  host/experiments/envelope.py, each with its source in docs/model.md), not a copy; Table II's
  axle viscosity, counted 0..1 times there, scales the drawn mu_1 and mu_2.

Success (``Criterion``): the robot did not fall (tilt from the vertical never beyond 45
degrees, and the plant stayed within its model), the wheel stayed within a circle of
4.5 cm diameter (the paper's Fig. 5) over the last 5 s of the run (for runs shorter than
10 s: the last half), and over the same window each motor's RMS torque stayed within the
load a servo can carry (station keeping's criterion, ``metrics.TORQUE_RMS_LIMIT_NM``). The
first seconds are the release transient from the initial tilt, which the paper's circle
does not judge either.

Run ``i`` of the campaign seeded ``S`` draws from ``SeedSequence(S, spawn_key=(i,))``
(host/campaigns/executor.py), every number in a fixed order whatever the bounds, so a run is
replayed alone by ``omburo montecarlo --seed S --replay i`` with the same distribution options.

``target`` (``--target``) runs the same draws through another target instead: ``host`` (the
host build of the whole firmware over ptys against sim-hw, Table II's plant only) or
``simavr`` (the AVR ELF against the same simulated devices); the record of a run is then
what that target's run gives, as deterministic for its seed.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from omburo.host.campaigns.executor import RunSeed, make_executor, run_campaign, run_seeds
from omburo.host.experiments.envelope import point_run, uncertain_values
from omburo.host.experiments.scenarios import station_keeping
from omburo.host.firmware.faults import fault_names
from omburo.host.targets.metrics import (
    TORQUE_RMS_LIMIT_NM,
    circle_diameter,
    torque_rms,
    torque_within,
)
from omburo.host.targets.result import TILT_FELL_DEG, Run
from omburo.host.targets.scenario import Scenario
from omburo.sim_hw.plant.params import PAPER, PlantParams

# Drawn by default, each within +-DEFAULT_BOUND of the paper's value (Table II).
DEFAULT_PARAMS = ("m_w", "m_b", "I_wx", "I_wy", "I_bx", "I_by", "I_bz", "I_rx", "l",
                  "mu_g", "mu_1", "mu_2")  # fmt: skip
# May also be given a bound (default 0: the paper's value). The draw order is this tuple's,
# whatever the bounds, so a bound of zero does not shift the other numbers of a run.
BOUNDABLE = (*DEFAULT_PARAMS, "R", "r")
NOT_BOUNDABLE = {
    "I_wz": "tied to I_wx (the model uses I_wx for both, by the wheel's symmetry): bound I_wx",
    "g": "gravity is not model error",
    "n": "the roller gear ratio is a design choice, not an uncertain value (docs/model.md)",
}
DEFAULT_BOUND = 0.20
DEFAULT_IMU_BIAS_DEG = 2.0
DEFAULT_COM_OFFSET_M = 0.005
DEFAULT_TILT_DEG = 3.0
DEFAULT_DURATION_S = 10.0
# How a run's imperfections are chosen: the profile as it is, or each over its sourced range.
IMPERFECTION_MODES = ("fixed", "sourced")
# The targets whose devices can be made imperfect (sil has ideal torque sources and sensors).
DEVICE_TARGETS = ("host", "simavr")


def default_imperfections(target: str) -> str:
    """``sourced`` on a target with simulated devices, else ``fixed`` (sil: ideal only)."""
    return "sourced" if target in DEVICE_TARGETS else "fixed"


# The other numbers of a run, after the parameters, in this order.
EXTRA_NAMES = ("imu_bias_pitch_deg", "imu_bias_roll_deg", "com_offset_x_m", "com_offset_y_m",
               "tilt0_pitch_deg", "tilt0_roll_deg")  # fmt: skip


def default_bounds() -> dict[str, float]:
    return {name: DEFAULT_BOUND for name in DEFAULT_PARAMS}


def _check_fraction(what: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{what}: a finite number, got {value!r}")
    if not 0.0 <= value < 1.0:
        raise ValueError(f"{what}: a fraction in [0, 1) (0.2 = +-20 %), got {value:g}")
    return float(value)


def check_bounds(bounds: dict[str, float]) -> dict[str, float]:
    """Names known and drawable, fractions in [0, 1): a parameter must stay positive."""
    out: dict[str, float] = {}
    for name, frac in bounds.items():
        if name in NOT_BOUNDABLE:
            raise ValueError(f"bound on {name}: not drawn ({NOT_BOUNDABLE[name]})")
        if name not in BOUNDABLE:
            raise ValueError(
                f"bound on {name!r}: unknown plant parameter; one of {', '.join(BOUNDABLE)}"
            )
        out[name] = _check_fraction(f"bound on {name}", frac)
    return out


def parse_bounds(items: Sequence[str]) -> dict[str, float]:
    """``NAME=FRAC`` items over the defaults; ``all=FRAC`` sets every default parameter."""
    bounds = default_bounds()
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--bounds {item!r}: expected NAME=FRAC, e.g. l=0.1")
        try:
            frac = float(text)
        except ValueError:
            raise ValueError(f"--bounds {item!r}: {text!r} is not a number") from None
        if name == "all":
            _check_fraction("--bounds all", frac)
            bounds |= dict.fromkeys(DEFAULT_PARAMS, frac)
        else:
            bounds[name] = frac
    return check_bounds(bounds)


@dataclass(frozen=True)
class Spread:
    """The distribution a campaign draws from (half-widths of uniform distributions)."""

    bounds: dict[str, float] = field(default_factory=default_bounds)  # relative, per parameter
    imu_bias_deg: float = DEFAULT_IMU_BIAS_DEG  # per axis
    com_offset_m: float = DEFAULT_COM_OFFSET_M  # per axis
    tilt_deg: float = DEFAULT_TILT_DEG  # per axis
    duration_s: float = DEFAULT_DURATION_S
    imperfections: str = "fixed"  # IMPERFECTION_MODES

    def __post_init__(self) -> None:
        object.__setattr__(self, "bounds", check_bounds(dict(self.bounds)))
        if self.imperfections not in IMPERFECTION_MODES:
            raise ValueError(
                f"--imperfections {self.imperfections!r}: one of {', '.join(IMPERFECTION_MODES)}"
            )
        for what, value, top in (
            ("imu bias (deg)", self.imu_bias_deg, 20.0),
            ("centre-of-mass offset (mm)", self.com_offset_m * 1000, 100.0),
            ("initial tilt (deg)", self.tilt_deg, 30.0),
        ):
            if not (math.isfinite(value) and 0.0 <= value <= top):
                raise ValueError(f"{what}: in [0, {top:g}], got {value:g}")
        if not (math.isfinite(self.duration_s) and 0.5 <= self.duration_s <= 3600.0):
            raise ValueError(f"duration: in [0.5, 3600] s, got {self.duration_s:g}")

    def options(self, target: str = "sil") -> list[str]:
        """The command-line options that give this spread on ``target`` (those that differ
        from the defaults there)."""
        opts: list[str] = []
        base = default_bounds()
        diff: list[str] = []
        common = {self.bounds.get(k, 0.0) for k in DEFAULT_PARAMS}
        if len(common) == 1 and (b := common.pop()) != DEFAULT_BOUND:
            diff.append(f"all={b:g}")
            base = dict.fromkeys(DEFAULT_PARAMS, b)
        diff += [
            f"{k}={self.bounds.get(k, 0.0):g}"
            for k in BOUNDABLE
            if self.bounds.get(k, 0.0) != base.get(k, 0.0)
        ]
        if diff:
            opts += ["--bounds", *diff]
        if self.imu_bias_deg != DEFAULT_IMU_BIAS_DEG:
            opts += ["--imu-bias-deg", f"{self.imu_bias_deg:g}"]
        if self.com_offset_m != DEFAULT_COM_OFFSET_M:
            opts += ["--com-offset-mm", f"{self.com_offset_m * 1000:g}"]
        if self.tilt_deg != DEFAULT_TILT_DEG:
            opts += ["--tilt-deg", f"{self.tilt_deg:g}"]
        if self.duration_s != DEFAULT_DURATION_S:
            opts += ["--duration", f"{self.duration_s:g}"]
        if self.imperfections != default_imperfections(target):
            opts += ["--imperfections", self.imperfections]
        return opts


@dataclass(frozen=True)
class Criterion:
    """Success: no fall, the wheel within ``circle_m`` over the last ``window_s``, and each
    motor's RMS torque over that window within ``torque_rms_Nm``."""

    circle_m: float = 0.045  # the paper's station-keeping circle (Section V-A, Fig. 5)
    window_s: float = 5.0
    # station keeping's: a fifth of the MX-64's stall torque (host/targets/metrics.py)
    torque_rms_Nm: float = TORQUE_RMS_LIMIT_NM

    def window_for(self, duration_s: float) -> float:
        return min(self.window_s, duration_s / 2)


# Where a run's firmware runs (host/targets/__init__.py, make_target): the C core alone,
# the host build over ptys against sim-hw, or the AVR ELF in simavr.
CAMPAIGN_TARGETS = ("sil", "host", "simavr")


def check_target(target: str, spread: Spread) -> None:
    """Refuse a target the campaign cannot run with this spread.

    Raises
    ------
    ValueError
        An unknown target, or sourced imperfections on a target without simulated devices.
        (Every target takes drawn plant parameters: the host target's devices through
        ``PlantParams``, simavr's the same.)
    """
    if target not in CAMPAIGN_TARGETS:
        raise ValueError(f"--target {target!r}: one of {', '.join(CAMPAIGN_TARGETS)}")
    if spread.imperfections == "sourced" and target not in DEVICE_TARGETS:
        raise ValueError(
            f"--imperfections sourced: target {target} has ideal torque sources and sensors, "
            f"no device models to make imperfect; use --target {' or '.join(DEVICE_TARGETS)}"
        )


_TARGETS: dict[str, Any] = {}  # one per worker process: simavr builds its ELF once


def _target(name: str) -> Any:
    from omburo.host.targets import make_target  # the C: loaded in the worker, at the run

    if name not in _TARGETS:
        _TARGETS[name] = make_target(name)
    return _TARGETS[name]


@dataclass(frozen=True)
class RunSpec:
    seed: RunSeed
    spread: Spread = field(default_factory=Spread)
    criterion: Criterion = field(default_factory=Criterion)
    target: str = "sil"
    profile: str = "ideal"  # the simulated hardware's imperfections (Scenario.profile)


@dataclass(frozen=True)
class Draw:
    params: PlantParams
    relative: dict[str, float]  # drawn parameter / nominal - 1, for the parameters with bounds
    extras: dict[str, float]  # EXTRA_NAMES
    noise_seed: int
    imperfections: dict[str, float]  # Uncertain.key -> value ({} unless sourced)
    profile: str  # the run's profile spec


def draw(spec: RunSpec) -> Draw:
    """The robot and the start of one run: every number drawn in a fixed order."""
    rng = spec.seed.rng()
    u = rng.uniform(-1.0, 1.0, size=len(BOUNDABLE) + len(EXTRA_NAMES))
    sp = spec.spread
    relative = {name: sp.bounds[name] * float(u[k]) for k, name in enumerate(BOUNDABLE)
                if sp.bounds.get(name, 0.0) > 0}  # fmt: skip
    nominal = PAPER.as_dict()
    changes = {name: nominal[name] * (1.0 + rel) for name, rel in relative.items()}
    if "I_wx" in changes:
        changes["I_wz"] = changes["I_wx"]
    params = PAPER.with_changes(**changes)
    e = u[len(BOUNDABLE) :]
    scale = [sp.imu_bias_deg] * 2 + [sp.com_offset_m] * 2 + [sp.tilt_deg] * 2
    extras = {name: float(k * v) for name, k, v in zip(EXTRA_NAMES, scale, e, strict=True)}
    unc = uncertain_values()
    w = rng.uniform(0.0, 1.0, size=len(unc))  # after the others: their draws do not move
    if sp.imperfections != "sourced":
        return Draw(params, relative, extras, spec.seed.int_seed(0), {}, spec.profile)
    values = {x.key: x.value(float(k)) for x, k in zip(unc, w, strict=True)}
    profile, plant = point_run(values, spec.profile)
    table = PAPER.as_dict()  # the envelope's plant changes are fractions of Table II's
    drawn = params.as_dict()
    params = params.with_changes(**{k: drawn[k] * v / table[k] for k, v in plant})
    return Draw(params, relative, extras, spec.seed.int_seed(0), values, profile)


def scenario_for(spec: RunSpec, d: Draw) -> Scenario:
    x = d.extras
    return station_keeping().with_(
        name="station-keeping-mc",
        duration_s=spec.spread.duration_s,
        theta0_deg=(x["tilt0_pitch_deg"], x["tilt0_roll_deg"]),
        imu_bias_deg=(x["imu_bias_pitch_deg"], x["imu_bias_roll_deg"]),
        com_offset_m=(x["com_offset_x_m"], x["com_offset_y_m"]),
        profile=d.profile,
    )


def simulate(spec: RunSpec) -> tuple[dict[str, Any], Run | None]:
    """One run: its record (small, JSON-ready) and the Run (None when the plant diverged)."""
    d = draw(spec)
    sc = scenario_for(spec, d)
    record: dict[str, Any] = {
        "index": spec.seed.index,
        "campaign_seed": spec.seed.campaign_seed,
        "relative": d.relative,
        "params": {k: getattr(d.params, k) for k in d.relative},
        **d.extras,
        "noise_seed": d.noise_seed,
        "imperfections": d.imperfections,
    }
    try:
        run = _target(spec.target).run(sc, seed=d.noise_seed, params=d.params)
    except ArithmeticError as exc:  # the plant left its model: a failure, reported as such
        record |= {"diverged": True, "fell": True, "success": False, "circle_m": None,
                   "torque_rms_Nm": None, "max_tilt_deg": None, "final_distance_m": None,
                   "faults": [], "error": str(exc)}  # fmt: skip
        return record, None
    tilt = run.tilt_deg()
    fell = bool(np.any(tilt > TILT_FELL_DEG))
    window = spec.criterion.window_for(spec.spread.duration_s)
    last = run.t >= run.t[-1] - window + 1e-9
    circle = None if fell else circle_diameter(run.xy[last])
    rms = None if fell or run.motor_torque is None else torque_rms(run.motor_torque[last])
    within = circle is not None and circle <= spec.criterion.circle_m
    record |= {
        "diverged": False,
        "fell": fell,
        "success": within and torque_within(rms, spec.criterion.torque_rms_Nm),
        "circle_m": circle,
        "torque_rms_Nm": rms,
        "max_tilt_deg": float(np.max(tilt)),
        "final_distance_m": float(np.hypot(*run.xy[-1])),
        "faults": fault_names(run.faults),
    }
    return record, run


def replay(spec: RunSpec, plot: Path | None = None) -> dict[str, Any]:
    """Run one run of a campaign alone, exactly as the campaign ran it.

    Parameters
    ----------
    spec : RunSpec
        The campaign's seed with the run's index, its spread and criterion.
    plot : Path, optional
        A PNG figure of the run, its circle window marked (not written when the plant
        diverged).

    Returns
    -------
    dict
        The run's record (``simulate``), with ``plot`` when one was written.
    """
    record, run = simulate(spec)
    if plot is not None and run is not None:
        from omburo.host.experiments.plots import plot_run

        title = f"montecarlo seed {spec.seed.campaign_seed} run {spec.seed.index}"
        window = spec.criterion.window_for(spec.spread.duration_s)
        record["plot"] = str(plot_run(plot, title, run, None, circle_window_s=window))
    return record


def write_runs_csv(path: Path, summary: dict[str, Any], records: Sequence[dict[str, Any]]) -> Path:
    """One row per run: outcome, relative parameter errors (of the drawn parameters), the
    other numbers drawn (``EXTRA_NAMES``) and the noise seed; empty cells for None."""
    names = [n for n in BOUNDABLE if n in summary["spread"]["bounds"]]
    imps = list(records[0].get("imperfections", {})) if records else []
    cols = ["index", "success", "fell", "diverged", "circle_m", "torque_rms_1_Nm",
            "torque_rms_2_Nm", "max_tilt_deg", "final_distance_m",
            *(f"rel_{n}" for n in names), *EXTRA_NAMES, *imps, "noise_seed"]  # fmt: skip
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in records:
            rms = r.get("torque_rms_Nm") or (None, None)
            row = {**r, **{f"rel_{n}": r["relative"].get(n) for n in names},
                   "torque_rms_1_Nm": rms[0], "torque_rms_2_Nm": rms[1],
                   **r.get("imperfections", {})}  # fmt: skip
            w.writerow(["" if row.get(c) is None else row.get(c) for c in cols])
    return path


def run_one(spec: RunSpec) -> dict[str, Any]:
    """The campaign's task: one run's record (top level, so workers import it by name)."""
    return simulate(spec)[0]


def drawn_value(record: dict[str, Any], name: str) -> float:
    """One drawn number of a run's record: a parameter's relative error, an imperfection's
    value (its ``Uncertain.key``), or one of ``EXTRA_NAMES``."""
    if name in record["relative"]:
        return record["relative"][name]
    return record.get("imperfections", {}).get(name, record.get(name))


def badness(record: dict[str, Any], criterion: Criterion | None = None) -> float:
    """Larger is worse: the run's circle or its motors' RMS torque as a fraction of its
    limit, whichever is larger (1 is at a limit); a fall beats any of them."""
    if record["fell"]:
        return math.inf
    c = criterion or Criterion()
    rms = record.get("torque_rms_Nm")
    torque = 0.0 if rms is None else max(rms) / c.torque_rms_Nm
    return max(float(record["circle_m"]) / c.circle_m, torque)


PERCENTILES = (5, 25, 50, 75, 90, 95, 99)


def influence(
    records: Sequence[dict[str, Any]], spread: Spread, criterion: Criterion | None = None
) -> list[dict[str, Any]]:
    """Spearman rank correlation of each drawn number with the badness of the run (falls
    rank worst; ``badness``: the circle or the torque, whichever is nearer its limit),
    signed and on the number's magnitude; strongest first."""
    from scipy.stats import spearmanr

    out: list[dict[str, Any]] = []
    if len(records) < 3:
        return out
    bad = np.array([badness(r, criterion) for r in records])
    bad = np.where(np.isinf(bad), np.nanmax(np.where(np.isinf(bad), 0, bad)) + 1.0, bad)
    names = [n for n in BOUNDABLE if all(n in r["relative"] for r in records)]
    spreads = dict(zip(EXTRA_NAMES, (spread.imu_bias_deg,) * 2 + (spread.com_offset_m,) * 2
                       + (spread.tilt_deg,) * 2, strict=True))  # fmt: skip
    names += [n for n in EXTRA_NAMES if spreads[n] > 0]
    names += list(records[0].get("imperfections", {}))
    if np.ptp(bad) == 0:
        return out
    for name in names:
        x = np.array([drawn_value(r, name) for r in records])
        if np.ptp(x) == 0:
            continue
        rho = float(spearmanr(x, bad).statistic)
        rho_abs = float(spearmanr(np.abs(x), bad).statistic)
        out.append({"name": name, "rho": rho, "rho_abs": rho_abs})
    out.sort(key=lambda e: -max(abs(e["rho"]), abs(e["rho_abs"])))
    return out


def replay_command(
    record: dict[str, Any], spread: Spread, criterion: Criterion | None = None,
    target: str = "sil",
) -> str:  # fmt: skip
    opts = " ".join(spread.options(target))
    if target != "sil":
        opts = f"--target {target} {opts}".strip()
    if criterion is not None and criterion.circle_m != Criterion().circle_m:
        opts = f"{opts} --circle-cm {criterion.circle_m * 100:g}".strip()
    if criterion is not None and criterion.torque_rms_Nm != Criterion().torque_rms_Nm:
        opts = f"{opts} --torque-rms-nm {criterion.torque_rms_Nm:g}".strip()
    return (f"omburo montecarlo --seed {record['campaign_seed']} --replay {record['index']}"
            + (f" {opts}" if opts else ""))  # fmt: skip


def summarize(
    records: Sequence[dict[str, Any]], spread: Spread, criterion: Criterion, worst: int = 5,
    target: str = "sil",
) -> dict[str, Any]:  # fmt: skip
    """The campaign's result from its records alone (no timing: that is the caller's)."""
    n = len(records)
    fell = [r for r in records if r["fell"]]
    standing = [r for r in records if not r["fell"]]
    circles = np.array([r["circle_m"] for r in standing], dtype=float)
    dist: dict[str, Any] = {"over": "runs that did not fall", "runs": len(standing)}
    if len(circles):
        dist |= {f"p{p}": float(np.percentile(circles, p)) for p in PERCENTILES}
        dist |= {"min": float(circles.min()), "max": float(circles.max()),
                 "mean": float(circles.mean())}  # fmt: skip
    # the larger of the two motors' RMS torques, over the runs that stood and whose
    # torques the target knows
    loads = np.array([max(r["torque_rms_Nm"]) for r in standing
                      if r.get("torque_rms_Nm") is not None], dtype=float)  # fmt: skip
    tdist: dict[str, Any] = {"over": "runs that did not fall, the larger motor's",
                             "runs": len(loads)}  # fmt: skip
    if len(loads):
        tdist |= {f"p{p}": float(np.percentile(loads, p)) for p in PERCENTILES}
        tdist |= {"min": float(loads.min()), "max": float(loads.max()),
                  "mean": float(loads.mean())}  # fmt: skip
    ranked = sorted(records, key=lambda r: (-badness(r, criterion), r["index"]))[:worst]
    successes = sum(r["success"] for r in records)
    outside = sum(r["circle_m"] > criterion.circle_m for r in standing)
    over = sum(not torque_within(r.get("torque_rms_Nm"), criterion.torque_rms_Nm)
               for r in standing)  # fmt: skip
    return {
        "runs": n,
        "target": target,
        "campaign_seed": records[0]["campaign_seed"] if records else None,
        "success_rate": successes / n if n else float("nan"),
        "successes": successes,
        "falls": len(fell),
        "diverged": sum(r["diverged"] for r in records),
        "outside_circle": outside,  # of the runs that stood (one may also be over_torque)
        "over_torque": over,
        "criterion": {
            "circle_m": criterion.circle_m,
            "torque_rms_Nm": criterion.torque_rms_Nm,
            "window_s": criterion.window_for(spread.duration_s),
            "text": (
                f"did not fall (tilt <= {TILT_FELL_DEG:g} deg, plant within its model), the "
                f"wheel within a {criterion.circle_m * 100:g} cm circle and each motor's RMS "
                f"torque within {criterion.torque_rms_Nm:.3g} N m over the last "
                f"{criterion.window_for(spread.duration_s):g} s of {spread.duration_s:g} s"
            ),
        },
        "spread": asdict(spread),
        "circle_diameter_m": dist,
        "torque_rms_Nm": tdist,
        "worst": [r | {"replay": replay_command(r, spread, criterion, target)} for r in ranked],
        "influence": influence(records, spread, criterion),
    }


def run_montecarlo(
    runs: int,
    seed: int = 0,
    spread: Spread | None = None,
    criterion: Criterion | None = None,
    executor: str = "process",
    workers: int | None = None,
    scheduler: str | None = None,
    worst: int = 5,
    progress: bool | None = None,
    target: str = "sil",
    profile: str = "ideal",
    on_result: Callable[[int, dict[str, Any]], None] | None = None,
    done: dict[int, dict[str, Any]] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The campaign: its summary (with timing) and every run's record, in run order;
    ``target`` is where each run's firmware runs (``CAMPAIGN_TARGETS``).

    ``on_result(index, record)`` sees each run as it finishes (a journal keeps it);
    ``done``: records of runs already finished (a resumed campaign), which are not run again.
    """
    spread = spread or Spread()
    criterion = criterion or Criterion()
    check_target(target, spread)
    if target == "simavr":  # built here once, so that the workers' make is a no-op
        from omburo.host.targets.simavr import build_elf

        build_elf()
    specs = [RunSpec(s, spread, criterion, target, profile) for s in run_seeds(seed, runs)]
    start = time.perf_counter()
    with make_executor(executor, workers, scheduler) as ex:
        records = run_campaign(run_one, specs, ex, progress=progress, desc="monte carlo",
                               on_result=on_result, done=done)  # fmt: skip
        used = ex.workers
    wall = time.perf_counter() - start
    summary = summarize(records, spread, criterion, worst, target)
    summary["profile"] = profile
    summary |= {"executor": executor, "workers": used, "wall_s": wall,
                "runs_per_s": runs / wall if wall > 0 else None}  # fmt: skip
    return summary, records


def _axis(name: str) -> tuple[str, float]:
    """A drawn quantity's axis label and the scale from its record's value: parameters in
    % of nominal, offsets in mm (as ``--com-offset-mm``), angles in degrees."""
    if name in BOUNDABLE:
        return f"{name} (% of nominal)", 100.0
    words = name.replace("_", " ")
    if name.endswith("_m"):
        return f"{words[:-2]} (mm)", 1000.0
    if name.endswith("_deg"):
        return f"{words[:-4]} (deg)", 1.0
    return words, 1.0


def plot_campaign(path: Path, summary: dict[str, Any], records: Sequence[dict[str, Any]]) -> Path:
    """Histogram of the circle diameters; success against the most influential numbers,
    on a grid of at most three columns (a readable page, not a strip)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    top = [e["name"] for e in summary["influence"][:4]]
    panels = 1 + len(top)
    ncols = min(3, panels)
    nrows = -(-panels // ncols)
    fig, grid = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.9 * nrows), squeeze=False)
    axes = list(grid.flat)
    ax = axes[0]
    circles = [r["circle_m"] * 100 for r in records if not r["fell"]]
    limit = summary["criterion"]["circle_m"] * 100
    ax.hist(circles, bins=min(40, max(5, len(circles) // 3)), color="tab:blue")
    ax.axvline(limit, color="tab:red", ls="--", label=f"success limit {limit:g} cm")
    ax.set_xlabel(f"circle diameter, last {summary['criterion']['window_s']:g} s (cm)")
    ax.set_ylabel("runs")
    ax.set_title("(a) Circle diameters of the runs that stood", fontsize=10)
    ax.legend(fontsize=8)
    worst_circle = max(circles) if circles else limit
    ok = np.array([r["success"] for r in records], dtype=bool)
    for k, (ax, name) in enumerate(zip(axes[1:], top, strict=False)):
        label, scale = _axis(name)
        x = np.array([drawn_value(r, name) for r in records]) * scale
        y = np.array([worst_circle * 1.1 if r["fell"] else r["circle_m"] * 100 for r in records])
        ax.scatter(x[ok], y[ok], s=8, color="tab:green", label="success")
        if (~ok).any():  # no legend entry for what did not happen
            ax.scatter(x[~ok], y[~ok], s=12, color="tab:red", label="failure (falls on top)")
        ax.axhline(limit, color="tab:red", ls="--", lw=0.8)
        ax.set_xlabel(label)
        ax.set_ylabel("circle (cm)")
        ax.set_title(f"({chr(ord('b') + k)}) Circle against {label.split(' (')[0]}", fontsize=10)
        ax.legend(fontsize=8)
    for ax in axes[panels:]:
        ax.set_axis_off()
    fig.suptitle(
        f"Monte Carlo over model error ({summary.get('target', 'sil')} target). "
        f"{summary['runs']} runs, {summary['success_rate'] * 100:.1f} % success, "
        f"{summary['falls']} falls.",
        fontsize=11,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
