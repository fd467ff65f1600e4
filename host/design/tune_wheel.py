"""The wheel-mode gains searched on the nonlinear simulation, against the experiments' criteria.

``python -m omburo.host.design.tune_wheel`` runs the whole firmware in-process (the host
target's lockstep, host/targets/fil.py, and software-in-the-loop, host/targets/sil.py) with
host/gains.toml's ``[wheel]`` gains changed at boot (``omb_core_configure``, as a parameter
change does and as tests/host/test_wheel_slope.py does: no rebuild per point), and scores a
point by what the issue asks of the wheel-mode law (docs/controller.md, "Wheel-mode gains
searched on the simulation"):

- the +X and -Y pushes of ``omburo run disturbance`` on seeds 0..3, against
  :data:`TARGET_FRACTION` of the paper's controller's times on the same seeds
  (:data:`PAPER_PUSH_S`); each push is also judged with the recovery band narrowed by
  :data:`BAND_FRACTION`, so that a point whose wheel only just stays inside the band (a
  time that jumps with a millimetre, as host and simavr then disagree) scores its later
  time;
- the 25 degree slope of ``omburo run incline`` on :data:`SLOPE_SEEDS`: a fall or a slope
  not held costs :data:`FAIL`, a lean beyond :data:`LEAN_MARGIN_DEG` of eq. (13) a
  penalty;
- station keeping's release on the default floor without sliding (the contact's slip time
  of a 4 s run, as tests/sim_hw/test_plant_slip.py judges it) and its 30 s circle;
- the ideal robot in software-in-the-loop: the README's run (released at 3 deg, pushed at
  1.5 s) recovered, and the eight 20 s Monte Carlo runs of tests/host/test_montecarlo.py
  (campaign seed 21) within the paper's circle over their last 10 s;
- the first :data:`SOURCED_RUNS` runs of the Monte Carlo over the sourced ranges of the
  imperfections (``omburo montecarlo --target host``), each failed run :data:`FAIL`;
- as a constraint, the unstable cases of host/design/robust.py's 415 (no more than
  ``--max-unstable``).

The terms are non-negative and are added in stages, cheapest first; a point stops as soon
as its partial cost passes the best point's (the cost only grows). The search is a (1 +
lambda) evolution strategy on the gains' logarithms (their signs are kept), its step
adapted by the one-fifth rule: it needs no gradient and takes the cost's jumps (a fall, a
push that leaves the band once more) as they are. Each point is printed as it is scored.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omburo.host.design import variant

# The paper's controller in simavr beside ours (docs/controller.md, "Measured with the
# committed [wheel] gains": `omburo compare --elf build/sketch/paper-controller/...
# --seed S --experiments disturbance`), per seed: push 1 (+X), push 2 (-Y) recovered, s.
PAPER_PUSH_S: dict[int, tuple[float, float]] = {
    0: (1.82, 1.13),
    1: (1.72, 1.87),
    2: (1.94, 1.15),
    3: (1.84, 1.15),
}
TARGET_FRACTION = 0.9  # the "no later than the paper's", with 10 % margin
BAND_FRACTION = 0.75  # the recovery band narrowed by a quarter (host/targets/metrics.py)
SLOPE_DEG = 25.0
SLOPE_SEEDS = (0, 1)
LEAN_MARGIN_DEG = 0.8  # of the criterion's 1 deg (LEAN_TOLERANCE_DEG): margin for other seeds
FAIL = 100.0  # a fall, a push never recovered, a slope not held, a slide on the default floor
PUSH_WEIGHT = 10.0  # per push and seed: per unit of time over the target (fraction)
PROGRESS_WEIGHT = 0.1  # per push and seed: times the time / target, so that faster is better
CIRCLE_LIMIT_M = 0.01  # station keeping's circle: the committed gains keep 0.2 cm
# Graded terms beside the pass/fail ones, which give the search no direction: the ideal
# servo's worst spectral radius in robust.py (its lag 0 unstable is what keeps the README's
# sil run from recovering), the short Monte Carlo's largest circle, the release's tilt
# (the default floor slid at 6.8 deg of release tilt, not with torque mode's 4.4 deg:
# tests/sim_hw/test_plant_slip.py).
GRADE_WEIGHT = 100.0
IDEAL_RHO = 0.995
CIRCLE_MARGIN = 0.9
TILT_WEIGHT = 5.0
RELEASE_TILT_DEG = 4.5
SIL_RECOVERY_S = 2.9  # the README's sil run ends 3 s after its push (the paper's 3 s, margin)
SOURCED_RUNS = 20  # of the sourced Monte Carlo (the committed gains: 300 of 300 succeed)
# tests/host/test_montecarlo.py's eight runs that must keep station: 20 s, the last 10 s judged
MC_SEED, MC_RUNS, MC_DURATION_S, MC_WINDOW_S = 21, 8, 20.0, 10.0

# The searched gains: (section key, index) in host/gains.toml's [wheel].
X_GAINS = [("k_x", 0), ("k_x", 1), ("k_x", 2), ("kp", 0), ("ki", 0)]
Y_GAINS = [("k_y", 0), ("k_y", 1), ("k_y", 2), ("kp", 1), ("ki", 1)]


def use_wheel_build() -> None:
    """Make this process's firmware extension the wheel-mode build whatever the file's mode.

    Writes the variants' gains headers as ``make test-modes`` does (in a child: the design
    loads the firmware's C) and sets ``OMBURO_ACTUATION=wheel`` (host/design/variant.py);
    must run before the firmware's C is first imported.
    """
    if variant.file_mode() != "wheel" and variant.requested() != "wheel":
        cmd = [sys.executable, "-m", "omburo.host.design.variant"]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        os.environ[variant.ENV] = "wheel"


def wheel_doc(changes: dict[str, list[float]] | None = None) -> dict[str, Any]:
    """host/gains.toml as a dict, ``motor.mode`` wheel and ``[wheel]`` updated by ``changes``."""
    from omburo.host.design.inputs import read_toml

    doc = read_toml()
    doc["motor"]["mode"] = "wheel"
    doc["wheel"].update(changes or {})
    return doc


def searched_gains(doc: dict[str, Any]) -> dict[str, list[float]]:
    """The ``[wheel]`` entries the search changes (k_x, k_y, kp, ki) of a design file."""
    return {k: list(doc["wheel"][k]) for k in ("k_x", "k_y", "kp", "ki")}


def core_config(doc: dict[str, Any]) -> dict[str, Any]:
    """The core's run-time configuration (``omb_core_configure`` fields) of a design file.

    Raises
    ------
    ValueError
        The design refuses the gains (host/design/checks.py).
    """
    from omburo.host.design.gains import design
    from omburo.host.design.inputs import inputs_from_dict

    d = design(inputs_from_dict(doc))
    return {
        "gain": d.gain_int,
        "pi_kp": d.pi_int["kp"],
        "pi_ki": d.pi_int["ki"],
        "corr_max": d.consts["CORR_MAX"],
    }


@contextmanager
def configured_host(cfg: dict[str, Any]) -> Iterator[None]:
    """The host target's firmware (host/targets/fil.py) with ``cfg`` set in its core at boot."""
    from omburo.host.firmware.app import FirmwareApp
    from omburo.host.firmware.core import configure
    from omburo.host.targets import fil

    class Configured(FirmwareApp):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            configure(self.app.core, **cfg)

    saved = fil.FirmwareApp
    fil.FirmwareApp = Configured  # type: ignore[misc]
    try:
        yield
    finally:
        fil.FirmwareApp = saved  # type: ignore[misc]


