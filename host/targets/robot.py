"""The one mapping from a ``Scenario`` to the simulated robot, and what each target honours.

Every target (host/targets/__init__.py) gets the same ``SimulatedRobot``: built once here
from the scenario, the seed and the plant parameters. ``engine_config`` is the one mapping
from it to the devices' ``EngineConfig`` (the ``host`` target in its own process, the
``simavr`` target); a device process gets that configuration as ``omburo sim-hw`` options
(``sim_hw_args``, which sim-hw's parser turns back into the same EngineConfig, to the
bit: sim_hw/runtime/cli.py ``config_args``). The ``sil`` target reads the robot's fields directly.

Conventions, decided here and nowhere else in host/targets:

- Attitude pairs are ordered as the model orders them (docs/model.md), (X, Y) = (theta1,
  theta2) = (pitch, roll), in ``Scenario``, the command line and sim-hw's options alike;
  the simulated IMU (``ImuModel.angle_bias_rad``) keeps its device's order, MIP's Euler
  angles field 0x82/0x0C (roll, pitch, yaw): ``imu_model`` swaps it once.
- A centre-of-mass offset d from the body's axis shows as an attitude offset atan(d / l)
  (``com_offset_tilt_rad``, host/experiments/scenarios.py).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from omburo.host.targets.scenario import Scenario, com_offset_tilt_rad
from omburo.sim_hw.devices.engine import DeviceFault, EngineConfig, Push
from omburo.sim_hw.devices.sensors import ImuModel
from omburo.sim_hw.devices.wire import ByteFaults
from omburo.sim_hw.plant.dynamics import Incline
from omburo.sim_hw.plant.params import PAPER, PlantParams
from omburo.sim_hw.profile import Profile, apply_profile
from omburo.sim_hw.runtime.cli import config_args

BYTE_FAULT_LINKS = ("dxl_rx", "dxl_tx", "imu_rx", "imu_tx")
"""The byte-fault keys of ``Scenario.byte_faults`` (link and direction, as sim-hw names them)."""


class UnsupportedScenarioError(ValueError):
    """A scenario field that a target cannot honour; names the field and the target."""

    def __init__(self, target: str, field: str, reason: str) -> None:
        self.target = target
        self.field = field
        super().__init__(f"target {target!r} cannot honour scenario field {field!r}: {reason}")


@dataclass(frozen=True)
class SimulatedRobot:
    """The simulated robot of one run, as every target receives it.

    Attributes
    ----------
    seed : int
        Seed of every random choice of the run (sensor noise, byte faults).
    params : PlantParams
        Plant parameters (Table II, or a Monte Carlo draw).
    incline : Incline
        The ground.
    theta0_deg : tuple of 2 float
        (theta1, theta2) at release, at rest (deg, from the ground normal).
    imu_bias_deg : tuple of 2 float
        (pitch, roll) bias of the IMU's attitude (deg).
    com_tilt_rad : tuple of 2 float
        (pitch, roll) of the centre-of-mass line from the IMU's axis, atan(d / l) (rad).
    imu_euler_noise_rad, imu_gyro_noise_rad_s : float or None
        1-sigma white noise on each reported Euler angle (rad) and angular rate (rad/s);
        None: the target's IMU model as it stands (``ImuModel``'s defaults on the device
        targets, ``SIL_IMU_NOISE`` in software-in-the-loop).
    pushes : tuple of Push
        Forces on the body's centre of mass (N, ground frame).
    device_faults : tuple of DeviceFault
        Faults of the simulated servos and IMU at given times.
    byte_faults : dict of str to ByteFaults
        Byte faults per link and direction (keys from ``BYTE_FAULT_LINKS``).
    byte_fault_specs : tuple of (str, str)
        The same as the scenario wrote them (sim-hw's option text).
    profile : Profile
        The simulated hardware's imperfections (sim_hw/profile.py).
    hold_s : float
        The body held at its initial attitude until then (s; ``Scenario.hold_s``).
    """

    seed: int
    params: PlantParams
    incline: Incline
    theta0_deg: tuple[float, float]
    imu_bias_deg: tuple[float, float]
    com_tilt_rad: tuple[float, float]
    imu_euler_noise_rad: float | None
    imu_gyro_noise_rad_s: float | None
    pushes: tuple[Push, ...]
    device_faults: tuple[DeviceFault, ...]
    byte_faults: dict[str, ByteFaults]
    byte_fault_specs: tuple[tuple[str, str], ...]
    profile: Profile
    hold_s: float

    @property
    def initial_state(self) -> tuple[float, ...]:
        """The plant's state at release: 8 numbers, at rest (rad, rad/s)."""
        t1, t2 = (math.radians(v) for v in self.theta0_deg)
        return (t1, t2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def imu_angle_offset_rad(self) -> tuple[float, float]:
        """(pitch, roll) added to what the IMU reports (rad): its bias and the CoM tilt,
        summed in degrees (the bias's unit, sim-hw's ``--imu-bias-deg``), then turned to
        radians once."""
        b, c = self.imu_bias_deg, self.com_tilt_rad
        return (math.radians(b[0] + math.degrees(c[0])), math.radians(b[1] + math.degrees(c[1])))

    def imu_model(self) -> ImuModel:
        """The device IMU's error model (MIP order: roll, pitch)."""
        pitch, roll = self.imu_angle_offset_rad
        d = ImuModel()
        return dataclasses.replace(
            d,
            angle_bias_rad=(roll, pitch),
            euler_noise_rad=d.euler_noise_rad
            if self.imu_euler_noise_rad is None
            else self.imu_euler_noise_rad,
            gyro_noise_rad_s=d.gyro_noise_rad_s
            if self.imu_gyro_noise_rad_s is None
            else self.imu_gyro_noise_rad_s,
        )


def robot_for(sc: Scenario, seed: int = 0, params: PlantParams = PAPER) -> SimulatedRobot:
    """The simulated robot of a scenario: the one mapping every target uses.

    Parameters
    ----------
    sc : Scenario
        The run (host/experiments/scenarios.py).
    seed : int
        The run's seed.
    params : PlantParams
        Plant parameters.

    Returns
    -------
    SimulatedRobot

    Raises
    ------
    ValueError
        A device fault or byte-fault spec that does not parse (the message names it).
    """
    faults: dict[str, ByteFaults] = {}
    for link, spec in sc.byte_faults:
        if link not in BYTE_FAULT_LINKS:
            raise ValueError(f"byte_faults: link {link!r}: one of {', '.join(BYTE_FAULT_LINKS)}")
        faults[link] = ByteFaults.parse(spec)
    return SimulatedRobot(
        seed=seed,
        params=params,
        incline=sc.incline,
        theta0_deg=(float(sc.theta0_deg[0]), float(sc.theta0_deg[1])),
        imu_bias_deg=(float(sc.imu_bias_deg[0]), float(sc.imu_bias_deg[1])),
        com_tilt_rad=(
            com_offset_tilt_rad(sc.com_offset_m[0], params.l),
            com_offset_tilt_rad(sc.com_offset_m[1], params.l),
        ),
        imu_euler_noise_rad=None if sc.imu_noise_deg is None else math.radians(sc.imu_noise_deg),
        imu_gyro_noise_rad_s=sc.gyro_noise_rad_s,
        pushes=tuple(sc.pushes),
        device_faults=tuple(DeviceFault.parse(f) for f in sc.device_faults),
        byte_faults=faults,
        byte_fault_specs=tuple(sc.byte_faults),
        profile=Profile.named(sc.profile),
        hold_s=float(sc.hold_s),
    )


def engine_config(robot: SimulatedRobot) -> EngineConfig:
    """The simulated devices' configuration (sim_hw.devices.Engine) for a robot."""
    config = EngineConfig(
        seed=robot.seed,
        params=robot.params,
        incline=robot.incline,
        initial_state=robot.initial_state,
        imu=robot.imu_model(),
        pushes=robot.pushes,
        device_faults=robot.device_faults,
        hold_s=robot.hold_s,
        **{f"{link}_faults": bf for link, bf in robot.byte_faults.items()},
    )
    return apply_profile(robot.profile, config)


def sim_hw_args(robot: SimulatedRobot) -> list[str]:
    """The ``omburo sim-hw`` options (sim_hw/runtime/cli.py) of the robot's devices:
    ``engine_config``'s, crossed exactly (``config_args``: sim-hw's parser gives that
    EngineConfig back, to the bit).

    Raises
    ------
    ValueError
        A field the options cannot describe: an explicit IMU noise (the device process takes
        one noise scale; the host target refuses it first, ``HostTarget``).
    """
    return config_args(engine_config(robot), robot.profile.to_spec())


def switch_off_pi(core: Any) -> None:
    """``Scenario.pi_enabled = False`` on a C core (an ``omb_core_t *``, after init, before
    arming): the PI bias compensator's gains (``cfg.pi_kp``, ``cfg.pi_ki``) to zero, for
    both axes, through the core's setter. The sil and host targets call it; the ELF's
    configuration is compiled in."""
    from omburo.host.firmware.core import configure  # the firmware extension, on use only

    configure(core, pi_kp=(0, 0), pi_ki=(0, 0))
