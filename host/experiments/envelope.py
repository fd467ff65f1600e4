"""The model's envelope: the paper's observations against every value the sources allow.

The realistic profile takes one value for each imperfection; where the sources disagree or
give none, docs/model.md ("Every value: its source or its range") gives a range instead.
This module samples those ranges with a space-filling design (SALib's Morris trajectories:
``r (k + 1)`` runs for ``k`` values, each trajectory moving one value at a time, so that
every step is an elementary effect), runs station keeping and the push recovery at each
point, for a controller (this project's firmware on the host target, or any ELF in simavr
with its robot file), and reports

- the envelope: the range each measure takes over the sample (the circle, the theta2 /
  theta1 frequency ratio, the two recovery times), and where the paper's observations
  (about 4.5 cm, 2, within 3 s) fall: inside or outside;
- Morris's global sensitivity indices of each measure: mu* (the mean absolute elementary
  effect, in the measure's unit per the whole range of the value) and sigma (their spread:
  large against mu* where the value acts through interactions or non-linearly).

A point where the robot fell has no circle; it counts as outside every band and its
elementary effects are left out (``mu_star`` over the remaining steps).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from omburo.host.experiments.fidelity import (
    PAPER_CIRCLE_M,
    PAPER_FREQUENCY_RATIO,
    PAPER_RECOVERY_S,
    FidelityRun,
)

# Table II's axle viscosities mu_1, mu_2 as a fraction of the paper's: 0 if its 0.005 N m
# s/rad is the servo's own friction (then counted by gear_friction), 1 if it is the wheel's
# bearing on top of the servo's (docs/model.md, "Double counting with Table II")
AXLE_VISCOSITY_RANGE = (0.0, 1.0)

# The bands the paper's observations give (the acceptance: a circle of 2.5..6.5 cm,
# "about 4.5"; theta2 at 1.5..2.5 times theta1's frequency, "twice"; recovery "within 3 s")
CIRCLE_BAND_M = (0.025, 0.065)
RATIO_BAND = (1.5, 2.5)


@dataclass(frozen=True)
class Uncertain:
    """One value the envelope samples.

    ``key``: ``imperfection.field`` (a profile value, sim_hw/profile.py), or
    ``gear_friction.breakaway_excess_Nm`` (the breakaway's excess over the Coulomb term, so
    that every point keeps breakaway >= Coulomb), or ``plant.axle_viscosity`` (a fraction of
    Table II's mu_1 and mu_2). ``log``: sampled evenly in the logarithm (a range of more
    than a decade)."""

    key: str
    low: float
    high: float
    log: bool
    source: str

    def value(self, u: float) -> float:
        """The value at ``u`` in [0, 1] of the range."""
        if self.log:
            return math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        return self.low + u * (self.high - self.low)


def uncertain_values() -> tuple[Uncertain, ...]:
    """The values the envelope samples, with the ranges defined beside the model."""
    from omburo.sim_hw.devices import sensors
    from omburo.sim_hw.devices.drivetrain import SERVO_RANGES
    from omburo.sim_hw.plant import omniwheel

    def servo(imp: str, fld: str, log: bool = False) -> Uncertain:
        lo, hi, src = SERVO_RANGES[fld]
        return Uncertain(f"{imp}.{fld}", lo, hi, log, src)

    lo, hi = sensors.TILT_TIME_CONSTANT_RANGE_S
    crr = omniwheel.ROLLING_RESISTANCE_RANGE
    mu = omniwheel.GROUND_FRICTION_RANGE
    return (
        servo("gear_friction", "coulomb_Nm"),
        servo("gear_friction", "breakaway_excess_Nm"),
        servo("gear_friction", "viscous_Nm_s", log=True),
        servo("gear_friction", "load_friction"),
        servo("armature", "armature_kgm2"),
        servo("current_loop", "wheel_duty_gain_s", log=True),
        servo("speed_report", "speed_filter_s", log=True),
        Uncertain("imu_filter.time_constant_s", lo, hi, True, "mip_sdk 0x0C,0x51; EKF (model.md)"),
        Uncertain("roller_friction.coefficient", *crr, False, "assumption"),
        Uncertain("wheel_slip.mu_s", *mu, False, "the paper's ~30 deg; rubber on floors"),
        Uncertain("plant.axle_viscosity", *AXLE_VISCOSITY_RANGE, False, "Table II, counted 0..1x"),
    )


def point_run(values: Mapping[str, float], base: str = "realistic") -> tuple[str, tuple]:
    """The profile spec and the plant changes of one point (``key`` -> value).

    Returns
    -------
    tuple
        ``(profile spec, ((plant field, value), ...))``.
    """
    from omburo.sim_hw.plant.omniwheel import GROUND_FRICTION
    from omburo.sim_hw.plant.params import PAPER
    from omburo.sim_hw.profile import Profile

    prof = Profile.named(base)
    settings = dict(prof.settings)
    plant: list[tuple[str, float]] = []
    vals = dict(values)
    if "gear_friction.breakaway_excess_Nm" in vals:
        from omburo.sim_hw.devices.drivetrain import ServoImperfections

        excess = vals.pop("gear_friction.breakaway_excess_Nm")
        set_before = dict(settings["gear_friction"].values)
        real = set_before.get("coulomb_Nm", ServoImperfections.realistic().coulomb_Nm)
        vals["gear_friction.static_Nm"] = vals.get("gear_friction.coulomb_Nm", real) + excess
    for key, v in vals.items():
        name, _, fld = key.partition(".")
        if name == "plant":
            plant += [("mu_1", PAPER.mu_1 * v), ("mu_2", PAPER.mu_2 * v)]
        elif key == "wheel_slip.mu_s":  # the contact's mu_s is the ground's x the scale
            settings[name] = replace(settings[name], enabled=True, scale=v / GROUND_FRICTION)
        else:
            settings[name] = settings[name].with_value(fld, v)
    return Profile("envelope", settings).to_spec(), tuple(plant)


def morris_design(k: int, trajectories: int, seed: int) -> np.ndarray:
    """Morris trajectories in the unit cube (SALib): ``trajectories x (k + 1)`` rows."""
    from SALib.sample import morris

    problem = {"num_vars": k, "names": [f"x{i}" for i in range(k)], "bounds": [[0, 1]] * k}
    return morris.sample(problem, trajectories, num_levels=4, seed=seed)


MEASURES = ("circle_cm", "frequency_ratio", "recovery_x_s", "recovery_y_s")


def measures_of(station: dict[str, Any], push: dict[str, Any]) -> dict[str, float]:
    """The four measures of one point from its station-keeping and disturbance results
    (fidelity._measure's dicts); a fall is NaN, a push never recovered from is the time
    left until the next push or the end (censored)."""
    fell = bool(station["fell"])
    rec = [*push.get("recovery_times_s", []), None, None]
    out = {
        "circle_cm": math.nan if fell else 100.0 * station["circle_diameter_m"],
        "frequency_ratio": math.nan if fell else float(station["frequency_ratio"]),
    }
    left = (9.0, 8.0)  # pushes at 8 s and 17 s of a 25 s run (scenarios.disturbance)
    for i, key in enumerate(("recovery_x_s", "recovery_y_s")):
        t = rec[i]
        out[key] = math.nan if push["fell"] else (left[i] if t is None else float(t))
    return out


def morris_indices(
    design: np.ndarray, outputs: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """mu*, mu and sigma of one output (Morris's elementary effects over the design's
    trajectories), skipping the steps where either end is NaN.

    Parameters
    ----------
    design : numpy.ndarray, shape (r (k + 1), k)
        The unit-cube points, trajectory after trajectory.
    outputs : numpy.ndarray, shape (r (k + 1),)
        The measure at each point.
    k : int
        The number of values.
    """
    r = len(design) // (k + 1)
    effects: list[list[float]] = [[] for _ in range(k)]
    for t in range(r):
        rows = slice(t * (k + 1), (t + 1) * (k + 1))
        x, y = design[rows], outputs[rows]
        for j in range(k):
            d = x[j + 1] - x[j]
            i = int(np.argmax(np.abs(d)))
            if abs(d[i]) == 0 or not (math.isfinite(y[j]) and math.isfinite(y[j + 1])):
                continue
            effects[i].append(float((y[j + 1] - y[j]) / d[i]))
    mu_star = np.array([np.mean(np.abs(e)) if e else math.nan for e in effects])
    mu = np.array([np.mean(e) if e else math.nan for e in effects])
    sigma = np.array([np.std(e, ddof=1) if len(e) > 1 else math.nan for e in effects])
    return mu_star, mu, sigma


def _inside(v: float, band: tuple[float, float]) -> bool:
    return math.isfinite(v) and band[0] <= v <= band[1]


def summarise(points: Sequence[dict[str, float]]) -> dict[str, Any]:
    """The envelope of the measures over the points, and where the paper's fall."""
    out: dict[str, Any] = {}
    for m in MEASURES:
        vals = np.array([p[m] for p in points], dtype=float)
        ok = vals[np.isfinite(vals)]
        out[m] = {
            "min": float(ok.min()) if len(ok) else math.nan,
            "median": float(np.median(ok)) if len(ok) else math.nan,
            "max": float(ok.max()) if len(ok) else math.nan,
        }
    circle = [_inside(p["circle_cm"] / 100.0, CIRCLE_BAND_M) for p in points]
    ratio = [_inside(p["frequency_ratio"], RATIO_BAND) for p in points]
    rec = [
        math.isfinite(p["recovery_x_s"])
        and math.isfinite(p["recovery_y_s"])
        and max(p["recovery_x_s"], p["recovery_y_s"]) <= PAPER_RECOVERY_S
        for p in points
    ]
    out["paper"] = {
        "circle_cm": 100.0 * PAPER_CIRCLE_M,
        "frequency_ratio": PAPER_FREQUENCY_RATIO,
        "recovery_s": PAPER_RECOVERY_S,
        "circle_band_cm": [100.0 * b for b in CIRCLE_BAND_M],
        "ratio_band": list(RATIO_BAND),
    }
    n = len(points)
    out["points"] = n
    out["fell"] = sum(not math.isfinite(p["circle_cm"]) for p in points)
    out["inside"] = {
        "circle": sum(circle),
        "ratio": sum(ratio),
        "recovery": sum(rec),
        "circle_and_ratio": sum(c and r for c, r in zip(circle, ratio, strict=True)),
        "all": sum(c and r and q for c, r, q in zip(circle, ratio, rec, strict=True)),
    }
    return out


def run_envelope(
    trajectories: int = 4,
    seed: int = 0,
    elf: str | None = None,
    robot: str | None = None,
    executor: Any = None,
    progress: bool | None = None,
    base: str = "realistic",
    duration: float | None = None,
    pushes: bool = True,
    hold_s: float = 0.0,
) -> dict[str, Any]:
    """Sample the uncertain values, run both experiments at each point, summarise.

    Parameters
    ----------
    trajectories : int
        Morris trajectories r: ``r (k + 1)`` points, two runs each.
    seed : int
        The design's seed and every run's.
    elf, robot : str, optional
        A controller's ELF (and its robot file) in simavr; None: this project's firmware on
        the host target.
    executor : Executor, optional
        Where the runs go (default: a process pool).
    progress : bool, optional
        A progress bar on stderr (None: when stderr is a terminal).
    base : str
        The profile the uncertain values are set on.
    duration : float, optional
        Seconds of station keeping (default the scenario's 30; the measures take its
        second half, at most 20 s); the disturbance run keeps its own 25 s.
    pushes : bool
        Run the disturbance experiment too (False: the recoveries are NaN; for a slow
        target).
    hold_s : float
        A held start (Scenario.hold_s) for every run: a controller that boots before it
        acts (the paper's sketch) is held upright until then; the measures start at the
        release.

    Returns
    -------
    dict
        ``values`` (the ranges), ``points`` (each point's values and measures), ``envelope``
        (``summarise``), ``morris`` (per measure: mu*, mu, sigma per value).
    """
    from omburo.host.experiments.fidelity import run_measures

    unc = uncertain_values()
    k = len(unc)
    design = morris_design(k, trajectories, seed)
    target = "simavr" if elf else "host"
    specs: list[FidelityRun] = []
    chosen: list[dict[str, float]] = []
    for row in design:
        values = {u.key: u.value(float(x)) for u, x in zip(unc, row, strict=True)}
        chosen.append(values)
        spec, plant = point_run(values, base)
        specs.append(FidelityRun("station-keeping", 0, spec, seed, duration, target,
                                 hold_s=hold_s, plant=plant, elf=elf, robot=robot))  # fmt: skip
        if pushes:
            specs.append(FidelityRun("disturbance", 0, spec, seed, None, target, hold_s=hold_s,
                                     plant=plant, elf=elf, robot=robot))  # fmt: skip
    results = run_measures(specs, executor, progress, "envelope")
    points = []
    per = 2 if pushes else 1
    for i, values in enumerate(chosen):
        no_push = {"fell": True, "recovery_times_s": []}  # not run: NaN recoveries
        m = measures_of(results[per * i], results[per * i + 1] if pushes else no_push)
        points.append({"values": values, **m})
    morris: dict[str, Any] = {}
    for m in MEASURES:
        y = np.array([p[m] for p in points], dtype=float)
        mu_star, mu, sigma = morris_indices(design, y, k)
        morris[m] = {
            u.key: {"mu_star": float(a), "mu": float(b), "sigma": float(c)}
            for u, a, b, c in zip(unc, mu_star, mu, sigma, strict=True)
        }
    return {
        "controller": elf or "this project's firmware (host target)",
        "base": base,
        "trajectories": trajectories,
        "seed": seed,
        "station_keeping_s": duration or 30.0,
        "pushes": pushes,
        "hold_s": hold_s,
        "values": [
            {"key": u.key, "low": u.low, "high": u.high, "log": u.log, "source": u.source}
            for u in unc
        ],
        "points": points,
        "envelope": summarise(points),
        "morris": morris,
    }


def plot_envelope(results: Sequence[dict[str, Any]], path: Any) -> Any:
    """(a) circle against frequency ratio at every point, per controller, with the paper's
    band; (b) Morris mu* of the circle per value; (c) of the ratio."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), gridspec_kw={"width_ratios": [1.2, 1, 1]})
    ax = axes[0]
    (c0, c1), (r0, r1) = CIRCLE_BAND_M, RATIO_BAND
    ax.add_patch(plt.Rectangle((100 * c0, r0), 100 * (c1 - c0), r1 - r0, color="0.85",
                               label="the paper's band"))  # fmt: skip
    ax.plot([100 * PAPER_CIRCLE_M], [PAPER_FREQUENCY_RATIO], "k*", ms=12, label="the paper")
    markers = ("o", "s", "^")
    for n, res in enumerate(results):
        pts = [p for p in res["points"] if math.isfinite(p["circle_cm"])]
        ax.scatter([p["circle_cm"] for p in pts], [p["frequency_ratio"] for p in pts],
                   s=18, marker=markers[n % 3], alpha=0.7, label=_label(res))  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("station-keeping circle (cm)")
    ax.set_ylabel(r"$\theta_2$ / $\theta_1$ frequency ratio")
    ax.set_title("(a) every point of the envelope")
    ax.legend(fontsize=7)
    keys = [v["key"] for v in results[0]["values"]]
    width = 0.8 / max(1, len(results))
    for ax, m, title in ((axes[1], "circle_cm", "(b) circle: Morris mu* (cm)"),
                         (axes[2], "frequency_ratio", "(c) ratio: Morris mu*")):  # fmt: skip
        for n, res in enumerate(results):
            mu = [res["morris"][m][key]["mu_star"] for key in keys]
            ax.barh(np.arange(len(keys)) + n * width, mu, height=width, label=_label(res))
        ax.set_yticks(np.arange(len(keys)) + 0.4 - width / 2)
        ax.set_yticklabels([k.replace("gear_friction.", "") for k in keys], fontsize=7)
        ax.set_title(title)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _label(res: dict[str, Any]) -> str:
    c = str(res["controller"])
    return "ours (host)" if c.startswith("this project") else c.rsplit("/", 1)[-1]
