"""The motor-speed observer: a steady-state Kalman filter on the motors' positions.

The law's wheel speeds (x[4], x[5]) come from the MX-64's Present Speed, which a short
servo filter (the assumed range is 2..50 ms, sim_hw/devices/drivetrain.py) leaves dominated
by the 4096-count angle differenced at the servo's own rate (docs/campaigns.md). The observer
does not read Present Speed: it predicts the motor speeds w = beta-dot and positions q from
the motor torques the core commanded and the body's angles and rates (the linearized robot
with the MX-64's armature and viscous friction on the motor side), and corrects them with
Present Position, the 4096-count angle, whose only noise is its quantization.

Per period, with y the positions read one period after the state they correct
(firmware/core/estimator.c):

    s+ = s- + M (y - C s-)            s = [w1, w2, q1, q2(, d1, d2)], C picks q(, w)
    s-(next) = As s+ + Ex xb + Bs tau   xb = [theta1, theta2, dtheta1, dtheta2]

M is the steady-state Kalman gain of (As, C) for a torque disturbance of standard deviation
``torque_sd_Nm`` on each motor (friction, backlash and the model's error) and the
quantization's variance q^2 / 12 on each position. ``python -m omburo.host.design.observer``
prints the matrices and the estimator's poles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from omburo.host.design import model
from omburo.sim_hw.devices import drivetrain as _drive
from omburo.sim_hw.plant.params import MX64, PlantParams

HEADER_NAME = "observer_generated.h"

# The MX-64's motor side as the realistic profile has it (sim_hw/devices/drivetrain.py:
# BAM's armature 0.0119 kg m^2 and viscous friction 0.0192 N m s/rad); the sourced range of
# the armature is 0.0035..0.0123 (SERVO_RANGES).
ARMATURE_KGM2 = _drive.ServoImperfections.realistic().armature_kgm2
VISCOUS_NM_S = _drive.ServoImperfections.realistic().viscous_Nm_s
# Assumption: the torque the model does not know, per motor and period (Coulomb friction
# 0.056..0.103 N m and its breakaway excess, docs/model.md), taken as white noise of
# 0.03 N m. Measured (docs/controller.md, "The motor-speed observer"): 0.3 and 1.0 trust the
# quantized positions more and keep larger circles on the realistic robot.
TORQUE_SD_NM = 0.03
# Optional: each motor's unknown torque d as a state, a random walk of this standard
# deviation per period (Coulomb friction is a steady torque while the wheel runs); 0: none.
# Measured with 0.002 (and 0.1 N m above): an 8.3 cm circle (docs/controller.md).
DRIFT_SD_NM = 0.0
# Optional: Present Speed as a second measurement, with this noise (rad/s); 0: not used.
SPEED_SD_RAD_S = 0.0


def measured(n: int, speed: bool) -> np.ndarray:
    """C: the positions q (states 2, 3), and with ``speed`` the speeds w (0, 1)."""
    C = np.zeros((4 if speed else 2, n))
    C[0, 2] = C[1, 3] = 1.0
    if speed:
        C[2, 0] = C[3, 1] = 1.0
    return C


@dataclass(frozen=True)
class Observer:
    """The observer's matrices, SI units (rad, rad/s, N m) on s = [w1, w2, q1, q2(, d1, d2)]
    (d: the motor torques the model does not know)."""

    As: np.ndarray  # (n, n)
    Ex: np.ndarray  # (n, 4) on xb = [theta1, theta2, dtheta1, dtheta2]
    Bs: np.ndarray  # (n, 2) on the motor torques tau
    M: np.ndarray  # (n, 2 or 4) Kalman gain on the innovation of [q1, q2(, w1, w2)]

    def poles(self) -> np.ndarray:
        """|eigenvalues| of the estimation error's period map (A - A M C)."""
        C = measured(self.As.shape[0], self.M.shape[1] == 4)
        return np.abs(np.linalg.eigvals(self.As - self.As @ self.M @ C))


