"""Every robot-file key means the same on every path (docs/robot-file.md, "Paths").

The simulated devices come up from the robot file through one mapping,
``sim_hw.robot_file.power_on``: simavr (``omburo run --target simavr --robot``) calls it on its
own engine; sim-hw (``omburo sim-hw --robot``), which the virtual board's and a real
board's runs talk to (``--target board`` passes the file on, ``board_sim_hw_args``), calls
it on the engine its options describe. The board's keys say which USART is which, read by
simavr and the virtual board alike (``Robot.roles``).
"""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

import pytest

from omburo.host.experiments.scenarios import station_keeping
from omburo.host.targets.board import board_sim_hw_args
from omburo.host.targets.robot import engine_config, robot_for
from omburo.sim_hw.devices.engine import Engine
from omburo.sim_hw.robot_file import DEFAULT_ROBOT, load_robot, power_on
from omburo.sim_hw.runtime import cli

# (key, a value other than robots/omburo.toml's)
CHANGES = [
    ("servos", "mode", '"wheel"'),
    ("servos", "ids", "[3, 4]"),
    ("servos", "baud", "115200"),
    ("servos", "return_delay_us", "100"),
    ("servos", "directions", "[-1, 1]"),
    ("imu", "baud", "57600"),
    ("imu", "stream_at_startup", "true"),
    ("imu", "filter_fields", '["euler_angles", "compensated_angular_rate"]'),
    ("imu", "filter_rate_hz", "250"),
    ("imu", "mounting", '"z-up-x-left"'),
]


def _file_with(tmp_path: Path, section: str, key: str, value: str) -> Path:
    """robots/omburo.toml with one key set to ``value`` (TOML text)."""
    data = tomllib.loads(DEFAULT_ROBOT.read_text())
    data[section][key] = tomllib.loads(f"v = {value}")["v"]
    text = "".join(
        f"[{name}]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in table.items())
        for name, table in data.items()
    )  # JSON's strings, lists, numbers and true/false are TOML's too
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def _devices(engine: Engine) -> tuple:
    """What the devices are at power-on: the servos' register images and directions, the
    GX4's settings, baud and mounting."""
    servos = tuple((bytes(s.image), s.direction) for s in engine.servos)
    imu = engine.imu
    return servos, imu.current, imu.startup, imu.config.mounting, imu.link.baud


@pytest.mark.parametrize(("section", "key", "value"), CHANGES, ids=[c[1] for c in CHANGES])
def test_sim_hw_and_simavr_bring_up_the_same_devices(
    tmp_path: Path, section: str, key: str, value: str
) -> None:
    path = _file_with(tmp_path, section, key, value)
    robot = load_robot(path)
    sc = station_keeping()
    # simavr's engine (host/targets/simavr.py run_simavr)
    simavr = Engine(power_on(robot, engine_config(robot_for(sc, 0))))
    # sim-hw's, with the options a board run gives it (host/targets/board.py)
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args(board_sim_hw_args(sc, 0, "/dev/null", "/dev/null", "log", str(path)))
    args.dxl_port = args.imu_port = args.state_log = None  # the devices only, no ports
    sim_hw = Engine(cli.config_from_args(args))
    assert _devices(sim_hw) == _devices(simavr)
    # and the key did change something (the file is not this project's board)
    assert _devices(simavr) != _devices(Engine(engine_config(robot_for(sc, 0))))


def test_sim_hw_takes_wheel_mode_at_power_on(tmp_path: Path) -> None:
    """The case that was refused: both Angle Limits (6, 8) are 0 at power-on."""
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    path = _file_with(tmp_path, "servos", "mode", '"wheel"')
    eng = Engine(cli.config_from_args(parser.parse_args([f"--robot={path}"])))
    for s in eng.servos:
        assert s.get("cw_angle_limit") == 0 and s.get("ccw_angle_limit") == 0
