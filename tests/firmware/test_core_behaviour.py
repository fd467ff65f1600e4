"""Stateful parts of the core: trapezoid, PI anti-windup, supervisor, encoder unwrap, IMU input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from omburo.host.design import gains as gd
from omburo.host.firmware.core import BOTH_FRESH, ENC_FRESH, IMU_FRESH, Core
from omburo.host.firmware.facts import ACTUATION_MODE
from omburo.host.firmware.loader import ffi, lib
from omburo.host.firmware.reference_law import ReferenceController

pytestmark = pytest.mark.ffi

DESIGN = gd.design(gd.load_inputs(mode=ACTUATION_MODE))  # the build's design
INP = DESIGN.inputs


def still(core: Core, flags: int = BOTH_FRESH, theta: int = 0) -> tuple[int, int, int]:
    return core.step_raw(theta, 0, 0, 0, 0, 0, 0, 0, flags)


def test_trapezoid_ramps_at_the_acceleration_limit() -> None:
    core = Core()
    core.configure(pi_kp=(0, core.raw.cfg.pi_kp[1]), pi_ki=(0, core.raw.cfg.pi_ki[1]))
    core.arm()
    core.set_velocity(0.4, -0.1)
    ref = ReferenceController(DESIGN)
    vx = []
    # the ramp to 0.4 m/s at the mode's acc_max (torque 0.5, wheel 0.25 m/s^2: 100 or 200
    # periods), then 50 periods of flat top
    for _ in range(math.ceil(0.4 / INP.acc_max[0] / INP.dt) + 50):
        still(core)
        ref.trapezoid(np.array([0.4, -0.1]))
        vx.append(core.vel_ref[0])
        # integer ramp of round(a dt) LSB per period vs the float ramp: the step is off by
        # at most half an LSB (2^-13 m/s) per period, so after k periods by k 2^-13 until
        # both reach the target exactly (it is representable within one LSB)
        k = len(vx)
        assert abs(core.vel_ref[0] - ref.vel_ref[0]) <= k * 2**-13 + 2**-12
    acc = np.diff(vx) / INP.dt
    assert np.max(acc) <= INP.acc_max[0] * 1.01  # never faster than the limit (+1 %: LSB)
    assert acc[0] > INP.acc_max[0] * 0.95  # and at the limit while ramping
    assert abs(vx[-1] - 0.4) <= 2**-12  # flat top at the command
    # v is quantized to half an LSB (2^-13 m/s), divided by R or r, then psidot rounded to
    # half its LSB (2^-9 rad/s); the multiplier's 1e-5 relative error is far below both
    assert core.psidot_ref[0] == pytest.approx(0.4 / INP.plant.R, abs=2**-13 / INP.plant.R + 2**-8)
    assert core.psidot_ref[1] == pytest.approx(-0.1 / INP.plant.r, abs=2**-13 / INP.plant.r + 2**-8)


def test_velocity_command_is_clamped() -> None:
    core = Core()
    core.set_velocity(5.0, -5.0)
    assert core.raw.vel_cmd[0] == round(INP.vel_max[0] * 4096)
    assert core.raw.vel_cmd[1] == -round(INP.vel_max[1] * 4096)


def test_pi_anti_windup() -> None:
    core = Core()
    core.arm()
    still(core)  # encoder baseline
    lim = core.raw.cfg.corr_max
    # the robot is held while its encoder 1 says it moved far backwards: the PI saturates
    for k in range(1, 2000):
        pos = (-(k * 3)) % 4096
        core.step_raw(0, 0, 0, 0, pos, (k * 3) % 4096, 0, 0, BOTH_FRESH)
    assert core.raw.theta_corr[0] == lim  # saturated, at the limit, not beyond
    ilim = lim * 2**INP.pi_i_frac
    assert abs(core.raw.pi_iterm[0]) <= ilim
    # the integrator stopped while saturated: when the error goes back to zero the output
    # leaves saturation at once instead of after unwinding a huge integral
    core.raw.pos_err[0] = 0
    still(core)
    assert core.raw.theta_corr[0] < lim
    assert abs(core.raw.theta_corr[0]) <= lim


def test_a_held_body_gets_no_torque_until_it_is_released() -> None:
    """Held 3 deg over with the wheel free (a hand or a stand, controller.c held_body): the
    law spins the wheel up (its advance up 3 counts, 0.58 rad/s, a period, as the realistic
    robot's held wheel does in `omburo run station-keeping --hold-s 0.3`; the speed words
    with it) while the body's rates stay zero; from the second such change on (two in one
    direction) for three periods the torque is zero and the PI restarted each period, until
    a rate of 0.06 rad/s (above the 0.05 release threshold) says the body moves. A still,
    leaning body whose wheel does not run (a slope) keeps its torque."""
    th = round(math.radians(3.0) * 2**13)
    core = Core()
    core.arm()
    words = []
    for k in range(8):
        pos = 2048 + 3 * k * (k + 1) // 2  # advance 3 k counts in period k
        words.append(core.step_raw(th, 0, 0, 0, pos, 2048, 48 * k, 0)[0])
    assert all(w != 0 for w in words[1:4])  # the signature has lasted 0, 1 and 2 periods
    assert words[4:] == [0] * 4 and core.raw.held >= 3
    assert list(core.raw.pos_err) == [0, 0] and list(core.raw.theta_corr) == [0, 0]
    rate = round(0.06 * 2**11)
    assert core.step_raw(th, 0, rate, 0, 2048 + 3 * 36, 2048, 384, 0)[0] != 0  # released
    assert core.raw.held == 0
    # a wheel jumping under a body that turns is not held (0.04 rad/s > 0.03)
    core = Core()
    core.arm()
    for k in range(20):
        pos = 2048 + 3 * k * (k + 1) // 2
        assert core.step_raw(th, 0, round(0.04 * 2**11), 0, pos, 2048, 48 * k, 0)[0] != 0
    # nor a still body over a still wheel (the law's steady torque on a slope)
    core = Core()
    core.arm()
    assert all(core.step_raw(th, 0, 0, 0, 2048, 2048, 0, 0)[0] != 0 for _ in range(200))
    assert core.raw.held == 0


def test_a_jumping_present_speed_over_still_counts_is_not_a_held_body() -> None:
    """A short servo filter (2 ms, docs/model.md "speed_report") makes Present Speed jump by
    0.48 rad/s (40 units) a period while the robot balances and its counts barely move.
    The held check looks at the counts' advance (controller.c advance_dir), so the law
    keeps its torque and its PI: taking those jumps for a held wheel zeroed the position
    error 8 % of the time and let the robot creep 18 cm (`omburo run station-keeping
    --profile realistic,speed_report.speed_filter_s=0.002`). Nor is a wheel dithering across
    a count's edge (advance +1, -1, ...: changes of 2 counts the quantisation makes of a
    nearly still wheel, their directions alternating), nor one whose advance alternates
    3, 0, 3 (a stick-slip)."""
    th = round(math.radians(1.0) * 2**13)
    core = Core()
    core.arm()
    for k in range(200):
        speed = 40 if k % 2 else 1024 + 40  # +-0.48 rad/s, alternating
        pos1 = 2048 + (k % 2)  # motor 1's advance +1, -1, +1, ...: changes of 2 counts
        pos2 = 2048 + 3 * ((k + 1) // 2)  # motor 2's 3, 0, 3, 0, ...: changes of 3
        assert core.step_raw(th, 0, 0, 0, pos1, pos2, speed, speed)[0] != 0
    assert core.raw.held == 0 and list(core.raw.pos_err) != [0, 0]


@pytest.mark.parametrize(("word", "motor"), [(100, 0), (1024 + 100, 0), (3, 0), (1024 + 100, 1)])
def test_coulomb_friction_is_fed_forward_in_the_direction_of_motion(word: int, motor: int) -> None:
    """Torque mode (host/gains.toml motor.friction_ff_Nm, controller.c friction_ff): each
    motor's torque is the law's T^T u plus F clamp(w / w0, -1, 1) from that motor's own
    speed, F the gearbox's Coulomb friction. 100 speed units (1.19 rad/s, beyond w0) give
    the whole F in the direction of motion; 3 units (0.036 rad/s, inside w0) a fraction
    w / w0 of it; the other motor gets none. Tolerance: the commanded torque is read back
    from the goal word, 1 unit = 6.3 mN m (half a unit of rounding), and T^T u is formed
    from u rounded to 2^-10 N m (n = 4: up to 2.5 LSB, 2.4 mN m): 6 mN m, a ninth of F."""
    ff = DESIGN.consts["FRICTION_FF"] / 2**10  # N m
    w0 = DESIGN.consts["FRICTION_W0"] / 2**8  # rad/s
    if ff == 0:
        pytest.skip("motor.friction_ff_Nm is 0 in host/gains.toml (the default: off)")
    units = -(word & 0x3FF) if word & 0x400 else word
    w = units * 0.114 * 2 * math.pi / 60  # rad/s (Present Speed: 0.114 rpm a unit)
    speeds = [0, 0]
    speeds[motor] = word
    core = Core()
    core.arm()
    out = core.step_raw(0, 0, 0, 0, 2048, 2048, speeds[0], speeds[1]) and core.last_output()
    law = (out.u[0] + 4 * out.u[1], 4 * out.u[1])  # T^T u, n = 4
    expect = [0.0, 0.0]
    expect[motor] = ff * max(-1.0, min(1.0, w / w0))
    for i in range(2):
        assert out.tau[i] - law[i] == pytest.approx(expect[i], abs=0.006)


def test_fall_pitch_and_roll_cut_torque() -> None:
    for axis, code in ((0, lib.OMB_FAULT_FALL_PITCH), (1, lib.OMB_FAULT_FALL_ROLL)):
        core = Core()
        core.arm()
        th = [0, 0]
        th[axis] = core.raw.cfg.fall_limit  # at the limit: still balancing
        g = core.step_raw(th[0], th[1], 0, 0, 0, 0, 0, 0)
        assert g[2] == 0 and core.last_output().torque_on
        assert g[0] != 0 or g[1] != 0
        th[axis] = -(core.raw.cfg.fall_limit + 1)  # beyond: fall
        g = core.step_raw(th[0], th[1], 0, 0, 0, 0, 0, 0)
        assert g == (0, 0, code)
        assert not core.last_output().torque_on
        assert core.mode == lib.OMB_MODE_FAULT
        # latched: upright again does not restart by itself
        assert still(core) == (0, 0, code)
        # the defined way back: arm
        core.arm()
        assert core.fault == 0 and core.mode == lib.OMB_MODE_RUNNING
        g = core.step_raw(400, 0, 0, 0, 0, 0, 0, 0)
        assert g[2] == 0 and g[0] != 0


@pytest.mark.parametrize(
    ("fresh", "code", "limit"),
    [(ENC_FRESH, lib.OMB_FAULT_IMU_STALE, "imu"), (IMU_FRESH, lib.OMB_FAULT_ENC_STALE, "enc")],
)
def test_stale_sensor_faults_after_the_limit(fresh: int, code: int, limit: str) -> None:
    core = Core()
    core.arm()
    still(core)
    n = getattr(core.raw.cfg, f"{limit}_stale_limit")
    for _ in range(n):  # an age of up to n periods is accepted
        assert still(core, fresh)[2] == 0
        assert core.last_output().torque_on
    assert still(core, fresh) == (0, 0, code)
    core.arm()
    assert still(core)[2] == 0  # fresh again after arm: running


def test_disarmed_and_reset_give_no_torque() -> None:
    core = Core()
    assert still(core, theta=1000)[:2] == (0, 0)  # init leaves it disarmed
    core.arm()
    assert still(core, theta=1000)[0] != 0
    core.disarm()
    assert still(core, theta=1000)[:2] == (0, 0)
    core.arm()
    core.reset()
    assert core.mode == lib.OMB_MODE_DISARMED and still(core, theta=1000)[:2] == (0, 0)


@given(st.lists(st.integers(-2047, 2047), min_size=1, max_size=60), st.integers(0, 4095))
def test_encoder_unwrap_counts_every_step(steps: list[int], start: int) -> None:
    # steps of less than half a revolution per period are unwrapped exactly, across 0/4095
    core = Core()
    core.arm()
    core.step_raw(0, 0, 0, 0, start, (-start) % 4096, 0, 0)
    pos = start
    for d in steps:
        pos += d
        core.step_raw(0, 0, 0, 0, pos % 4096, (-pos) % 4096, 0, 0, BOTH_FRESH)
    assert core.enc_count == (pos - start, -(pos - start))


def test_motor_direction_is_applied_in_one_place() -> None:
    mirrored, plain = Core(), Core()
    mirrored.configure(motor_dir=(-1, mirrored.raw.cfg.motor_dir[1]))
    for core in (mirrored, plain):
        core.arm()
        core.step_raw(0, 0, 0, 0, 100, 100, 0, 0)
    # servo 1 counts up: on the mirrored mounting that is beta1 going down
    mirrored.step_raw(0, 0, 0, 0, 110, 100, 0, 0)
    assert mirrored.enc_count == (-10, 0)
    mirrored.raw.enc_count[0] = 0
    for core in (mirrored, plain):
        core.raw.pos_err[0] = core.raw.pos_err[1] = 0
    m = mirrored.step_raw(400, 0, 0, 0, 110, 100, 0, 0)
    p = plain.step_raw(400, 0, 0, 0, 100, 100, 0, 0)
    assert p[0] != 0
    assert m[0] == p[0] ^ 0x400  # same torque on beta1, opposite servo direction bit
    assert m[1] == p[1]


@given(st.floats(allow_nan=True, allow_infinity=True, width=32), st.sampled_from([11, 13]))
def test_imu_float_conversion(v: float, frac: int) -> None:
    # The conversion works on the binary32 bits in integers (imu_input.c); v x 2^frac is exact
    # in a Python float (a float32 times a power of two), so the expected value is the
    # exact one, rounded half away from zero: no tolerance.
    out = ffi.new("int16_t *", 1234)
    status = lib.omb_fix16_from_float(v, frac, out)
    if math.isnan(v) or math.isinf(v):
        assert status == lib.OMB_FIX_REJECTED and out[0] == 1234  # untouched
        return
    exact = v * 2**frac
    rounded = int(math.copysign(math.floor(abs(exact) + 0.5), exact))
    if not -32768 <= rounded <= 32767:
        assert status == lib.OMB_FIX_SATURATED
        assert out[0] == (32767 if v > 0 else -32768)
    else:
        assert status == lib.OMB_FIX_OK
        assert out[0] == rounded


@pytest.mark.parametrize(
    ("v", "want"),
    [
        (0.5 / 8192, 1),  # a tie rounds away from zero
        (-0.5 / 8192, -1),
        (0.49999997 / 8192, 0),  # just below the tie (software float rounded it up)
        (-4.0, -32768),  # exactly the most negative Q2.13 value: not saturated
        (32767.5 / 8192, None),  # rounds to 32768: saturated
        (1e-45, 0),  # subnormal
        (-0.0, 0),
    ],
)
def test_imu_float_conversion_edges(v: float, want: int | None) -> None:
    out = ffi.new("int16_t *")
    status = lib.omb_imu_angle_from_float(v, out)
    if want is None:
        assert status == lib.OMB_FIX_SATURATED and out[0] == 32767
    else:
        assert status == lib.OMB_FIX_OK and out[0] == want


def test_imu_rate_format() -> None:
    out = ffi.new("int16_t *")
    assert lib.omb_imu_rate_from_float(1.0, out) == lib.OMB_FIX_OK and out[0] == 2048
    assert lib.omb_imu_rate_from_float(-100.0, out) == lib.OMB_FIX_SATURATED
    assert out[0] == -32768
