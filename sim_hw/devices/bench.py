"""One MX-64 on a bench: its wheel-mode response to a goal-speed profile, as a log, and the
servo model fitted back to such a log (``omburo identify --log FILE``, issue 26).

The bench: the servo in wheel mode (Moving Speed 32) drives a known inertia J_L on its
horn and nothing else, from a supply of known voltage. J_L of about 0.05 kg m^2 (a weighted bar or
disc) makes the speed loop's time constant (J + J_L) / (stall (1 / w_noload + gain)) some
60 ms: long enough for the loop's gain to show apart from the friction (with 0.01 kg m^2,
13 ms, the fit traded the gain against the Coulomb term by 12 %). The servo is the model of
sim_hw/devices/drivetrain.py run by the wheel-mode law the simulated MX-64 runs
(drive_torque in sim_hw/csrc/drivetrain.c, through mx64.ServoRig): the duty-cycle speed
loop, friction, backlash, armature, gear compliance, the quantised and filtered speed
estimate. The load integrates J_L domega/dt = the torque the gear transmits.

The log (CSV, one row a millisecond; docs/model.md, "Calibrating the servo model from a
bench log")::

    # omburo servo bench: wheel mode, load_inertia_kgm2=0.05, voltage_V=14.4
    t_s,goal_speed_rad_s,present_position_count,present_speed_rad_s
    0.000,0.0,2048,0.0

``goal_speed_rad_s``: the Moving Speed commanded (0.114 rpm a unit, e-manual; CW negative);
``present_position_count``: Present Position (36), 0..4095, as the servo reports it (a
simulated bench's from servo_position_counts in sim_hw/csrc/plant.c, the register's one
definition: its horn starts at angle 0, count 2048); ``present_speed_rad_s``: Present
Speed (38) in rad/s.
A real bench writes the same from its own Dynamixel client, its horn starting wherever it
stands: the fit takes the angle from the first row's count on (``BenchLog.angle``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .._plant import lib
from ..plant.params import MX64
from .drivetrain import SERVO_RANGES, ServoImperfections
from .motor import MotorModel
from .mx64_bus import ServoMode, ServoRig

COLUMNS = ("t_s", "goal_speed_rad_s", "present_position_count", "present_speed_rad_s")
HEADER = re.compile(
    r"#\s*omburo servo bench: wheel mode, load_inertia_kgm2=(?P<J>[0-9.eE+-]+), "
    r"voltage_V=(?P<V>[0-9.eE+-]+)"
)
COUNT_RAD = 2.0 * math.pi / MX64.encoder_counts_per_rev
DT = 1e-3  # the servo's own 1 ms loop and the log's row period

# what --log fits: the drive train's friction (Coulomb, breakaway, viscous), backlash,
# armature and wheel-mode speed loop, each inside the range the sources bound
# (SERVO_RANGES). The breakaway and the gap show only at low speed: the excitation's slow
# ramps from rest (the motor starts where the duty's torque passes the breakaway) and its
# slow reversals (the load coasts while the motor crosses the gap) are there for them;
# with steps alone they came out 35..97 % off on simulated logs (docs/model.md,
# "Calibrating the servo model from a bench log").
FIT_FIELDS: dict[str, tuple[float, float, bool]] = {
    "coulomb_Nm": (*SERVO_RANGES["coulomb_Nm"][:2], False),
    "breakaway_excess_Nm": (0.005, SERVO_RANGES["breakaway_excess_Nm"][1], True),
    "viscous_Nm_s": (*SERVO_RANGES["viscous_Nm_s"][:2], True),
    "backlash_rad": (*SERVO_RANGES["backlash_rad"][:2], True),
    "armature_kgm2": (*SERVO_RANGES["armature_kgm2"][:2], False),
    "wheel_duty_gain_s": (*SERVO_RANGES["wheel_duty_gain_s"][:2], True),
}


@dataclass(frozen=True)
class BenchLog:
    """A bench log: its rows as arrays and the bench's load and supply."""

    t: np.ndarray
    goal: np.ndarray  # rad/s
    position_count: np.ndarray  # 0..4095
    speed: np.ndarray  # rad/s
    load_inertia_kgm2: float
    voltage_V: float
    true_angle: np.ndarray | None = None  # a simulated log's unquantised angle (rad)

    def angle(self) -> np.ndarray:
        """The unwrapped angle (rad) from the counts (a turn per 4096), from the first row's
        on: a bench's horn starts where it stands (a simulated one's at count 2048)."""
        turned = np.unwrap(self.position_count * COUNT_RAD, period=2.0 * math.pi)
        return turned - turned[0]


