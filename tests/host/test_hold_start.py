"""A held start (``Scenario.hold_s``, ``--hold-s``): the body held at its initial attitude
until the release on every target, the metrics from the release on."""

from __future__ import annotations

import argparse
import subprocess
import sys

import numpy as np
import pytest

from omburo.host.experiments.scenarios import Scenario, station_keeping
from omburo.host.targets import make_target
from omburo.host.targets.result import Run
from omburo.host.targets.robot import engine_config, robot_for, sim_hw_args
from omburo.sim_hw.runtime import cli

HOLD_S = 0.4


def _held_then_free(run: Run) -> None:
    held = run.t < HOLD_S - 1e-9
    th = run.state[:, :2]
    # held: theta exactly its initial value (nothing integrates it); released 3 degrees
    # off, it moves within the 0.3 s after (a balancing robot's first correction, or a fall)
    assert held.sum() >= 10 and np.all(th[held] == th[0])
    assert np.max(np.abs(th[~held] - th[0])) > 1e-4


def test_metrics_start_at_the_release() -> None:
    """A Run whose body lies 60 degrees over during the hold (as no held body does, but the
    window is what is tested) did not fall: the metrics see only t >= hold_s."""
    t = np.arange(0.0, 2.0, 0.008)
    att = np.zeros((len(t), 2))
    att[t < 1.0, 0] = np.radians(60.0)
    n = len(t)
    z2 = np.zeros((n, 2))

    def run(hold: float) -> Run:
        sc = Scenario("x", 2.0, hold_s=hold)
        return Run(sc, t, np.zeros((n, 8)), z2, z2, z2, att)

    assert run(0.0).metrics()["fell"]
    released = run(1.0).released()
    assert released.t[0] >= 1.0 and len(released.t) == np.sum(t >= 1.0)
    assert not run(1.0).metrics()["fell"] and run(1.0).metrics()["max_tilt_deg"] == 0.0


@pytest.mark.parametrize("target", ["sil", "host", "simavr"])
def test_each_target_holds_the_body(target: str) -> None:
    sc = station_keeping().with_(duration_s=HOLD_S + 0.3, hold_s=HOLD_S)
    run = make_target(target).run(sc, 0)
    _held_then_free(run)


def test_the_board_and_sim_hw_get_the_hold() -> None:
    """The board target's sim-hw takes the scenario's hold (sim_hw_args, --hold-s)."""
    robot = robot_for(station_keeping().with_(hold_s=HOLD_S), 0)
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    config = cli.config_from_args(parser.parse_args(sim_hw_args(robot)))
    assert config.hold_s == HOLD_S == engine_config(robot).hold_s


def test_a_bad_hold_is_refused_in_one_line() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "omburo.host.cli", "run", "station-keeping", "--target", "sil",
         "--hold-s", "-1"], capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2 and "--hold-s" in out.stderr and "Traceback" not in out.stderr


def test_a_scenario_file_holds_too(tmp_path) -> None:
    from omburo.host.experiments.runner import custom_scenario, load_scenario_file, with_options

    f = tmp_path / "s.toml"
    f.write_text("hold_s = 0.25\n")
    assert custom_scenario(load_scenario_file(f)).hold_s == 0.25
    with pytest.raises(ValueError, match="hold_s: a time >= 0"):
        with_options(station_keeping(), {"hold_s": -1})


def test_our_firmware_held_at_the_start_does_not_fall() -> None:
    """Held 3 deg over for 0.3 s (as compare holds a firmware that boots), this firmware
    gives no torque once it finds the body held (controller.c, held_body) and balances from
    the release. Before, it spun the free wheel to full speed against the hand and was
    thrown 1.5 s after the release. 2 s after the release is past that fall; the 10 deg bound
    is three times the start's lean (a thrown robot passes 25 deg and faults)."""
    sc = station_keeping().with_(duration_s=2.3, hold_s=0.3)
    run = make_target("host").run(sc, 0).released()
    assert not run.metrics()["fell"]
    assert np.degrees(np.max(np.abs(run.state[:, :2]))) < 10.0
