"""The OmBURo plant: nonlinear dynamics of eq. (3) on flat or inclined ground.

The equations are the generated C (csrc/plant_generated.c, from derivation.py), reached
through cffi. The state is 8 numbers, q = [theta1, theta2, phi1, phi2] then their rates;
the wheel's position on the ground follows from q (Appendix A: x = R psi1, y = r psi2,
psi = theta + phi), so it is integrated alongside by construction.

Conventions (docs/model.md): theta1 pitch and theta2 roll of the body relative to the ground
normal (on a slope the IMU's pitch is theta1 - gamma for a slope along X), phi1 and phi2 the
wheel and roller angles relative to the body, u1 and u2 the generalized forces at phi (N m).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .._plant import ffi, lib
from .omniwheel import GROUND_FRICTION, Omniwheel
from .params import PAPER, PlantParams

STATE_SIZE = 8


@dataclass(frozen=True)
class Incline:
    """Ground inclined by gamma (rad), falling towards azimuth beta (rad) from the X axis."""

    gamma: float = 0.0
    beta: float = 0.0

    def __post_init__(self) -> None:
        for name in ("gamma", "beta"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"incline {name}: must be a finite number, got {value!r}")
        if not 0.0 <= self.gamma < math.pi / 2:
            raise ValueError(f"incline gamma: must be in [0, 90) degrees, got {self.gamma} rad")

    @classmethod
    def degrees(cls, gamma_deg: float, beta_deg: float = 0.0) -> Incline:
        return cls(math.radians(gamma_deg), math.radians(beta_deg))


FLAT = Incline()


@dataclass(frozen=True)
class ContactReport:
    """What the contact needed during an integration (flagged, never hidden)."""

    min_normal_force_N: float
    max_friction_ratio: float  # |tangential force| / normal force
    lifted_off: bool  # normal force went below zero: the no-lift-off assumption broke
    # slip not modelled: more friction needed than the coefficient allows (no-slip broke);
    # slip modelled ("wheel_slip"): the contact slid during the integration
    slipped: bool
    max_slip_speed_m_s: float = 0.0  # the largest slip speed at a step's end (slip modelled)


class Plant:
    """Nonlinear OmBURo dynamics with a fixed-step RK4 integrator (C, deterministic).

    ``friction_coefficient`` is the ground's static coefficient mu_s; without the wheel's
    slip it only flags states where the no-slip assumption of the model would not hold
    (Section III-B lists the assumptions); the default 0.6 makes tan(gamma) <= mu_s hold up
    to 31 degrees, the paper's largest feasible slope (Section V-E: "presumably limited by
    the ground friction"). ``omniwheel`` adds the wheel's discrete rollers, their rolling
    resistance and its slip (sim_hw/plant/omniwheel.py); None or its default: the paper's smooth
    wheel, rolling without slip. With slip on, the contact's slip state (``slip_state``:
    slid distance, slip velocity, friction work) is the plant's, carried from call to call.
    """

    def __init__(
        self,
        params: PlantParams = PAPER,
        incline: Incline = FLAT,
        friction_coefficient: float = GROUND_FRICTION,
        internal_rate_hz: float = 1000.0,
        omniwheel: Omniwheel | None = None,
    ) -> None:
        if not isinstance(params, PlantParams):
            raise ValueError(f"params: expected PlantParams, got {type(params).__name__}")
        if not isinstance(incline, Incline):
            raise ValueError(f"incline: expected Incline, got {type(incline).__name__}")
        if not (math.isfinite(friction_coefficient) and friction_coefficient > 0):
            raise ValueError(f"friction_coefficient: must be > 0, got {friction_coefficient}")
        if not (math.isfinite(internal_rate_hz) and internal_rate_hz >= 1000.0):
            raise ValueError(f"internal_rate_hz: must be at least 1000 Hz, got {internal_rate_hz}")
        if math.tan(incline.gamma) > friction_coefficient:
            raise ValueError(
                f"incline gamma: {math.degrees(incline.gamma):.1f} degrees needs a friction "
                f"coefficient of at least tan(gamma) = {math.tan(incline.gamma):.2f} to stand "
                f"without slipping; the ground has {friction_coefficient}"
            )
        self.params = params
        self.incline = incline
        self.friction_coefficient = friction_coefficient
        self.dt = 1.0 / internal_rate_hz
        # the parameters as the C takes them (plant_params_t, sim_hw/csrc/plant.h): the
        # engine's grid step (sim_hw/devices/engine.py) hands them to its C too
        self.c_params = ffi.new("plant_params_t *")
        for name, value in params.as_dict().items():
            if hasattr(self.c_params, name):
                setattr(self.c_params, name, value)
        self.c_params.gamma = incline.gamma
        self.c_params.beta = incline.beta
        self.omniwheel = omniwheel or Omniwheel()  # off: the paper's smooth wheel
        self.omniwheel.load(self.c_params, params.R)
        self._slip = None
        if self.omniwheel.slip.enabled:
            self.c_params.slip_mu_s, self.c_params.slip_mu_k = self.omniwheel.slip.coefficients(
                friction_coefficient
            )
            self._slip = ffi.new("plant_slip_t *")
            self.c_params.slip = self._slip
        self._u = ffi.new("double[2]")
        self._f = ffi.new("double[3]")
        self._report = ffi.new("plant_report_t *")
        self._scratch = ffi.new("double[8]")
        self._q4 = ffi.new("double[4]")

    # -- evaluation -----------------------------------------------------------------
    @property
    def held(self) -> bool:
        """A hand holds the body at its attitude, the wheel free (plant_params_t.held)."""
        return bool(self.c_params.held)

    @held.setter
    def held(self, value: bool) -> None:
        self.c_params.held = int(value)

    def _load_inputs(self, u: Sequence[float], f_body: Sequence[float] | None) -> None:
        self._u[0], self._u[1] = float(u[0]), float(u[1])
        f = (0.0, 0.0, 0.0) if f_body is None else f_body
        self._f[0], self._f[1], self._f[2] = float(f[0]), float(f[1]), float(f[2])

    def accelerations(
        self, state: Sequence[float], u: Sequence[float], f_body: Sequence[float] | None = None
    ) -> np.ndarray:
        """qdd = M(q)^-1 (W(u) + Q_push - C - F - G)."""
        s = ffi.new("double[8]", [float(v) for v in state])
        self._load_inputs(u, f_body)
        out = ffi.new("double[4]")
        if lib.plant_accelerations(self.c_params, s, self._u, self._f, out) != 0:
            raise ArithmeticError("M(q) is not positive definite at this state")
        return np.frombuffer(ffi.buffer(out), dtype=np.float64).copy()

    def rhs(
        self, state: Sequence[float], u: Sequence[float], f_body: Sequence[float] | None = None
    ) -> np.ndarray:
        """W(u) + Q_push - C - F - G of eq. (3) (so that M qdd = rhs)."""
        s = ffi.new("double[8]", [float(v) for v in state])
        self._load_inputs(u, f_body)
        out = ffi.new("double[4]")
        lib.plant_rhs(self.c_params, s, s + 4, self._u, self._f, out)
        return np.frombuffer(ffi.buffer(out), dtype=np.float64).copy()

    def mass_matrix(self, q: Sequence[float]) -> np.ndarray:
        qq = ffi.new("double[4]", [float(v) for v in q])
        out = ffi.new("double[16]")
        lib.plant_mass_matrix(self.c_params, qq, out)
        return np.frombuffer(ffi.buffer(out), dtype=np.float64).reshape(4, 4).copy()

    def rhs_jacobians(
        self, state: Sequence[float], u: Sequence[float], f_body: Sequence[float] | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """d rhs/d q (4x4), d rhs/d qd (4x4), d rhs/d u (4x2), exact (generated)."""
        s = ffi.new("double[8]", [float(v) for v in state])
        self._load_inputs(u, f_body)
        d_q, d_qd, d_u = ffi.new("double[16]"), ffi.new("double[16]"), ffi.new("double[8]")
        lib.plant_rhs_jacobian(self.c_params, s, s + 4, self._u, self._f, d_q, d_qd, d_u)

        def arr(buf, shape: tuple[int, int]) -> np.ndarray:
            return np.frombuffer(ffi.buffer(buf), dtype=np.float64).reshape(shape).copy()

        return arr(d_q, (4, 4)), arr(d_qd, (4, 4)), arr(d_u, (4, 2))

    def energy(self, state: Sequence[float]) -> float:
        """K + U (J), with U measured from the contact plane."""
        s = ffi.new("double[8]", [float(v) for v in state])
        out = ffi.new("double *")
        lib.plant_energy(self.c_params, s, s + 4, out)
        return float(out[0])

    def contact_force(
        self, state: Sequence[float], u: Sequence[float], f_body: Sequence[float] | None = None
    ) -> np.ndarray:
        """Force of the ground on the robot, ground frame (N): [x, y, normal]."""
        qdd = self.accelerations(state, u, f_body)
        s = ffi.new("double[8]", [float(v) for v in state])
        acc = ffi.new("double[4]", list(qdd))
        out = ffi.new("double[3]")
        lib.plant_contact_force(self.c_params, s, s + 4, acc, self._f, out)
        return np.frombuffer(ffi.buffer(out), dtype=np.float64).copy()

    def positions(self, q: Sequence[float]) -> dict[str, np.ndarray]:
        """Ground-frame positions (m) of the roller contact frame, wheel centre, body CoM
        (with the contact's slid distance, slip modelled)."""
        for i in range(4):
            self._q4[i] = float(q[i])
        roller, wheel, body = (ffi.new("double[3]") for _ in range(3))
        lib.plant_positions(self.c_params, self._q4, roller, wheel, body)
        out = {
            name: np.frombuffer(ffi.buffer(buf), dtype=np.float64).copy()
            for name, buf in (("roller", roller), ("wheel", wheel), ("body", body))
        }
        s = self.slid_distance()
        if s is not None:
            for v in out.values():
                v[0] += s[0]
                v[1] += s[1]
        return out

    def wheel_xy(self, state: Sequence[float]) -> tuple[float, float]:
        """Where the wheel touches the ground: x = R psi1, y = r psi2 (Appendix A), plus
        how far the contact has slid (slip modelled)."""
        p = self.params
        x, y = p.R * (state[0] + state[2]), p.r * (state[1] + state[3])
        s = self.slid_distance()
        if s is not None:
            x, y = x + s[0], y + s[1]
        return x, y

    # -- the contact's slip (omniwheel "wheel_slip") ---------------------------------
    def slid_distance(self) -> tuple[float, float] | None:
        """How far the contact has slid (m, ground x and y), None while it never has (or
        slip is not modelled): positions are then the rolling constraint's, bit for bit."""
        c = self._slip
        if c is None or (c.s[0] == 0.0 and c.s[1] == 0.0):
            return None
        return float(c.s[0]), float(c.s[1])

    @property
    def slip_state(self) -> dict[str, object] | None:
        """The contact's slip state: sliding, s (m), sd (m/s), work (J, dissipated by
        friction); None when slip is not modelled."""
        c = self._slip
        if c is None:
            return None
        return {
            "sliding": bool(c.sliding),
            "s": (float(c.s[0]), float(c.s[1])),
            "sd": (float(c.sd[0]), float(c.sd[1])),
            "work": float(c.work),
        }

    def set_slip(self, sd: Sequence[float], s: Sequence[float] = (0.0, 0.0)) -> None:
        """Start the contact sliding at slip velocity ``sd`` (m/s) having slid ``s`` (m)."""
        c = self._slip
        if c is None:
            raise ValueError("set_slip: this plant has no wheel_slip (Omniwheel.slip)")
        c.s[0], c.s[1] = float(s[0]), float(s[1])
        c.sd[0], c.sd[1] = float(sd[0]), float(sd[1])
        c.sliding = int(sd[0] != 0.0 or sd[1] != 0.0)

    def stop_sliding(self) -> None:
        """The contact at rest on the ground (a fallen robot stops): no slip velocity; what
        it slid is kept. Nothing when slip is not modelled."""
        c = self._slip
        if c is not None:
            c.sd[0] = c.sd[1] = 0.0
            c.sliding = 0

    def slip_energy(self, state: Sequence[float]) -> float:
        """K + U (J) with the contact's slip velocity and slid distance (slip modelled)."""
        c = self._slip
        if c is None:
            return self.energy(state)
        s = ffi.new("double[8]", [float(v) for v in state])
        out = ffi.new("double *")
        lib.plant_slip_energy(self.c_params, s, s + 4, c.s, c.sd, out)
        return float(out[0])

    def report(self, rep) -> ContactReport:
        """A ``plant_report_t`` (cffi) as a ContactReport (here and in the engine's C grid)."""
        slipped = (
            bool(rep.slid)
            if self._slip is not None
            else (rep.max_friction_ratio > self.friction_coefficient)
        )
        return ContactReport(
            min_normal_force_N=rep.min_normal_force,
            max_friction_ratio=rep.max_friction_ratio,
            lifted_off=rep.min_normal_force < 0.0,
            slipped=slipped,
            max_slip_speed_m_s=rep.max_slip_speed,
        )

    # -- integration ----------------------------------------------------------------
    def advance(
        self,
        state: np.ndarray,
        u: Sequence[float],
        duration: float,
        f_body: Sequence[float] | None = None,
    ) -> ContactReport:
        """Integrate ``state`` (8 floats, changed in place) over ``duration`` seconds.

        u and f_body are held constant (zero-order hold). The duration is split into whole
        internal steps of at most 1/internal_rate_hz.
        """
        steps = max(1, math.ceil(duration / self.dt - 1e-9))
        self._load_inputs(u, f_body)
        buf = ffi.from_buffer("double[]", state)
        rc = lib.plant_rk4(
            self.c_params, buf, self._u, self._f, duration / steps, steps, self._report
        )
        if rc != 0:
            raise ArithmeticError("M(q) is not positive definite: the state left the model")
        return self.report(self._report)

    def simulate(
        self,
        state0: Sequence[float],
        duration: float,
        sample_dt: float,
        u: Sequence[float] = (0.0, 0.0),
    ) -> tuple[np.ndarray, np.ndarray]:
        """Open-loop run with constant u; returns times and states at each sample."""
        state = np.array(state0, dtype=np.float64)
        if state.shape != (STATE_SIZE,):
            raise ValueError(f"state0: expected {STATE_SIZE} numbers, got {state.shape}")
        n = round(duration / sample_dt)
        times = np.arange(n + 1) * sample_dt
        states = np.empty((n + 1, STATE_SIZE))
        states[0] = state
        for k in range(n):
            self.advance(state, u, sample_dt)
            states[k + 1] = state
        return times, states


def initial_state(
    theta1: float = 0.0, theta2: float = 0.0, dtheta1: float = 0.0, dtheta2: float = 0.0
) -> np.ndarray:
    """A state at rest on the ground (phi = 0) with the given body angles and rates."""
    return np.array([theta1, theta2, 0.0, 0.0, dtheta1, dtheta2, 0.0, 0.0])
