"""What the 3DM-GX4-25 measures, from the plant's state: angles, rates, specific force.

Frames. The plant's geometry (Appendix A positions, sim_hw/plant.py) puts the body's axis at
(sin theta1, cos theta1 sin theta2, cos theta1 cos theta2) in the ground frame (X forward,
Y left, Z up): a positive theta2 tilts the body towards +Y, which is a rotation by -theta2
about +X. So the body's rotation in the ground frame is R_gb = Rx(-theta2) Ry(theta1). The
ground is tilted by gamma towards azimuth beta (plant.Incline: "falling towards azimuth
beta"), so the ground frame sits in the gravity frame (z up) as
R_wg = Rz(beta) Ry(gamma) Rz(-beta); world "up" seen from the ground frame is
[-sin g cos b, -sin g sin b, cos g], as in sim_hw/incline.py.

Mounting (the one place this is decided): the GX4 is mounted z down, as the real one sits,
with its x axis pointing backwards (-X of the body) and y to the body's left: IMU axes =
body axes rotated by pi about Y (R_bi = Ry(pi)). MIP reports Euler angles of the sensor in a
north-east-down world frame (NED = the z-up frame rotated by pi about x). With this mounting
the roll and pitch it reports are +theta2 and +theta1 on flat ground (exact per axis, yaw
reads 180 degrees): R_ned,imu = Rx(pi) R_wg R_gb Ry(pi), and (roll, pitch, yaw) are its
Z-Y-X Euler angles (MIP order). Consequences for a reader of the data: at rest upright the
accelerometer reads -1 g on z (specific force, z down), as a real GX4 does; the gyro reads
[dtheta2 cos theta1, dtheta1, dtheta2 sin theta1] in IMU axes.

Errors, all seeded (numpy Generator): an attitude bias on roll and pitch (the paper's robot
balances at a non-zero angle because of it, Section IV-C), a gyro bias (absent from the
filter's compensated rate, which is bias-corrected), white noise on every output, and a
first-order lag of the filter's outputs (0x82) and optionally of the IMU Euler (0x80).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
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
    """R_gb = Rx(-theta2) Ry(theta1): the body's axis R_gb e_z is where Appendix A puts it."""
    return rot_x(-theta2) @ rot_y(theta1)


R_BODY_IMU = rot_y(math.pi)  # the IMU in the body: z down, x backwards (see the docstring)
R_NED_UP = rot_x(math.pi)  # north-east-down seen from the z-up world


def imu_in_world(state: np.ndarray, incline: Incline = FLAT) -> np.ndarray:
    """R_ned,imu: the sensor's axes in MIP's north-east-down frame."""
    return R_NED_UP @ ground_in_world(incline) @ body_in_ground(state[0], state[1]) @ R_BODY_IMU


def euler_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Z-Y-X Euler angles (roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw


@functools.lru_cache(maxsize=64)
def _ned_ground(gamma: float, beta: float) -> tuple[tuple[float, ...], ...]:
    """Rx(pi) R_wg as nested tuples (one per incline: computed once)."""
    m = R_NED_UP @ ground_in_world(Incline(gamma, beta))
    return tuple(tuple(float(v) for v in row) for row in m)


def true_euler(state: np.ndarray, incline: Incline = FLAT) -> tuple[float, float, float]:
    """The attitude the IMU reports without errors (rad): roll, pitch, yaw (MIP order).

    The same as ``euler_rpy(imu_in_world(state, incline))`` (a test compares them),
    written out with scalars because it runs every control period of software-in-the-loop:
    R_gb Ry(pi) = Rx(-theta2) Ry(theta1 + pi) = [[c, 0, s], [-s2 s, c2, s2 c],
    [-c2 s, -s2, c2 c]] with c, s of theta1 + pi and c2, s2 of theta2.
    """
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = _ned_ground(incline.gamma, incline.beta)
    p = float(state[0]) + math.pi
    c, s = math.cos(p), math.sin(p)
    c2, s2 = math.cos(float(state[1])), math.sin(float(state[1]))
    b00, b01, b02 = c, 0.0, s
    b10, b11, b12 = -s2 * s, c2, s2 * c
    b20, b21, b22 = -c2 * s, -s2, c2 * c
    r00 = a00 * b00 + a01 * b10 + a02 * b20
    r10 = a10 * b00 + a11 * b10 + a12 * b20
    r20 = a20 * b00 + a21 * b10 + a22 * b20
    r21 = a20 * b01 + a21 * b11 + a22 * b21
    r22 = a20 * b02 + a21 * b12 + a22 * b22
    pitch = -math.asin(max(-1.0, min(1.0, r20)))
    return math.atan2(r21, r22), pitch, math.atan2(r10, r00)


def body_rates(state: np.ndarray) -> np.ndarray:
    """Angular velocity in IMU axes: [dtheta2 cos theta1, dtheta1, dtheta2 sin theta1].

    In body axes R_gb^T dR_gb/dt = [-dtheta2 cos theta1, dtheta1, -dtheta2 sin theta1];
    the mounting Ry(pi) turns x and z round."""
    t1, dt1, dt2 = float(state[0]), float(state[4]), float(state[5])
    return np.array([dt2 * math.cos(t1), dt1, dt2 * math.sin(t1)])


def specific_force_g(
    state: np.ndarray, accel_ground: np.ndarray, incline: Incline = FLAT, g: float = 9.81
) -> np.ndarray:
    """Accelerometer reading (g) in IMU axes: (R_gb R_bi)^T (a - g_vec), a in the ground frame."""
    up_in_ground = ground_in_world(incline).T @ np.array([0.0, 0.0, 1.0])
    f_ground = np.asarray(accel_ground, dtype=float) + g * up_in_ground
    return (body_in_ground(state[0], state[1]) @ R_BODY_IMU).T @ f_ground / G0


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


Vec3 = np.ndarray | Sequence[float]


@dataclass
class ImuReading:
    """One sample; each field three numbers (arrays from ImuSensor, lists of floats from
    the engine's C grid steps: the GX4 packs them as floats either way)."""

    accel_g: Vec3
    gyro_rad_s: Vec3
    euler_rpy_rad: Vec3
    filter_euler_rpy_rad: Vec3
    filter_rate_rad_s: Vec3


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
