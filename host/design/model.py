"""Step 1 of the design: the linear models it works on, continuous and sampled.

State x = [theta1, theta2, dtheta1, dtheta2, dphi1, dphi2] (rad, rad/s), input
u = [u1, u2] (N m), as in the paper (eq. 3 linearized at upright, Appendix B). The PI of
Section IV-B adds the encoder positions phi = [phi1, phi2] (rad) and the integrals I of the
position error (m s).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from omburo.sim_hw.devices import drivetrain as _drive
from omburo.sim_hw.plant import linear as _linear
from omburo.sim_hw.plant.params import MX64, PlantParams

C_OUT = np.array([[0, 0, 1, 0, 1, 0], [0, 0, 0, 1, 0, 1]], dtype=float)
"""Eq. (9): the outputs the reference r = psidot_ref acts on, (2, 6)."""


def state_space(p: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """The plant linearized at upright.

    Parameters
    ----------
    p : PlantParams
        The robot (Table II).

    Returns
    -------
    A : ndarray, shape (6, 6)
        1/s and 1/s^2 entries on x (SI).
    B : ndarray, shape (6, 2)
        Per N m of u.

    Notes
    -----
    The exact linearization of the nonlinear model (``sim_hw.plant.linear.linearize``), equal to
    the paper's Appendix B closed forms (tests/sim_hw/test_plant.py).
    """
    return _linear.linearize(p)


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The zero-order-hold sampled pair, by python-control's ``sample_system``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    dt : float
        Sampling period, s.

    Returns
    -------
    Ad : ndarray, shape (n, n)
    Bd : ndarray, shape (n, m)
    """
    n, m = B.shape
    sysd = control.sample_system(control.ss(A, B, np.eye(n), np.zeros((n, m))), dt, "zoh")
    return np.asarray(sysd.A), np.asarray(sysd.B)


