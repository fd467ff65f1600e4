"""The equations of motion of OmBURo, derived again from the paper's Appendix A.

Everything here is symbolic (sympy). It starts from what the paper states as modelling
choices, not from its printed results:

- positions of the roller, wheel and body frames (Appendix A, first display);
- kinetic energies K_r, K_w, K_b with the angular velocities the appendix gives;
- potential energy U = m_w g z_w + m_b g z_b, here generalized to a ground inclined by gamma
  with its downhill direction at azimuth beta from the robot's X axis (Section V-E, eq. 13);
- the dissipation function D;
- the Lagrange equation d/dt dL/dqdot - dL/dq + dD/dqdot = W(u), q = [theta1, theta2,
  phi1, phi2], with psi1 = theta1 + phi1 and psi2 = theta2 + phi2 (Section IV-B: psidot =
  phidot + thetadot) and W = [0, 0, u1, u2] (generalized forces at phi).

From these it computes M(q), C(q, qdot), F(qdot), G(q) of eq. (3), an external force on the
body's centre of mass (pushes), the contact force at the ground (to flag lift-off and
slipping), and the energy. ``paper_printed()`` transcribes what the paper prints, so that the
test suite compares every entry (tests/sim_hw/test_derivation.py) and docs/errata.md can say where
the two differ. ``codegen.py`` writes the C plant from this derivation.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import sympy as sp

# Parameter symbols, named as PlantParams' fields (sim_hw/plant/params.py), plus the incline.
PARAM_NAMES = (
    "R", "r", "l", "m_w", "m_b", "I_wx", "I_wy", "I_wz", "I_bx", "I_by", "I_bz", "I_rx",
    "mu_g", "mu_1", "mu_2", "g",
)  # fmt: skip
INCLINE_NAMES = ("gamma", "beta")  # slope angle, azimuth of the downhill direction (rad)


@dataclass(frozen=True)
class Symbols:
    q: sp.Matrix  # theta1, theta2, phi1, phi2
    qd: sp.Matrix
    qdd: sp.Matrix
    u: sp.Matrix  # u1, u2: generalized forces at phi1, phi2 (N m)
    f_body: sp.Matrix  # external force on the body's centre of mass, ground frame (N)
    p: dict[str, sp.Symbol]  # plant parameters and incline


@cache
def symbols() -> Symbols:
    q = sp.Matrix(sp.symbols("theta1 theta2 phi1 phi2", real=True))
    qd = sp.Matrix(sp.symbols("dtheta1 dtheta2 dphi1 dphi2", real=True))
    qdd = sp.Matrix(sp.symbols("ddtheta1 ddtheta2 ddphi1 ddphi2", real=True))
    u = sp.Matrix(sp.symbols("u1 u2", real=True))
    f_body = sp.Matrix(sp.symbols("f_bx f_by f_bz", real=True))
    p = {name: sp.Symbol(name, positive=True) for name in PARAM_NAMES}
    p.update({name: sp.Symbol(name, real=True) for name in INCLINE_NAMES})
    return Symbols(q, qd, qdd, u, f_body, p)


def _time_derivative(expr: sp.Expr, s: Symbols) -> sp.Expr:
    """d/dt of an expression in q (and qd), by the chain rule."""
    return sum(
        (sp.diff(expr, s.q[i]) * s.qd[i] + sp.diff(expr, s.qd[i]) * s.qdd[i] for i in range(4)),
        sp.Integer(0),
    )


@dataclass(frozen=True)
class Derivation:
    s: Symbols
    positions: dict[str, sp.Matrix]  # "roller", "wheel", "body": ground-frame positions
    K: sp.Expr  # kinetic energy
    U: sp.Expr  # potential energy (inclined gravity)
    D: sp.Expr  # dissipation function
    M: sp.Matrix  # 4x4 inertia matrix
    C: sp.Matrix  # Coriolis and centrifugal terms
    F: sp.Matrix  # viscous friction
    G: sp.Matrix  # gravity (inclined)
    W: sp.Matrix  # control inputs [0, 0, u1, u2]
    Q_push: sp.Matrix  # generalized force of f_body applied at the body's centre of mass
    gravity: sp.Matrix  # gravity vector in the ground frame (m/s^2)

    @property
    def rhs(self) -> sp.Matrix:
        """Right-hand side of M qdd = rhs: W + Q_push - C - F - G."""
        return self.W + self.Q_push - self.C - self.F - self.G

    def contact_force(self) -> sp.Matrix:
        """Force of the ground on the robot (ground frame), as a function of q, qd, qdd.

        Newton for the whole robot: sum of m_i a_i = N + m g + f_body, so the ground's
        force is sum m_i a_i - (m_w + m_b) g - f_body. The rollers' mass is part of m_w and
        moves with the wheel frame (Appendix A).
        """
        s, p = self.s, self.s.p
        total = sp.zeros(3, 1)
        for name, mass in (("wheel", p["m_w"]), ("body", p["m_b"])):
            pos = self.positions[name]
            vel = pos.jacobian(s.q) * s.qd
            acc = sp.Matrix([_time_derivative(vel[k], s) for k in range(3)])
            total += mass * (acc - self.gravity)
        return total - s.f_body


@cache
def derive() -> Derivation:
    s = symbols()
    p = s.p
    th1, th2, ph1, ph2 = s.q
    dth1, dth2, dph1, dph2 = s.qd
    R, r, l = p["R"], p["r"], p["l"]
    psi1, psi2 = th1 + ph1, th2 + ph2  # Section IV-B: psi = phi + theta
    dpsi1, dpsi2 = dth1 + dph1, dth2 + dph2

    # Appendix A: positions of the roller, wheel and body frames.
    roller = sp.Matrix([R * psi1, r * psi2, r])
    wheel = roller + sp.Matrix([0, (R - r) * sp.sin(th2), (R - r) * sp.cos(th2)])
    body = wheel + sp.Matrix(
        [l * sp.sin(th1), l * sp.cos(th1) * sp.sin(th2), l * sp.cos(th1) * sp.cos(th2)]
    )

    def translational(mass: sp.Symbol, pos: sp.Matrix) -> sp.Expr:
        vel = pos.jacobian(s.q) * s.qd
        return sp.Rational(1, 2) * mass * (vel.T * vel)[0, 0]

    # Appendix A: kinetic energies, angular velocities as printed there.
    w_wheel = sp.Matrix([dth2 * sp.cos(psi1), dpsi1, dth2 * sp.sin(psi1)])
    w_body = sp.Matrix([dth2 * sp.cos(th1), dth1, dth2 * sp.sin(th1)])
    I_w = sp.diag(p["I_wx"], p["I_wy"], p["I_wz"])
    I_b = sp.diag(p["I_bx"], p["I_by"], p["I_bz"])
    K_r = sp.Rational(1, 2) * p["I_rx"] * dpsi2**2
    K_w = sp.Rational(1, 2) * (w_wheel.T * I_w * w_wheel)[0, 0] + translational(p["m_w"], wheel)
    K_b = sp.Rational(1, 2) * (w_body.T * I_b * w_body)[0, 0] + translational(p["m_b"], body)
    # The appendix notes I_wx = I_wz (symmetry); with it K_w does not depend on psi1.
    K = sp.expand(K_r + K_w + K_b).subs(p["I_wz"], p["I_wx"])

    # Gravity in the ground frame: magnitude g, tilted by gamma towards azimuth beta.
    # gamma = 0 gives the paper's U = m_w g z_w + m_b g z_b.
    gamma, beta = p["gamma"], p["beta"]
    gravity = p["g"] * sp.Matrix(
        [sp.sin(gamma) * sp.cos(beta), sp.sin(gamma) * sp.sin(beta), -sp.cos(gamma)]
    )
    U = -(p["m_w"] * (gravity.T * wheel)[0, 0] + p["m_b"] * (gravity.T * body)[0, 0])

    # Appendix A: dissipation.
    D = (
        sp.Rational(1, 2) * p["mu_g"] * (dpsi1**2 + dpsi2**2)
        + sp.Rational(1, 2) * p["mu_1"] * dph1**2
        + sp.Rational(1, 2) * p["mu_2"] * dph2**2
    )

    dK_dqd = sp.Matrix([sp.diff(K, v) for v in s.qd])
    M = dK_dqd.jacobian(s.qd).applyfunc(sp.simplify)
    C = (dK_dqd.jacobian(s.q) * s.qd - sp.Matrix([sp.diff(K, v) for v in s.q])).applyfunc(
        lambda e: sp.simplify(sp.expand(e))
    )
    F = sp.Matrix([sp.diff(D, v) for v in s.qd])
    G = sp.Matrix([sp.diff(U, v) for v in s.q]).applyfunc(sp.simplify)
    W = sp.Matrix([0, 0, s.u[0], s.u[1]])
    Q_push = (body.jacobian(s.q).T * s.f_body).applyfunc(sp.simplify)
    return Derivation(
        s=s,
        positions={"roller": roller, "wheel": wheel, "body": body},
        K=K,
        U=U,
        D=D,
        M=M,
        C=C,
        F=F,
        G=G,
        W=W,
        Q_push=Q_push,
        gravity=gravity,
    )


def paper_printed() -> dict[str, sp.Expr]:
    """What the paper prints in Appendix A (M, C, F, G) and Appendix B (a1..a6, A, B).

    Transcribed symbol for symbol, errors included, so that the tests can tell which entries
    agree with the derivation. Ground is flat here (the paper's model).
    """
    s = symbols()
    p = s.p
    th1, th2, _, _ = s.q
    dth1, dth2, dph1, dph2 = s.qd
    R, r, l, g = p["R"], p["r"], p["l"], p["g"]
    m_b, m_w = p["m_b"], p["m_w"]
    I_bx, I_by, I_bz = p["I_bx"], p["I_by"], p["I_bz"]
    I_wx, I_wy, I_rx = p["I_wx"], p["I_wy"], p["I_rx"]
    mu_g, mu_1, mu_2 = p["mu_g"], p["mu_1"], p["mu_2"]
    m = m_b + m_w
    d = R + r * sp.cos(th2) - r
    c1, s1, c2, s2 = sp.cos(th1), sp.sin(th1), sp.cos(th2), sp.sin(th2)
    out: dict[str, sp.Expr] = {
        "M11": I_by + I_wy + m_b * l**2 + m * R**2 + 2 * m_b * l * R * c1,
        "M12": -m_b * l * r * s1 * s2,
        "M13": I_wy + m * R**2 + m_b * l * R * c1,
        "M14": -m_b * l * r * s1 * s2,
        "M22": sp.Rational(1, 2) * (I_bx + I_bz + m_b * l**2)
        + I_rx
        + I_wx
        + m * (2 * r**2 - 2 * r * R + R**2)
        + 2 * m * r * (R - r) * c2
        + sp.Rational(1, 2) * (I_bx - I_bz + m_b * l**2) * sp.cos(2 * th1)
        + 2 * m_b * l * c1 * d,
        "M23": sp.Integer(0),
        "M24": I_rx + m * r**2 + r * (m * (R - r) + m_b * l * c1) * c2,
        "M33": I_wy + m * R**2,
        "M34": sp.Integer(0),
        "M44": I_rx + m * r**2,
        "C1": ((I_bx - I_bz + m_b * l**2) * c1 + m_b * l * (R - r)) * dth2**2 * s1
        - m_b * l * R * dth1**2 * s1,
        "C2": 2 * ((I_bz - I_bx - m_b * l**2) * c1 - m_b * l * d) * dth1 * dth2 * s1
        - (m * (R - r) + m_b * l * c1) * r * dth2**2 * s2
        - m_b * l * r * dth1**2 * c1 * s2,
        "C3": -m_b * l * R * dth1**2 * s1,
        "C4": -m_b * l * r * dth1**2 * c1 * s2
        - 2 * m_b * l * r * dth1 * dth2 * s1 * c2
        - (m * (R - r) + m_b * l * c1) * r * dth2**2 * s2,
        "F1": mu_g * (dth1 + dph1),
        "F2": mu_g * (dth2 + dph2),
        "F3": mu_g * (dth1 + dph1) + mu_1 * dph1,
        "F4": mu_g * (dth2 + dph2) + mu_2 * dph2,
        "G1": -m_b * g * l * s1 * c2,
        "G2": (m * (R - r) + m_b * l * c1) * g * s2,
        "G3": sp.Integer(0),
        "G4": sp.Integer(0),
    }
    # Appendix B.
    a1 = I_by + I_wy + m_b * l**2 + m * R**2 + 2 * m_b * l * R
    a2 = I_wy + m * R**2 + m_b * l * R
    a3 = -m_b * g * l
    a4 = I_bx + I_rx + I_wx + m_b * l**2 + m * R**2 + 2 * m_b * l * R
    a5 = I_rx + m * r * R + m_b * l * r
    a6 = -m_b * g * l - m * g * (R - r)
    M33, M44 = I_wy + m * R**2, I_rx + m * r**2
    dx, dy = a2**2 - a1 * M33, a5**2 - a4 * M44
    out.update({"a1": a1, "a2": a2, "a3": a3, "a4": a4, "a5": a5, "a6": a6})
    out.update(
        {
            "A31": a3 * M33 / dx,
            "A33": mu_g * (M33 - a2) / dx,
            "A35": (mu_g * M33 - (mu_g + mu_1) * a2) / dx,
            "A42": a6 * M44 / dy,
            "A44": mu_g * (M44 - a5) / dy,
            "A46": (mu_g * M44 - (mu_g + mu_2) * a5) / dy,
            "A51": -a2 * a3 / dx,
            "A53": mu_g * (a1 - a2) / dx,
            "A55": (-mu_g * a2 + (mu_g + mu_1) * a1) / dx,
            "A62": -a5 * a6 / dy,
            "A64": mu_g * (a4 - a5) / dy,
            "A66": (-mu_g * a5 + (mu_g + mu_2) * a4) / dy,
            "B31": a2 / dx,
            "B42": a5 / dy,
            "B51": -a1 / dx,
            "B62": -a4 / dy,
        }
    )
    return out


def linearized_state_space(dv: Derivation | None = None) -> tuple[sp.Matrix, sp.Matrix]:
    """Symbolic A (6x6), B (6x2) at upright on flat ground, in the paper's state order.

    x = [theta1, theta2, dtheta1, dtheta2, dphi1, dphi2]. At the equilibrium q = qd = 0,
    u = 0 the right-hand side vanishes, so d(M^-1 rhs) = M(0)^-1 d(rhs).
    """
    dv = dv or derive()
    s = dv.s
    flat = {s.p["gamma"]: 0, s.p["beta"]: 0}
    zero = {v: 0 for v in [*s.q, *s.qd, *s.u, *s.f_body]}
    rhs = dv.rhs.subs(flat)
    M0 = dv.M.subs(flat).subs(zero)
    x = [s.q[0], s.q[1], s.qd[0], s.qd[1], s.qd[2], s.qd[3]]
    J_x = rhs.jacobian(x).subs(zero)
    J_u = rhs.jacobian(s.u).subs(zero)
    M0_inv = M0.inv()
    acc_x = (M0_inv * J_x).applyfunc(sp.simplify)  # rows: ddtheta1, ddtheta2, ddphi1, ddphi2
    acc_u = (M0_inv * J_u).applyfunc(sp.simplify)
    A = sp.zeros(6, 6)
    B = sp.zeros(6, 2)
    A[0, 2] = A[1, 3] = 1
    for row, acc_row in ((2, 0), (3, 1), (4, 2), (5, 3)):
        A[row, :] = acc_x[acc_row, :]
        B[row, :] = acc_u[acc_row, :]
    return A, B


@dataclass(frozen=True)
class SlipDerivation:
    """The robot with its contact point free to slide (sim_hw/plant/omniwheel.py, "wheel_slip").

    Two more coordinates, s = [s_x, s_y]: how far the contact has slid on the ground. The
    roller frame sits at [R psi1 + s_x, r psi2 + s_y, r] (Appendix A's position plus s), so
    that s = 0, sd = 0 is the paper's rolling constraint. Lagrange over q6 = [q, s] gives

        M qdd + Mqs sdd = rhs (unchanged: W + Q_push - C - F - G of eq. 3)
        Mqs^T qdd + Mss sdd = rhs_s + F_t

    where F_t is the ground's tangential force at the contact (x, y): the material point of
    the wheel that touches the ground moves by exactly ds, so F_t does virtual work
    F_t . ds and is the generalized force on s. With sdd = 0 the second row is the force
    the rolling constraint needs (contact_force x, y). The normal force is linear in the
    accelerations: N = normal0 + normal_q . qdd (z does not depend on s).
    """

    s: sp.Matrix  # s_x, s_y (m)
    sd: sp.Matrix  # their rates (m/s)
    Mqs: sp.Matrix  # 4x2 coupling of q and s in the inertia matrix
    Mss: sp.Matrix  # 2x2, (m_w + m_b) I
    rhs_s: sp.Matrix  # 2: Q_push_s - C_s - G_s (no W, no dissipation on s)
    normal0: sp.Expr  # N at qdd = 0
    normal_q: sp.Matrix  # 4: dN/dqdd
    K: sp.Expr  # kinetic energy with s free
    U: sp.Expr  # potential energy with s free


@cache
def derive_slip() -> SlipDerivation:
    dv = derive()
    s, p = dv.s, dv.s.p
    sl = sp.Matrix(sp.symbols("s_x s_y", real=True))
    sld = sp.Matrix(sp.symbols("ds_x ds_y", real=True))
    q6 = sp.Matrix([*s.q, *sl])
    qd6 = sp.Matrix([*s.qd, *sld])
    offset = sp.Matrix([sl[0], sl[1], 0])

    def translational(mass: sp.Symbol, pos: sp.Matrix, q: sp.Matrix, qd: sp.Matrix) -> sp.Expr:
        vel = pos.jacobian(q) * qd
        return sp.Rational(1, 2) * mass * (vel.T * vel)[0, 0]

    # K without the translational parts (the rotational energies do not see s), then the
    # translational parts again with the contact free.
    K = dv.K
    for name, mass in (("wheel", p["m_w"]), ("body", p["m_b"])):
        pos = dv.positions[name]
        K = K - translational(mass, pos, s.q, s.qd) + translational(mass, pos + offset, q6, qd6)
    K = sp.expand(K)
    m = p["m_w"] + p["m_b"]
    U = dv.U - m * (dv.gravity[0] * sl[0] + dv.gravity[1] * sl[1])
    dK = sp.Matrix([sp.diff(K, v) for v in qd6])
    M6 = dK.jacobian(qd6).applyfunc(sp.simplify)
    C6 = (dK.jacobian(q6) * qd6 - sp.Matrix([sp.diff(K, v) for v in q6])).applyfunc(
        lambda e: sp.simplify(sp.expand(e))
    )
    G6 = sp.Matrix([sp.diff(U, v) for v in q6]).applyfunc(sp.simplify)
    body = dv.positions["body"] + offset
    Q6 = (body.jacobian(q6).T * s.f_body).applyfunc(sp.simplify)
    rhs_s = sp.Matrix([Q6[4 + k] - C6[4 + k] - G6[4 + k] for k in range(2)])
    normal = dv.contact_force()[2]
    normal_q = sp.Matrix([sp.diff(normal, a) for a in s.qdd]).applyfunc(sp.simplify)
    normal0 = sp.simplify(normal.subs({a: 0 for a in s.qdd}))
    return SlipDerivation(
        s=sl,
        sd=sld,
        Mqs=M6[:4, 4:],
        Mss=M6[4:, 4:],
        rhs_s=rhs_s,
        normal0=normal0,
        normal_q=normal_q,
        K=K,
        U=U,
    )
