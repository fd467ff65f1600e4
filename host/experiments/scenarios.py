"""The paper's experiments (Section V) as scenarios, and their metrics.

One definition serves every target: software-in-the-loop (host/targets/sil.py: the C core against
the plant), firmware-in-the-loop over pseudo-terminals (host/targets/fil.py: the whole host build of
the firmware against the simulated devices), and the simulated chip.

- station-keeping (V-A, Fig. 5): released out of balance with an IMU bias and a centre-of-mass
  offset; the paper's robot stayed within a circle of about 4.5 cm.
- disturbance (V-B, Fig. 6): pushes on the body in +X near 8 s and in -Y near 17 s (errata
  E4); the paper's robot recovered within 3 s.
- velocity-tracking (V-C, Fig. 7): a trapezoidal velocity reference in X, then in Y.
- path-following (V-D, Fig. 8): a triangle and a circle driven as velocity references at
  10 cm/s, and the triangle as the paper's authors drove it (5 cm/s legs, 2 s stops).
- incline (V-E, Fig. 9): released on slopes of 0..30 degrees; the steady lean against eq. (13).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from omburo.host.targets.metrics import PAPER as PAPER  # the paper's figures, re-exported
from omburo.host.targets.scenario import Push, Scenario
from omburo.sim_hw.plant.dynamics import Incline

# The robot of Section V-A: about a degree of IMU bias and a few millimetres of CoM offset
# (the paper's Fig. 5(b) shows both angles settling about a degree off zero).
BIAS_DEG = (1.0, -1.0)
COM_OFFSET_M = (0.004, 0.003)


def trapezoid_steps(t: float, steps: list[tuple[float, float, tuple[float, float]]]):
    """Piecewise-constant commands (start, end, v); the core's trapezoid generator ramps them."""
    for start, end, v in steps:
        if start <= t < end:
            return v
    return (0.0, 0.0)


def _velocity_tracking(t: float) -> tuple[float, float]:
    return trapezoid_steps(t, [(2.0, 10.0, (0.3, 0.0)), (14.0, 22.0, (0.0, 0.1))])


PATH_SPEED = 0.1  # m/s, "intentionally made slow and steady" (Section V-D)
TRIANGLE_SIDE = 0.8  # m
CIRCLE_RADIUS = 0.4  # m
PATH_START = 2.0  # s


def _triangle_velocity(t: float) -> tuple[float, float]:
    leg = TRIANGLE_SIDE / PATH_SPEED
    k = math.floor((t - PATH_START) / leg)
    if t < PATH_START or k > 2:
        return (0.0, 0.0)
    a = 2 * math.pi * k / 3  # legs at 0, 120, 240 degrees
    return (PATH_SPEED * math.cos(a), PATH_SPEED * math.sin(a))


def _triangle_reference(t: float) -> tuple[float, float]:
    """Where the reference velocity leads: the triangle's perimeter at PATH_SPEED."""
    leg = TRIANGLE_SIDE / PATH_SPEED
    s = min(max(t - PATH_START, 0.0), 3 * leg)
    x = y = 0.0
    for k in range(3):
        a = 2 * math.pi * k / 3
        d = min(max(s - k * leg, 0.0), leg) * PATH_SPEED
        x, y = x + d * math.cos(a), y + d * math.sin(a)
    return x, y


# The triangle as the paper's authors drove it (their published sketch's path function,
# restated in docs/fil.md): legs of 15 s at about 5 cm/s, steps without ramps (the core's
# trapezoid ramps them), a 2 s stop at each corner; (vx, vy) in m/s. Their sketch starts it
# 6 s after boot; here at PATH_START, as the other paths.
PAPER_TRIANGLE_LEGS = ((15.0, (0.0, -0.05)), (15.0, (0.04, 0.025)), (15.0, (-0.04, 0.025)))
PAPER_TRIANGLE_STOP_S = 2.0


def _paper_triangle_steps() -> list[tuple[float, float, tuple[float, float]]]:
    steps, t = [], PATH_START
    for length, v in PAPER_TRIANGLE_LEGS:
        steps.append((t, t + length, v))
        t += length + PAPER_TRIANGLE_STOP_S
    return steps


def _paper_triangle_velocity(t: float) -> tuple[float, float]:
    return trapezoid_steps(t, _paper_triangle_steps())


def _paper_triangle_reference(t: float) -> tuple[float, float]:
    """Where the commanded steps lead (the integral of the velocity commands)."""
    x = y = 0.0
    for start, end, (vx, vy) in _paper_triangle_steps():
        d = min(max(t - start, 0.0), end - start)
        x, y = x + vx * d, y + vy * d
    return x, y


def _circle_velocity(t: float) -> tuple[float, float]:
    w = PATH_SPEED / CIRCLE_RADIUS
    if t < PATH_START or t > PATH_START + 2 * math.pi / w:
        return (0.0, 0.0)
    a = w * (t - PATH_START)
    return (PATH_SPEED * math.cos(a), PATH_SPEED * math.sin(a))


