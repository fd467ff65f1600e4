"""Identification: the uncertain values fitted to one set of the paper's observations, and
validated on the others (issue 26).

Fitted to: station keeping with a controller (the paper's, as an ELF in simavr, or this
project's on the host target), its circle ("about 4.5 cm") and its shape (theta2 at twice
theta1's frequency). The cost is

    J = (ln(circle / 4.5 cm) / ln(6.5 / 4.5))^2 + ((ratio - 2) / 0.5)^2

so that the edges of the bands the paper's words allow cost 1 (the ratio's 1.5 and 2.5,
the circle's 6.5 cm) or 2.6 (the circle's 2.5 cm, further in the logarithm); a fall costs
infinity. The search stays inside the ranges the sources bound
(docs/model.md): a Latin hypercube of ``points`` (SALib) over the profile's uncertain
values (the envelope's, less the two that are not a profile's: Table II's axle viscosity and
the floor's mu_s, which station keeping does not feel), then ``refine`` points drawn around
the best so far (a Gaussian of 0.1 of each range, clipped to it). Validated on what it was
not fitted to: the push recovery ("within 3 s"), the slopes (eq. 13's lean, held), and for a
controller that takes a velocity reference the triangle and the retrograde start.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from omburo.host.experiments.envelope import Uncertain, point_run, uncertain_values
from omburo.host.experiments.fidelity import (
    PAPER_CIRCLE_M,
    PAPER_FREQUENCY_RATIO,
    FidelityRun,
    _measure,
    _rows,
)

NOT_FITTED = ("plant.axle_viscosity", "wheel_slip.mu_s")  # not profile values / not felt
CIRCLE_SCALE = math.log(6.5 / 4.5)  # the band's edge in ln(circle / 4.5 cm)
RATIO_SCALE = 0.5
VALIDATION = ("disturbance", "incline", "path-following", "velocity-tracking")


def fitted_values() -> tuple[Uncertain, ...]:
    return tuple(u for u in uncertain_values() if u.key not in NOT_FITTED)


def cost(station: dict[str, Any]) -> float:
    """J of one station-keeping result (module docstring); inf for a fall."""
    if station["fell"]:
        return math.inf
    c, r = station["circle_diameter_m"], station["frequency_ratio"]
    if not (c > 0 and math.isfinite(r)):
        return math.inf
    return (math.log(c / PAPER_CIRCLE_M) / CIRCLE_SCALE) ** 2 + (
        (r - PAPER_FREQUENCY_RATIO) / RATIO_SCALE
    ) ** 2


def _values(unc: Sequence[Uncertain], u: np.ndarray) -> dict[str, float]:
    return {v.key: v.value(float(x)) for v, x in zip(unc, u, strict=True)}


def identify(
    points: int = 8,
    refine: int = 4,
    seed: int = 0,
    elf: str | None = None,
    robot: str | None = None,
    duration: float | None = 20.0,
    executor: Any = None,
    progress: bool | None = None,
    validate: bool = True,
    hold_s: float = 0.0,
) -> dict[str, Any]:
    """Fit, then validate (module docstring).

    Parameters
    ----------
    points, refine : int
        The Latin hypercube's size and the refinement's number of points.
    seed : int
        The design's seed and every run's.
    elf, robot : str, optional
        The controller's ELF and robot file (simavr); None: this project's firmware (host).
    duration : float, optional
        Seconds of station keeping per evaluation (its second half, at most 20 s, is judged).
    executor : Executor, optional
        Where the runs go.
    progress : bool, optional
        Progress bars on stderr.
    validate : bool
        Run the held-out experiments with the fitted values.
    hold_s : float
        A held start for every run (Scenario.hold_s; the paper's sketch boots for 0.26 s).

    Returns
    -------
    dict
        ``values`` (the fitted ``imperfection.field`` -> value), ``profile`` (its spec),
        ``fit`` (circle, ratio, cost of the best point, and every evaluated point),
        ``validation`` (fidelity rows of the held-out experiments; those the controller
        cannot run, with the reason).
    """
    from SALib.sample import latin

    from omburo.host.campaigns.executor import make_executor, run_campaign
    from omburo.host.experiments.scenarios import experiment

    unc = fitted_values()
    k = len(unc)
    target = "simavr" if elf else "host"
    problem = {"num_vars": k, "names": [u.key for u in unc], "bounds": [[0.0, 1.0]] * k}
    design = list(latin.sample(problem, points, seed=seed))
    own = executor is None
    ex = make_executor("process") if own else executor

    def evaluate(us: Sequence[np.ndarray], desc: str) -> list[dict[str, Any]]:
        specs = []
        for u in us:
            spec, plant = point_run(_values(unc, u))
            specs.append(FidelityRun("station-keeping", 0, spec, seed, duration, target,
                                     hold_s=hold_s, plant=plant, elf=elf,
                                     robot=robot))  # fmt: skip
        return run_campaign(_measure, specs, ex, progress=progress, desc=desc)

    try:
        tried: list[tuple[np.ndarray, dict[str, Any]]] = list(
            zip(design, evaluate(design, "identify: design"), strict=True)
        )
        rng = np.random.default_rng(seed)
        for _ in range(refine):
            best_u = min(tried, key=lambda t: cost(t[1]))[0]
            u = np.clip(best_u + rng.normal(0.0, 0.1, k), 0.0, 1.0)
            tried.append((u, evaluate([u], "identify: refine")[0]))
        best_u, best = min(tried, key=lambda t: cost(t[1]))
        values = _values(unc, best_u)
        spec, plant = point_run(values)
        validation: list[dict[str, Any]] = []
        refused: list[dict[str, str]] = []
        if validate:
            specs = []
            for e in VALIDATION:
                for i in range(len(experiment(e))):
                    specs.append(FidelityRun(e, i, spec, seed, None, target, hold_s=hold_s,
                                             plant=plant, elf=elf, robot=robot))  # fmt: skip
            done = run_campaign(_guarded, specs, ex, progress=progress, desc="identify: validate")
            ok = []
            for s, r in zip(specs, done, strict=True):
                if "refused" in r:
                    refused.append({"experiment": s.experiment, "reason": r["refused"]})
                else:
                    ok.append((s, r))
            validation = _rows(ok)
    finally:
        if own:
            ex.close()
    dedup = {(r["experiment"], r["reason"]): r for r in refused}
    return {
        "controller": elf or "this project's firmware (host target)",
        "fitted_to": "station keeping: circle (about 4.5 cm) and theta2/theta1 frequency ratio (2)",
        "values": values,
        "profile": spec,
        "fit": {
            "circle_cm": 100.0 * best["circle_diameter_m"],
            "frequency_ratio": float(best["frequency_ratio"]),
            "cost": cost(best),
            "evaluated": [
                {
                    "values": _values(unc, u),
                    "circle_cm": 100.0 * r["circle_diameter_m"],
                    "frequency_ratio": float(r["frequency_ratio"]),
                    "fell": bool(r["fell"]),
                    "cost": cost(r),
                }
                for u, r in tried
            ],
        },
        "validation": validation,
        "not_validated": list(dedup.values()),
        "seed": seed,
        "station_keeping_s": duration or 30.0,
        "hold_s": hold_s,
    }


def _guarded(spec: FidelityRun) -> dict[str, Any]:
    """_measure, or the reason a target refuses the experiment (a controller without a
    velocity reference cannot follow a path)."""
    from omburo.host.targets import UnsupportedScenarioError

    try:
        return _measure(spec)
    except UnsupportedScenarioError as exc:
        return {"refused": str(exc)}


def write_identified(result: dict[str, Any], path: Any) -> None:
    """sim_hw/identified.py from an identification's result (``omburo identify --write``;
    pprint's layout: ``ruff format`` the file before committing it)."""
    import pprint

    from omburo.sim_hw.profile import IMPERFECTIONS

    values = {}
    for key, v in result["values"].items():
        name, _, fld = key.partition(".")
        if name in IMPERFECTIONS and fld in IMPERFECTIONS[name].fields:
            values[key] = float(v)
        elif key == "gear_friction.breakaway_excess_Nm":
            coulomb = result["values"]["gear_friction.coulomb_Nm"]
            values["gear_friction.static_Nm"] = float(coulomb + v)
    fit = {k: result[k] for k in ("controller", "fitted_to", "seed", "station_keeping_s", "hold_s")}
    fit["result"] = {k: result["fit"][k] for k in ("circle_cm", "frequency_ratio", "cost")}
    fit["validation"] = [
        {k: r[k] for k in ("experiment", "metric", "paper", "sim")} for r in result["validation"]
    ]
    fit["not_validated"] = result["not_validated"]
    header = (
        '"""The ``identified`` profile\'s values: what ``omburo identify`` fitted (issue 26).\n\n'
        "Written by ``omburo identify --write`` (host/experiments/identify.py); do not edit.\n"
        "These values are not sources: they are the realistic profile's uncertain values\n"
        '(docs/model.md, "Every value: its source or its range") fitted, within the ranges\n'
        "the sources bound, to one set of the paper's observations (``FIT['fitted_to']``) and\n"
        "validated on others (``FIT['validation']``; docs/fidelity.md).\n"
        '"""\n\nfrom __future__ import annotations\n\nfrom typing import Any\n\n'
    )
    body = (
        f"IDENTIFIED: dict[str, float] = {pprint.pformat(values, width=88)}\n"
        '"""``imperfection.field`` -> value, applied on top of the realistic profile."""\n\n'
        f"FIT: dict[str, Any] = {pprint.pformat(_plain(fit), width=88, sort_dicts=False)}\n"
        '"""What the values were fitted to, with what result, and the held-out validation."""\n'
    )
    from pathlib import Path

    Path(path).write_text(header + body)


def _plain(x: Any) -> Any:
    """JSON-like plain values (numpy scalars to float, NaN to None)."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, str | int):
        return x
    v = float(x)
    return None if math.isnan(v) else round(v, 6)