EXCITATION_S = 10.6  # goal_steps' length


def goal_steps() -> Callable[[float], float]:
    """The default excitation (10.6 s): steps at several speeds, from rest and back to it
    (the friction's Coulomb and viscous parts from the standing speed errors), and
    reversals near the no-load speed, where the duty saturates at 0.9625 and the
    acceleration shows the inertia alone (without them the speed loop's gain and the
    inertia trade against each other); each long enough to settle. Then (from 6.6 s) two
    slow ramps from rest, 0.3 rad/s in 1 s each way (the start shows the breakaway), and
    a slow sine of 0.4 rad/s at 1 Hz (each reversal crosses the backlash's gap)."""
    steps = ((0.2, 1.0), (1.0, 0.0), (1.4, -1.0), (2.2, 0.0), (2.6, 3.0), (3.4, 0.0),
             (3.8, -2.0), (4.6, 7.0), (5.4, -7.0), (6.2, 0.0))  # fmt: skip

    def goal(t: float) -> float:
        if 6.6 <= t < 7.6:
            return 0.3 * (t - 6.6)
        if 8.0 <= t < 9.0:
            return -0.3 * (t - 8.0)
        if 9.4 <= t < 10.4:
            return 0.4 * math.sin(2.0 * math.pi * (t - 9.4))
        g = 0.0
        for start, w in steps:
            if t >= start:
                g = w
        return g if t < 6.6 else 0.0

    return goal


def simulate(
    servo: ServoImperfections,
    goal: Callable[[float], float] | Sequence[float],
    duration: float = EXCITATION_S,
    load_inertia_kgm2: float = 0.05,
    voltage_V: float = MX64.battery_V,
) -> BenchLog:
    """The bench's response (module docstring) to ``goal`` (a function of t, or one goal a
    millisecond), with ``servo``'s drive train (its one implementation, the C of
    sim_hw/csrc/drivetrain.c, stepped through ``ServoRig``)."""
    n = len(goal) if not callable(goal) else round(duration / DT)
    goals = np.array([goal(i * DT) for i in range(n)] if callable(goal) else goal, dtype=float)
    p = servo.drive(roller=False, dt=DT)
    if p is None:
        raise ValueError("bench: an ideal servo has no drive train to fit")
    rig = ServoRig(drive=p, dt=DT)
    law = rig.laws[0]  # the goal set on the law itself: the bench's wheel mode
    law.mode, law.cap, law.voltage = int(ServoMode.WHEEL), MotorModel().stall_torque, voltage_V
    beta = omega = 0.0
    counts = np.empty(n)
    speeds = np.empty(n)
    angles = np.empty(n)
    for i in range(n):
        law.w_goal = float(goals[i])
        angles[i] = beta
        counts[i] = lib.servo_position_counts(beta)  # Present Position's one definition
        speeds[i] = law.speed_est if p.measures_speed else omega
        out = lib.sim_servo_step(rig.laws + 0, beta, omega, DT)
        omega = omega + out / load_inertia_kgm2 * DT
        beta = beta + omega * DT
    t = np.arange(n) * DT
    return BenchLog(t, goals, counts, speeds, load_inertia_kgm2, voltage_V, angles)


def write_log(log: BenchLog, path: str | Path) -> None:
    """The log as CSV (module docstring)."""
    lines = [
        f"# omburo servo bench: wheel mode, load_inertia_kgm2={log.load_inertia_kgm2!r}, "
        f"voltage_V={log.voltage_V!r}",
        ",".join(COLUMNS),
    ]
    for row in zip(log.t, log.goal, log.position_count, log.speed, strict=True):
        lines.append(f"{row[0]:.3f},{float(row[1])!r},{int(row[2])},{float(row[3])!r}")
    Path(path).write_text("\n".join(lines) + "\n")


