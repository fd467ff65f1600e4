"""Wheel-mode gains robust over the servo's and the robot's uncertain values.

The wheel-mode law (docs/controller.md, "Actuation mode") commands the servos' speeds; the
loop it closes goes through the MX-64's own speed loop, whose gain, armature and speed
filter are not known (docs/model.md, ``sim_hw.devices.drivetrain.SERVO_RANGES``), through
the IMU filter's lag and through Table II's values. This module

- models the speed-commanded robot with the servo's Present Speed filter in its loop
  (:func:`servo_loop_model`: the wheel mode's duty law acts on the filtered speed, and the
  law reads the same filtered speed as Present Speed, 38);
- lifts the sampled loop with the firmware's timing (:func:`lifted_loop`: encoders and
  Present Speed read 7.5 ms before the step, the IMU's outputs lagged; or, for
  ``motor.speed_from_servo = false``, the law's speed the position reads differenced over
  the period) into one period's matrix, and from it the spectral radius and the commanded
  speed's response to the speed reading's quantisation noise;
- evaluates a set of gains over a grid of the uncertain values (:func:`evaluate`) and
  tunes them for the worst case (:func:`tune`; ``python -m omburo.host.design.robust``).

Linear only: Coulomb friction, backlash and the quantisation's nonlinearity are checked in
simulation (docs/controller.md has the figures).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from omburo.host.design.checks import ENCODER_AGE_S, IMU_LAG_S
from omburo.host.design.inputs import default_toml_dict
from omburo.host.design.model import WheelServo, gear_matrix, zoh
from omburo.sim_hw.devices import drivetrain as _drive
from omburo.sim_hw.devices.mx64_bus import WHEEL_MODE_K_NM_S_PER_RAD
from omburo.sim_hw.plant.params import MX64, PlantParams

# the control period the [wheel] gains are for: host/gains.toml's design.rate_hz, one definition
DT = 1.0 / default_toml_dict()["design"]["rate_hz"]
SUBSTEPS = 32  # lifting grid per period (0.25 ms; the encoder age is a whole number of them)


@dataclass(frozen=True)
class ServoCase:
    """One servo as the robust check sees it (both servos alike).

    ``ideal``: the ideal profile's servo (sim_hw/devices/mx64_bus.py): tau = k (w_goal - w),
    k = 2 N m s/rad on the true speed, no armature, no back EMF. Otherwise the realistic
    servo's duty law (sim_hw/csrc/drivetrain.c) on the filtered speed estimate w_f:
    tau = stall (w_goal / w_noload + g (w_goal - w_f) - w / w_noload) - b w.
    """

    duty_gain_s: float = WheelServo().duty_gain_s
    armature_kgm2: float = WheelServo().armature_kgm2
    viscous_Nm_s: float = WheelServo().viscous_Nm_s
    speed_filter_s: float = _drive.ServoImperfections.realistic().speed_filter_s
    ideal: bool = False

    def gains(self) -> tuple[float, float, float]:
        """(a, k_f, b): N m per rad/s of the true speed's back EMF, of the filtered speed's
        error, and of viscous friction; the goal speed enters with a + k_f."""
        if self.ideal:
            return 0.0, WHEEL_MODE_K_NM_S_PER_RAD, 0.0
        stall = _drive.stall_at(MX64.battery_V)
        no_load = _drive.no_load_at(MX64.battery_V)
        return stall / no_load, stall * self.duty_gain_s, self.viscous_Nm_s


IDEAL_SERVO = ServoCase(armature_kgm2=0.0, viscous_Nm_s=0.0, speed_filter_s=0.0, ideal=True)


def servo_loop_model(
    p: PlantParams, servo: ServoCase
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The robot with both servos in wheel mode, their speed filter and the encoder positions.

    Parameters
    ----------
    p : PlantParams
        The robot (Table II).
    servo : ServoCase
        Both servos' loop.

    Returns
    -------
    A : ndarray, shape (n, n)
        States [x (6), phi1, phi2] and, with a speed filter, the filtered motor speeds
        [w_f1, w_f2] (rad/s) after them (n = 8 or 10).
    B : ndarray, shape (n, 2)
        Per rad/s of c (c1 the wheel motor's goal, c2 = phi2-dot goal / n, as
        :func:`omburo.host.design.model.speed_commanded`).
    C_speed : ndarray, shape (2, n)
        The phi-dot the law computes from the two Present Speed words (eq. 1: T w_f).
    C_pos : ndarray, shape (2, n)
        phi from Present Position.

    Notes
    -----
    Each motor: tau = (a + k_f) w_goal - k_f w_f - (a + b) beta-dot (:meth:`ServoCase.gains`),
    w_f-dot = (beta-dot - w_f) / T_f (the servo's first-order filter on its differenced
    angle), u = T^-T tau, beta-dot = T^-1 phi-dot; the armature adds J_a (T T^T)^-1 to the
    mass matrix's phi block. Without a filter (T_f = 0) w_f is beta-dot itself.
    """
    from omburo.sim_hw.plant.dynamics import Plant  # the C extension, as model.py does

    plant = Plant(p)
    d_q, d_qd, d_u = plant.rhs_jacobians(np.zeros(8), (0.0, 0.0))
    M = np.array(plant.mass_matrix(np.zeros(4)), dtype=float)
    T = gear_matrix(p)
    Ti = np.linalg.inv(T)
    D = Ti.T @ Ti
    M[2:, 2:] += servo.armature_kgm2 * D
    a, kf, b = servo.gains()
    filt = servo.speed_filter_s > 0.0
    n = 10 if filt else 8
    S = np.array([[1.0, 0.0], [-1.0, 1.0]])  # motor goals w = S c
    rhs = np.zeros((4, n))
    rhs[:, :2] = d_q[:, :2]
    rhs[:, 2:6] = d_qd
    # generalized forces per motor torque: u = T^-T tau
    Gu = d_u @ Ti.T
    rhs[:, 4:6] -= Gu @ ((a + b) * Ti)
    if filt:
        rhs[:, 8:10] -= Gu * kf
    else:
        rhs[:, 4:6] -= Gu @ (kf * Ti)
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    A[0, 2] = A[1, 3] = 1.0
    A[2:6, :] = np.linalg.solve(M, rhs)
    B[2:6, :] = np.linalg.solve(M, Gu @ ((a + kf) * S))
    A[6, 4] = A[7, 5] = 1.0
    C_speed = np.zeros((2, n))
    C_pos = np.zeros((2, n))
    C_pos[0, 6] = C_pos[1, 7] = 1.0
    if filt:
        tf = servo.speed_filter_s
        A[8:10, 4:6] = Ti / tf
        A[8:10, 8:10] = -np.eye(2) / tf
        C_speed[:, 8:10] = T
    else:
        C_speed[:, 4:6] = np.eye(2)
    return A, B, C_speed, C_pos


