"""The servo bus's direction pin (the robot file's ``servo_direction_pin``, the transceiver's
DE and /RE): in simavr the firmware's bytes reach the servos only while it drives the pin
high, the servos' bytes reach the chip only while it is low (sim_hw/avr/bridge.py, the
harness's omb_avr_uart_direction_pin). A sketch that forgets either edge gets no answer
(never driving: the servos hear nothing; never releasing: no status arrives whole, only
what starts while its last byte may still be leaving); the one that switches it, as the
authors' firmware does, gets every one."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from omburo.host.experiments.scenarios import station_keeping
from omburo.protocol import dynamixel as dxl

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        shutil.which("avr-g++") is None, reason="needs Debian's gcc-avr and arduino-core-avr"
    ),
]

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "paper-controller"
DRIVE, RELEASE = "digitalWrite(DIR_PIN, HIGH);", "digitalWrite(DIR_PIN, LOW);"


def _run(tmp: Path, forget: str | None) -> tuple[int, int, int]:
    """The sketch (without the line ``forget``) for 0.5 s against the servos: bytes it
    wrote to the bus, bytes the servos received, whole status packets that reached the
    chip."""
    from omburo.host.arduino.sketch import build_sketch
    from omburo.host.targets.robot import engine_config, robot_for
    from omburo.sim_hw.avr.bridge import AvrDeviceBridge
    from omburo.sim_hw.avr.chip import Mega2560
    from omburo.sim_hw.devices.engine import Engine
    from omburo.sim_hw.robot_file import load_robot, power_on

    src = tmp / "paper-controller"
    shutil.copytree(EXAMPLE, src)
    ino = src / "paper-controller.ino"
    if forget is not None:
        text = ino.read_text()
        assert forget in text
        ino.write_text(text.replace(forget, ""))
    elf = build_sketch(src, tmp / "build").elf
    board = load_robot(EXAMPLE / "robot.toml")
    roles = board.roles()
    pin = board.board.servo_direction_pin
    sc = station_keeping().with_(hold_s=1.0)
    eng = Engine(power_on(board, engine_config(robot_for(sc, 0))))
    chip = Mega2560(elf)
    bus = roles["dynamixel"]
    received = []
    link = eng.dxl_link
    plain = link.receive

    def counted(data: bytes, start: float) -> None:
        received.append(len(data))
        plain(data, start=start)

    link.receive = counted  # type: ignore[method-assign]
    AvrDeviceBridge(chip, eng, bus, roles["imu"], direction_pin=(pin.port, pin.bit)).run_to(0.5)
    framer = dxl.Framer()
    statuses = sum(framer.feed(0.0, b) is not None for _, b in chip.uart_delivered(bus))
    return chip.uart_count(bus), sum(received), statuses


def test_the_sketch_that_switches_the_pin_gets_every_answer(tmp_path: Path) -> None:
    # the boot's ten position reads (8-byte statuses), then bulk reads (two 8-byte statuses)
    sent, heard, answers = _run(tmp_path, None)
    assert sent > 100 and heard == sent and answers >= 10 + 2 * 8


@pytest.mark.parametrize("forget", [DRIVE, RELEASE])
def test_a_sketch_that_forgets_the_pin_gets_no_answer(tmp_path: Path, forget: str) -> None:
    # never driven: the servos hear nothing; never released: their answers never arrive
    sent, heard, answers = _run(tmp_path, forget)
    assert sent > 0 and answers == 0
    assert heard == (0 if forget == DRIVE else sent)
