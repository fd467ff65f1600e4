"""The robot file (sim_hw/robot_file.py): this project's board, every refusal, another wiring."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from omburo.protocol import dynamixel as dxl
from omburo.sim_hw import robot_file as rb
from omburo.sim_hw.devices import sensors

ROOT = Path(__file__).resolve().parents[2]
OMBURO = ROOT / "robots" / "omburo.toml"

GOOD = """
[board]
servo_usart = 1
servo_direction_pin = "PA0"
imu_usart = 2
telemetry_usart = 0
[servos]
ids = [1, 2]
baud = 1000000
mode = "joint"
return_delay_us = 0
[imu]
baud = 115200
stream_at_startup = false
filter_fields = ["euler_angles", "compensated_angular_rate"]
filter_rate_hz = 125
mounting = "z-down-x-back"
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "robot.toml"
    p.write_text(text)
    return p


def test_this_projects_board_is_the_committed_wiring_header() -> None:
    """robots/omburo.toml is the one source of pins.h's choices: the committed header is
    exactly what it generates, and docs/wiring.md's port table names the same USARTs."""
    robot = rb.load_robot(OMBURO)
    header = (ROOT / "firmware" / "board" / "avr" / "wiring_generated.h").read_text()
    assert header == rb.render_wiring_header(robot), (
        "regenerate: python -m omburo.sim_hw.robot_file robots/omburo.toml "
        "--header firmware/board/avr/wiring_generated.h"
    )
    table = (ROOT / "docs" / "wiring.md").read_text()
    for port, role in (
        ("HAL_PORT_TELEMETRY", "telemetry"),
        ("HAL_PORT_DXL", "dynamixel"),
        ("HAL_PORT_IMU", "imu"),
    ):
        m = re.search(rf"\| `{port}` \| USART(\d) \|", table)
        assert m and int(m.group(1)) == robot.roles()[role], port
    assert f"D22 = {robot.board.servo_direction_pin}" in table


def test_the_named_mounting_is_the_sensor_models() -> None:
    """'z-down-x-back' is how the GX4-25 sits on OmBURo: sim_hw/devices/sensors.py's R_BODY_IMU."""
    assert np.array_equal(rb.MOUNTINGS["z-down-x-back"], sensors.R_BODY_IMU.round())
    for name, r in rb.MOUNTINGS.items():  # every choice a proper rotation
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0), name


def test_a_good_file_reads_back(tmp_path: Path) -> None:
    robot = rb.load_robot(_write(tmp_path, GOOD))
    assert robot.roles() == {"dynamixel": 1, "imu": 2, "telemetry": 0}
    assert robot.board.servo_direction_pin == rb.Pin("A", 0)
    assert robot.servos.baud_register == 1 and robot.servos.baud == 1_000_000
    assert robot.imu.filter_decimation == 4  # 500 Hz / 125 Hz


@pytest.mark.parametrize(
    ("bps", "register"),
    # e-manual MX-64 baud table: value 16 = 115200 (-2.124 %), 34 = 57600 (0.794 %),
    # 103 = 19200, 207 = 9600, 3 = 500000, 250..252 = 2.25M, 2.5M, 3M
    [(115200, 16), (57600, 34), (19200, 103), (9600, 207), (500000, 3), (3_000_000, 252)],
)
def test_servo_baud_in_bps_maps_to_the_register(tmp_path: Path, bps: int, register: int) -> None:
    robot = rb.load_robot(_write(tmp_path, GOOD.replace("baud = 1000000", f"baud = {bps}")))
    assert robot.servos.baud_register == register


