"""What the 3DM-GX4-25 measures, from the plant's state: angles, rates, specific force.

Frames (sim_hw/plant.py, docs/model.md): the body's rotation in the ground frame is
R_gb = Rx(theta2) Ry(theta1). The ground is tilted by gamma towards azimuth beta
(plant.Incline: "falling towards azimuth beta"), so the ground frame sits in the gravity
(world, z up) frame as R_wg = Rz(beta) Ry(gamma) Rz(-beta); with it, world "up" seen from
the ground frame is [-sin g cos b, -sin g sin b, cos g], as in sim_hw/incline.py.

Mounting (the one place this is decided): the IMU's axes are the body's axes (x forward,
y left, z up along the body), so on flat ground roll = theta2 and pitch = theta1 to first
order; exactly, (roll, pitch, yaw) are the Z-Y-X Euler angles of R_wb = R_wg R_gb (MIP
Euler order: roll, pitch, yaw). Consequences a reader of the data must know: the
accelerometer reads the specific force in these axes, +1 g on z at rest upright (a real
GX4 mounted upright, z down, reads -1 g); the gyro reads body rates
[dtheta2 cos theta1, dtheta1, dtheta2 sin theta1] (R_gb^T dR_gb/dt).

Errors, all seeded (numpy Generator): an attitude bias on roll and pitch (the paper's robot
balances at a non-zero angle because of it, Section IV-C), a gyro bias (absent from the
filter's compensated rate, which is bias-corrected), white noise on every output, and a
first-order lag of the filter's outputs (0x82) and optionally of the IMU Euler (0x80).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .plant import FLAT, Incline

G0 = 9.80665  # m/s^2 per g (the unit of the MIP scaled accelerometer field)


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def ground_in_world(incline: Incline) -> np.ndarray:
    """R_wg: the inclined ground frame in the gravity frame."""
    return rot_z(incline.beta) @ rot_y(incline.gamma) @ rot_z(-incline.beta)


def body_in_ground(theta1: float, theta2: float) -> np.ndarray:
    """R_gb = Rx(theta2) Ry(theta1)."""
    return rot_x(theta2) @ rot_y(theta1)


def euler_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Z-Y-X Euler angles (roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw


def true_euler(state: np.ndarray, incline: Incline = FLAT) -> tuple[float, float, float]:
    """The body's attitude with respect to gravity (rad): roll, pitch, yaw."""
    return euler_rpy(ground_in_world(incline) @ body_in_ground(state[0], state[1]))


def body_rates(state: np.ndarray) -> np.ndarray:
    """Angular velocity in body axes: [dtheta2 cos theta1, dtheta1, dtheta2 sin theta1]."""
    t1, dt1, dt2 = float(state[0]), float(state[4]), float(state[5])
    return np.array([dt2 * math.cos(t1), dt1, dt2 * math.sin(t1)])


def specific_force_g(
    state: np.ndarray, accel_ground: np.ndarray, incline: Incline = FLAT, g: float = 9.81
) -> np.ndarray:
    """Accelerometer reading (g) in body axes: R_gb^T (a - g_vec), a in the ground frame."""
    up_in_ground = ground_in_world(incline).T @ np.array([0.0, 0.0, 1.0])
    f_ground = np.asarray(accel_ground, dtype=float) + g * up_in_ground
    return body_in_ground(state[0], state[1]).T @ f_ground / G0


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class ImuModel:
    """Error figures of the simulated IMU (all zero noise and lag: an ideal sensor).

    Defaults from the 3DM-GX4-25 data sheet orders of magnitude: gyro noise density
    0.005 deg/s/sqrt(Hz) and accelerometer 100 ug/sqrt(Hz) over a 500 Hz bandwidth give
    about 2e-3 rad/s and 2e-3 g per sample; attitude noise a few thousandths of a degree.
    """

    angle_bias_rad: tuple[float, float] = (0.0, 0.0)  # roll, pitch added to the estimates
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_noise_rad_s: float = 2e-3
    accel_noise_g: float = 2e-3
    euler_noise_rad: float = 5e-5
    filter_lag_s: float = 0.005  # first-order time constant of the 0x82 outputs
    imu_euler_lag_s: float = 0.0  # of the 0x80 (complementary filter) Euler angles

    def __post_init__(self) -> None:
        for name in ("gyro_noise_rad_s", "accel_noise_g", "euler_noise_rad"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"imu {name}: must be >= 0")
        if not (self.filter_lag_s >= 0 and self.imu_euler_lag_s >= 0):
            raise ValueError("imu lags must be >= 0")

    @classmethod
    def ideal(cls) -> ImuModel:
        return cls(gyro_noise_rad_s=0.0, accel_noise_g=0.0, euler_noise_rad=0.0, filter_lag_s=0.0)


@dataclass
class ImuReading:
    accel_g: np.ndarray
    gyro_rad_s: np.ndarray
    euler_rpy_rad: np.ndarray
    filter_euler_rpy_rad: np.ndarray
    filter_rate_rad_s: np.ndarray


class ImuSensor:
    """Samples the IMU at its base rate; keeps the filters' lag state."""

    def __init__(
        self, model: ImuModel, rng: np.random.Generator, incline: Incline = FLAT, g: float = 9.81
    ) -> None:
        self.model = model
        self.rng = rng
        self.incline = incline
        self.g = g
        self._filter_euler: np.ndarray | None = None
        self._filter_rate: np.ndarray | None = None
        self._imu_euler: np.ndarray | None = None

    @staticmethod
    def _lag(prev: np.ndarray | None, x: np.ndarray, tau: float, dt: float, angles: bool):
        if prev is None or tau <= 0.0:
            return x.copy()
        k = 1.0 - math.exp(-dt / tau)
        d = x - prev
        if angles:
            d = np.array([_wrap(v) for v in d])
        out = prev + k * d
        return np.array([_wrap(v) for v in out]) if angles else out

    def sample(self, state: np.ndarray, accel_ground: np.ndarray, dt: float) -> ImuReading:
        m = self.model
        rng = self.rng
        noise = rng.standard_normal(12)
        euler = np.array(true_euler(state, self.incline))
        euler[0] += m.angle_bias_rad[0]
        euler[1] += m.angle_bias_rad[1]
        rate = body_rates(state)
        accel = specific_force_g(state, accel_ground, self.incline, self.g)
        self._imu_euler = self._lag(self._imu_euler, euler, m.imu_euler_lag_s, dt, True)
        self._filter_euler = self._lag(self._filter_euler, euler, m.filter_lag_s, dt, True)
        self._filter_rate = self._lag(self._filter_rate, rate, m.filter_lag_s, dt, False)
        return ImuReading(
            accel_g=accel + m.accel_noise_g * noise[0:3],
            gyro_rad_s=rate + np.asarray(m.gyro_bias_rad_s) + m.gyro_noise_rad_s * noise[3:6],
            euler_rpy_rad=self._imu_euler + m.euler_noise_rad * noise[6:9],
            filter_euler_rpy_rad=self._filter_euler + m.euler_noise_rad * noise[9:12],
            filter_rate_rad_s=self._filter_rate + m.gyro_noise_rad_s * noise[3:6],
        )