def narrow_recovery(run: Any, fraction: float = BAND_FRACTION) -> list[float | None]:
    """The run's recovery times (host/targets/metrics.py) with its band narrowed by
    ``fraction``: judged on the wheel's positions magnified by 1 / ``fraction`` (so the
    circle it stood in before the push is magnified too)."""
    from omburo.host.targets.metrics import recovery_times

    r = run.released()
    pushes = [p.t for p in r.scenario.pushes]
    return recovery_times(r.t, r.xy / fraction, r.tilt_deg(), pushes)


def push_term(times: Sequence[float | None], seed: int) -> float:
    """Cost of one disturbance run's recovery times (either band's), against the targets."""
    cost = 0.0
    for t, paper in zip(times, PAPER_PUSH_S[seed], strict=True):
        if t is None:
            cost += FAIL
            continue
        ratio = t / (TARGET_FRACTION * paper)
        cost += PUSH_WEIGHT * max(ratio - 1.0, 0.0) + PROGRESS_WEIGHT * ratio
    return cost


def slope_term(m: dict[str, Any]) -> float:
    """Cost of one 25 deg incline run's metrics (``Run.metrics``)."""
    if m["fell"] or not m.get("held"):
        return FAIL
    off = abs(m["lean_deg"] - m["lean_eq13_deg"])
    return PUSH_WEIGHT * max(off - LEAN_MARGIN_DEG, 0.0)