# (what is changed, the key the one-line message must name)
BAD = [
    (("[board]", "[board]\nspare_usart = 3"), "board.spare_usart"),
    (("[imu]", "[lqr]\nq = 1\n[imu]"), "[lqr]"),
    (("servo_usart = 1", "servo_usart = 4"), "board.servo_usart"),
    (("imu_usart = 2", "imu_usart = -1"), "board.imu_usart"),
    (("imu_usart = 2", "imu_usart = 1"), "board.imu_usart"),
    (("telemetry_usart = 0", "telemetry_usart = 2"), "board.telemetry_usart"),
    (('"PA0"', '"PI0"'), "board.servo_direction_pin"),
    (('"PA0"', '"PG6"'), "board.servo_direction_pin"),
    (('"PA0"', '"PA8"'), "board.servo_direction_pin"),
    (('"PA0"', '"D22"'), "board.servo_direction_pin"),
    (('"PA0"', '"PD3"'), "board.servo_direction_pin"),  # TXD1: the bus's own pin
    (("servo_usart = 1", 'servo_usart = "1"'), "board.servo_usart"),
    (("baud = 1000000", "baud = 1500000"), "servos.baud"),
    (("baud = 1000000", "baud = 7"), "servos.baud"),
    (("baud = 1000000", "baud = 1000000\nbaud_register = 1"), "servos.baud"),
    (("baud = 1000000", "baud_register = 253"), "servos.baud_register"),
    (("ids = [1, 2]", "ids = [1, 1]"), "servos.ids"),
    (("ids = [1, 2]", "ids = [1, 254]"), "servos.ids"),
    (("ids = [1, 2]", "ids = [1]"), "servos.ids"),
    (('mode = "joint"', 'mode = "multi-turn"'), "servos.mode"),
    (("return_delay_us = 0", "return_delay_us = 3"), "servos.return_delay_us"),
    (("return_delay_us = 0", "return_delay_us = 600"), "servos.return_delay_us"),
    (("[imu]\nbaud = 115200", "[imu]\nbaud = 7"), "imu.baud"),
    (("filter_rate_hz = 125", "filter_rate_hz = 30"), "imu.filter_rate_hz"),
    (("filter_rate_hz = 125", "filter_rate_hz = 1000"), "imu.filter_rate_hz"),
    (('"compensated_angular_rate"]', '"quaternion"]'), "imu.filter_fields"),
    (('mounting = "z-down-x-back"', 'mounting = "sideways"'), "imu.mounting"),
    (('mounting = "z-down-x-back"', ""), "imu.mounting"),
    (("stream_at_startup = false", "stream_at_startup = 1"), "imu.stream_at_startup"),
]


@pytest.mark.parametrize(("change", "key"), BAD, ids=[f"{k}:{c[1][:20]}" for c, k in BAD])
def test_a_bad_file_is_refused_in_one_line_naming_the_key(
    tmp_path: Path, change: tuple[str, str], key: str
) -> None:
    text = GOOD.replace(*change, 1)
    assert text != GOOD
    path = _write(tmp_path, text)
    with pytest.raises(rb.RobotFileError) as err:
        rb.load_robot(path)
    msg = str(err.value)
    assert "\n" not in msg and key in msg and str(path) in msg
    # The command line says the same in one line on stderr, exit 2, no traceback
    proc = subprocess.run(
        [sys.executable, "-m", "omburo.sim_hw.robot_file", str(path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and key in proc.stderr and "Traceback" not in proc.stderr


def test_missing_and_unreadable_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(rb.RobotFileError, match="cannot read"):
        rb.load_robot(tmp_path / "nope.toml")
    with pytest.raises(rb.RobotFileError, match="not TOML"):
        rb.load_robot(_write(tmp_path, "[board\n"))


ALT = ROOT / "tests" / "robots" / "usart3-pc5.toml"  # another wiring
# two test workers build that wiring into one folder: one make at a time (util-linux flock)
(ROOT / "build").mkdir(exist_ok=True)
_LOCKED = ["flock", str(ROOT / "build" / ".robot-make.lock")]


@pytest.mark.skipif(shutil.which("avr-gcc") is None, reason="needs avr-gcc (make setup)")
def test_the_firmware_built_for_another_wiring_uses_it(tmp_path: Path) -> None:
    """`make firmware ROBOT=FILE`: the bus on USART3 with its direction on PC5, the IMU on
    USART1. Booted in simavr for 50 ms, the firmware's first Dynamixel packets (it pings the
    servos at boot) come out of USART3 with PC5 high around them, MIP commands out of USART1,
    and nothing out of the USARTs the default wiring uses for them (2 for the IMU)."""
    from omburo.sim_hw.avr.chip import F_CPU, Mega2560

    path = ALT
    proc = subprocess.run(
        [*_LOCKED, "make", "--no-print-directory", "firmware", f"ROBOT={path}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    elf = ROOT / "build" / "avr-usart3-pc5" / "omburo.elf"
    target = Mega2560(elf)
    target.watch_pin("C", 5)
    target.run_for(F_CPU // 20)
    bus = target.uart_bytes(3)
    assert bus.startswith(bytes(dxl.HEADER)), bus[:8].hex()
    assert target.uart_bytes(1).startswith(b"\x75\x65")  # MIP sync
    assert target.uart_bytes(2) == b""
    assert len(target.pin_changes("C", 5)) >= 2  # driven high for the packet, then released
