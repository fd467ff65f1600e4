"""The harness's fast-forward over busy-wait passes (sim_hw/simavr/harness.c): a firmware
that busy-waits (the paper's sketch: Stream::readBytes polling millis(), Serial.flush polling
TXCn) runs the same, to the cycle, with it as without it, while most of its waiting is
jumped over instead of run instruction by instruction."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest

from omburo.host.experiments.scenarios import station_keeping

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        shutil.which("avr-g++") is None, reason="needs Debian's gcc-avr and arduino-core-avr"
    ),
]

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "paper-controller"


@pytest.fixture(scope="module")
def sketch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from omburo.host.arduino.sketch import build_sketch

    return build_sketch(EXAMPLE, tmp_path_factory.mktemp("ff") / "build").elf


def _cosim(elf: Path, fast_forward: bool, seconds: float, gate: bool = True) -> tuple[str, float]:
    """The sketch against the simulated robot for ``seconds``: a digest of every byte each
    way with its cycle, on all four USARTs, and of the plant's state every 8 ms; and the
    share of the cycles jumped over."""
    from omburo.host.targets.robot import engine_config, robot_for
    from omburo.sim_hw.avr.bridge import AvrDeviceBridge
    from omburo.sim_hw.avr.chip import Mega2560
    from omburo.sim_hw.devices.engine import Engine
    from omburo.sim_hw.robot_file import load_robot, power_on

    board = load_robot(EXAMPLE / "robot.toml")
    roles = board.roles()
    sc = station_keeping().with_(duration_s=seconds, hold_s=0.3)
    eng = Engine(power_on(board, engine_config(robot_for(sc, 0))))
    chip = Mega2560(elf, fast_forward=fast_forward)
    pin = board.board.servo_direction_pin
    direction = (pin.port, pin.bit) if gate else None
    bridge = AvrDeviceBridge(chip, eng, roles["dynamixel"], roles["imu"], direction_pin=direction)
    digest = hashlib.sha256()
    for k in range(1, round(seconds / 0.008) + 1):
        bridge.run_to(k * 0.008)
        digest.update(np.asarray(eng.state, dtype=float).tobytes())
    for u in range(4):
        digest.update(repr((chip.uart_received(u), chip.uart_delivered(u))).encode())
    return digest.hexdigest(), chip.skipped_cycles / chip.cycle


def test_the_sketch_runs_the_same_to_the_cycle_with_and_without_it(sketch: Path) -> None:
    # 1.5 s: the boot (ten position reads, 220 ms of delay), the hold and its release, and
    # ~150 passes of bulk read, poll, law and sync write. Every byte at the same cycle and the
    # plant to the bit; and it did jump (about half the cycles of this stretch are waiting on
    # bytes or on TXC; 0.3 leaves room, and a fast-forward that never fires fails it).
    on, skipped = _cosim(sketch, True, 1.5)
    off, none = _cosim(sketch, False, 1.5)
    assert on == off
    assert none == 0.0 and skipped > 0.3


def test_the_direction_pin_changes_nothing_for_a_sketch_that_switches_it(sketch: Path) -> None:
    # the bus gated by the sketch's DE and /RE (tests/sim_hw/test_avr_direction_pin.py) lets
    # through every byte of a firmware that switches it as it must: the same run to the bit
    assert _cosim(sketch, True, 1.0)[0] == _cosim(sketch, True, 1.0, gate=False)[0]