def read_log(path: str | Path) -> BenchLog:
    """A bench log (module docstring); errors name the line and what is wrong."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ValueError(f"--log {path}: cannot read it ({exc.strerror})") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    m = HEADER.match(lines[0]) if lines else None
    if m is None:
        raise ValueError(
            f"--log {path}: line 1 must be '# omburo servo bench: wheel mode, "
            "load_inertia_kgm2=J, voltage_V=V' (docs/model.md)"
        )
    if len(lines) < 3 or tuple(c.strip() for c in lines[1].split(",")) != COLUMNS:
        raise ValueError(f"--log {path}: line 2 must be the columns {','.join(COLUMNS)}")
    rows = []
    for no, ln in enumerate(lines[2:], start=3):
        try:
            vals = [float(c) for c in ln.split(",")]
        except ValueError:
            raise ValueError(f"--log {path}: line {no}: not numbers") from None
        if len(vals) != len(COLUMNS) or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"--log {path}: line {no}: {len(COLUMNS)} finite numbers expected")
        rows.append(vals)
    a = np.array(rows)
    if np.any(np.abs(np.diff(a[:, 0]) - DT) > 1e-4):
        raise ValueError(f"--log {path}: t_s must step by {DT} s (one row a millisecond)")
    J, V = float(m["J"]), float(m["V"])
    if not (J > 0 and V > 0):
        raise ValueError(f"--log {path}: load_inertia_kgm2 and voltage_V must be > 0")
    return BenchLog(a[:, 0], a[:, 1], a[:, 2], a[:, 3], J, V)


def _servo_at(u: np.ndarray, base: ServoImperfections) -> ServoImperfections:
    vals = {}
    for x, (name, (lo, hi, log)) in zip(u, FIT_FIELDS.items(), strict=True):
        x = float(np.clip(x, 0.0, 1.0))
        vals[name] = math.exp(math.log(lo) + x * math.log(hi / lo)) if log else lo + x * (hi - lo)
    excess = vals.pop("breakaway_excess_Nm")
    return replace(base, **vals, static_Nm=vals["coulomb_Nm"] + excess)


def fitted_values(servo: ServoImperfections) -> dict[str, float]:
    """The fitted fields of a servo model, as ``FIT_FIELDS`` names them."""
    out = {k: float(getattr(servo, k)) for k in FIT_FIELDS if hasattr(servo, k)}
    out["breakaway_excess_Nm"] = float(servo.static_Nm - servo.coulomb_Nm)
    return {k: out[k] for k in FIT_FIELDS}


def fit(
    log: BenchLog,
    base: ServoImperfections | None = None,
    n_starts: int = 48,
    refine: int = 4,
    seed: int = 0,
) -> dict[str, Any]:
    """The FIT_FIELDS that make ``simulate`` reproduce ``log``: least squares (scipy, trust
    region, bounded to the ranges; the starts in the code's comments) on the angle, in
    counts:
    the simulation's unquantised angle against the log's counts (unwrapped), so that the
    cost is smooth in the values where the counts are steps (the log's quantisation is
    then half a count of noise).

    Returns
    -------
    dict
        ``values`` (FIT_FIELDS name -> value), ``rms_angle_rad``, ``rms_speed_rad_s`` (the
        fitted model against the log), ``evaluations``.
    """
    from scipy.optimize import least_squares

    base = base or ServoImperfections.realistic()
    angle = log.angle()

    def residuals(u: np.ndarray) -> np.ndarray:
        sim = simulate(_servo_at(u, base), log.goal, load_inertia_kgm2=log.load_inertia_kgm2,
                       voltage_V=log.voltage_V)  # fmt: skip
        return (sim.true_angle - angle) / COUNT_RAD

    k = len(FIT_FIELDS)
    # the cost is rough (stick-slip, the duty's clip): a space-filling start (a Latin
    # hypercube, seeded), then the trust region from the best ``refine`` of it
    rng = np.random.default_rng(seed)
    starts = (rng.permuted(np.tile(np.arange(n_starts), (k, 1)), axis=1).T
              + rng.random((n_starts, k))) / n_starts  # fmt: skip
    costs = [float(np.sum(residuals(u) ** 2)) for u in starts]
    evaluations = n_starts
    best = None
    for i in np.argsort(costs)[:refine]:
        r = least_squares(residuals, starts[i], bounds=(0.0, 1.0), diff_step=2e-2,
                          max_nfev=25 * k)  # fmt: skip
        evaluations += int(r.nfev)
        if best is None or r.cost < best.cost:
            best = r
    assert best is not None
    # polished from the best with a finer difference step (the breakaway and the gap move
    # the cost by fractions of a count near the optimum)
    r = least_squares(residuals, best.x, bounds=(0.0, 1.0), diff_step=5e-3, max_nfev=10 * k)
    evaluations += int(r.nfev)
    best = r if r.cost < best.cost else best
    servo = _servo_at(best.x, base)
    sim = simulate(servo, log.goal, load_inertia_kgm2=log.load_inertia_kgm2,
                   voltage_V=log.voltage_V)  # fmt: skip
    return {
        "values": fitted_values(servo),
        "rms_angle_rad": float(np.sqrt(np.mean((sim.angle() - angle) ** 2))),
        "rms_speed_rad_s": float(np.sqrt(np.mean((sim.speed - log.speed) ** 2))),
        "evaluations": evaluations,
    }
