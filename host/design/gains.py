"""Gain design for the fixed-point core: LQR (paper eq. 8-11), PI, limits -> gains_generated.h.

Inputs come from one TOML file (``host/gains.toml``). :func:`design` runs the steps, one
module each:

0. ``inputs.py``: the file read and checked (types, ranges, unknown keys refused by name);
1. ``model.py``: the plant linearized at upright (``sim_hw.plant.linear.linearize``, equal to the
   paper's Appendix B closed forms) and sampled with python-control's ``sample_system``
   (zero-order hold at the control rate);
2. ``lqr.py``: the continuous LQR ``K`` (paper: MATLAB ``lqr``) and the discrete ``K_d``
   (``control.dlqr``); by default (``pi.method = "lqr"``) ``K_d``, kp and ki jointly from
   one ``control.dlqr(..., integral_action=...)`` on the plant with the encoder positions
   (``"manual"`` takes kp, ki from the file); ``H`` of eq. (11) for either;
3. ``checks.py``: the sampled loops with the PI, ideal and with the firmware's sensor
   timing, must be stable; the torques from 3 degrees are reported;
4. ``quantize.py``: every gain and conversion constant in the Q formats of
   ``firmware/core/fixed.h``;
5. ``header.py``: the C header and the JSON report.

Bad inputs raise ValueError saying which input and why; nothing is written then.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from omburo.host.design.checks import (
    ENCODER_AGE_S,
    IMU_LAG_S,
    peak_torque,
    pi_loop_eigenvalues,
    timing_spectral_radius,
)
from omburo.host.design.header import render_header, to_json
from omburo.host.design.inputs import (
    DEFAULT_TOML,
    HEADER_PATH,
    DesignInputs,
    check_document,
    default_toml_dict,
    inputs_from_dict,
    load_inputs,
)
from omburo.host.design.lqr import check_weights, pi_by_lqr, reference_gain, state_feedback
from omburo.host.design.model import (
    C_OUT,
    augmented,
    check_controllable,
    speed_commanded,
    state_space,
    zoh,
)
from omburo.host.design.quantize import (
    ANGLE_LSB,
    BRATE_LSB,
    COLUMN_LSB,
    COLUMN_NAMES,
    ENC_COUNTS,
    GOAL_UNIT_A,
    INT16_MAX,
    INT32_MAX,
    TORQUE_LSB,
    VEL_LSB,
    WRATE_LSB,
    conversion_constants,
    mul_shift,
    quantize_gains,
    quantize_pi,
)
from omburo.sim_hw.plant.params import MX64, PlantParams

__all__ = [
    "ANGLE_LSB",
    "BRATE_LSB",
    "COLUMN_LSB",
    "COLUMN_NAMES",
    "C_OUT",
    "DEFAULT_TOML",
    "ENCODER_AGE_S",
    "ENC_COUNTS",
    "GOAL_UNIT_A",
    "HEADER_PATH",
    "IMU_LAG_S",
    "INT16_MAX",
    "INT32_MAX",
    "MX64",
    "TORQUE_LSB",
    "VEL_LSB",
    "WRATE_LSB",
    "Design",
    "DesignInputs",
    "PlantParams",
    "augmented",
    "check_controllable",
    "check_document",
    "check_weights",
    "default_toml_dict",
    "design",
    "inputs_from_dict",
    "load_inputs",
    "mul_shift",
    "pi_by_lqr",
    "render_header",
    "state_space",
    "timing_spectral_radius",
    "to_json",
    "zoh",
]


@dataclass
class Design:
    """A finished design: the models, the gains (SI and quantized), the loops' checks.

    Shapes: A (6, 6), B (6, 2) continuous; Ad, Bd sampled; K, K_discrete (2, 6) N m per
    state unit; H, H_discrete (2, 2) N m per rad/s; eigenvalues 1/s (continuous) or z plane.
    """

    inputs: DesignInputs
    A: np.ndarray
    B: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    K: np.ndarray
    H: np.ndarray
    K_discrete: np.ndarray
    H_discrete: np.ndarray
    eig_continuous: np.ndarray
    eig_discrete: np.ndarray
    eig_pi_discrete: np.ndarray
    gain_int: list[list[int]]
    gain_error: list[list[float]]
    pi_int: dict[str, list[int]]
    pi_error: dict[str, list[float]]
    pi_gains: dict[str, list[float]]  # kp (rad/m), ki (rad/(m s)) before quantization
    rho_timing: float  # spectral radius with the firmware's sensor timing (< 1: stable)
    consts: dict[str, int]
    const_error: dict[str, float]
    peak_torque_Nm: list[float]

    @property
    def K_used(self) -> np.ndarray:
        return self.K_discrete if self.inputs.method == "discrete" else self.K

    @property
    def H_used(self) -> np.ndarray:
        return self.H_discrete if self.inputs.method == "discrete" else self.H

    def gain_si(self) -> np.ndarray:
        """The implemented gains [-K | H] (2x8), SI, exactly as quantized."""
        return np.array(
            [
                [
                    self.gain_int[i][j] * TORQUE_LSB / COLUMN_LSB[j] / 2**self.inputs.gain_frac
                    for j in range(8)
                ]
                for i in range(2)
            ]
        )


def wheel_gains(inputs: DesignInputs) -> np.ndarray:
    """The wheel-mode K (2, 6) from ``wheel.k_x`` and ``wheel.k_y``: c = -K x, per axis."""
    assert inputs.wheel_k is not None
    K = np.zeros((2, 6))
    K[0, [0, 2, 4]] = inputs.wheel_k[0]
    K[1, [1, 3, 5]] = inputs.wheel_k[1]
    return K


def plant_model(inputs: DesignInputs) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) at upright for ``motor.mode``: torque input u (N m, eq. 3) or the
    servos' speed commands (wheel mode, :func:`model.speed_commanded`)."""
    if inputs.mode == "wheel":
        return speed_commanded(inputs.plant)
    return state_space(inputs.plant)


