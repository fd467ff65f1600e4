"""The host target's two lockstep links give the same run: the devices in the runner's own
process (``--link inproc``, the default) and the forked sim-hw over ptys (``--link pty``),
both driving sim_hw/runtime/lockstep.py's LockstepCore (host/targets/fil.py)."""

from __future__ import annotations

import numpy as np
import pytest

from omburo.host.experiments.scenarios import station_keeping
from omburo.host.targets import make_target
from omburo.host.targets.fil import run_lockstep
from omburo.host.targets.result import Run
from omburo.host.targets.robot import engine_config, robot_for, sim_hw_args
from omburo.host.targets.scenario import Push, Scenario
from omburo.sim_hw.plant.dynamics import Incline

pytestmark = [pytest.mark.ffi]

ARRAYS = ("t", "state", "xy", "v_cmd", "imu_pitch_roll", "attitude")


def same_run(a: Run, b: Run) -> None:
    """Bit for bit: every array, every extra (the log's columns included), the flags."""
    for name in ARRAYS:
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert (a.faults, a.lifted_off, a.slip_time_s) == (b.faults, b.lifted_off, b.slip_time_s)
    assert a.firmware == b.firmware
    assert a.extra.keys() == b.extra.keys()
    for key, value in a.extra.items():
        if key == "log":
            for col, x in value.items():
                if col.endswith("_name") or col == "telemetry":  # names, the firmware's bytes
                    assert x == b.extra["log"][col], col
                else:
                    assert np.array_equal(x, b.extra["log"][col], equal_nan=True), col
        else:
            assert value == b.extra[key], key


def both(sc: Scenario, seed: int = 0) -> tuple[Run, dict]:
    (a, final_a), (b, final_b) = (run_lockstep(sc, seed, link=k) for k in ("pty", "inproc"))
    same_run(a, b)
    # the devices' own account: plant snapshot, bus and IMU counts, byte faults per link,
    # overruns, output nobody read, when the fall was seen
    assert final_a == final_b
    return a, final_a


# Each case is 1.5-2.5 s of robot time (~0.1 s a run here): long enough for the release,
# a push, a fault and the firmware's answer to it, a fall.
CASES = {
    "realistic": station_keeping().with_(duration_s=2.5, profile="realistic"),
    "ideal, a push": station_keeping().with_(
        duration_s=2.0, profile="ideal", pushes=(Push(0.5, 0.1, (6.0, 0.0, 0.0)),)
    ),
    "device faults": station_keeping().with_(
        duration_s=2.5, device_faults=("servo_overload:1@0.6", "imu_stop_streaming@1.5")
    ),
    "byte faults": station_keeping().with_(
        duration_s=2.0,
        byte_faults=(
            ("imu_tx", "corrupt=0.002"),
            ("dxl_tx", "drop=0.001"),
            ("dxl_rx", "delay=0.002,delay_s=0.0001"),
        ),
    ),
    "a fall": station_keeping().with_(duration_s=2.0, theta0_deg=(25.0, 0.0)),
}


@pytest.mark.parametrize("name", list(CASES))
def test_inproc_and_pty_give_the_same_run(name: str) -> None:
    a, final = both(CASES[name], seed=3)
    if name == "byte faults":
        assert all(any(final["faults"][k].values()) for k in ("imu_tx", "dxl_tx", "dxl_rx"))
    if name == "a fall":
        assert final["fell_at"] is not None
        assert a.metrics()["fell"] and len(a.t) < 250  # the run stops at the fall
    if name == "device faults":
        assert a.firmware.fault is not None  # the firmware saw the servo's alarm


def test_the_velocity_commands_go_the_same_way() -> None:
    """SET_VELOCITY frames on the telemetry port (velocity tracking starts at 2 s)."""
    from omburo.host.experiments.scenarios import velocity_tracking

    a, _ = both(velocity_tracking().with_(duration_s=3.0))
    assert a.v_cmd[-1, 0] > 0


def test_the_pty_links_options_give_the_same_config_back() -> None:
    """The one EngineConfig of a scenario (``engine_config``) crosses into the device process
    as sim-hw options (``sim_hw_args``) and comes back from sim-hw's own parser equal, to
    the bit, for every case here (faults, pushes, profiles, a CoM offset and an IMU bias
    whose degrees are not round radians): config -> argv -> config. Planted bug: formatting
    the bias as ``repr(math.degrees(rad))`` without the exact search fails the CoM case
    (a few ulps off)."""
    from omburo.sim_hw.runtime import cli

    parser = cli._Parser()
    cli.add_arguments(parser)
    extra = station_keeping().with_(com_offset_m=(0.0031, -0.0017), imu_bias_deg=(0.7, -1.3),
                                    incline=Incline.degrees(7.0, 33.0))  # fmt: skip
    for name, sc in [*CASES.items(), ("offsets", extra)]:
        robot = robot_for(sc.with_(device_faults=("servo_mute:2@1",)), 9)
        config = engine_config(robot)
        args = [*sim_hw_args(robot), "--lockstep"]
        assert cli.config_from_args(parser.parse_args(args)) == config, name


def test_cli_link_option_and_its_refusals(tmp_path, capsys) -> None:
    """``omburo run --link pty`` writes the same log bytes as the default (in-process);
    ``--link`` is refused with real time and on another target: one line, exit 2."""
    from omburo.host.cli import main

    base = ["run", "station-keeping", "--duration", "1"]
    logs = []
    for link in ("pty", "inproc"):
        log = tmp_path / f"{link}.csv"
        assert main([*base, "--link", link, "--log", str(log)]) in (0, 1)  # 1 s: no circle yet
        logs.append(log.read_bytes())
    assert logs[0] == logs[1] and len(logs[0].splitlines()) > 100
    capsys.readouterr()
    for bad in (["--link", "inproc", "--clock", "realtime"], ["--link", "pty", "--target", "sil"],
                ["--link", "socket"]):  # fmt: skip
        assert main([*base, *bad]) == 2, bad
        err = capsys.readouterr().err
        assert "--link" in err and "Traceback" not in err
        assert len(err.strip().splitlines()) <= 2, err  # argparse's usage line at most, and one


def test_the_target_names_its_link() -> None:
    assert make_target("host").link == "inproc"
    assert make_target("host", "realtime").link == "pty"
    assert make_target("host", link="pty").link == "pty"
    with pytest.raises(ValueError, match="lockstep only"):
        make_target("host", "realtime", link="inproc")