@dataclass(frozen=True)
class WheelGains:
    """The wheel-mode law's gains as host/gains.toml's [wheel] holds them."""

    k_x: tuple[float, float, float]
    k_y: tuple[float, float, float]
    kp: tuple[float, float]
    ki: tuple[float, float]

    def K(self) -> np.ndarray:
        """(2, 6) on x = [theta1, theta2, dtheta1, dtheta2, dphi1, dphi2]: c = -K x."""
        K = np.zeros((2, 6))
        K[0, [0, 2, 4]] = self.k_x
        K[1, [1, 3, 5]] = self.k_y
        return K

    def vector(self) -> np.ndarray:
        return np.array([*self.k_x, *self.k_y, *self.kp, *self.ki], dtype=float)

    @classmethod
    def from_vector(cls, v: Sequence[float]) -> WheelGains:
        v = [float(x) for x in v]
        return cls((v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7]), (v[8], v[9]))


def lifted_loop(
    A: np.ndarray,
    B: np.ndarray,
    C_speed: np.ndarray,
    C_pos: np.ndarray,
    gains: WheelGains,
    p: PlantParams,
    imu_lag_s: float = IMU_LAG_S,
    encoder_age_s: float = ENCODER_AGE_S,
    speed_from_servo: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One control period's map of the loop with the firmware's timing.

    Parameters
    ----------
    A, B, C_speed, C_pos : ndarray
        From :func:`servo_loop_model`.
    gains : WheelGains
    p : PlantParams
        R and r of the position error (eq. 2).
    imu_lag_s : float
        First-order time constant of the IMU filter's outputs, s.
    encoder_age_s : float
        Age of Present Position and Present Speed when the law uses them, s.
    speed_from_servo : bool
        host/gains.toml's ``motor.speed_from_servo``: True, the law's phi-dot is Present
        Speed (``C_speed``, read with the positions); False, it is the last two position
        reads differenced over the period (controller.c: ``k_diff_w`` of ``enc_delta``), and
        the lifted state keeps the read before the last in place of the speed read.

    Returns
    -------
    M : ndarray, shape (n + 10, n + 10)
        z+ = M z on z = [plant (n), I (2), imu (4), position read (2), speed read (2)]; with
        ``speed_from_servo`` False the last two are the position read before (phi).
    G : ndarray, shape (n + 10, 2)
        Where a reading's error enters z+: Present Speed's (rad/s of each motor, at the
        read), or without it the position's (rad of each motor's angle, at the read).
    U : ndarray, shape (2, n + 10)
        The commanded c of the period as a function of z (rad/s).

    Notes
    -----
    As :func:`omburo.host.design.checks.timing_spectral_radius` (which this generalises to
    the servo's states): the core integrates the position error, forms the correction and
    commands c = -K x_meas at the period's start (controller.c's order); the command is held
    over the period; the readings are taken ``encoder_age_s`` before the period's end.
    """
    n = A.shape[0]
    h = DT / SUBSTEPS
    Ah, Bh = zoh(A, B, h)
    L = np.array([p.R, p.r])
    kp, ki = np.array(gains.kp), np.array(gains.ki)
    K = gains.K()
    ni, nimu, npos, nsp = n, n + 2, n + 6, n + 8
    N = n + 10  # lifted state
    W = N + 2  # with the held command
    init = np.zeros((W, N))
    init[:N, :N] = np.eye(N)
    # e = -L phi_read; I+ = I + ki dt e; corr = kp e + I+
    dI = np.zeros((2, N))
    dI[:, ni : ni + 2] = np.eye(2)
    dI[:, npos : npos + 2] += np.diag(-ki * DT * L)
    init[ni : ni + 2] = dI
    corr = dI.copy()
    corr[:, npos : npos + 2] += np.diag(-kp * L)
    xm = np.zeros((6, N))
    xm[0:4, nimu : nimu + 4] = np.eye(4)
    xm[0:2] -= corr
    if speed_from_servo:
        xm[4:6, nsp : nsp + 2] = np.eye(2)
    else:  # (phi read - phi read a period before) / dt
        xm[4:6, npos : npos + 2] = np.eye(2) / DT
        xm[4:6, nsp : nsp + 2] = -np.eye(2) / DT
    U = -K @ xm
    init[N:W] = U
    k_lag = 1.0 - math.exp(-h / imu_lag_s) if imu_lag_s > 0 else 1.0
    F = np.eye(W)
    F[:n, :n] = Ah
    F[:n, N:W] = Bh
    body = np.zeros((4, n))
    body[:, :4] = np.eye(4)
    F[nimu : nimu + 4, :] = (1.0 - k_lag) * F[nimu : nimu + 4, :]
    F[nimu : nimu + 4, :] += k_lag * body @ F[:n, :]
    E = np.eye(W)
    E[npos : npos + 2] = 0.0
    E[nsp : nsp + 2] = 0.0
    E[npos : npos + 2, :n] = C_pos
    if speed_from_servo:
        E[nsp : nsp + 2, :n] = C_speed
    else:  # the read before moves back as the new one is taken
        E[nsp : nsp + 2, npos : npos + 2] = np.eye(2)
    sample_at = SUBSTEPS - round(encoder_age_s / h)
    P = (
        np.linalg.matrix_power(F, SUBSTEPS - sample_at)
        @ E
        @ np.linalg.matrix_power(F, sample_at)
        @ init
    )
    M = P[:N, :]
    G = np.zeros((N, 2))
    # a speed error at the read: the law's phi-dot = T (w_f + v), in the state read then;
    # or a motor angle's error: phi read = T (beta + v)
    g0 = nsp if speed_from_servo else npos
    G[g0 : g0 + 2] = gear_matrix(p)
    return M, G, U


# Present Speed's quantisation noise (docs/model.md, "speed_report"): the servo differences
# its 4096-count angle every millisecond (a step of 2 pi / 4096 rad per ms, 1.53 rad/s) and
# filters it first order. The angle's rounding error is uniform, variance q^2 / 12; the
# difference of two has q^2 / 6; through the filter of gain k per ms the variance is
# k / (2 - k) of that. Read once a period (8 ms), successive reads are about independent
# for filters of up to a few ms; the figure is an index of how much the law amplifies the
# noise, not a prediction of the torque's spectrum.
SPEED_QUANTUM_RAD_S = 2.0 * math.pi / MX64.encoder_counts_per_rev / 1e-3


def speed_noise_sd(speed_filter_s: float) -> float:
    """Standard deviation of Present Speed's quantisation noise, rad/s (model above)."""
    if speed_filter_s <= 0.0:
        return 0.0
    k = 1.0 - math.exp(-1e-3 / speed_filter_s)
    return SPEED_QUANTUM_RAD_S / math.sqrt(6.0) * math.sqrt(k / (2.0 - k))