def unstable_cases(
    gains: dict[str, list[float]], speed_from_servo: bool = True
) -> tuple[int, float]:
    """How many of host/design/robust.py's 415 cases the gains leave unstable, and the
    largest spectral radius of those with the ideal servo (the sil target's robot)."""
    from omburo.host.design import robust

    w = robust.WheelGains(
        tuple(gains["k_x"]), tuple(gains["k_y"]), tuple(gains["kp"]), tuple(gains["ki"])
    )
    n, ideal = 0, 0.0
    for case in robust.grid(full=True):
        A, B, Cs, Cp = robust._model(case)
        M, _, _ = robust.lifted_loop(
            A, B, Cs, Cp, w, case.plant, imu_lag_s=case.imu_lag_s,
            speed_from_servo=speed_from_servo,
        )  # fmt: skip
        rho = float(np.max(np.abs(np.linalg.eigvals(M))))
        n += rho >= 1.0
        ideal = max(ideal, rho) if case.servo.ideal else ideal
    return n, ideal


@dataclass
class Score:
    """One point's cost, the figures it came from, and whether it was stopped early."""

    cost: float = 0.0
    figures: dict[str, Any] = field(default_factory=dict)
    stopped: str | None = None


Stage = Callable[[dict[str, Any], Score], float]


def _sil_stage(cfg: dict[str, Any], score: Score) -> float:
    from omburo.host.campaigns.executor import RunSeed
    from omburo.host.campaigns.montecarlo import Criterion, RunSpec, Spread, draw, scenario_for
    from omburo.host.firmware.core import configure
    from omburo.host.targets.metrics import circle_diameter
    from omburo.host.targets.scenario import Push, Scenario
    from omburo.host.targets.sil import run_sil

    def boot(core: object) -> None:
        configure(core, **cfg)

    cost = 0.0
    # the README's run, `omburo run custom --target sil --duration 4.5 --theta0-deg 3,-3
    # --push 1.5,0.1,4,0,0`, run on to 6 s: its push must be recovered within the 3 s
    # the README's run leaves (SIL_RECOVERY_S, with margin); graded by how much later
    sc = Scenario("custom", 6.0, (3.0, -3.0), pushes=(Push(1.5, 0.1, (4.0, 0.0, 0.0)),))
    try:
        m = run_sil(sc, configure=boot).metrics()
        rec = m["recovery_times_s"][0]
        fell = m["fell"]
    except ArithmeticError:
        rec, fell = None, True
    score.figures["sil_push_s"] = rec
    if fell or rec is None:
        cost += 2 * FAIL
    elif rec > SIL_RECOVERY_S:
        cost += FAIL + GRADE_WEIGHT * (rec - SIL_RECOVERY_S) / SIL_RECOVERY_S
    crit, circles = Criterion(window_s=MC_WINDOW_S), []
    for i in range(MC_RUNS):
        spec = RunSpec(RunSeed(MC_SEED, i), Spread(duration_s=MC_DURATION_S), crit)
        d = draw(spec)
        try:
            run = run_sil(scenario_for(spec, d), seed=d.noise_seed, params=d.params,
                          configure=boot)  # fmt: skip
        except ArithmeticError:
            circles.append(math.inf)
            continue
        last = run.t >= run.t[-1] - crit.window_for(MC_DURATION_S) + 1e-9
        circles.append(circle_diameter(run.xy[last]))
    score.figures["mc_circle_max_m"] = max(circles)
    cost += FAIL * sum(c > crit.circle_m for c in circles)
    return cost + GRADE_WEIGHT * max(max(circles) / crit.circle_m - CIRCLE_MARGIN, 0.0)


