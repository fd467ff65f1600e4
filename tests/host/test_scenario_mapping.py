"""The one mapping from a scenario to the simulated robot (host/targets/robot.py), with known
answers: the release in radians, the IMU's offset as its bias plus the CoM line's atan(d / l),
in MIP's order (roll, pitch) for the device IMU and pitch, roll for sim-hw's options (the order
a user types, docs/model.md), the pushes, the faults and the profile."""

from __future__ import annotations

import math

import pytest

from omburo.host.experiments.scenarios import Push, Scenario
from omburo.host.firmware.core import Core
from omburo.host.targets.robot import engine_config, robot_for, sim_hw_args, switch_off_pi
from omburo.sim_hw.plant.dynamics import Incline
from omburo.sim_hw.plant.params import PAPER

SC = Scenario(
    "mapped",
    4.0,
    theta0_deg=(3.0, -2.0),
    imu_bias_deg=(1.0, -0.5),
    com_offset_m=(0.004, -0.003),
    pushes=(Push(1.0, 0.1, (6.0, -3.0, 0.5)),),
    incline=Incline(math.radians(10.0), math.radians(30.0)),
    device_faults=("servo_overload:1@2",),
    byte_faults=(("dxl_rx", "corrupt=0.001"),),
    profile="realistic",
)


def test_release_and_imu_offsets() -> None:
    robot = robot_for(SC, seed=7)
    assert robot.seed == 7
    assert robot.initial_state == (math.radians(3.0), math.radians(-2.0), 0, 0, 0, 0, 0, 0)
    # the CoM line: atan(d / l) with Table II's l = 0.2511 m, exactly
    assert robot.com_tilt_rad == (math.atan2(0.004, PAPER.l), math.atan2(-0.003, PAPER.l))
    # summed in degrees (the bias's unit, as sim-hw's option is), then turned to radians once:
    # the same float on every link, exactly
    pitch, roll = robot.imu_angle_offset_rad
    assert pitch == math.radians(1.0 + math.degrees(math.atan2(0.004, PAPER.l)))
    assert roll == math.radians(-0.5 + math.degrees(math.atan2(-0.003, PAPER.l)))
    # MIP's order in the device IMU: (roll, pitch)
    assert robot.imu_model().angle_bias_rad == (roll, pitch)


def test_engine_config_carries_every_field() -> None:
    cfg = engine_config(robot_for(SC, seed=7))
    assert cfg.seed == 7 and cfg.incline == SC.incline
    assert cfg.initial_state[:2] == (math.radians(3.0), math.radians(-2.0))
    (push,) = cfg.pushes
    assert (push.t, push.duration_s, tuple(push.force_N)) == (1.0, 0.1, (6.0, -3.0, 0.5))
    (fault,) = cfg.device_faults
    assert (fault.kind, fault.servo_id, fault.t) == ("servo_overload", 1, 2.0)
    assert cfg.dxl_rx_faults.corrupt == 0.001
    assert not cfg.servo.is_ideal()  # the realistic profile applied


def test_sim_hw_options_give_the_same_robot() -> None:
    args = sim_hw_args(robot_for(SC, seed=7))
    opts = dict(a.removeprefix("--").split("=", 1) for a in args)
    assert opts["seed"] == "7"
    pitch, roll = (float(v) for v in opts["imu-bias-deg"].split(","))
    # sim-hw's order: pitch, roll (deg), the CoM's tilt included; each option's text is the
    # float that turns back into the configuration's radians exactly (a few ulps from the sum)
    assert pitch == pytest.approx(1.0 + math.degrees(math.atan2(0.004, PAPER.l)), rel=1e-12)
    assert roll == pytest.approx(-0.5 + math.degrees(math.atan2(-0.003, PAPER.l)), rel=1e-12)
    assert [float(v) for v in opts["theta0-deg"].split(",")] == pytest.approx(
        [3.0, -2.0], rel=1e-12
    )
    assert float(opts["incline-deg"]) == pytest.approx(10.0, rel=1e-12)
    assert float(opts["incline-azimuth-deg"]) == pytest.approx(30.0, rel=1e-12)
    assert [float(v) for v in opts["push"].split(",")] == [1.0, 0.1, 6.0, -3.0, 0.5]
    assert opts["fault"] == "servo_overload:1@2.0"
    assert "corrupt=0.001" in opts["dxl-rx-faults"].split(",")
    assert opts["profile"] != "ideal"
    assert not any(a.startswith("--param") for a in args)  # Table II: no changes
    changed = sim_hw_args(robot_for(SC, params=PAPER.with_changes(l=0.3)))
    assert "--param=l=0.3" in changed


def test_a_bad_byte_fault_link_is_named() -> None:
    with pytest.raises(ValueError, match="byte_faults: link 'nowhere'"):
        robot_for(SC.with_(byte_faults=(("nowhere", "drop=0.1"),)))


def test_every_byte_fault_link_reaches_the_engine_and_sim_hw() -> None:
    links = ("dxl_rx", "dxl_tx", "imu_rx", "imu_tx")
    sc = SC.with_(byte_faults=tuple((k, "drop=0.01") for k in links))
    cfg = engine_config(robot_for(sc))
    assert all(getattr(cfg, f"{k}_faults").drop == 0.01 for k in links)
    args = sim_hw_args(robot_for(sc))
    given = dict(
        a.removeprefix("--").split("=", 1) for a in args if a.endswith("faults") or "-faults=" in a
    )
    assert all("drop=0.01" in given[f"{k.replace('_', '-')}-faults"].split(",") for k in links)


def test_defaults_and_the_records_own_rules() -> None:
    import dataclasses

    from omburo.host.targets.robot import UnsupportedScenarioError

    robot = robot_for(Scenario("plain", 1.0))
    assert robot.seed == 0
    assert "--profile" not in " ".join(sim_hw_args(robot))  # the ideal robot: no option
    with pytest.raises(dataclasses.FrozenInstanceError):
        robot.seed = 3  # type: ignore[misc]
    err = UnsupportedScenarioError("simavr", "pi_enabled", "compiled in")
    assert (err.target, err.field) == ("simavr", "pi_enabled")
    assert str(err) == "target 'simavr' cannot honour scenario field 'pi_enabled': compiled in"
    with pytest.raises(ValueError) as bad:
        robot_for(SC.with_(byte_faults=(("nowhere", "drop=0.1"),)))
    assert str(bad.value) == "byte_faults: link 'nowhere': one of dxl_rx, dxl_tx, imu_rx, imu_tx"


def test_switch_off_pi_zeroes_both_gains_of_both_axes_and_keeps_the_rest() -> None:
    core = Core()
    cfg = core.raw.cfg
    assert any(cfg.pi_kp) and any(
        cfg.pi_ki
    )  # the compiled-in PI is on: there is something to switch off
    gain = [list(row) for row in cfg.gain]
    switch_off_pi(core.raw)
    # exactly zero: a gain of one LSB left on still integrates (the host run cannot tell it
    # from zero over a run's drift, so it is read back here)
    assert (list(cfg.pi_kp), list(cfg.pi_ki)) == ([0, 0], [0, 0]), "the PI is not off"
    assert [list(row) for row in cfg.gain] == gain, "switching off the PI changed the LQR gain"