def motor_model(
    p: PlantParams, armature_kgm2: float, viscous_Nm_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """The robot linearized at upright in motor coordinates, torques in.

    Returns
    -------
    A : ndarray, shape (6, 6)
        On [theta1, theta2, dtheta1, dtheta2, w1, w2] (w = beta-dot, eq. 1: phi-dot = T w).
    B : ndarray, shape (6, 2)
        Per N m of motor torque tau (u = T^-T tau).

    Notes
    -----
    As :func:`omburo.host.design.model.speed_commanded` forms it: the armature adds J_a D
    to the mass matrix's phi block and the viscous friction -b D phi-dot, D = (T T^T)^-1.
    """
    from omburo.sim_hw.plant.dynamics import Plant  # the C extension, as model.py does

    plant = Plant(p)
    d_q, d_qd, d_u = plant.rhs_jacobians(np.zeros(8), (0.0, 0.0))
    M = np.array(plant.mass_matrix(np.zeros(4)), dtype=float)
    T = model.gear_matrix(p)
    D = np.linalg.inv(T @ T.T)
    M[2:, 2:] += armature_kgm2 * D
    rhs = np.hstack([d_q[:, :2], d_qd]).astype(float)
    rhs[:, 4:6] -= d_u @ (viscous_Nm_s * D)
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[0, 2] = A[1, 3] = 1.0
    A[2:, :] = np.linalg.solve(M, rhs)
    B[2:, :] = np.linalg.solve(M, d_u)
    S = np.eye(6)
    S[4:, 4:] = T  # x (phi-dot) = S x (w)
    return np.linalg.solve(S, A @ S), np.linalg.solve(S, B @ np.linalg.inv(T).T)


def design(
    p: PlantParams | None = None,
    dt: float = 0.008,
    armature_kgm2: float = ARMATURE_KGM2,
    viscous_Nm_s: float = VISCOUS_NM_S,
    torque_sd_Nm: float = TORQUE_SD_NM,
    drift_sd_Nm: float = DRIFT_SD_NM,
    speed_sd_rad_s: float = SPEED_SD_RAD_S,
) -> Observer:
    """The observer for the robot ``p`` sampled at ``dt`` (zero-order hold).

    Parameters
    ----------
    p : PlantParams, optional
        The robot (default: Table II).
    dt : float
        The control period, s.
    armature_kgm2, viscous_Nm_s : float
        The motor side of each MX-64.
    torque_sd_Nm : float
        Standard deviation of the unmodelled motor torque per period.
    drift_sd_Nm : float
        0: no unknown-torque states; else their random walk's standard deviation.
    speed_sd_rad_s : float
        0: Present Speed not used; else its noise's standard deviation as a measurement.

    Returns
    -------
    Observer
    """
    A, B = motor_model(p or PlantParams(), armature_kgm2, viscous_Nm_s)
    Ad, Bd = model.zoh(*model.with_encoder_positions(A, B), dt)
    n = 6 if drift_sd_Nm > 0 else 4
    idx = [4, 5, 6, 7]
    As = np.zeros((n, n))
    As[:4, :4] = Ad[np.ix_(idx, idx)]
    if n == 6:
        As[:4, 4:] = Bd[4:8]  # the unknown torques act as the commanded ones
        As[4:, 4:] = np.eye(2)  # and stay (a random walk)
    Ex = np.zeros((n, 4))
    Ex[:4] = Ad[4:8, 0:4]
    Bs = np.zeros((n, 2))
    Bs[:4] = Bd[4:8]
    C = measured(n, speed_sd_rad_s > 0)
    q = 2.0 * math.pi / MX64.encoder_counts_per_rev
    Qn = torque_sd_Nm**2 * Bs @ Bs.T + 1e-12 * np.eye(n)
    if n == 6:
        Qn[4:, 4:] += drift_sd_Nm**2 * np.eye(2)
    Rn = np.diag([q**2 / 12.0] * 2 + [speed_sd_rad_s**2] * (C.shape[0] - 2))
    P = scipy.linalg.solve_discrete_are(As.T, C.T, Qn, Rn)
    M = P @ C.T @ np.linalg.inv(C @ P @ C.T + Rn)
    return Observer(As=As, Ex=Ex, Bs=Bs, M=M)


def render_header(obs: Observer) -> str:
    """firmware/core/observer_generated.h: the matrices as C float initializers."""

    def mat(a: np.ndarray) -> str:
        rows = ", ".join("{" + ", ".join(f"{float(v):.9e}f" for v in r) + "}" for r in a)
        return "{" + rows + "}"

    return "\n".join(
        [
            "/*",
            " * GENERATED by `make generate` (host/design/observer.py): the motor-speed",
            " * observer's matrices, SI, on s = [w1, w2, q1, q2] (rad/s, rad)"
            + (", d1, d2 (N m)" if obs.As.shape[0] > 4 else "")
            + ". Do not edit.",
            f" * armature {ARMATURE_KGM2} kg m^2, viscous {VISCOUS_NM_S} N m s/rad,"
            f" torque sd {TORQUE_SD_NM} N m,",
            f" * drift sd {DRIFT_SD_NM} N m, Present Speed sd {SPEED_SD_RAD_S} rad/s;",
            " * estimation poles |z| = " + ", ".join(f"{v:.4f}" for v in obs.poles()),
            " */",
            "#ifndef OMBURO_CORE_OBSERVER_GENERATED_H",
            "#define OMBURO_CORE_OBSERVER_GENERATED_H",
            f"#define OMB_OBS_N {obs.As.shape[0]} /* states */",
            f"#define OMB_OBS_NY {obs.M.shape[1]} /* measurements: q1, q2[, w1, w2] */",
            f"#define OMB_OBS_AS {mat(obs.As)}",
            f"#define OMB_OBS_EX {mat(obs.Ex)}",
            f"#define OMB_OBS_BS {mat(obs.Bs)}",
            f"#define OMB_OBS_M {mat(obs.M)}",
            "#endif",
            "",
        ]
    )


def loop_radius(
    obs: Observer,
    K: np.ndarray,
    p: PlantParams | None = None,
    armature_kgm2: float = ARMATURE_KGM2,
    imu_lag_s: float = 0.005,
    encoder_age_s: float = 0.0075,
    with_observer: bool = True,
    dt: float = 0.008,
    substeps: int = 32,
) -> float:
    """The sampled loop of the law K on the observer's speeds, lifted with sensor timing.

    As :func:`omburo.host.design.checks.timing_spectral_radius` lifts the loop (the law at
    the period's start on the IMU's first-order-lagged angles and rates, encoders read
    ``encoder_age_s`` before the next step), without the PI: the plant is the motor model
    with ``armature_kgm2`` (the robot's, which may differ from the observer's), and the
    law's motor speeds are the observer's prediction (``with_observer``) or the true
    speeds at the encoder reading.

    Returns
    -------
    float
        The largest |eigenvalue| of the period map other than the two at 1 (the positions,
        which nothing here holds: the PI's job).
    """
    pp = p or PlantParams()
    A, B = motor_model(pp, armature_kgm2, VISCOUS_NM_S)
    h = dt / substeps
    Ah, Bh = model.zoh(*model.with_encoder_positions(A, B), h)
    k_lag = 1.0 - math.exp(-h / imu_lag_s)
    read_after = substeps - round(encoder_age_s / h)
    T = model.gear_matrix(pp)
    n = obs.As.shape[0]

    def period(v: np.ndarray) -> np.ndarray:
        z, imu, enc, s = v[:8], v[8:12], v[12:20].copy(), v[20 : 20 + n]
        w = s[:2] if with_observer else enc[4:6]
        tau = T.T @ (-K @ np.concatenate([imu, T @ w]))
        xb = imu.copy()
        for j in range(substeps):
            z = Ah @ z + Bh @ tau
            imu = imu + k_lag * (z[:4] - imu)
            if j == read_after - 1:
                enc = z.copy()
        y = enc[6:8] if obs.M.shape[1] == 2 else np.concatenate([enc[6:8], enc[4:6]])
        s = s + obs.M @ (y - measured(n, obs.M.shape[1] == 4) @ s)
        return np.concatenate([z, imu, enc, obs.As @ s + obs.Ex @ xb + obs.Bs @ tau])

    M = np.column_stack([period(e) for e in np.eye(20 + n)])
    ev = np.linalg.eigvals(M)
    return float(np.max(np.abs(ev[np.abs(ev - 1.0) > 1e-6])))


if __name__ == "__main__":
    from omburo.host.design import gains

    np.set_printoptions(precision=5, suppress=True, linewidth=150)
    o = design()
    print("As", o.As, "Ex", o.Ex, "Bs", o.Bs, "M", o.M, "poles", o.poles(), sep="\n")
    K = gains.design(gains.load_inputs(mode="torque")).K_used  # the torque law's gains
    print("lifted loop radius (no PI), IMU lag 5..9 ms; robot's armature 0 | 0.0119:")
    for lag in (0.005, 0.007, 0.009):
        r = [loop_radius(o, K, armature_kgm2=a, imu_lag_s=lag) for a in (0.0, ARMATURE_KGM2)]
        r0 = loop_radius(o, K, imu_lag_s=lag, with_observer=False)
        print(f"  {lag * 1e3:.0f} ms: observer {r[0]:.4f} | {r[1]:.4f}; true speeds {r0:.4f}")
