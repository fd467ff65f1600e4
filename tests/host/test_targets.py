"""One target interface and one mapping from Scenario to the simulated robot (host/targets/).

Every field of ``Scenario`` is, for every target, either honoured (a test below, or the named
test elsewhere, shows its effect) or refused by name before the run. The device targets
(host over ptys, simavr) get the same simulated robot: sim-hw's own parser turns the host
target's options into the EngineConfig the simavr target builds directly.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from omburo.host.experiments.scenarios import (
    Push,
    Scenario,
    disturbance,
    path_triangle,
    station_keeping,
)
from omburo.host.targets import (
    TARGETS,
    SilTarget,
    SimavrTarget,
    UnsupportedScenarioError,
    make_target,
)
from omburo.host.targets.robot import engine_config, robot_for, sim_hw_args
from omburo.sim_hw.plant.dynamics import Incline
from omburo.sim_hw.plant.params import PAPER

FIELDS = {f.name for f in dataclasses.fields(Scenario)}

# (field, target) -> where its effect is shown: "module::test". Fields a target refuses
# are in Target.refuses and are tested below by name.
HONOURED: dict[str, dict[str, str]] = {
    "sil": {
        "name": "tests/host/test_targets.py::test_the_run_carries_its_scenario",
        "duration_s": "tests/host/test_targets.py::test_the_run_carries_its_scenario",
        "theta0_deg": "tests/host/test_targets.py::test_sil_honours_its_fields",
        "imu_bias_deg": "tests/host/test_targets.py::test_a_pitch_bias_is_pitch_everywhere",
        "com_offset_m": "tests/host/test_targets.py::test_sil_honours_its_fields",
        "pi_enabled": "tests/host/test_sil.py::test_without_pi_the_biased_robot_drifts_away",
        "velocity": "tests/host/test_sil.py::test_velocity_step_tracks_and_starts_retrograde",
        "reference_path": "tests/host/test_targets.py::test_the_run_carries_its_scenario",
        "pushes": "tests/host/test_targets.py::test_sil_honours_its_fields",
        "incline": "tests/host/test_targets.py::test_sil_honours_its_fields",
        "imu_noise_deg": "tests/host/test_targets.py::test_sil_honours_its_fields",
        "gyro_noise_rad_s": "tests/host/test_targets.py::test_sil_honours_its_fields",
        "hold_s": "tests/host/test_hold_start.py::test_each_target_holds_the_body",
    },
    "host": {
        "name": "tests/host/test_targets.py::test_the_run_carries_its_scenario",
        "duration_s": "tests/host/test_targets.py::test_the_run_carries_its_scenario",
        "theta0_deg": "tests/host/test_targets.py::test_device_fields_reach_the_devices",
        "imu_bias_deg": "tests/host/test_targets.py::test_a_pitch_bias_is_pitch_everywhere",
        "com_offset_m": "tests/host/test_targets.py::test_device_fields_reach_the_devices",
        "pi_enabled": "tests/host/test_targets.py::test_host_honours_pi_enabled",
        "velocity": "tests/host/test_fil.py::"
        "test_velocity_commands_reach_the_firmware_over_its_telemetry_port",
        "reference_path": "tests/host/test_targets.py::test_the_run_carries_its_scenario",
        "pushes": "tests/host/test_fil.py::test_pushes_recover_within_three_seconds",
        "incline": "tests/host/test_targets.py::test_device_fields_reach_the_devices",
        "device_faults": "tests/host/test_targets.py::test_device_fields_reach_the_devices",
        "byte_faults": "tests/host/test_targets.py::test_device_fields_reach_the_devices",
        "profile": "tests/host/test_targets.py::test_the_profile_reaches_the_devices",
        "hold_s": "tests/host/test_hold_start.py::test_each_target_holds_the_body",
    },
    "simavr": {
        "name": "tests/host/test_avr_run.py::test_simavr_honours_the_device_fields",
        "duration_s": "tests/host/test_avr_run.py::test_simavr_honours_the_device_fields",
        "theta0_deg": "tests/host/test_targets.py::test_device_fields_reach_the_devices",
        "imu_bias_deg": "tests/host/test_avr_run.py::test_simavr_honours_the_device_fields",
        "com_offset_m": "tests/host/test_targets.py::test_device_fields_reach_the_devices",
        "velocity": "tests/host/test_avr_run.py::"
        "test_the_avr_binary_follows_a_velocity_reference_that_changes_every_period",
        "reference_path": "tests/host/test_avr_run.py::"
        "test_the_avr_binary_follows_a_velocity_reference_that_changes_every_period",
        "pushes": "tests/host/test_targets.py::test_device_fields_reach_the_devices",
        "incline": "tests/host/test_targets.py::test_device_fields_reach_the_devices",
        "imu_noise_deg": "tests/host/test_targets.py::test_simavr_takes_the_scenarios_imu_noise",
        "gyro_noise_rad_s": "tests/host/test_targets.py::test_simavr_takes_the_scenarios_imu_noise",
        "device_faults": "tests/host/test_avr_run.py::test_simavr_honours_the_device_fields",
        "byte_faults": "tests/host/test_avr_run.py::test_simavr_honours_the_device_fields",
        "profile": "tests/host/test_targets.py::test_the_profile_reaches_the_devices",
        "hold_s": "tests/host/test_hold_start.py::test_each_target_holds_the_body",
    },
    "board": {
        "name": "tests/host/test_board.py::test_station_keeping_on_the_virtual_board_in_real_time",
        "duration_s": "tests/host/test_board.py::"
        "test_station_keeping_on_the_virtual_board_in_real_time",
        "theta0_deg": "tests/host/test_board.py::test_board_gives_sim_hw_the_scenarios_robot",
        "imu_bias_deg": "tests/host/test_board.py::test_board_gives_sim_hw_the_scenarios_robot",
        "com_offset_m": "tests/host/test_board.py::test_board_gives_sim_hw_the_scenarios_robot",
        "velocity": "tests/host/test_board.py::test_commands_follow_the_scenarios_velocity",
        "reference_path": "tests/host/test_board.py::"
        "test_station_keeping_on_the_virtual_board_in_real_time",
        "pushes": "tests/host/test_board.py::test_board_gives_sim_hw_the_scenarios_robot",
        "incline": "tests/host/test_board.py::test_board_gives_sim_hw_the_scenarios_robot",
        "device_faults": "tests/host/test_board.py::test_board_gives_sim_hw_the_scenarios_robot",
        "byte_faults": "tests/host/test_board.py::test_board_gives_sim_hw_the_scenarios_robot",
        "profile": "tests/host/test_board.py::test_board_gives_sim_hw_the_scenarios_robot",
        "hold_s": "tests/host/test_hold_start.py::test_the_board_and_sim_hw_get_the_hold",
    },
}

# a value other than the default for each field, to ask a target for it
ASKED = {
    "name": "other",
    "duration_s": 1.0,
    "theta0_deg": (1.0, 0.0),
    "imu_bias_deg": (0.5, 0.0),
    "com_offset_m": (0.002, 0.0),
    "pi_enabled": False,
    "velocity": lambda t: (0.1, 0.0),
    "reference_path": lambda t: (0.0, 0.0),
    "pushes": (Push(0.5, 0.1, (1.0, 0.0, 0.0)),),
    "incline": Incline(math.radians(5.0), 0.0),
    "imu_noise_deg": 0.05,
    "gyro_noise_rad_s": 0.01,
    "device_faults": ("servo_mute:1@0.5",),
    "byte_faults": (("dxl_tx", "corrupt=0.01"),),
    "profile": "realistic",
    "hold_s": 0.3,
}


def test_every_field_is_honoured_or_refused_by_every_target() -> None:
    """A new Scenario field must be classified for each target, or this fails: nothing is
    dropped in silence."""
    assert set(ASKED) == FIELDS
    assert set(HONOURED) == set(TARGETS)
    for name, cls in TARGETS.items():
        honoured, refused = set(HONOURED[name]), set(cls.refuses)
        assert honoured | refused == FIELDS, (name, FIELDS - honoured - refused)
        assert not honoured & refused, (name, honoured & refused)


def test_every_named_test_exists() -> None:
    # read from the file, not imported as ``tests.x.y``: that needs the checkout's root on
    # sys.path, which ``python -m pytest`` adds and a plain ``pytest`` does not
    root = Path(__file__).resolve().parents[2]
    for name, fields in HONOURED.items():
        for field, where in fields.items():
            path, test = where.split("::")
            tree = ast.parse((root / path).read_text())
            defined = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
            assert test in defined, (name, field, where)


@pytest.mark.parametrize(
    ("target", "field"), [(n, f) for n, cls in TARGETS.items() for f in cls.refuses]
)
def test_a_refused_field_is_refused_by_name_before_the_run(target: str, field: str) -> None:
    sc = station_keeping().with_(**{field: ASKED[field]})
    with pytest.raises(UnsupportedScenarioError) as err:
        make_target(target).run(sc)  # refused before any process, build or chip starts
    assert err.value.field == field and err.value.target == target
    assert repr(field) in str(err.value) and repr(target) in str(err.value)


def test_refused_fields_at_their_default_are_not_asked_for() -> None:
    for name in TARGETS:
        make_target(name).check(station_keeping())


def test_a_run_checks_its_scenario_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """Target.run is the one check (issue 23: run_fil built a second HostTarget and checked
    again); its runner refuses nothing itself. A runner that checked again, or a Target
    that skipped the check, fails the count."""
    seen: list[str] = []
    check = SilTarget.check

    def counted(self: SilTarget, sc: object, *args: object) -> None:
        seen.append(sc.name)  # type: ignore[attr-defined]
        check(self, sc, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(SilTarget, "check", counted)
    make_target("sil").run(station_keeping().with_(duration_s=0.05))
    assert seen == ["station-keeping"]


def test_registry_and_clocks() -> None:
    assert list(TARGETS) == ["host", "sil", "simavr", "board"]  # the first: omburo run's default
    assert isinstance(make_target("sil"), SilTarget)
    assert make_target("host", "realtime").clock == "realtime"
    assert make_target("simavr").clock == "lockstep"
    with pytest.raises(ValueError, match="--target sil runs on lockstep"):
        make_target("sil", "realtime")
    with pytest.raises(ValueError, match="--target 'bench'"):
        make_target("bench")


def test_cli_refuses_a_clock_the_target_lacks_in_one_line() -> None:
    cmd = [sys.executable, "-m", "omburo.host.cli", "run", "station-keeping", "--target", "sil",
           "--clock", "realtime"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "--target sil" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


# -- one mapping -------------------------------------------------------------------------
def _everything() -> Scenario:
    """A scenario asking for every device-side field at once (not the noise: see below)."""
    return disturbance().with_(
        theta0_deg=(1.5, -0.5),
        incline=Incline(math.radians(10.0), math.radians(30.0)),
        device_faults=("servo_overload:1@2.5", "imu_stop_streaming@3"),
        byte_faults=(("dxl_rx", "corrupt=1e-4"), ("imu_tx", "drop=0.01,delay=0.1")),
    )


def _parsed(args: list[str]):
    from omburo.sim_hw.runtime.cli import add_arguments, config_from_args

    p = argparse.ArgumentParser()
    add_arguments(p)
    return config_from_args(p.parse_args(args))


def test_the_host_and_simavr_targets_simulate_the_same_robot() -> None:
    """sim-hw's parser turns the host target's options into the simavr target's
    EngineConfig, exactly (sim_hw/runtime/cli.py config_args)."""
    robot = robot_for(_everything(), seed=3)
    assert _parsed(sim_hw_args(robot)) == engine_config(robot)


def test_device_fields_reach_the_devices() -> None:
    """Each device-side field changes the devices' configuration as it says, on both
    device targets (the host target's through sim-hw's parser)."""
    base = robot_for(station_keeping())
    for build in (lambda r: _parsed(sim_hw_args(r)), engine_config):
        b = build(base)
        r = build(robot_for(_everything(), seed=3))
        assert r.seed == 3 and b.seed == 0
        assert r.initial_state[:2] == pytest.approx((math.radians(1.5), math.radians(-0.5)))
        assert r.incline.gamma == pytest.approx(math.radians(10.0))
        assert r.incline.beta == pytest.approx(math.radians(30.0))
        assert [p.force_N for p in r.pushes] == [(6.0, 0.0, 0.0), (0.0, -3.0, 0.0)]
        assert [(f.kind, f.servo_id, f.t) for f in r.device_faults] == [
            ("servo_overload", 1, 2.5),
            ("imu_stop_streaming", None, 3.0),
        ]
        assert r.dxl_rx_faults.corrupt == 1e-4 and not r.dxl_tx_faults.active
        assert (r.imu_tx_faults.drop, r.imu_tx_faults.delay) == (0.01, 0.1)
        # a CoM offset along Y alone moves the roll offset (MIP order: roll first) alone
        y = build(robot_for(station_keeping().with_(com_offset_m=(0.004, 0.01))))
        assert y.imu.angle_bias_rad[1] == pytest.approx(b.imu.angle_bias_rad[1], abs=1e-15)
        assert y.imu.angle_bias_rad[0] - b.imu.angle_bias_rad[0] == pytest.approx(
            math.atan2(0.01, base.params.l) - math.atan2(0.003, base.params.l)
        )


def test_a_pitch_bias_is_pitch_everywhere() -> None:
    """A pitch-only IMU bias is a pitch offset for every target: SIL adds it to the pitch it
    reports, the devices' IMU model (roll, pitch in MIP order) to its second angle, through
    sim-hw's options and directly. The runs then show it: what the firmware saw minus the
    true attitude, the median over the last second (noise and the 5 ms filter lag of the
    GX4 model, a fraction of a milli-radian, well under the 35 mrad asked)."""
    sc = station_keeping().with_(imu_bias_deg=(2.0, 0.0), com_offset_m=(0.0, 0.0),
                                 duration_s=2.0)  # fmt: skip
    robot = robot_for(sc)
    assert robot.imu_angle_offset_rad == (math.radians(2.0), 0.0)
    for cfg in (_parsed(sim_hw_args(robot)), engine_config(robot)):
        roll, pitch = cfg.imu.angle_bias_rad
        assert roll == 0.0 and pitch == pytest.approx(math.radians(2.0), abs=1e-15)
    for name in ("sil", "host"):
        run = make_target(name).run(sc)
        last = run.t > run.t[-1] - 1.0
        seen = np.median(run.imu_pitch_roll[last] - run.attitude[last], axis=0)
        assert seen == pytest.approx((math.radians(2.0), 0.0), abs=2e-3), name


def test_simavr_takes_the_scenarios_imu_noise() -> None:
    """simavr's devices take both noise fields as the ImuModel's 1-sigma figures (the same
    meaning as SIL's: white noise on each reported angle and rate)."""
    d = engine_config(robot_for(station_keeping()))
    n = engine_config(robot_for(station_keeping().with_(imu_noise_deg=0.05,
                                                        gyro_noise_rad_s=0.01)))  # fmt: skip
    assert n.imu.euler_noise_rad == pytest.approx(math.radians(0.05))
    assert n.imu.gyro_noise_rad_s == 0.01
    assert (d.imu.euler_noise_rad, d.imu.gyro_noise_rad_s) != (
        n.imu.euler_noise_rad,
        n.imu.gyro_noise_rad_s,
    )
    SimavrTarget().check(station_keeping().with_(imu_noise_deg=0.05))


def test_the_run_carries_its_scenario() -> None:
    """name, duration and the reference path are the run's: one row per control period for
    the duration, the path's metric computed from the scenario the run carries."""
    for name in ("sil", "host"):
        sc = path_triangle().with_(name="short", duration_s=1.0)
        run = make_target(name).run(sc)
        assert run.scenario is sc
        assert len(run.t) == pytest.approx(125, abs=1)
        assert "path_rms_error_m" in run.metrics()


def test_sil_honours_its_fields() -> None:
    """Each field, asked for alone, changes the run (2 s, seed 0)."""
    sc = Scenario("base", 2.0)
    base = make_target("sil").run(sc)
    for field in ("theta0_deg", "com_offset_m", "pushes", "incline", "imu_noise_deg",
                  "gyro_noise_rad_s"):  # fmt: skip
        run = make_target("sil").run(sc.with_(**{field: ASKED[field]}))
        assert not np.array_equal(run.state, base.state), field


def test_host_honours_pi_enabled() -> None:
    """The PI bias compensator switched off in the host build's core: with a biased IMU the
    wheel then goes elsewhere within 3 s (the PI acts from the release)."""
    sc = station_keeping().with_(duration_s=3.0)
    on = make_target("host").run(sc)
    off = make_target("host").run(sc.with_(pi_enabled=False))
    assert np.max(np.abs(on.xy - off.xy)) > 1e-3


finite = st.floats(-1e3, 1e3, allow_nan=False)


@given(finite, finite)
def test_the_pair_forms_of_the_kinematics_are_the_array_forms_bit_for_bit(a, b) -> None:
    """SIL calls sim_hw.plant.kinematics' two-number forms every period (arrays cost it a third
    of its speed); they are the same arithmetic as the array forms, so exactly equal."""
    from omburo.sim_hw.plant import kinematics

    assert kinematics.beta_from_phi_pair(PAPER, a, b) == tuple(
        kinematics.beta_from_phi(PAPER, np.array([a, b]))
    )
    assert kinematics.u_from_motor_torque_pair(PAPER, a, b) == tuple(
        kinematics.u_from_motor_torques(PAPER, np.array([a, b]))
    )


@pytest.mark.parametrize("spec", ["realistic", "realistic,-battery", "ideal,+backlash*0.5"])
def test_the_profile_reaches_the_devices(spec: str) -> None:
    """A scenario's profile gives the same devices on both device targets: through sim-hw's
    --profile option (host) and directly (simavr); ideal gives today's configuration."""
    from omburo.sim_hw.profile import Profile, apply_profile

    robot = robot_for(station_keeping().with_(profile=spec), seed=2)
    direct, via_options = engine_config(robot), _parsed(sim_hw_args(robot))
    assert direct == apply_profile(Profile.named(spec), engine_config(robot_for(
        station_keeping(), seed=2)))  # fmt: skip
    assert via_options == direct
    assert direct != engine_config(robot_for(station_keeping(), seed=2))


@pytest.mark.parametrize("target", ["sil", "host"])
def test_one_bias_typed_three_ways_is_one_run(target: str, tmp_path) -> None:
    """Attitude pairs are (pitch, roll) everywhere (docs/model.md): the same P,R typed on the
    command line (``--imu-bias-deg 1.5,-0.5``), in a scenario file (``imu_bias_deg =
    [1.5, -0.5]``) and given to the API (``Scenario.imu_bias_deg``) logs byte for byte the
    same run, and that run saw a pitch bias of 1.5 deg and a roll bias of -0.5 deg.
    Checked by swapping the pair in the command line's parsing (runner.with_options): the
    command line's and the file's logs then differ from the API's."""
    from omburo.host.cli import main
    from omburo.host.experiments.logs import write_log

    bias = (1.5, -0.5)
    cli, file, api = tmp_path / "cli.csv", tmp_path / "file.csv", tmp_path / "api.csv"
    common = ["run", "custom", "--target", target, "--duration", "2", "--out", str(tmp_path)]
    assert main([*common, "--imu-bias-deg", "1.5,-0.5", "--log", str(cli)]) in (0, 1)
    toml = tmp_path / "bias.toml"
    toml.write_text("imu_bias_deg = [1.5, -0.5]\n")
    assert main([*common, "--scenario", str(toml), "--log", str(file)]) in (0, 1)
    profile = make_target(target).default_profile
    sc = Scenario("custom", 2.0, imu_bias_deg=bias, profile=profile)
    run = make_target(target).run(sc, 0)
    write_log(api, run)
    assert cli.read_bytes() == file.read_bytes() == api.read_bytes()
    # what the firmware saw minus the true attitude, over the last second: the bias (the
    # sensors' noise and the 5 ms filter lag are well under the 0.3 deg asked)
    last = run.t > run.t[-1] - 1.0
    seen = np.degrees(np.median(run.imu_pitch_roll[last] - run.attitude[last], axis=0))
    assert seen == pytest.approx(bias, abs=0.3)


def test_a_wheel_mode_build_has_no_commanded_motor_torques(monkeypatch: pytest.MonkeyPatch) -> None:
    """In torque mode the firmware's u (N m) through the gear are the motors' torques that
    station keeping's torque criterion judges (tau1 = u1 + n u2, tau2 = n u2, n = 4); in a
    wheel-mode build (motor.mode = "wheel") u are speed commands, and reading them as torques
    would judge rad/s against a limit in N m: no torques then (simavr falls back on the ones
    the servos applied). Exact: the same float arithmetic."""
    from omburo.host.targets import result
    from omburo.sim_hw.plant import kinematics

    u = np.array([[0.5, -1.0, 0.25], [0.1, 0.0, -0.2]])
    monkeypatch.setattr(result, "ACTUATION_WHEEL", False)
    tau = result.commanded_motor_torque(PAPER, u)
    assert tau is not None and tau.shape == (3, 2)
    np.testing.assert_array_equal(tau, kinematics.motor_torques_from_u(PAPER, u).T)
    assert tau[0, 0] == pytest.approx(0.5 + PAPER.n * 0.1) and tau[0, 1] == pytest.approx(
        PAPER.n * 0.1
    )
    monkeypatch.setattr(result, "ACTUATION_WHEEL", True)
    assert result.commanded_motor_torque(PAPER, u) is None
