"""Balancing on an inclined plane: the model's static balance against eq. (13).

Eq. (13), m_b l sin(theta1) = (m_b + m_w) R sin(gamma), puts the robot's centre of mass
above the contact point. Its theta1 is the pitch from the gravity vertical (what the IMU
reads), leaning uphill. The model's theta1 is measured from the ground's normal, which on a
slope along X is tilted by gamma downhill, so model theta1 = -(gamma + theta1_eq13) for a
slope falling towards +X (docs/model.md, docs/errata.md E3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .dynamics import Incline, Plant
from .params import PlantParams


def eq13_lean(p: PlantParams, gamma: float) -> float:
    """|theta1| from eq. (13) (rad), the lean from the gravity vertical."""
    ratio = p.m * p.R * math.sin(gamma) / (p.m_b * p.l)
    if ratio > 1.0:
        raise ValueError(
            f"incline gamma: {math.degrees(gamma):.1f} degrees has no balance: eq. (13) needs "
            f"sin(theta1) = {ratio:.3f} > 1"
        )
    return math.asin(ratio)


@dataclass(frozen=True)
class StaticBalance:
    theta1: float  # model pitch, from the ground normal (rad)
    theta2: float  # model roll (rad)
    pitch_from_vertical: float  # what an IMU would read (rad)
    u: tuple[float, float]  # generalized forces that hold the wheel still (N m)


def static_balance(p: PlantParams, incline: Incline, friction_coefficient: float = 0.6):
    """Equilibrium of the nonlinear model at rest (qd = qdd = 0) on the incline.

    The theta rows of eq. (3) carry no input, so they fix the body angles; the phi rows then
    give the torques that hold the wheel and rollers still.
    """
    plant = Plant(p, incline, friction_coefficient=friction_coefficient)

    def theta_rows(theta: np.ndarray) -> np.ndarray:
        return plant.rhs([theta[0], theta[1], 0, 0, 0, 0, 0, 0], (0.0, 0.0))[:2]

    # imported here: scipy.optimize is most of a second of CPU, which every omburo command
    # (they all import this module) paid at its start
    from scipy.optimize import fsolve

    guess = -(incline.gamma + eq13_lean(p, incline.gamma))
    theta, _, _, msg = fsolve(
        theta_rows,
        [guess * math.cos(incline.beta), guess * math.sin(incline.beta)],
        full_output=True,
        xtol=1e-12,
    )
    # The theta rows are moments of about a newton metre; 1e-9 N m is a solved balance.
    if not np.all(np.abs(theta_rows(theta)) < 1e-9):
        raise ValueError(f"incline: no static balance found ({msg})")
    rest = [theta[0], theta[1], 0, 0, 0, 0, 0, 0]
    # rhs = W - G at rest; the holding torques make the phi rows zero: u = G_phi.
    g_phi = -plant.rhs(rest, (0.0, 0.0))[2:]
    # Pitch from the gravity vertical: the body's axis against "up" = -gravity.
    up = np.array(
        [
            -math.sin(incline.gamma) * math.cos(incline.beta),
            -math.sin(incline.gamma) * math.sin(incline.beta),
            math.cos(incline.gamma),
        ]
    )
    pitch = theta[0] - math.atan2(up[0], up[2])
    return StaticBalance(float(theta[0]), float(theta[1]), float(pitch), tuple(g_phi))
