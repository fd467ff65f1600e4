"""Static balance on an incline against eq. (13) (docs/errata.md E3)."""

from __future__ import annotations

import math

import pytest

from omburo.sim_hw.plant.dynamics import Incline, Plant
from omburo.sim_hw.plant.incline import eq13_lean, static_balance
from omburo.sim_hw.plant.params import PAPER


@pytest.mark.parametrize("gamma_deg", [0, 5, 10, 15, 20, 25, 30])
def test_static_balance_agrees_with_eq13(gamma_deg: float) -> None:
    """Eq. (13) is exact for the model's statics (CoM above the contact point): the balance
    is solved to 1e-9 N m on moments of ~1 N m, so the angles agree to ~1e-9 rad."""
    incline = Incline.degrees(gamma_deg)
    balance = static_balance(PAPER, incline)
    lean = eq13_lean(PAPER, incline.gamma)
    assert -balance.pitch_from_vertical == pytest.approx(lean, abs=1e-8)
    assert balance.theta1 == pytest.approx(-(incline.gamma + lean), abs=1e-8)
    assert balance.theta2 == pytest.approx(0.0, abs=1e-12)


def test_balance_holds_in_the_nonlinear_model() -> None:
    """At the balance with the holding torque, the robot stays put (an equilibrium)."""
    incline = Incline.degrees(15)
    balance = static_balance(PAPER, incline)
    plant = Plant(PAPER, incline)
    state = [balance.theta1, balance.theta2, 0, 0, 0, 0, 0, 0]
    qdd = plant.accelerations(state, balance.u)
    assert max(abs(a) for a in qdd) < 1e-8


def test_balance_in_any_direction_of_the_slope() -> None:
    incline = Incline.degrees(15, 90)  # slope falling towards +Y: the robot rolls instead
    balance = static_balance(PAPER, incline)
    assert balance.theta1 == pytest.approx(0.0, abs=1e-9)
    assert balance.theta2 < 0  # leans uphill
    plant = Plant(PAPER, incline)
    qdd = plant.accelerations([balance.theta1, balance.theta2, 0, 0, 0, 0, 0, 0], balance.u)
    assert max(abs(a) for a in qdd) < 1e-8


def test_slopes_the_model_cannot_stand_on_are_refused() -> None:
    with pytest.raises(ValueError, match="friction"):
        Plant(PAPER, Incline.degrees(35))  # tan 35 = 0.70 > mu_s = 0.6
    short = PAPER.with_changes(l=0.05)  # CoM too low to lean far enough
    with pytest.raises(ValueError, match="no balance"):
        eq13_lean(short, math.radians(20))