# Present Position's rounding (one count of 4096 a revolution, uniform: sd q / sqrt(12)),
# each read's independent of the last; the differenced speed's noise is this through the
# lifted loop (a position error v at the read, :func:`lifted_loop`'s G).
POSITION_NOISE_SD_RAD = 2.0 * math.pi / MX64.encoder_counts_per_rev / math.sqrt(12.0)


@dataclass(frozen=True)
class Case:
    """One point of the grid: the robot, its servos, the IMU's lag."""

    plant: PlantParams
    servo: ServoCase
    imu_lag_s: float
    label: str


def plant_variants(scale: float = 0.2) -> list[tuple[str, PlantParams]]:
    """Table II and its corners that matter most for a balancing body: the body's
    height l and its mass and inertias, each +-``scale`` (the Monte Carlo's +-20 %)."""
    p0 = PlantParams()
    out = [("table2", p0)]
    for sl in (1 - scale, 1 + scale):
        for sm in (1 - scale, 1 + scale):
            body = {
                "l": p0.l * sl,
                "m_b": p0.m_b * sm,
                "I_bx": p0.I_bx * sm,
                "I_by": p0.I_by * sm,
                "I_bz": p0.I_bz * sm,
            }
            out.append((f"l{sl:.1f}m{sm:.1f}", replace(p0, **body)))
    return out