def _host_runs(name: str, seeds: Sequence[int]) -> Stage:
    def stage(cfg: dict[str, Any], score: Score) -> float:
        from omburo.host.experiments.scenarios import disturbance, incline, station_keeping
        from omburo.host.targets.fil import run_fil

        cost = 0.0
        with configured_host(cfg):
            for seed in seeds:
                if name == "disturbance":
                    run = run_fil(disturbance().with_(profile="realistic"), seed=seed)
                    m = run.metrics()
                    times = m["recovery_times_s"] if not m["fell"] else [None, None]
                    narrow = narrow_recovery(run) if not m["fell"] else [None, None]
                    score.figures[f"push_s_{seed}"] = times
                    score.figures[f"push_narrow_s_{seed}"] = narrow
                    cost += max(push_term(times, seed), push_term(narrow, seed))
                elif name == "slope":
                    m = run_fil(incline(SLOPE_DEG).with_(profile="realistic"), seed=seed).metrics()
                    score.figures[f"slope_{seed}"] = (
                        "fell" if m["fell"] else round(m["lean_deg"] - m["lean_eq13_deg"], 3)
                        if m.get("held") else "not held"
                    )  # fmt: skip
                    cost += slope_term(m)
                elif name == "release":  # tests/sim_hw/test_plant_slip.py's 4 s
                    sc = station_keeping().with_(duration_s=4.0, profile="realistic")
                    m = run_fil(sc, seed=seed).metrics()
                    score.figures["release_slip_s"] = m["slip_time_s"]
                    score.figures["release_tilt_deg"] = round(m["max_tilt_deg"], 2)
                    cost += FAIL if m["fell"] or m["slip_time_s"] > 0 else 0.0
                    cost += TILT_WEIGHT * max(m["max_tilt_deg"] - RELEASE_TILT_DEG, 0.0)
                else:  # station keeping's circle
                    m = run_fil(station_keeping().with_(profile="realistic"), seed=seed).metrics()
                    score.figures[f"circle_m_{seed}"] = m["circle_diameter_m"]
                    cost += FAIL if m["fell"] or m["circle_diameter_m"] > CIRCLE_LIMIT_M else 0.0
            return cost

    return stage


def _sourced_stage(cfg: dict[str, Any], score: Score) -> float:
    """The first SOURCED_RUNS runs of `omburo montecarlo --target host --seed 0` (the
    imperfections over their sourced ranges, Table II +-20 %): FAIL per failed run."""
    from omburo.host.campaigns.executor import RunSeed
    from omburo.host.campaigns.montecarlo import Criterion, RunSpec, Spread, simulate

    failed = []
    with configured_host(cfg):
        for i in range(SOURCED_RUNS):
            spec = RunSpec(RunSeed(0, i), Spread(imperfections="sourced"), Criterion(),
                           "host", "realistic")  # fmt: skip
            if not simulate(spec)[0]["success"]:
                failed.append(i)
    score.figures["sourced_failed"] = failed
    return FAIL * len(failed)


# cheapest and most often failed first
STAGES: list[tuple[str, Stage]] = [
    ("disturbance seed 0", _host_runs("disturbance", [0])),
    ("sourced", _sourced_stage),
    ("slope seed 0", _host_runs("slope", [0])),
    ("release", _host_runs("release", [0])),
    ("sil", _sil_stage),
    ("disturbance seeds 1..3", _host_runs("disturbance", [1, 2, 3])),
    ("slope seeds 1..", _host_runs("slope", SLOPE_SEEDS[1:])),
    ("circle", _host_runs("circle", [0])),
]
STAGE_KINDS = ("disturbance", "slope", "release", "sil", "circle", "sourced")


def score(
    gains: dict[str, list[float]],
    bound: float = math.inf,
    max_unstable: int = 21,
    stages: Sequence[tuple[str, Stage]] = STAGES,
) -> Score:
    """A point's cost (lower is better); stopped once the partial cost exceeds ``bound``.

    Parameters
    ----------
    gains : dict
        ``[wheel]`` entries (k_x, k_y, kp, ki) replacing host/gains.toml's.
    bound : float
        The best cost so far: a point past it is stopped (the rest of its stages unrun).
    max_unstable : int
        The robust check's unstable cases allowed; more: cost ``10 FAIL`` plus the count.
    stages : sequence
        The stages to run (name, function of the core's configuration and the score).
    """
    s = Score()
    doc = wheel_doc(gains)
    n, ideal = unstable_cases(doc["wheel"], bool(doc["motor"]["speed_from_servo"]))
    s.figures["unstable"], s.figures["ideal_rho"] = n, round(ideal, 4)
    if n > max_unstable:
        s.cost, s.stopped = 10 * FAIL + n, "robust"
        return s
    # graded, so that the search is led out of the ideal robot's failures (below)
    s.cost += GRADE_WEIGHT * max(ideal - IDEAL_RHO, 0.0)
    try:
        cfg = core_config(doc)
    except ValueError as exc:
        s.cost, s.stopped = 10 * FAIL + 1000, f"design: {exc}"
        return s
    for name, stage in stages:
        s.cost += stage(cfg, s)
        if s.cost > bound:
            s.stopped = name
            break
    return s