def _models(inputs: DesignInputs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step 1: (A, B) at upright and (Ad, Bd) sampled, both checked controllable."""
    A, B = plant_model(inputs)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ValueError("plant: the linearization is not finite")
    check_controllable(A, B, "plant")
    Ad, Bd = zoh(A, B, inputs.dt)
    check_controllable(Ad, Bd, f"plant sampled at {inputs.rate_hz} Hz")
    return A, B, Ad, Bd


def _check_loops(
    inputs: DesignInputs,
    A: np.ndarray,
    B: np.ndarray,
    Ad: np.ndarray,
    Bd: np.ndarray,
    K_used: np.ndarray,
    kp: np.ndarray,
    ki: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Step 3: the sampled loops, without and with the PI and the firmware's timing."""
    eig_cl_d = np.linalg.eigvals(Ad - Bd @ K_used)
    # wheel mode: the wheel's position is what holds the wheel speed (the PI's encoder
    # position, eq. 2); without it the loop may drift, so only the loop with the PI counts
    if inputs.mode != "wheel" and np.max(np.abs(eig_cl_d)) >= 1.0:
        raise ValueError(
            f"lqr: the {inputs.method} gains do not stabilize the loop sampled at "
            f"{inputs.rate_hz} Hz (spectral radius {np.max(np.abs(eig_cl_d)):.4f}): "
            "use method = 'discrete' or slower weights"
        )
    eig_pi = pi_loop_eigenvalues(inputs, A, B, K_used, (kp, ki))
    rho = float(np.max(np.abs(eig_pi)))
    # wheel mode: gains tuned on the loop with the firmware's timing, which is the loop
    # the robot has (the ideal-timing loop is reported, not required)
    if inputs.mode != "wheel" and rho >= 1.0:
        raise ValueError(
            f"pi: kp = {list(kp)}, ki = {list(ki)} destabilize the sampled loop "
            f"(spectral radius {rho:.5f} >= 1): check their sign and size"
        )
    rho_timing = timing_spectral_radius(inputs, A, B, K_used, kp, ki)
    if rho_timing >= 1.0:
        raise ValueError(
            f"lqr/pi: stable when sensors are ideal, but not with the firmware's timing "
            f"(encoders {ENCODER_AGE_S * 1e3:g} ms old, IMU lag {IMU_LAG_S * 1e3:g} ms: "
            f"spectral radius {rho_timing:.4f} >= 1): weight the wheel and roller speeds "
            "more or the torques more (lqr.q[4:6], lqr.r)"
        )
    return eig_cl_d, eig_pi, rho_timing


def design(inputs: DesignInputs) -> Design:
    """The whole design from checked inputs (steps 1 to 4; the header is step 5).

    Parameters
    ----------
    inputs : DesignInputs
        From :func:`load_inputs` or :func:`inputs_from_dict`.

    Returns
    -------
    Design

    Raises
    ------
    ValueError
        An input that gives no stabilizing, representable controller, naming it.
    """
    check_weights(inputs.Q, inputs.R)
    A, B, Ad, Bd = _models(inputs)  # step 1
    kp, ki = np.array(inputs.kp), np.array(inputs.ki)
    if inputs.mode == "wheel":
        # the gains are the file's (tuned on the delayed, lifted loop: robust.py); the
        # checks below and robust.check_cases decide whether they are kept
        Kd = wheel_gains(inputs)
        K, Ad_cl = Kd, Ad - Bd @ Kd
        eig_c = np.linalg.eigvals(A - B @ Kd)
        eig_d = np.linalg.eigvals(Ad_cl)
    else:
        K, eig_c, Kd, eig_d = state_feedback(A, B, Ad, Bd, inputs.Q, inputs.R)  # step 2
    if inputs.pi_method == "lqr":
        # The six-state gains of the joint design replace the plain dlqr's: K, kp and ki
        # are optimal together (the plain K_d is the design without the PI's states).
        Kd, kp, ki, _ = pi_by_lqr(inputs, A, B)
    if inputs.mode == "wheel":
        # eq. (11) on the sampled speed-commanded loop; its cross terms (the shared motor
        # couples the axes) are dropped so that each row keeps four gains (the step's cycle
        # budget, docs/avr.md): the PI's position error takes up what they would have done
        Hw = reference_gain(Ad, Bd, Kd, inputs.dt)
        H = np.diag(np.diag(Hw))
    else:
        H = reference_gain(A, B, K)  # eq. (11)
    Hd = H if inputs.mode == "wheel" else reference_gain(Ad, Bd, Kd, inputs.dt)
    K_used, H_used = (Kd, Hd) if inputs.method == "discrete" else (K, H)
    eig_cl_d, eig_pi, rho_timing = _check_loops(inputs, A, B, Ad, Bd, K_used, kp, ki)  # 3
    gain_int, gain_err = quantize_gains(np.hstack([-K_used, H_used]), inputs.gain_frac)  # 4
    pi_int, pi_err, eshift, corr_max = quantize_pi(inputs, kp, ki)
    conv, const_err = conversion_constants(inputs)
    consts: dict[str, int] = {}
    for key, value in conv.items():  # the order of the JSON report, as before the split
        if key == "FALL_LIMIT":
            consts["PI_ESHIFT_X"], consts["PI_ESHIFT_Y"] = eshift
            consts["CORR_MAX"] = corr_max
        consts[key] = value
    return Design(
        inputs=inputs,
        A=A,
        B=B,
        Ad=Ad,
        Bd=Bd,
        K=K,
        H=H,
        K_discrete=Kd,
        H_discrete=Hd,
        eig_continuous=eig_c,
        eig_discrete=eig_cl_d if inputs.method == "discrete" else eig_d,
        eig_pi_discrete=eig_pi,
        gain_int=gain_int,
        gain_error=gain_err,
        pi_int=pi_int,
        pi_error=pi_err,
        pi_gains={"kp": [float(v) for v in kp], "ki": [float(v) for v in ki]},
        rho_timing=rho_timing,
        consts=consts,
        const_error=const_err,
        peak_torque_Nm=peak_torque(Ad, Bd, K_used, inputs.plant.n),
    )
