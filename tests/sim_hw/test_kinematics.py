"""Eq. (1), (2), Table I and the motor/phi maps (virtual work)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from omburo.sim_hw.plant import kinematics as kin
from omburo.sim_hw.plant.dynamics import Plant
from omburo.sim_hw.plant.params import PAPER

finite = st.floats(-100, 100, allow_nan=False)

# Table I: motor-speed conditions -> direction alpha.
TABLE_I = [
    ((1.0, -1.0), (0.0, 0.0)),
    ((1.0, 0.5), (0.0, math.pi / 2)),
    ((0.0, 1.0), (math.pi / 2, math.pi / 2)),
    ((-1.0, 3.0), (math.pi / 2, math.pi)),
    ((-1.0, 1.0), (math.pi, math.pi)),
    ((-1.0, -0.5), (math.pi, 3 * math.pi / 2)),
    ((0.0, -1.0), (3 * math.pi / 2, 3 * math.pi / 2)),
    ((1.0, -3.0), (3 * math.pi / 2, 2 * math.pi)),
]


@pytest.mark.parametrize(("w", "alpha_range"), TABLE_I)
def test_table_i(w, alpha_range) -> None:
    alpha = kin.moving_direction(kin.jacobian(PAPER) @ np.array(w))
    lo, hi = alpha_range
    if lo == hi:
        assert alpha == pytest.approx(lo, abs=1e-12)
    else:
        assert lo < alpha < hi


@given(st.tuples(finite, finite))
def test_j_inverse_round_trip(v) -> None:
    w = kin.motor_speeds_for_velocity(PAPER, np.array(v))
    np.testing.assert_allclose(kin.jacobian(PAPER) @ w, v, atol=1e-9)


@given(st.tuples(finite, finite), st.tuples(finite, finite))
def test_virtual_work(u, beta_dot) -> None:
    """tau . beta_dot = u . phi_dot for every motion: the torque map is power-consistent."""
    tau = kin.motor_torques_from_u(PAPER, np.array(u))
    phi_dot = kin.phi_from_beta(PAPER, np.array(beta_dot))
    assert tau @ np.array(beta_dot) == pytest.approx(np.array(u) @ phi_dot, rel=1e-9, abs=1e-6)
    np.testing.assert_allclose(kin.u_from_motor_torques(PAPER, tau), u, atol=1e-9)
    np.testing.assert_allclose(kin.beta_from_phi(PAPER, phi_dot), beta_dot, atol=1e-9)


def test_eq1_agrees_with_the_dynamic_model_at_upright() -> None:
    """Upright (theta = 0) the wheel's ground speed R dpsi1, r dpsi2 equals eq. (1)'s J w."""
    plant = Plant(PAPER)
    beta = np.array([0.7, -0.2])
    phi = kin.phi_from_beta(PAPER, beta)
    x, y = plant.wheel_xy(np.array([0.0, 0.0, phi[0], phi[1], 0, 0, 0, 0]))
    np.testing.assert_allclose([x, y], kin.position_from_motor_angles(PAPER, beta), atol=1e-15)
