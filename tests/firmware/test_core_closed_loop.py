"""The fixed-point core in the loop with the linearized plant (numpy, 125 Hz, ZOH).

Plant: x = [theta1, theta2, dtheta1, dtheta2, dphi1, dphi2] (eq. 8) plus phi1, phi2, from the
design's (A, B), discretized with zero-order hold over the 8 ms period. Sensors as the
firmware gets them: theta in Q2.13, rates in Q4.11, encoder positions as 12-bit counts of
beta (phi1 = beta1, phi2 = n (beta1 + beta2)), present speed in 0.114 rpm sign-magnitude
words. The torque applied is what the goal-torque words command (4.5 mA x 1.404 N m/A per
unit), mapped back to u by u1 = tau1 - tau2, u2 = tau2 / n.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omburo.host.design import gains as gd
from omburo.host.firmware.core import Core, goal_word_to_units, to_fix
from omburo.sim_hw.devices import motor
from omburo.sim_hw.plant.params import MX64

# the torque law's own loop (goal-torque words applied as torques): on the torque build
pytestmark = [pytest.mark.ffi, pytest.mark.torque_law]

DESIGN = gd.design(gd.load_inputs(mode="torque"))
P = DESIGN.inputs.plant
DT = DESIGN.inputs.dt
TAU_UNIT = MX64.torque_per_amp_Nm_per_A * gd.GOAL_UNIT_A
RAD_PER_SPEED_UNIT = motor.SPEED_UNIT_RAD_S  # MX-64 present speed (38): 0.114 rpm


def _plant() -> tuple[np.ndarray, np.ndarray]:
    A = np.zeros((8, 8))
    B = np.zeros((8, 2))
    A[:6, :6], B[:6] = DESIGN.A, DESIGN.B
    A[6, 4] = A[7, 5] = 1.0
    return gd.zoh(A, B, DT)


AD, BD = _plant()


def _speed_word(w: float) -> int:
    units = min(1023, round(abs(w) / RAD_PER_SPEED_UNIT))
    return units | (0x400 if w < 0 and units else 0)


def simulate(
    theta0_deg: float, bias_deg: float, seconds: float, pi: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Returns (history of x, history of the wheel position [x, y] in m)."""
    core = Core()
    if not pi:
        core.configure(pi_kp=(0, 0), pi_ki=(0, 0))
    core.arm()
    s = np.zeros(8)
    s[0] = s[1] = math.radians(theta0_deg)
    bias = math.radians(bias_deg)
    n = P.n
    xs, ps = [], []
    cpr = MX64.encoder_counts_per_rev
    for _ in range(round(seconds / DT)):
        beta1 = s[6]
        beta2 = s[7] / n - s[6]
        w1, w2 = s[4], s[5] / n - s[4]
        g1, g2, fault = core.step_raw(
            to_fix(s[0] + bias, 13),
            to_fix(s[1] + bias, 13),
            to_fix(s[2], 11),
            to_fix(s[3], 11),
            math.floor(beta1 * cpr / (2 * math.pi)) % cpr,
            math.floor(beta2 * cpr / (2 * math.pi)) % cpr,
            _speed_word(w1),
            _speed_word(w2),
        )
        assert fault == 0
        tau1, tau2 = goal_word_to_units(g1) * TAU_UNIT, goal_word_to_units(g2) * TAU_UNIT
        u = np.array([tau1 - tau2, tau2 / n])
        s = AD @ s + BD @ u
        xs.append(s[:6].copy())
        ps.append([P.R * (s[6] + s[0]), P.r * (s[7] + s[1])])
    return np.array(xs), np.array(ps)


def test_released_from_3_degrees_converges() -> None:
    # LQR alone: the slowest LQR mode has |z| = 0.986 per period (tau ~ 0.55 s): after 3 s
    # a 3 degree start is below 0.05 degree, well above what quantization leaves
    # (0.007 degree per angle LSB, 0.088 degree per encoder count)
    xs, _ = simulate(3.0, 0.0, 3.0, pi=False)
    assert np.max(np.abs(xs[-50:, 0:2])) < math.radians(0.05)
    assert np.max(np.abs(xs[-50:, 2:4])) < 0.05  # rad/s
    # with the PI the robot also walks back to where it started, leaning to do so: the PI
    # loop is slower (largest |z| 0.9976 per period, tau ~ 3.3 s): settled after 20 s
    xs, ps = simulate(3.0, 0.0, 20.0, pi=True)
    assert np.max(np.abs(xs[-125:, 0:2])) < math.radians(0.1)
    assert np.max(np.abs(ps[-1])) < 0.005  # m, back at the start
    assert np.max(np.abs(xs[:, 0:2])) < math.radians(3.5)  # no overshoot towards a fall


def test_imu_bias_pi_holds_position_without_pi_drifts() -> None:
    _, with_pi = simulate(0.0, 1.0, 30.0, pi=True)
    _, without = simulate(0.0, 1.0, 30.0, pi=False)
    # with the PI the biased lean is corrected; the position returns near the start (the
    # paper's robot stays in a 4.5 cm circle): within 3 cm in both axes after 30 s
    assert np.max(np.abs(with_pi[-1])) < 0.03
    # without the PI a 1 degree bias is a constant velocity reference: it keeps moving
    assert np.max(np.abs(without[-1])) > 0.3
    assert np.max(np.abs(without[-1])) > 10 * np.max(np.abs(with_pi[-1]))