def _circle_reference(t: float) -> tuple[float, float]:
    w = PATH_SPEED / CIRCLE_RADIUS
    a = w * min(max(t - PATH_START, 0.0), 2 * math.pi / w)
    return CIRCLE_RADIUS * math.sin(a), CIRCLE_RADIUS * (1 - math.cos(a))


def station_keeping() -> Scenario:
    return Scenario(
        "station-keeping", 30.0, (3.0, -3.0), imu_bias_deg=BIAS_DEG, com_offset_m=COM_OFFSET_M
    )


def disturbance() -> Scenario:
    return Scenario(
        "disturbance",
        25.0,
        (2.0, -2.0),
        imu_bias_deg=BIAS_DEG,
        com_offset_m=COM_OFFSET_M,
        pushes=(Push(8.0, 0.1, (6.0, 0.0, 0.0)), Push(17.0, 0.1, (0.0, -3.0, 0.0))),
    )


def velocity_tracking() -> Scenario:
    return Scenario(
        "velocity-tracking",
        26.0,
        imu_bias_deg=BIAS_DEG,
        com_offset_m=COM_OFFSET_M,
        velocity=_velocity_tracking,
    )


def path_triangle() -> Scenario:
    leg = TRIANGLE_SIDE / PATH_SPEED
    return Scenario(
        "path-triangle",
        PATH_START + 3 * leg + 4.0,
        imu_bias_deg=BIAS_DEG,
        com_offset_m=COM_OFFSET_M,
        velocity=_triangle_velocity,
        reference_path=_triangle_reference,
    )


def path_paper_triangle() -> Scenario:
    end = _paper_triangle_steps()[-1][1]
    return Scenario(
        "path-paper-triangle",
        end + 4.0,
        imu_bias_deg=BIAS_DEG,
        com_offset_m=COM_OFFSET_M,
        velocity=_paper_triangle_velocity,
        reference_path=_paper_triangle_reference,
    )


def path_circle() -> Scenario:
    return Scenario(
        "path-circle",
        PATH_START + 2 * math.pi * CIRCLE_RADIUS / PATH_SPEED + 4.0,
        imu_bias_deg=BIAS_DEG,
        com_offset_m=COM_OFFSET_M,
        velocity=_circle_velocity,
        reference_path=_circle_reference,
    )


INCLINE_SLOPES_DEG = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)


def incline(gamma_deg: float) -> Scenario:
    """Released at rest standing vertical (the body along gravity) on the slope."""
    gamma = math.radians(gamma_deg)
    return Scenario(
        f"incline-{gamma_deg:g}",
        20.0,  # 10 s to roll down and balance ("quickly", V-E), 10 s judged (metrics.held)
        (-gamma_deg, 0.0),  # model theta1 from the ground normal: -gamma is vertical
        imu_bias_deg=BIAS_DEG,
        com_offset_m=COM_OFFSET_M,
        incline=Incline(gamma, 0.0),
    )


# Each experiment is one or more runs.
EXPERIMENTS: dict[str, Callable[[], list[Scenario]]] = {
    "station-keeping": lambda: [station_keeping()],
    "disturbance": lambda: [disturbance()],
    "velocity-tracking": lambda: [velocity_tracking()],
    "path-following": lambda: [path_triangle(), path_circle(), path_paper_triangle()],
    "incline": lambda: [incline(g) for g in INCLINE_SLOPES_DEG],
}


def experiment(name: str) -> list[Scenario]:
    try:
        return EXPERIMENTS[name]()
    except KeyError:
        known = ", ".join(sorted(EXPERIMENTS))
        raise ValueError(f"unknown experiment {name!r}; known: {known}") from None


def _velocity_step(t: float) -> tuple[float, float]:
    """0.3 m/s in X from 2 s to 8 s, then 0.1 m/s in Y from 10 s to 15 s."""
    vx = 0.3 if 2.0 <= t < 8.0 else 0.0
    vy = 0.1 if 10.0 <= t < 15.0 else 0.0
    return vx, vy


# The sil target's own test scenarios (tests/host/test_sil.py, tests/bench/bench_sil.py;
# `omburo sil` runs the experiments, as `omburo run`): the unbiased robot, the biased one
# (with PI off it drifts away, Section IV-B), a velocity step; and the pushes.
SIL_SCENARIOS: dict[str, Callable[[], Scenario]] = {
    "station-keeping": lambda: Scenario("station-keeping", 30.0, theta0_deg=(3.0, -3.0)),
    "station-keeping-bias": lambda: station_keeping().with_(
        name="station-keeping-bias", duration_s=40.0
    ),
    "velocity-step": lambda: Scenario("velocity-step", 20.0, velocity=_velocity_step),
    "disturbance": disturbance,
}


def sil_scenario(name: str) -> Scenario:
    try:
        return SIL_SCENARIOS[name]()
    except KeyError:
        known = ", ".join(sorted(SIL_SCENARIOS))
        raise ValueError(f"unknown scenario {name!r}; known: {known}") from None
