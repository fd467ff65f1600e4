"""Any Mega firmware against the simulated robot: a robot file for the wiring and the devices'
power-on settings, an Arduino sketch in wheel mode with a polled IMU, a baud mismatch."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from omburo.host.experiments.scenarios import station_keeping, velocity_tracking
from omburo.host.targets import make_target
from omburo.host.targets.robot import UnsupportedScenarioError
from omburo.sim_hw.robot_file import DEFAULT_ROBOT, load_robot, parse_robot

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "arduino-wheel-mode"

pytestmark = pytest.mark.skipif(
    shutil.which("avr-g++") is None, reason="needs Debian's gcc-avr and arduino-core-avr"
)


@pytest.fixture(scope="module")
def sketch_elf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from omburo.host.arduino.sketch import build_sketch

    return build_sketch(EXAMPLE, tmp_path_factory.mktemp("sketch")).elf


@pytest.mark.slow
def test_the_wheel_mode_sketch_balances_for_30_s(sketch_elf: Path) -> None:
    """The example (not this project's firmware: wheel mode, polled IMU, Serial3/Serial1 at
    115200, direction on D2) holds the realistic robot up for 30 s from a 3 degree release
    with the paper's IMU bias and CoM offset. Limits: never past 10 degrees (the release is
    3; a balancing robot's transient stays within a few), within 0.5 m of the start (its
    position loop is slow: a few centimetres after the transient, a hand-tuned example)."""
    target = make_target("simavr", elf=sketch_elf, robot=EXAMPLE / "robot.toml")
    run = target.run(station_keeping().with_(profile="realistic"), 0)
    m = run.metrics()
    assert run.t[-1] >= 29.9 and not m["fell"]
    assert m["max_tilt_deg"] < 10.0 and m["final_distance_m"] < 0.5
    assert run.extra["serial_output"]["usart0"].startswith("wheel-mode sketch: balancing")


def test_the_sketch_drives_wheel_mode_and_polls_the_imu(sketch_elf: Path) -> None:
    """In its first second the sketch writes Moving Speed (32) by SYNC WRITE on USART3 and
    polls the filter (0x0C 0x03, ACK suppressed) on USART1, never Goal Torque or a stream."""
    from omburo.host.targets.simavr import run_simavr

    run = run_simavr(
        station_keeping().with_(duration_s=1.0), 0, sketch_elf,
        robot_file=load_robot(EXAMPLE / "robot.toml"),
    )  # fmt: skip
    assert not run.metrics()["fell"]
    assert run.extra["serial_output"] == {"usart0": "wheel-mode sketch: balancing\r\n"}


def test_a_scenario_with_a_velocity_reference_is_refused_without_a_command_port(
    sketch_elf: Path,
) -> None:
    target = make_target("simavr", elf=sketch_elf, robot=EXAMPLE / "robot.toml")
    with pytest.raises(UnsupportedScenarioError, match="telemetry_usart"):
        target.run(velocity_tracking().with_(duration_s=1.0), 0)


ALT = ROOT / "tests" / "robots" / "usart3-pc5.toml"  # another wiring
# two test workers build that wiring into one folder: one make at a time (util-linux flock)
(ROOT / "build").mkdir(exist_ok=True)
_LOCKED = ["flock", str(ROOT / "build" / ".robot-make.lock")]


def test_this_firmware_rebuilt_for_a_second_wiring_balances(tmp_path: Path) -> None:
    """`make firmware ROBOT=FILE` and the same file for the run: this project's firmware on
    USART3 (bus, direction PC5) and USART1 (IMU) holds the robot up and reports running."""
    path = ALT
    subprocess.run([*_LOCKED, "make", "--no-print-directory", "-s", "firmware", f"ROBOT={path}"],
                   cwd=ROOT, check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    target = make_target("simavr", elf=ROOT / "build" / "avr-usart3-pc5" / "omburo.elf", robot=path)
    run = target.run(station_keeping().with_(duration_s=3.0), 0)
    assert not run.metrics()["fell"] and run.firmware.state == "run"
    assert run.firmware.telemetry_frames > 300  # 125 a second


def _robot_with(**changes: dict) -> object:
    import tomllib

    data = tomllib.loads(DEFAULT_ROBOT.read_text())
    for section, values in changes.items():
        data[section].update(values)
    return parse_robot(data)


def test_servos_at_another_baud_never_answer_and_the_firmware_never_arms() -> None:
    """This firmware talks 1 Mbps; the robot file says the servos were left at 57600 (Baud
    Rate 34). What the servos' receivers decode of 1 Mbps frames is garbage that no servo
    answers (a real bus, half duplex: then it is quiet), so the firmware times out on its
    servos and never arms."""
    from omburo.host.targets.simavr import run_simavr

    slow = _robot_with(servos={"baud": 57600})
    assert slow.servos.baud_register == 34 and load_robot(DEFAULT_ROBOT).servos.baud_register == 1
    run = run_simavr(station_keeping().with_(duration_s=1.5), 0, robot_file=slow)
    assert run.firmware.state != "run"
    assert run.extra["usart_bytes_in"]["dynamixel"] == 0


def test_an_imu_streaming_at_another_baud_is_garbage_to_the_chip_not_silence() -> None:
    """The GX4-25's saved settings stream at 57600 from power-on; the firmware listens at
    115200. Each 57600 bit covers two of the chip's: it receives bytes (not silence), and
    they are garbage: no MIP packet in them (the firmware's commands go unanswered, its
    timeouts count) and no filter sample, so it never arms."""
    from omburo.host.targets.simavr import run_simavr

    slow = _robot_with(imu={"baud": 57600, "stream_at_startup": True})
    run = run_simavr(station_keeping().with_(duration_s=1.5), 0, robot_file=slow)
    assert run.extra["usart_bytes_in"]["imu"] > 100
    assert run.firmware.counters["imu_timeouts"] > 0
    assert run.firmware.state != "run"


def test_a_foreign_firmwares_log_holds_what_is_known_and_its_lean_is_the_robots(
    sketch_elf: Path, tmp_path: Path
) -> None:
    """Issue 28: with the sketch imu_pitch_rad was 0 on every row (it sends no telemetry:
    what it saw is unknown), and the incline's lean, taken from it, was the same 1.91 deg
    on every slope. The log now holds the columns docs/logs.md marks for another firmware
    (tests/host/test_first_hour.py reads them), and the lean is the body's true one: on
    20 deg it leans uphill by eq. (13)'s 13 deg within a few degrees (the sketch's own LQR
    and the realistic robot), not by the CoM offset's tilt alone."""
    import csv

    from test_first_hour import documented_columns  # tests/host is on sys.path (pytest)

    from omburo.host.experiments.logs import write_log
    from omburo.host.experiments.scenarios import experiment

    target = make_target("simavr", elf=sketch_elf, robot=EXAMPLE / "robot.toml")
    slope = next(sc for sc in experiment("incline") if sc.name == "incline-20")
    run = target.run(slope.with_(duration_s=8.0))
    with write_log(tmp_path / "s.csv", run).open() as fh:
        header = next(csv.reader(fh))
    assert header == documented_columns("sketch")
    m = run.metrics()
    assert not m["fell"], m
    assert abs(m["lean_deg"] - m["lean_eq13_deg"]) < 4.0, m