def _changes(
    base: dict[str, list[float]], names: Sequence[tuple[str, int]], v: np.ndarray
) -> dict[str, list[float]]:
    """``base`` with the gains ``names`` set to exp(v), each with its sign in ``base``."""
    out = {k: list(base[k]) for k in ("k_x", "k_y", "kp", "ki")}
    for (key, i), x in zip(names, v, strict=True):
        out[key][i] = math.copysign(math.exp(x), base[key][i])
    return out


def search(
    start: dict[str, list[float]],
    names: Sequence[tuple[str, int]],
    evaluations: int,
    sigma: float = 0.2,
    lam: int = 4,
    seed: int = 0,
    max_unstable: int = 21,
    stages: Sequence[tuple[str, Stage]] = STAGES,
    log: Callable[[str], None] = print,
) -> tuple[dict[str, list[float]], Score]:
    """(1 + lambda) evolution strategy on the logarithms of the gains ``names`` from ``start``.

    Each generation draws ``lam`` points about the best, scores them (each stopped once worse
    than the best), keeps the best; the step ``sigma`` (in log units: 0.2 is about 20 %)
    grows by 1.5 after a generation that improved and shrinks by 1.5^(1/4) after one that
    did not (the one-fifth rule).
    """
    rng = np.random.default_rng(seed)
    x0 = np.array([math.log(abs(start[k][i])) for k, i in names])
    best_g = _changes(start, names, x0)
    best = score(best_g, max_unstable=max_unstable, stages=stages)
    log(f"start cost {best.cost:.3f} {json.dumps(best.figures)}")
    used, t0 = 1, time.monotonic()
    x = x0
    while used < evaluations:
        improved = False
        for _ in range(lam):
            if used >= evaluations:
                break
            y = x + sigma * rng.standard_normal(len(x))
            g = _changes(start, names, y)
            s = score(g, bound=best.cost, max_unstable=max_unstable, stages=stages)
            used += 1
            tag = f"stopped at {s.stopped}" if s.stopped else "full"
            log(
                f"[{used}/{evaluations} {time.monotonic() - t0:.0f}s sigma {sigma:.3f}] "
                f"cost {s.cost:.3f} ({tag}) {json.dumps(g)} "
                f"{json.dumps(s.figures)}"
            )
            if s.stopped is None and s.cost < best.cost:
                x, best, best_g, improved = y, s, g, True
                log(f"  best {best.cost:.3f}")
        sigma = sigma * 1.5 if improved else sigma / 1.5**0.25
    return best_g, best


def main(argv: Sequence[str] | None = None) -> int:
    """Search from host/gains.toml's [wheel] gains, or score one point (``--score``)."""
    ap = argparse.ArgumentParser(prog="python -m omburo.host.design.tune_wheel")
    ap.add_argument("--axes", default="x", choices=("x", "y", "xy"), help="gains searched")
    ap.add_argument("--evaluations", type=int, default=100)
    ap.add_argument("--sigma", type=float, default=0.2, help="first step, log units")
    ap.add_argument("--seed", type=int, default=0, help="the search's random draws")
    ap.add_argument("--max-unstable", type=int, default=21, help="robust.py's cases")
    ap.add_argument("--start", help="JSON of [wheel] entries replacing the file's to start from")
    ap.add_argument("--score", action="store_true", help="score the start point and exit")
    ap.add_argument("--stages", default=",".join(STAGE_KINDS), help=f"of {', '.join(STAGE_KINDS)}")
    args = ap.parse_args(argv)
    kinds = args.stages.split(",")
    if not set(kinds) <= set(STAGE_KINDS):
        ap.error(f"--stages: of {', '.join(STAGE_KINDS)}")
    stages = [(n, f) for n, f in STAGES if n.split()[0] in kinds]
    use_wheel_build()
    from omburo.host.firmware.facts import ACTUATION_WHEEL

    if not ACTUATION_WHEEL:
        print("tune_wheel: the firmware extension is not the wheel build", file=sys.stderr)
        return 2
    start = searched_gains(wheel_doc(json.loads(args.start or "{}")))
    if args.score:
        s = score(start, max_unstable=args.max_unstable, stages=stages)
        print(json.dumps({"cost": s.cost, "stopped": s.stopped, **s.figures}))
        return 0
    names = {"x": X_GAINS, "y": Y_GAINS, "xy": X_GAINS + Y_GAINS}[args.axes]
    best_g, best = search(start, names, args.evaluations, args.sigma, seed=args.seed,
                          max_unstable=args.max_unstable, stages=stages,
                          log=lambda s: print(s, flush=True))  # fmt: skip
    print(json.dumps({"best": best_g, "cost": best.cost, **best.figures}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
