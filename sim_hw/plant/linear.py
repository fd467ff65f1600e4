"""Linearized OmBURo at upright: eq. (4)-(8) and Appendix B.

State x = [theta1, theta2, dtheta1, dtheta2, dphi1, dphi2] (eq. 8), input u = [u1, u2]
(generalized forces at phi1, phi2, N m).

``paper_state_space`` evaluates the closed forms printed in Appendix B. They agree with the
derivation (tests/sim_hw/test_derivation.py): the printed state-space appendix is right even though
the printed G2 has the wrong sign (docs/errata.md, E1), because a6 carries the right one.
"""

from __future__ import annotations

import numpy as np

from .params import PlantParams

STATE_NAMES = ("theta1", "theta2", "dtheta1", "dtheta2", "dphi1", "dphi2")
INPUT_NAMES = ("u1", "u2")


def paper_coefficients(p: PlantParams) -> dict[str, float]:
    """a1..a6, M33, M44 of Appendix B."""
    m = p.m
    return {
        "a1": p.I_by + p.I_wy + p.m_b * p.l**2 + m * p.R**2 + 2 * p.m_b * p.l * p.R,
        "a2": p.I_wy + m * p.R**2 + p.m_b * p.l * p.R,
        "a3": -p.m_b * p.g * p.l,
        "a4": p.I_bx + p.I_rx + p.I_wx + p.m_b * p.l**2 + m * p.R**2 + 2 * p.m_b * p.l * p.R,
        "a5": p.I_rx + m * p.r * p.R + p.m_b * p.l * p.r,
        "a6": -p.m_b * p.g * p.l - m * p.g * (p.R - p.r),
        "M33": p.I_wy + m * p.R**2,
        "M44": p.I_rx + m * p.r**2,
    }


def paper_state_space(p: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """A (6x6) and B (6x2) from the closed forms of Appendix B, as printed."""
    c = paper_coefficients(p)
    a1, a2, a3, a4, a5, a6 = (c[f"a{i}"] for i in range(1, 7))
    M33, M44 = c["M33"], c["M44"]
    mu_g, mu_1, mu_2 = p.mu_g, p.mu_1, p.mu_2
    dx = a2**2 - a1 * M33  # denominator of the X (pitch) entries
    dy = a5**2 - a4 * M44  # denominator of the Y (roll) entries
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 0] = a3 * M33 / dx
    A[2, 2] = mu_g * (M33 - a2) / dx
    A[2, 4] = (mu_g * M33 - (mu_g + mu_1) * a2) / dx
    A[3, 1] = a6 * M44 / dy
    A[3, 3] = mu_g * (M44 - a5) / dy
    A[3, 5] = (mu_g * M44 - (mu_g + mu_2) * a5) / dy
    A[4, 0] = -a2 * a3 / dx
    A[4, 2] = mu_g * (a1 - a2) / dx
    A[4, 4] = (-mu_g * a2 + (mu_g + mu_1) * a1) / dx
    A[5, 1] = -a5 * a6 / dy
    A[5, 3] = mu_g * (a4 - a5) / dy
    A[5, 5] = (-mu_g * a5 + (mu_g + mu_2) * a4) / dy
    B[2, 0] = a2 / dx
    B[3, 1] = a5 / dy
    B[4, 0] = -a1 / dx
    B[5, 1] = -a4 / dy
    return A, B


def linearize(p: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """A (6x6) and B (6x2) at upright on flat ground, from the nonlinear model.

    Exact Jacobians of the generated right-hand side (csrc/plant_generated.c, from the
    symbolic derivation) at q = qd = 0, u = 0: there rhs = 0, so d(qdd) = M(0)^-1 d(rhs).
    phi1 and phi2 themselves do not enter on flat ground (Section III-B), which is why the
    paper's state keeps only their rates; tests check that their columns vanish.
    """
    from .dynamics import Plant  # the C extension; imported here to keep this module light

    plant = Plant(p)
    d_q, d_qd, d_u = plant.rhs_jacobians(np.zeros(8), (0.0, 0.0))
    M0 = plant.mass_matrix(np.zeros(4))
    acc_x = np.linalg.solve(M0, np.hstack([d_q[:, :2], d_qd]))  # columns: x's order
    acc_u = np.linalg.solve(M0, d_u)
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[0, 2] = A[1, 3] = 1.0
    A[2:, :] = acc_x
    B[2:, :] = acc_u
    return A, B
