"""Float reference of the controller core's law (numpy), for tests against the fixed point.

Same equations and order as firmware/core/controller.c, with the design's unquantized SI
gains:

- law: u = -K (x - [theta_corr, 0, 0, 0, 0]) + H psidot_ref          (eq. 8-11)
- torque map: tau = T^T u, T = [[1, 0], [n, n]]; goal units = tau / (k_t 4.5 mA), clamped
- trapezoid: v_ref moves towards v_cmd by at most a_max dt per period; psidot = [vx/R, vy/r]
- PI: e += (psidot_ref - dphi_meas) dt (phi, rad); theta_corr = kp L e + I, I += ki dt L e,
  L = (R, r) (eq. 2), anti-windup as in C (no integration while saturated the same way).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from omburo.host.design.gains import GOAL_UNIT_A, Design
from omburo.sim_hw.plant.params import MX64


@dataclass
class ReferenceController:
    design: Design
    vel_ref: np.ndarray = field(default_factory=lambda: np.zeros(2))
    pos_err: np.ndarray = field(default_factory=lambda: np.zeros(2))  # phi, rad
    iterm: np.ndarray = field(default_factory=lambda: np.zeros(2))  # rad
    theta_corr: np.ndarray = field(default_factory=lambda: np.zeros(2))  # rad

    def __post_init__(self) -> None:
        d, i = self.design, self.design.inputs
        self.K = np.asarray(d.K_used, dtype=float)
        self.H = np.asarray(d.H_used, dtype=float)
        self.dt = i.dt
        self.n = i.plant.n
        self.L = np.array([i.plant.R, i.plant.r])
        self.kp = np.array(i.kp)
        self.ki = np.array(i.ki)
        self.corr_max = i.corr_max_rad
        self.acc_step = np.array(i.acc_max) * self.dt
        self.vel_max = np.array(i.vel_max)
        self.tau_unit = MX64.torque_per_amp_Nm_per_A * GOAL_UNIT_A  # N m per goal unit
        self.limit = i.torque_limit_units

    # --- pure maps
    def law(self, x: np.ndarray, theta_corr: np.ndarray, psidot_ref: np.ndarray) -> np.ndarray:
        xe = np.asarray(x, dtype=float).copy()
        xe[0:2] -= theta_corr
        return -self.K @ xe + self.H @ np.asarray(psidot_ref, dtype=float)

    def motor_torque(self, u: np.ndarray) -> np.ndarray:
        """tau = T^T u (N m), not saturated."""
        return np.array([u[0] + self.n * u[1], self.n * u[1]])

    def goal_units(self, u: np.ndarray) -> np.ndarray:
        """Signed goal-torque units (float, clamped at the torque limit)."""
        return np.clip(self.motor_torque(u) / self.tau_unit, -self.limit, self.limit)

    def psidot_ref(self, v: np.ndarray) -> np.ndarray:
        return np.asarray(v, dtype=float) / self.L

    # --- stateful parts
    def trapezoid(self, v_cmd: np.ndarray) -> np.ndarray:
        v_cmd = np.clip(np.asarray(v_cmd, dtype=float), -self.vel_max, self.vel_max)
        self.vel_ref = self.vel_ref + np.clip(v_cmd - self.vel_ref, -self.acc_step, self.acc_step)
        return self.vel_ref

    def pi(self, psidot_ref: np.ndarray, dphi_advance: np.ndarray) -> np.ndarray:
        """One PI period: dphi_advance is the measured phi advance (rad) over the period."""
        self.pos_err = self.pos_err + np.asarray(psidot_ref) * self.dt - dphi_advance
        e_m = self.pos_err * self.L
        for j in range(2):
            p = self.kp[j] * e_m[j]
            inc = self.ki[j] * self.dt * e_m[j]
            out = p + self.iterm[j]
            if not ((out >= self.corr_max and inc > 0) or (out <= -self.corr_max and inc < 0)):
                self.iterm[j] = min(max(self.iterm[j] + inc, -self.corr_max), self.corr_max)
            self.theta_corr[j] = min(max(p + self.iterm[j], -self.corr_max), self.corr_max)
        return self.theta_corr
