"""Kinematics of OmBURo: eq. (1), (2), Table I, and the motor-to-phi maps.

Motor angles beta (relative to the body, as the servos measure them) and the model's
generalized coordinates phi: the wheel motor turns the wheel directly, so phi1 = beta1;
the roller motor drives the rollers through the gear of ratio n and the wheel's own turn
enters too (eq. 1: v_y = n (w1 + w2) r), so phi2 = n (beta1 + beta2). With T = [[1, 0],
[n, n]], phi = T beta. By virtual work (tau . d beta = u . d phi for every d beta) the motor
torques are tau = T^T u: tau1 = u1 + n u2, tau2 = n u2.
"""

from __future__ import annotations

import math

import numpy as np

from .params import PlantParams


def jacobian(p: PlantParams) -> np.ndarray:
    """J of eq. (1): v = J w, w = motor speeds (rad/s), v = [v_x, v_y] (m/s)."""
    return np.array([[p.R, 0.0], [p.n * p.r, p.n * p.r]])


def motor_speeds_for_velocity(p: PlantParams, v: np.ndarray) -> np.ndarray:
    """w = J^-1 v (J is nonsingular: det = R n r > 0)."""
    return np.linalg.solve(jacobian(p), np.asarray(v, dtype=float))


def position_from_motor_angles(p: PlantParams, beta: np.ndarray) -> np.ndarray:
    """Eq. (2): p = J beta (the upright approximation; exact is x = R psi1, y = r psi2)."""
    return jacobian(p) @ np.asarray(beta, dtype=float)


def phi_from_beta(p: PlantParams, beta: np.ndarray) -> np.ndarray:
    b1, b2 = np.asarray(beta, dtype=float)
    return np.array([b1, p.n * (b1 + b2)])


def beta_from_phi(p: PlantParams, phi: np.ndarray) -> np.ndarray:
    f1, f2 = np.asarray(phi, dtype=float)
    return np.array(beta_from_phi_pair(p, f1, f2))


def beta_from_phi_pair(p: PlantParams, phi1: float, phi2: float) -> tuple[float, float]:
    """``beta_from_phi`` on two numbers, without arrays (for loops run every period)."""
    return phi1, phi2 / p.n - phi1


def motor_torques_from_u(p: PlantParams, u: np.ndarray) -> np.ndarray:
    """tau = T^T u (virtual work)."""
    u1, u2 = np.asarray(u, dtype=float)
    return np.array([u1 + p.n * u2, p.n * u2])


def u_from_motor_torques(p: PlantParams, tau: np.ndarray) -> np.ndarray:
    t1, t2 = np.asarray(tau, dtype=float)
    return np.array(u_from_motor_torque_pair(p, t1, t2))


def u_from_motor_torque_pair(p: PlantParams, tau1: float, tau2: float) -> tuple[float, float]:
    """``u_from_motor_torques`` on two numbers, without arrays (for loops run every period)."""
    return tau1 - tau2, tau2 / p.n


def moving_direction(v: np.ndarray) -> float:
    """Direction alpha in [0, 2 pi) of the velocity v (Table I's alpha)."""
    return math.atan2(float(v[1]), float(v[0])) % (2.0 * math.pi)
