"""The paper's controller (examples/paper-controller: the authors' law, gains, filters,
wheel mode, polled IMU with their short poll, 125 Hz busy-wait) on the realistic robot:
it balances station keeping, recovers both pushes of the disturbance experiment and goes
round its own triangle, as the authors' firmware did on the real robot (Section V).

The robot is held upright until the sketch has booted (0.26 s: ten position reads and
220 ms of delay; ``hold_s``, docs/fil.md): released at t = 0 it is 5 and 6 degrees over
and falling when its first command goes out.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from omburo.host.experiments.scenarios import PAPER, disturbance, station_keeping
from omburo.host.targets import make_target

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "paper-controller"
ROBOT = EXAMPLE / "robot.toml"
HOLD_S = 0.3  # the sketch's boot (0.26 s) and a little more

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        shutil.which("avr-g++") is None, reason="needs Debian's gcc-avr and arduino-core-avr"
    ),
]


def _build(tmp: Path, path_experiment: str) -> Path:
    """The sketch with ``experiment.h`` set to ``path_experiment``, built in ``tmp``."""
    from omburo.host.arduino.sketch import build_sketch

    src = tmp / "paper-controller"
    shutil.copytree(EXAMPLE, src)
    (src / "experiment.h").write_text(f"#define PATH_EXPERIMENT {path_experiment}\n")
    return build_sketch(src, tmp / "build").elf


@pytest.fixture(scope="module")
def elf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _build(tmp_path_factory.mktemp("paper"), "PATH_NONE")


def _target(image: Path):
    return make_target("simavr", elf=image, robot=ROBOT)


def test_it_keeps_station_within_the_papers_circle(elf: Path) -> None:
    """20 s (the circle is taken over the last 10 s, after 10 s to settle): within the
    paper's 4.5 cm (Fig. 5: the authors' robot with this controller; measured 1.8 cm
    over 30 s, docs/fidelity.md)."""
    sc = station_keeping().with_(duration_s=20.0, profile="realistic", hold_s=HOLD_S)
    m = _target(elf).run(sc, 0).metrics()
    assert not m["fell"] and m["circle_diameter_m"] < PAPER["circle_diameter_m"]


def test_it_recovers_both_pushes_within_three_seconds(elf: Path) -> None:
    """The disturbance experiment's pushes (6 N in +X at 8 s, 3 N in -Y at 17 s), each
    recovered within the paper's 3 s (Section V-B; measured 1.7 s and 2.9 s)."""
    sc = disturbance().with_(profile="realistic", hold_s=HOLD_S)
    m = _target(elf).run(sc, 0).metrics()
    rec = m["recovery_times_s"]
    assert not m["fell"] and all(r is not None and r <= PAPER["recovery_time_s"] for r in rec)


def test_it_goes_round_its_own_triangle(tmp_path: Path) -> None:
    """The sketch's own triangle (legs of 15 s at 5 cm/s from 6 s, 2 s stops): it stays up
    and each leg moves the wheel along the leg's reference. Legs' references (m/s, the
    sketch's (vref1, vref2)): (0, -0.05), (0.04, 0.025), (-0.04, 0.025) for 15 s each, i.e.
    0.75 m, 0.71 m, 0.71 m; each leg must cover at least half of that in the reference's
    direction (a slow PI on the velocity: the real robot's legs were "slow and steady"),
    and the triangle closes to within 0.3 m of its first corner's start."""
    image = _build(tmp_path, "PATH_TRIANGLE")
    sc = station_keeping().with_(duration_s=58.0, profile="realistic", hold_s=HOLD_S)
    run = _target(image).run(sc, 0)
    assert not run.metrics()["fell"]
    at = {t: run.xy[int(np.searchsorted(run.t, t))] for t in (6.0, 21.0, 23.0, 38.0, 40.0, 55.0)}
    legs = [(6.0, 21.0), (23.0, 38.0), (40.0, 55.0)]
    directions = [_LEG_XY[0], _LEG_XY[1], _LEG_XY[2]]
    for (a, b), d in zip(legs, directions, strict=True):
        moved = at[b] - at[a]
        along = float(np.dot(moved, d / np.linalg.norm(d)))
        assert along > 0.5 * 15.0 * float(np.linalg.norm(d)), (a, b, moved)
    assert float(np.linalg.norm(run.xy[-1] - at[6.0])) < 0.3


# The legs' references in the ground frame (m/s): the sketch's vref1 drives axis 1 (the
# wheel, theta1: rolling along ground X), vref2 axis 2 (the rollers, theta2: along Y)
_LEG_XY = [np.array(v) for v in ((0.0, -0.05), (0.04, 0.025), (-0.04, 0.025))]


def test_released_at_once_it_falls_as_an_unpowered_robot_until_its_first_command(
    elf: Path,
) -> None:
    """Why the hold: released at t = 0, the sketch spends its boot (ten position reads and
    ~220 ms of delay) writing no goal, so until its first Moving Speed write the robot falls
    exactly as one whose servos get no bytes at all (the same plant from the same 3 degrees;
    0.05 deg: the two runs differ only in the status replies' bus traffic, none of which moves
    a motor). Measured: about 7.5 deg from the vertical by then, from 4.2 (docs/fil.md)."""
    import math

    from omburo.host.targets.robot import engine_config, robot_for
    from omburo.protocol.dynamixel import Instruction
    from omburo.sim_hw.avr.bridge import AvrDeviceBridge
    from omburo.sim_hw.avr.chip import Mega2560
    from omburo.sim_hw.devices.engine import Engine
    from omburo.sim_hw.devices.sensors import true_euler
    from omburo.sim_hw.robot_file import load_robot, power_on

    board = load_robot(ROBOT)
    roles = board.roles()
    sc = station_keeping().with_(profile="realistic", hold_s=0.0)
    pin = board.board.servo_direction_pin

    def engine() -> Engine:
        return Engine(power_on(board, engine_config(robot_for(sc, 0))))

    eng, chip = engine(), Mega2560(elf)
    bridge = AvrDeviceBridge(
        chip, eng, roles["dynamixel"], roles["imu"], direction_pin=(pin.port, pin.bit)
    )
    bus = roles["dynamixel"]
    while bytes([0xFE, 10, Instruction.SYNC_WRITE]) not in chip.uart_bytes(bus):
        bridge.run_to(bridge.t + 0.002)
        assert bridge.t < 1.0, "no goal written within 1 s"
    unpowered = engine()
    unpowered.advance_to(eng.t)

    def tilt(e: Engine) -> float:
        roll, pitch, _ = true_euler(e.state, sc.incline)
        return math.degrees(math.hypot(roll, pitch))

    assert 0.2 < eng.t < 0.35  # the boot
    assert tilt(eng) == pytest.approx(tilt(unpowered), abs=0.05)
    assert tilt(eng) > 6.0  # well past the 4.2 deg it was released at