# The uncertain servo values (SERVO_RANGES, docs/model.md), the armature up to 1.5 x BAM's
# fit (wider than SERVO_RANGES' 0.0123, as the issue asks); the IMU filter's lag,
# sim_hw/devices/sensors.py (assumed 5 ms, plausible 2..10 ms; 0 on the ideal profile,
# whose servo is IDEAL_SERVO). The armature's low end is Dynaban's empty gearbox (SERVO_RANGES):
# a motor has a rotor; the ideal servo stands for the armature 0.
DUTY_GAINS_S = (0.01, 0.05, 0.2)
ARMATURES_KGM2 = (0.0035, 0.0119, 0.018)
SPEED_FILTERS_S = (0.002, 0.01, 0.05)
IMU_LAGS_S = (0.002, 0.005, 0.010)


def grid(full: bool = True) -> list[Case]:
    """The cases the gains must hold.

    ``full``: every combination of the values above on Table II and its four body corners,
    and the ideal servo on each. Otherwise a quicker set for tuning: the corners of the
    servo's values and the IMU lag on Table II, the realistic servo on the body corners,
    and the ideal servo.
    """
    cases = []
    real = ServoCase()
    if full:
        values = itertools.product(DUTY_GAINS_S, ARMATURES_KGM2, SPEED_FILTERS_S, IMU_LAGS_S)
    else:
        ends = [(v[0], v[-1]) for v in (DUTY_GAINS_S, ARMATURES_KGM2, SPEED_FILTERS_S)]
        values = itertools.product(*ends, IMU_LAGS_S[1:])
    for g, j, tf, lag in values:
        servo = ServoCase(duty_gain_s=g, armature_kgm2=j, speed_filter_s=tf)
        for pl, p in plant_variants() if full else plant_variants()[:1]:
            cases.append(Case(p, servo, lag, f"{pl} g={g} J={j} Tf={tf} lag={lag}"))
    if not full:
        for pl, p in plant_variants()[1:]:
            cases.append(Case(p, real, IMU_LAG_S, f"{pl} realistic servo lag={IMU_LAG_S}"))
    for (pl, p), lag in itertools.product(plant_variants(), (0.0, IMU_LAG_S)):
        if full or pl == "table2":
            cases.append(Case(p, IDEAL_SERVO, lag, f"{pl} ideal servo lag={lag}"))
    return cases


