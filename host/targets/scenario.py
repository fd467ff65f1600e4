"""What a target runs: a ``Scenario`` (the robot's release, biases, commands, pushes, ground,
simulated faults and imperfections), the same for every target (host/targets/).

The paper's experiments are scenarios built in host/experiments/scenarios.py; a scenario of
one's own comes from the command line or a TOML file (host/experiments/runner.py
``with_options``, docs/api.md). Attitude pairs are (pitch, roll): the paper's (theta1,
theta2), docs/model.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from omburo.sim_hw.devices.engine import Push  # the one Push: sim-hw takes it as it is
from omburo.sim_hw.plant.dynamics import FLAT, Incline

Velocity = Callable[[float], tuple[float, float]]


def com_offset_tilt_rad(com_offset_m: float, l_m: float) -> float:
    """The attitude offset (rad) of the centre-of-mass line from the body's axis.

    A centre of mass ``com_offset_m`` (m) off the axis, ``l_m`` (m, Table II's l) above the
    wheel's axle, lies atan(d / l) off the axis the IMU is fixed to: the IMU reads
    theta + atan(d / l) where the model's theta is the angle of the centre-of-mass line
    (the inertia tensor's small rotation neglected).
    """
    return math.atan2(com_offset_m, l_m)


@dataclass(frozen=True)
class Scenario:
    """One run of the robot, the same for every target (host/targets/).

    Each field is honoured by a target or refused by it by name (``Target.refuses``); the
    one mapping to the simulated robot is host/targets/robot.py.

    Attributes
    ----------
    name : str
        The run's name (figures, logs).
    duration_s : float
        Seconds of robot time.
    theta0_deg : (float, float)
        Released at rest from this tilt (theta1, theta2), deg from the ground normal.
    imu_bias_deg : (float, float)
        Added to the IMU's pitch, roll readings (deg).
    com_offset_m : (float, float)
        Centre of mass off the body's axis along X, Y (m); the IMU then reads
        ``com_offset_tilt_rad`` more.
    pi_enabled : bool
        The firmware's PI bias compensator on (Section IV-B).
    velocity : callable, optional
        Commanded velocity v(t) (m/s), sent as the engineer's PC sends it.
    reference_path : callable, optional
        Where the wheel should be, p_ref(t) (m): for the path metric only.
    pushes : tuple of Push
        Forces on the body's centre of mass.
    incline : Incline
        The ground.
    imu_noise_deg, gyro_noise_rad_s : float, optional
        1-sigma white noise on each reported Euler angle (deg) and rate (rad/s); None: the
        target's IMU model as it stands.
    device_faults, byte_faults
        Faults of the simulated servos and IMU, and of the serial links (below).
    profile : str
        The simulated hardware's imperfections (sim_hw/profile.py, docs/model.md): ``ideal``,
        ``realistic``, a TOML profile file, or either with changes (``realistic,-battery``).
        ``ideal`` here; the commands default to ``realistic``.
    hold_s : float
        A held start: until then (s) the body is held at ``theta0_deg``, the wheel free to
        turn (as a hand or a stand holds it while a firmware boots; EngineConfig.hold_s),
        then released. The metrics start at the release. 0: released at t = 0.
    """

    name: str
    duration_s: float
    theta0_deg: tuple[float, float] = (0.0, 0.0)  # released at rest from this tilt
    imu_bias_deg: tuple[float, float] = (0.0, 0.0)  # added to the pitch, roll readings
    com_offset_m: tuple[float, float] = (0.0, 0.0)  # centre of mass off the axis (X, Y)
    pi_enabled: bool = True
    velocity: Velocity | None = None  # commanded velocity v(t) (m/s)
    reference_path: Callable[[float], tuple[float, float]] | None = None  # p_ref(t) (m)
    pushes: tuple[Push, ...] = ()
    incline: Incline = FLAT
    # White noise (1 sigma) on each Euler angle and angular rate the IMU reports; None: the
    # target's IMU model as it stands (host/targets/robot.py, SimulatedRobot).
    imu_noise_deg: float | None = None
    gyro_noise_rad_s: float | None = None
    # Faults of the simulated hardware (the targets with simulated devices: host, simavr),
    # as sim-hw takes them: device faults "KIND[:ID]@T" (e.g. "servo_overload:1@2") and byte
    # faults per link and direction, (("dxl_rx", "corrupt=1e-4"), ...) (docs/sim-hw.md).
    device_faults: tuple[str, ...] = ()
    byte_faults: tuple[tuple[str, str], ...] = ()
    profile: str = "ideal"
    hold_s: float = 0.0

    def with_(self, **changes: Any) -> Scenario:
        return replace(self, **changes)
