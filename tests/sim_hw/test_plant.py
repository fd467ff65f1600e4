"""The numeric plant (generated C through cffi): dynamics, integrator, linearization, contact."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from omburo.sim_hw.plant.derivation import INCLINE_NAMES, PARAM_NAMES, derive
from omburo.sim_hw.plant.dynamics import Incline, Plant, initial_state
from omburo.sim_hw.plant.linear import linearize, paper_state_space
from omburo.sim_hw.plant.params import PAPER, PlantParams

FRICTIONLESS = PAPER.with_changes(mu_g=0.0, mu_1=0.0, mu_2=0.0)


@pytest.mark.slow
def test_c_plant_matches_the_symbolic_derivation() -> None:
    """M and rhs from the generated C equal the sympy expressions at random points.

    Both evaluate the same expressions in double precision, in a different order; entries are
    O(1) with a few dozen operations, so agreement to 1e-10 relative is what rounding allows
    while any transcription error (a sign, a factor) shows up at O(1).
    """
    dv = derive()
    s = dv.s
    args = [*s.q, *s.qd, *s.u, *s.f_body, *(s.p[n] for n in (*PARAM_NAMES, *INCLINE_NAMES))]
    M_f = sp.lambdify(args, dv.M.tolist(), "math")
    rhs_f = sp.lambdify(args, list(dv.rhs), "math")
    rng = np.random.default_rng(1)
    for _ in range(20):
        params = PAPER.with_changes(
            **{n: getattr(PAPER, n) * rng.uniform(0.5, 1.5) for n in PARAM_NAMES}
        )
        incline = Incline(rng.uniform(0, 0.5), rng.uniform(-math.pi, math.pi))
        plant = Plant(params, incline, friction_coefficient=1.0)
        state = rng.uniform(-1.5, 1.5, 8)
        u = rng.uniform(-2, 2, 2)
        f = rng.uniform(-5, 5, 3)
        values = [*state, *u, *f, *(getattr(params, n) for n in PARAM_NAMES)]
        values += [incline.gamma, incline.beta]
        want_M = np.array(M_f(*values), dtype=float)
        want_rhs = np.array(rhs_f(*values), dtype=float).ravel()
        np.testing.assert_allclose(plant.mass_matrix(state[:4]), want_M, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(plant.rhs(state, u, f), want_rhs, rtol=1e-10, atol=1e-12)


def test_energy_is_conserved_without_friction_and_inputs() -> None:
    """RK4 at 1 kHz over 5 s of large, fast motion (the body falls through and spins).

    RK4's global error is O(dt^4): here ~1e-9 relative is measured. 1e-6 leaves room for
    other machines' libm while a wrong term in C or G (not a conservative system any more)
    changes the energy by O(1).
    """
    plant = Plant(FRICTIONLESS)
    state = initial_state(0.3, -0.2, 0.5, 0.2)
    e0 = plant.energy(state)
    for _ in range(500):
        plant.advance(state, (0.0, 0.0), 0.01)
    assert abs(state[0]) > 1.0  # it really moved far from the start
    assert abs(plant.energy(state) - e0) < 1e-6 * abs(e0)


def test_friction_only_dissipates() -> None:
    plant = Plant(PAPER)
    state = initial_state(0.3, -0.2, 0.5, 0.2)
    energies = [plant.energy(state)]
    for _ in range(300):
        plant.advance(state, (0.0, 0.0), 0.01)
        energies.append(plant.energy(state))
    # Energy can only go down with passive friction (dE/dt = -2D <= 0); 1e-9 J of slack is
    # the integrator's error per 10 ms step measured above.
    assert np.all(np.diff(energies) <= 1e-9)
    assert energies[-1] < energies[0] - 0.1


def test_linearize_is_the_jacobian_of_the_nonlinear_model() -> None:
    """Central differences of the full nonlinear accelerations around upright.

    Step 1e-6: truncation error ~h^2 * f''' ~ 1e-10 and rounding ~eps/h ~ 1e-10 relative to
    entries of O(1..1e4), so 1e-6 relative agreement is a safe bound.
    """
    A, B = linearize(PAPER)
    plant = Plant(PAPER)
    h = 1e-6
    full = [0, 1, 4, 5, 6, 7]  # x in the 8-element plant state: theta, dtheta, dphi

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        state = np.zeros(8)
        state[full] = x
        qdd = plant.accelerations(state, u)
        return np.array([x[2], x[3], *qdd])

    A_num = np.zeros((6, 6))
    B_num = np.zeros((6, 2))
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        A_num[:, j] = (f(e, np.zeros(2)) - f(-e, np.zeros(2))) / (2 * h)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        B_num[:, j] = (f(np.zeros(6), e) - f(np.zeros(6), -e)) / (2 * h)
    np.testing.assert_allclose(A, A_num, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(B, B_num, rtol=1e-6, atol=1e-6)


def test_linearize_equals_the_appendix_closed_forms() -> None:
    A, B = linearize(PAPER)
    A_p, B_p = paper_state_space(PAPER)
    np.testing.assert_allclose(A, A_p, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(B, B_p, rtol=1e-12, atol=1e-12)


def test_linear_dynamics_decouple_into_x_and_y() -> None:
    """Eq. (4)-(7): X (theta1, phi1, u1) and Y (theta2, phi2, u2) do not couple at upright."""
    A, B = linearize(PAPER)
    x_idx, y_idx = [0, 2, 4], [1, 3, 5]
    assert np.all(A[np.ix_(x_idx, y_idx)] == 0) and np.all(A[np.ix_(y_idx, x_idx)] == 0)
    assert np.all(B[x_idx, 1] == 0) and np.all(B[y_idx, 0] == 0)


def test_open_loop_is_unstable_in_both_axes() -> None:
    A, _ = linearize(PAPER)
    for idx in ([0, 2, 4], [1, 3, 5]):
        eig = np.linalg.eigvals(A[np.ix_(idx, idx)])
        assert max(eig.real) > 1.0  # a falling pendulum: time constant well under a second
    # and the nonlinear model falls from 2 degrees in under a second
    plant = Plant(PAPER)
    _, states = plant.simulate(initial_state(math.radians(2), math.radians(2)), 1.0, 0.01)
    assert np.all(np.abs(states[-1, :2]) > math.radians(30))


def test_wheel_position_follows_appendix_a() -> None:
    plant = Plant(PAPER)
    state = np.array([0.1, -0.05, 2.0, -3.0, 0, 0, 0, 0])
    x, y = plant.wheel_xy(state)
    roller = plant.positions(state[:4])["roller"]
    assert (x, y) == pytest.approx((roller[0], roller[1]), abs=1e-15)
    assert x == pytest.approx(PAPER.R * (0.1 + 2.0))
    assert y == pytest.approx(PAPER.r * (-0.05 - 3.0))


def test_contact_force_at_rest_is_the_weight() -> None:
    plant = Plant(PAPER)
    force = plant.contact_force(np.zeros(8), (0.0, 0.0))
    np.testing.assert_allclose(force, [0.0, 0.0, PAPER.m * PAPER.g], atol=1e-12)


def test_lift_off_and_slip_are_flagged_not_hidden() -> None:
    plant = Plant(PAPER)
    weight = PAPER.m * PAPER.g
    state = np.zeros(8)
    report = plant.advance(state, (0.0, 0.0), 0.01, f_body=(0.0, 0.0, 2.0 * weight))
    assert report.lifted_off and report.min_normal_force_N < 0
    state = np.zeros(8)
    report = plant.advance(state, (0.0, 0.0), 0.01, f_body=(0.0, 0.0, 0.0))
    assert not report.lifted_off and not report.slipped
    # A hard torque on the wheel accelerates the robot faster than mu_s = 0.6 allows.
    state = np.zeros(8)
    report = plant.advance(state, (5.0, 0.0), 0.01)
    assert report.slipped and report.max_friction_ratio > 0.6


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"incline": Incline.degrees(40)}, "incline gamma"),
        ({"friction_coefficient": -1.0}, "friction_coefficient"),
        ({"internal_rate_hz": 100.0}, "internal_rate_hz"),
    ],
)
def test_bad_plant_options_are_refused_by_name(kwargs, field) -> None:
    with pytest.raises(ValueError, match=field):
        Plant(PAPER, **kwargs)


def test_bad_incline_values_are_refused() -> None:
    with pytest.raises(ValueError, match="gamma"):
        Incline(float("nan"))
    with pytest.raises(ValueError, match="gamma"):
        Incline(-0.1)


@pytest.mark.parametrize("name", ["m_b", "m_w", "I_bx", "I_rx", "l", "R", "g"])
def test_non_positive_parameters_are_refused_by_name(name: str) -> None:
    with pytest.raises(ValueError, match=name):
        PAPER.with_changes(**{name: 0.0})
    with pytest.raises(ValueError, match=name):
        PAPER.with_changes(**{name: float("nan")})


def test_parameter_table_in_si_units() -> None:
    """Table II: g m^2 -> kg m^2 (x 1e-3), N cm/(rad/s) -> N m s/rad (x 1e-2)."""
    assert PAPER.I_bx == pytest.approx(38.909e-3)
    assert PAPER.mu_g == pytest.approx(0.09)
    assert PAPER.mu_1 == pytest.approx(0.005)
    assert PAPER.m == pytest.approx(1.85)
    with pytest.raises(ValueError, match="unknown plant parameter"):
        PAPER.with_changes(mass=1.0)
    with pytest.raises(ValueError, match="r"):
        PlantParams(r=0.2)  # a roller bigger than the wheel