_MODEL_CACHE: dict[tuple, tuple[np.ndarray, ...]] = {}


def _model(case: Case) -> tuple[np.ndarray, ...]:
    key = (case.plant, case.servo)
    if key not in _MODEL_CACHE:
        _MODEL_CACHE[key] = servo_loop_model(case.plant, case.servo)
    return _MODEL_CACHE[key]


# The performance index's scales (Bryson's rule, as host/gains.toml's weights): a push
# that starts the body at 0.5 rad/s about either axis, judged by the body's angle
# (0.05 rad), the wheel's position (3 cm, the PI's weight) and the commanded speed
# (5 rad/s: the wheel servo's no-load speed at 14.8 V is about 8 rad/s).
PUSH_RATE_RAD_S = 0.5
THETA_SCALE_RAD = 0.05
POSITION_SCALE_M = 0.03
COMMAND_SCALE_RAD_S = 5.0


def push_cost(M: np.ndarray, U: np.ndarray, p: PlantParams) -> float:
    """Sum over the periods after a push of the scaled squares of the body's angles, the
    wheel's position and the command (a push about each axis, summed; s per period).

    Parameters
    ----------
    M, U : ndarray
        From :func:`lifted_loop`.
    p : PlantParams
        R and r of the wheel's position (eq. 2).
    """
    N = M.shape[0]
    X0 = np.zeros((N, 2))
    X0[2, 0] = X0[3, 1] = PUSH_RATE_RAD_S
    Sigma = scipy.linalg.solve_discrete_lyapunov(M, X0 @ X0.T)
    Cz = np.zeros((6, N))
    Cz[0, 0] = Cz[1, 1] = 1.0 / THETA_SCALE_RAD
    Cz[2, 6] = p.R / POSITION_SCALE_M
    Cz[3, 7] = p.r / POSITION_SCALE_M
    Cz[4:6] = U / COMMAND_SCALE_RAD_S
    return float(np.trace(Cz @ Sigma @ Cz.T)) * DT


def case_figures(
    gains: WheelGains, case: Case, speed_from_servo: bool = True
) -> tuple[float, float, float]:
    """(spectral radius, sd of the commanded speed from the speed reading's quantisation
    noise in rad/s, :func:`push_cost`) of one case; the last two are inf where the loop is
    unstable. ``speed_from_servo`` as :func:`lifted_loop`'s (the noise then Present
    Speed's, or Present Position's rounding)."""
    A, B, Cs, Cp = _model(case)
    M, G, U = lifted_loop(
        A,
        B,
        Cs,
        Cp,
        gains,
        case.plant,
        imu_lag_s=case.imu_lag_s,
        speed_from_servo=speed_from_servo,
    )
    rho = float(np.max(np.abs(np.linalg.eigvals(M))))
    if rho >= 1.0:
        return rho, math.inf, math.inf
    cost = push_cost(M, U, case.plant)
    if speed_from_servo:
        sd = speed_noise_sd(case.servo.speed_filter_s)
    else:
        sd = POSITION_NOISE_SD_RAD
    if sd == 0.0:
        return rho, 0.0, cost
    Sigma = scipy.linalg.solve_discrete_lyapunov(M, sd**2 * G @ G.T)
    var_c = U @ Sigma @ U.T
    return rho, float(math.sqrt(max(np.max(np.diag(var_c)), 0.0))), cost