def with_encoder_positions(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plant with the encoder positions as states: [x (6), phi1, phi2], phi-dot = dphi.

    Returns
    -------
    Aa : ndarray, shape (8, 8)
    Ba : ndarray, shape (8, 2)
    """
    Aa = np.zeros((8, 8))
    Ba = np.zeros((8, 2))
    Aa[:6, :6], Ba[:6] = A, B
    Aa[6, 4] = Aa[7, 5] = 1.0  # phi-dot = dphi
    return Aa, Ba


def integral_rows(dt: float, p: PlantParams) -> np.ndarray:
    """What the core integrates per period from the 8 states: I+ = I + dt L e, e = -L phi.

    Returns
    -------
    ndarray, shape (2, 8)
        m s per rad of phi (zero reference; L = [R, r], eq. 2).
    """
    C = np.zeros((2, 8))
    C[0, 6], C[1, 7] = -dt * p.R, -dt * p.r
    return C


def augmented(inputs: object, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sampled plant with the PI's states: z = [x (6), phi1, phi2, I1, I2].

    Parameters
    ----------
    inputs : DesignInputs
        Its ``dt`` (s) and ``plant``.
    A, B : ndarray, shapes (6, 6), (6, 2)
        The continuous plant.

    Returns
    -------
    Az : ndarray, shape (10, 10)
    Bz : ndarray, shape (10, 2)

    Notes
    -----
    phi is the encoder position (phi-dot = dphi), I the integral of the position error
    e = L (phi_ref - phi) in m s, updated as the core does: I+ = I + dt L e (zero
    reference). The same block form as python-control's ``dlqr(..., integral_action=C)``.
    """
    dt, plant = inputs.dt, inputs.plant  # type: ignore[attr-defined]
    Ad8, Bd8 = zoh(*with_encoder_positions(A, B), dt)
    C = integral_rows(dt, plant)
    Az = np.block([[Ad8, np.zeros((8, 2))], [C, np.eye(2)]])
    Bz = np.vstack([Bd8, np.zeros((2, 2))])
    return Az, Bz


def check_controllable(A: np.ndarray, B: np.ndarray, what: str) -> None:
    """Refuse an uncontrollable pair.

    PBH test: rank [A - lambda I, B] = n at every eigenvalue lambda of A (robust to the
    scaling of the states, unlike the rank of the controllability matrix).

    Raises
    ------
    ValueError
        Naming ``what`` and the mode that cannot be moved.
    """
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        M = np.hstack([A - lam * np.eye(n), B])
        s = np.linalg.svd(M, compute_uv=False)
        if s[-1] <= 1e-9 * max(1.0, s[0]):
            raise ValueError(
                f"{what}: (A, B) is not controllable: the mode at eigenvalue "
                f"{complex(lam):.4g} cannot be moved by u (PBH rank test)"
            )


@dataclass(frozen=True)
class WheelServo:
    """The MX-64's wheel (speed) mode as the linear design sees it, motor-side values.

    Defaults: the simulated servo's realistic values and their sources
    (``sim_hw.devices.drivetrain.ServoImperfections.realistic``): the duty-cycle speed loop
    duty = w_goal / w_noload + g (w_goal - w) (g assumed 0.05 s/rad, plausible
    0.01..0.2), the stall torque and no-load speed at the battery's voltage (e-manual,
    ``sim_hw.plant.params.MX64``), BAM's armature 0.0119 kg m^2 and viscous friction
    0.0192 N m s/rad. Coulomb friction and backlash are not linear: the loop's robustness
    to them is checked in simulation (docs/controller.md).
    """

    duty_gain_s: float = _drive.ServoImperfections.realistic().wheel_duty_gain_s
    armature_kgm2: float = _drive.ServoImperfections.realistic().armature_kgm2
    viscous_Nm_s: float = _drive.ServoImperfections.realistic().viscous_Nm_s
    voltage_V: float = MX64.battery_V

    @property
    def k_speed(self) -> float:
        """N m per rad/s of speed error: stall (1 / w_noload + g), the duty law's slope."""
        stall, no_load = _drive.stall_at(self.voltage_V), _drive.no_load_at(self.voltage_V)
        return stall * (1.0 / no_load + self.duty_gain_s)


def gear_matrix(p: PlantParams) -> np.ndarray:
    """T of eq. (1): phi-dot = T beta-dot, T = [[1, 0], [n, n]]; motor torques tau = T^T u."""
    return np.array([[1.0, 0.0], [p.n, p.n]])


def speed_commanded(
    p: PlantParams, servo: WheelServo | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The plant with both servos in wheel mode: input c = [w1, w1 + w2] (rad/s).

    Parameters
    ----------
    p : PlantParams
        The robot (Table II).
    servo : WheelServo, optional
        The servos' speed loop and motor side (default: the realistic values).

    Returns
    -------
    A : ndarray, shape (6, 6)
    B : ndarray, shape (6, 2)
        Per rad/s of c: c1 the wheel motor's goal speed, c2 = phi2-dot goal / n (the
        roller drive's speed at the motors, eq. 1), so the motor goals are
        w = [c1, c2 - c1] (what the core writes to Moving Speed, 32).

    Notes
    -----
    Each servo drives tau_i = k (w_goal_i - beta-dot_i) - b beta-dot_i on its motor; the
    generalized forces are u = T^-T tau and beta-dot = T^-1 phi-dot (eq. 1), so
    u = k T^-T (w_goal) - (k + b) D phi-dot with D = (T T^T)^-1; the armature adds
    J_a D to the mass matrix's phi block (its kinetic energy J_a |beta-dot|^2 / 2).
    Linearized at upright from the same Jacobians as :func:`state_space`.
    """
    from omburo.sim_hw.plant.dynamics import Plant  # the C extension, as sim_hw.plant.linear does

    servo = servo or WheelServo()
    plant = Plant(p)
    d_q, d_qd, d_u = plant.rhs_jacobians(np.zeros(8), (0.0, 0.0))
    M = np.array(plant.mass_matrix(np.zeros(4)), dtype=float)
    T = gear_matrix(p)
    D = np.linalg.inv(T @ T.T)
    k = servo.k_speed
    M[2:, 2:] += servo.armature_kgm2 * D
    rhs = np.hstack([d_q[:, :2], d_qd]).astype(float)
    rhs[:, 4:6] -= d_u @ ((k + servo.viscous_Nm_s) * D)
    # w_goal = [c1, c2 - c1] = S c, u = k T^-T S c
    S = np.array([[1.0, 0.0], [-1.0, 1.0]])
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[0, 2] = A[1, 3] = 1.0
    A[2:, :] = np.linalg.solve(M, rhs)
    B[2:, :] = np.linalg.solve(M, d_u @ (k * np.linalg.inv(T).T @ S))
    return A, B
