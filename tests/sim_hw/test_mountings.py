"""Mountings from the robot file: the IMU's axes in the body (sim_hw/devices/sensors.py
"Mountings", the GX4's output in that frame) and a servo mounted mirrored
(Mx64Servo.direction); what this project's firmware accepts (sim_hw/robot_file.py)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis_budget import examples

from omburo.protocol import dynamixel as dxl
from omburo.protocol import mip
from omburo.sim_hw import robot_file as rb
from omburo.sim_hw.devices import sensors
from omburo.sim_hw.devices.engine import Engine, EngineConfig
from omburo.sim_hw.devices.motor import CW_BIT
from omburo.sim_hw.devices.sensors import MOUNTINGS, ImuModel, ImuReading

ROOT = Path(__file__).resolve().parents[2]


def test_the_24_right_angle_mountings() -> None:
    rots = list(MOUNTINGS.values())
    assert len(MOUNTINGS) == 24
    assert len({r.tobytes() for r in rots}) == 24  # all different
    for name, r in MOUNTINGS.items():
        assert np.array_equal(r @ r.T, np.eye(3)) and round(np.linalg.det(r)) == 1, name
        # the name says where the sensor's z and x point in the body
        _, z, _, x = name.split("-")
        assert tuple(r[:, 2]) == sensors.DIRECTIONS[z] and tuple(r[:, 0]) == sensors.DIRECTIONS[x]
    # the four the robot file named before keep their meaning
    assert np.array_equal(MOUNTINGS["z-down-x-back"], np.rint(sensors.R_BODY_IMU))
    assert np.array_equal(MOUNTINGS["z-down-x-forward"], np.rint(sensors.rot_x(math.pi)))
    assert np.array_equal(MOUNTINGS["z-up-x-forward"], np.eye(3))
    assert np.array_equal(MOUNTINGS["z-up-x-back"], np.rint(sensors.rot_z(math.pi)))
    assert sensors.mounting_turn("z-down-x-back") is None


def truth(state: np.ndarray, accel: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, ...]:
    """What a sensor with axes ``m`` (in the body) reads, computed directly from the body's
    motion (not through remount): R_ned,S, the rate in S, the specific force in S."""
    r_gb = sensors.body_in_ground(state[0], state[1])
    r_ned_s = sensors.R_NED_UP @ r_gb @ m  # flat ground: R_wg = I
    t1, dt1, dt2 = state[0], state[4], state[5]
    w_body = np.array([-dt2 * math.cos(t1), dt1, -dt2 * math.sin(t1)])  # sensors.body_rates
    f = (r_gb @ m).T @ (accel + np.array([0.0, 0.0, 9.81])) / sensors.G0
    return r_ned_s, m.T @ w_body, f


angle = st.floats(-0.6, 0.6)
rate = st.floats(-3.0, 3.0)


@settings(max_examples=examples(60), deadline=None)
@given(
    st.tuples(angle, angle, rate, rate),
    st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5)),
    st.sampled_from(sorted(MOUNTINGS)),
    st.sampled_from(sorted(MOUNTINGS)),
)
def test_the_same_state_through_two_mountings_is_related_by_their_rotation(
    s: tuple[float, float, float, float], a: tuple[float, float, float], m_a: str, m_b: str
) -> None:
    state = np.array([s[0], s[1], 0.0, 0.0, s[2], s[3], 0.0, 0.0])
    accel = np.array(a)
    # the default mounting's reading, as the samplers produce it
    euler0 = sensors.true_euler(state)
    w0, f0 = sensors.body_rates(state), sensors.specific_force_g(state, accel)
    r0 = ImuReading(f0, w0, euler0, euler0, w0)

    def through(name: str) -> ImuReading:
        q = sensors.mounting_turn(name)
        return r0 if q is None else sensors.remount(r0, q)

    ra, rb_ = through(m_a), through(m_b)
    ma, mb = MOUNTINGS[m_a], MOUNTINGS[m_b]
    r_ab = ma.T @ mb  # B's axes in A's
    # vectors: v_B = R_AB^T v_A (exact; the tolerance is float rounding)
    for field in ("accel_g", "gyro_rad_s", "filter_rate_rad_s"):
        np.testing.assert_allclose(getattr(rb_, field), r_ab.T @ getattr(ra, field), atol=1e-12)
    # attitude: R_ned,B = R_ned,A R_AB, compared as matrices (Euler angles are not unique
    # at pitch +-90 degrees, which right-angle mountings reach)
    for field in ("euler_rpy_rad", "filter_euler_rpy_rad"):
        lhs = sensors.euler_matrix(*getattr(rb_, field))
        np.testing.assert_allclose(lhs, sensors.euler_matrix(*getattr(ra, field)) @ r_ab, atol=1e-9)
    # and each is what the sensor in that mounting reads, computed from the motion itself
    for name, r in ((m_a, ra), (m_b, rb_)):
        r_ned_s, w_s, f_s = truth(state, accel, MOUNTINGS[name])
        np.testing.assert_allclose(sensors.euler_matrix(*r.euler_rpy_rad), r_ned_s, atol=1e-9)
        np.testing.assert_allclose(r.gyro_rad_s, w_s, atol=1e-12)
        np.testing.assert_allclose(r.accel_g, f_s, atol=1e-12)


def test_euler_angles_of_a_turned_sensor_are_composed_not_sign_flipped() -> None:
    # tilted about both axes: z-up-x-forward is z-down-x-back turned by pi about z then x;
    # flipping signs of roll and pitch alone gives another attitude
    state = np.array([0.3, 0.2, 0, 0, 0, 0, 0, 0])
    e0 = np.array(sensors.true_euler(state))
    q = sensors.mounting_turn("z-left-x-forward")
    e = np.array(sensors.remount(ImuReading(e0, e0, e0, e0, e0), q).euler_rpy_rad)
    r_true = truth(state, np.zeros(3), MOUNTINGS["z-left-x-forward"])[0]
    np.testing.assert_allclose(sensors.euler_matrix(*e), r_true, atol=1e-12)
    for signs in ((1, 1, 1), (-1, 1, 1), (1, -1, 1), (-1, -1, 1)):
        flipped = sensors.euler_matrix(*(np.array(signs) * e0))
        assert not np.allclose(flipped, r_true, atol=1e-3), signs


def _polled(mounting: str) -> tuple[tuple[float, ...], ...]:
    """Poll IMU data (accel, gyro, Euler) and filter data (Euler, rate) from a tilted,
    turning robot whose IMU sits as ``mounting``; the same seed, the same instant."""
    state = (0.05, -0.04, 0.0, 0.0, 0.4, -0.3, 0.0, 0.0)
    e = Engine(EngineConfig(seed=3, imu=ImuModel.ideal(), initial_state=state,
                            imu_mounting=mounting))  # fmt: skip
    e.feed_imu(mip.set_idle(), start=0.0)
    e.advance_to(0.01)
    e.take_imu()
    out = []
    for poll, n in ((mip.poll_imu_data([0x04, 0x05, 0x0C], True), 3),
                    (mip.poll_filter_data([0x05, 0x0E], True), 2)):  # fmt: skip
        e.feed_imu(poll, start=e.t)
        e.advance_to(e.t + 0.01)
        (pkt,) = mip.StreamDecoder().feed(e.take_imu())
        assert len(pkt.fields) == n
        out += [struct.unpack(">fff", f.data[:12]) for f in pkt.fields]
    return tuple(out)


def test_the_gx4_sends_what_its_mounting_reads() -> None:
    base = _polled("z-down-x-back")
    other = _polled("z-up-x-left")
    q = sensors.mounting_turn("z-up-x-left")
    assert q is not None
    accel, gyro, euler, f_euler, f_rate = (np.array(v) for v in base)
    want = sensors.remount(ImuReading(accel, gyro, euler, f_euler, f_rate), q)
    # float32 on the wire (7 significant digits): 1e-6 of the values' size
    np.testing.assert_allclose(other[0], want.accel_g, atol=2e-6)
    np.testing.assert_allclose(other[1], want.gyro_rad_s, atol=2e-6)
    np.testing.assert_allclose(other[4], want.filter_rate_rad_s, atol=2e-6)
    for i, exp in ((2, want.euler_rpy_rad), (3, want.filter_euler_rpy_rad)):
        np.testing.assert_allclose(
            sensors.euler_matrix(*other[i]), sensors.euler_matrix(*exp), atol=2e-6
        )
    # at rest upright the default reads -1 g on z; z-up reads +1 g there (gravity's sign)
    assert base[0][2] < -0.9 and other[0][2] > 0.9


# -- a servo mounted mirrored


def _servo_engine(directions: tuple[int, int], beta1: float = 0.2) -> Engine:
    # the wheel servo turned by beta1 relative to the body (phi1 = beta1, no tilt)
    state = (0.0, 0.0, beta1, 0.0, 0.0, 0.0, 0.0, 0.0)
    return Engine(EngineConfig(seed=1, initial_state=state, servo_directions=directions))


def _read(e: Engine, address: int, size: int) -> int:
    e.feed_dxl(dxl.read(1, address, size), start=e.t)
    e.advance_to(e.t + 0.002)
    (s,) = dxl.StreamDecoder("status", gap_s=None).feed(e.take_dxl())
    return s.value()  # type: ignore[union-attr]


def test_a_mirrored_servo_reads_the_robots_angle_the_other_way() -> None:
    plain, mirrored = _servo_engine((1, 1)), _servo_engine((-1, 1))
    p, m = _read(plain, 36, 2), _read(mirrored, 36, 2)
    assert p != m and (p + m) % 4096 == 0  # counts(-beta) = 4096 - counts(beta)
    assert p == 2048 + round(0.2 * 4096 / (2 * math.pi))


def test_a_mirrored_servo_turns_the_robot_the_other_way_for_the_same_command() -> None:
    runs = {}
    for d in (1, -1):
        e = _servo_engine((d, 1), beta1=0.0)
        for pkt in (dxl.write(1, 24, b"\x01"), dxl.write(1, 70, b"\x01"),
                    dxl.write(1, 71, (200).to_bytes(2, "little"))):  # fmt: skip
            e.feed_dxl(pkt, start=e.t)
            e.advance_to(e.t + 0.002)
        e.take_dxl()
        e.advance_to(0.05)
        speed = _read(e, 38, 2)
        load = _read(e, 40, 2)
        runs[d] = (float(e.tau[0]), float(e.beta()[1][0]), speed, load)
    (tau_p, w_p, sp_p, ld_p), (tau_m, w_m, sp_m, ld_m) = runs[1], runs[-1]
    # CCW Goal Torque: +beta on the plain servo, -beta on the mirrored one, the same size
    # (the laws are odd: the same numbers up to rounding of the registers)
    assert tau_p > 0 and tau_m == pytest.approx(-tau_p, rel=1e-9)
    assert w_p > 0 and w_m == pytest.approx(-w_p, rel=1e-9)
    # each servo reports its own CCW: both read CCW speed and CCW load
    assert not sp_p & CW_BIT and not sp_m & CW_BIT and sp_p == sp_m
    assert not ld_p & CW_BIT and not ld_m & CW_BIT


def test_a_mirrored_servo_in_joint_mode_goes_to_its_goal_the_other_way() -> None:
    e = _servo_engine((-1, 1), beta1=0.0)
    start = _read(e, 36, 2)
    for pkt in (dxl.write(1, 24, b"\x01"), dxl.write(1, 30, (start + 200).to_bytes(2, "little"))):
        e.feed_dxl(pkt, start=e.t)
        e.advance_to(e.t + 0.002)
    e.take_dxl()
    e.advance_to(e.t + 0.3)
    # the servo reached its goal (its own counts, within the PD stand-in's error against the
    # body) and the robot saw its beta go negative
    assert abs(_read(e, 36, 2) - (start + 200)) < 25
    assert e.beta()[0][0] < -0.2


# -- the robot file


def _robot(tmp_path: Path, **changes: str) -> Path:
    text = (ROOT / "robots" / "omburo.toml").read_text()
    for old, new in changes.items():
        assert old in text
        text = text.replace(old, new, 1)
    p = tmp_path / "robot.toml"
    p.write_text(text)
    return p


def test_robot_file_mountings_reach_the_devices(tmp_path: Path) -> None:
    path = _robot(
        tmp_path,
        **{'"z-down-x-back"': '"z-up-x-right"', "directions = [1, 1]": "directions = [-1, 1]"},
    )
    robot = rb.load_robot(path)
    cfg = rb.power_on(robot, EngineConfig())
    assert cfg.servo_directions == (-1, 1) and cfg.imu_mounting == "z-up-x-right"
    e = Engine(cfg)
    assert [s.direction for s in e.servos] == [-1, 1]
    assert robot.imu.r_body_imu.tolist() == MOUNTINGS["z-up-x-right"].tolist()


def test_this_projects_firmware_takes_only_its_own_mounting(tmp_path: Path) -> None:
    own = rb.load_robot(ROOT / "robots" / "omburo.toml")
    rb.check_for_this_firmware(own, (1, 1))  # fine
    turned = rb.load_robot(_robot(tmp_path, **{'"z-down-x-back"': '"z-up-x-forward"'}))
    with pytest.raises(rb.RobotFileError, match=r"^imu\.mounting: .*this project's firmware"):
        rb.check_for_this_firmware(turned)
    with pytest.raises(rb.RobotFileError, match=r"^imu\.mounting"):
        rb.render_wiring_header(turned)  # make firmware ROBOT=... stops here
    with pytest.raises(rb.RobotFileError, match=r"^servos\.directions: .*motor\.dir"):
        rb.check_for_this_firmware(own, (-1, 1))  # built mirrored, file says plain


def test_omburo_run_refuses_its_firmware_on_another_mounting_in_one_line(tmp_path: Path) -> None:
    import subprocess
    import sys

    path = _robot(tmp_path, **{'"z-down-x-back"': '"z-up-x-forward"'})
    proc = subprocess.run(
        [sys.executable, "-m", "omburo.host.cli", "run", "station-keeping", "--target",
         "simavr", "--robot", str(path), "--duration", "1"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "imu.mounting" in proc.stderr
    assert "Traceback" not in proc.stderr