@dataclass
class Evaluation:
    """Gains over a grid: the worst of each figure of :func:`case_figures`, and where."""

    rho_worst: float
    rho_case: str
    noise_worst: float
    noise_case: str
    cost_worst: float
    cost_case: str
    figures: list[tuple[float, float, float]]


def evaluate(gains: WheelGains, cases: Sequence[Case], speed_from_servo: bool = True) -> Evaluation:
    """The worst case of :func:`case_figures` over ``cases``."""
    figs = [case_figures(gains, c, speed_from_servo) for c in cases]
    worst = [int(np.argmax([f[i] for f in figs])) for i in range(3)]
    return Evaluation(
        figs[worst[0]][0],
        cases[worst[0]].label,
        figs[worst[1]][1],
        cases[worst[1]].label,
        figs[worst[2]][2],
        cases[worst[2]].label,
        figs,
    )


def objective(
    v: np.ndarray, cases: Sequence[Case], noise_weight: float, speed_from_servo: bool = True
) -> float:
    """Worst :func:`push_cost` plus ``noise_weight`` x the worst noise index (per rad/s);
    a loop with spectral radius >= 0.999 anywhere is refused (a large value)."""
    gains = WheelGains.from_vector(v)
    worst = np.zeros(3)
    for c in cases:
        worst = np.maximum(worst, case_figures(gains, c, speed_from_servo))
    if worst[0] >= 0.999:
        return 1e6 * worst[0]
    return float(worst[2] + noise_weight * worst[1])


def tune(
    start: WheelGains,
    cases: Sequence[Case],
    noise_weight: float = 0.0,
    iters: int = 2000,
    speed_from_servo: bool = True,
) -> WheelGains:
    """Nelder-Mead on :func:`objective` from ``start``."""
    import scipy.optimize

    v0 = start.vector()
    res = scipy.optimize.minimize(
        objective,
        v0,
        args=(cases, noise_weight, speed_from_servo),
        method="Nelder-Mead",
        options={"maxiter": iters, "xatol": 1e-3, "fatol": 1e-6, "adaptive": True},
    )
    return WheelGains.from_vector(res.x)


def main(argv: Sequence[str] | None = None) -> int:
    """Evaluate host/gains.toml's [wheel] gains over the grid; ``--tune`` improves them."""
    from omburo.host.design.inputs import read_toml

    ap = argparse.ArgumentParser(prog="python -m omburo.host.design.robust")
    ap.add_argument("--tune", action="store_true", help="tune from the file's gains")
    ap.add_argument("--noise-weight", type=float, default=0.0)
    ap.add_argument("--iters", type=int, default=2000)
    args = ap.parse_args(argv)
    doc = read_toml()
    w = doc["wheel"]
    from_servo = bool(doc["motor"]["speed_from_servo"])
    gains = WheelGains(tuple(w["k_x"]), tuple(w["k_y"]), tuple(w["kp"]), tuple(w["ki"]))
    full = grid(full=True)
    if args.tune:
        gains = tune(gains, grid(full=False), args.noise_weight, args.iters, from_servo)
    ev = evaluate(gains, full, from_servo)
    out = {
        "gains": {"k_x": gains.k_x, "k_y": gains.k_y, "kp": gains.kp, "ki": gains.ki},
        "speed_from_servo": from_servo,
        "cases": len(full),
        "rho_worst": ev.rho_worst,
        "rho_case": ev.rho_case,
        "unstable": int(sum(f[0] >= 1.0 for f in ev.figures)),
        "noise_worst_rad_s": ev.noise_worst,
        "noise_case": ev.noise_case,
        "cost_worst": ev.cost_worst,
        "cost_case": ev.cost_case,
    }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
