"""Step 4 of the design: gains and unit conversions in the firmware's fixed-point formats.

Every signal's LSB is that of its Q format in ``firmware/core/fixed.h``
(docs/fixed-point.md); every conversion the core makes is an integer multiply and shift,
chosen here. Values that do not fit are refused, naming the input to change.
"""

from __future__ import annotations

import math

import numpy as np

from omburo.host.design.inputs import DesignInputs
from omburo.host.firmware import facts as _facts
from omburo.sim_hw.devices import motor as _motor
from omburo.sim_hw.plant.params import MX64

# Q formats of firmware/core/fixed.h (through facts): LSB of each signal.
ANGLE_LSB = 2.0**-_facts.ANGLE_FRAC  # rad
BRATE_LSB = 2.0**-_facts.BRATE_FRAC  # rad/s
WRATE_LSB = 2.0**-_facts.WRATE_FRAC  # rad/s
VEL_LSB = 2.0**-_facts.VEL_FRAC  # m/s
TORQUE_LSB = 2.0**-_facts.TORQUE_FRAC  # N m
# LSB of the gain columns [theta1, theta2, dtheta1, dtheta2, dphi1, dphi2, psidot1, psidot2]
COLUMN_LSB = (ANGLE_LSB,) * 2 + (BRATE_LSB,) * 2 + (WRATE_LSB,) * 4
COLUMN_NAMES = ("theta1", "theta2", "dtheta1", "dtheta2", "dphi1", "dphi2", "psidot1", "psidot2")

# MX-64 register units, from the one place the simulated servo takes them too
ENC_COUNTS = _motor.COUNTS_PER_REV  # present position (36), counts per revolution
GOAL_UNIT_A = _motor.GOAL_TORQUE_UNIT_A  # goal torque (71) LSB: 4.5 mA of motor current
INT16_MAX = 32767
INT32_MAX = 2**31 - 1


def mul_shift(factor: float, max_mul: int = INT16_MAX, max_shift: int = 30) -> tuple[int, int]:
    """An integer multiply and shift for a conversion factor.

    Parameters
    ----------
    factor : float
        The factor, > 0.
    max_mul : int
        Largest multiplier allowed.
    max_shift : int
        Largest shift tried.

    Returns
    -------
    (int, int)
        (mul, shift) with mul / 2^shift ~ factor, mul <= max_mul, the largest shift
        (1..max_shift).
    """
    if not factor > 0:
        raise ValueError(f"conversion factor must be > 0, got {factor}")
    best = None
    for s in range(1, max_shift + 1):
        m = round(factor * 2**s)
        if m > max_mul:
            break
        best = (m, s)
    if best is None or best[0] == 0:
        raise ValueError(f"conversion factor {factor:.6g} does not fit a {max_mul} multiplier")
    return best


def _quant(value: float, scale: float, name: str) -> tuple[int, float]:
    """round(value * scale) as int16, with the absolute error in the value's units."""
    q = round(value * scale)
    if abs(q) > INT16_MAX:
        raise ValueError(
            f"{name} = {value:.6g} does not fit int16 in its Q format "
            f"({value * scale:.0f} LSB > {INT16_MAX}): lower the format's frac bits or the gain"
        )
    return q, q / scale - value


def quantize_gains(G: np.ndarray, gain_frac: int) -> tuple[list[list[int]], list[list[float]]]:
    """The gains [-K | H] in int16 at 2^gain_frac (u LSB per column LSB).

    Parameters
    ----------
    G : ndarray, shape (2, 8)
        SI gains on [theta1, theta2, dtheta1, dtheta2, dphi1, dphi2, psidot1, psidot2].
    gain_frac : int
        Binary point (``format.gain_frac``).

    Returns
    -------
    gain_int : list of list of int, 2 x 8
    gain_error : list of list of float, 2 x 8
        Quantized minus designed, SI.
    """
    gain_int: list[list[int]] = [[0] * 8 for _ in range(2)]
    gain_err: list[list[float]] = [[0.0] * 8 for _ in range(2)]
    for i in range(2):
        for j in range(8):
            scale = COLUMN_LSB[j] / TORQUE_LSB * 2**gain_frac
            name = f"gain[{i}][{COLUMN_NAMES[j]}] (format.gain_frac = {gain_frac})"
            gain_int[i][j], gain_err[i][j] = _quant(float(G[i, j]), scale, name)
    for i in range(2):
        # every |v_j| <= 2^15, so sum_j |g_ij| <= 65535 keeps the int32 accumulator exact
        # (65535 * 2^15 < 2^31): the only saturation is then the final one to int16
        total = sum(abs(g) for g in gain_int[i])
        if total > 65535:
            raise ValueError(
                f"gains row u{i + 1}: sum |g| = {total} LSB > 65535 at format.gain_frac = "
                f"{gain_frac}: the int32 accumulator could saturate; lower gain_frac"
            )
    return gain_int, gain_err


def quantize_pi(
    inputs: DesignInputs, kp: np.ndarray, ki: np.ndarray
) -> tuple[dict[str, list[int]], dict[str, list[float]], list[int], int]:
    """The PI gains on the position error in 2^-8 encoder counts, scaled down by 2^eshift.

    Parameters
    ----------
    inputs : DesignInputs
        Formats, period, position-error range, plant lengths R and r.
    kp, ki : ndarray, shape (2,)
        rad/m and rad/(m s).

    Returns
    -------
    pi_int : dict
        ``{"kp": [X, Y], "ki": [X, Y]}`` as int16.
    pi_error : dict
        The same keys: quantized minus designed, SI.
    eshift : list of int
        The shift of the position error per axis.
    corr_max : int
        The correction limit, Q2.13 rad.
    """
    p = inputs.plant
    counts_per_rad = ENC_COUNTS / (2 * math.pi)
    lengths = (p.R, p.r)  # x = R phi1, y = r phi2 (eq. 2 with phi1 = beta1, phi2 = n(b1+b2))
    eshift: list[int] = []
    pi_int: dict[str, list[int]] = {"kp": [], "ki": []}
    pi_err: dict[str, list[float]] = {"kp": [], "ki": []}
    for ax in range(2):
        e_max = inputs.pos_err_max_m[ax] / lengths[ax] * counts_per_rad * 256
        s = max(0, math.ceil(math.log2(e_max / INT16_MAX)))
        if s > 30:
            raise ValueError("pi.pos_err_max_m: too large for the int32 position error")
        s = max(s, 1)
        eshift.append(s)
        lsb_e_m = lengths[ax] / counts_per_rad / 256 * 2**s
        for key, gain, frac, per in (
            ("kp", float(kp[ax]), inputs.pi_p_frac, 1.0),
            ("ki", float(ki[ax]), inputs.pi_i_frac, inputs.dt),
        ):
            scale = gain * per * lsb_e_m / ANGLE_LSB * 2**frac
            q = round(scale)
            name = f"pi.{key}[{'XY'[ax]}]"
            if abs(q) > INT16_MAX:
                raise ValueError(
                    f"{name} = {gain} does not fit int16 at format.pi_{key[1]}_frac = {frac} "
                    f"({scale:.0f} LSB): lower the frac bits"
                )
            if gain != 0 and q == 0:
                raise ValueError(
                    f"{name} = {gain} quantizes to zero at format.pi_{key[1]}_frac = {frac}: "
                    "raise the frac bits"
                )
            pi_int[key].append(q)
            pi_err[key].append((q / scale - 1.0) * gain if scale != 0 else 0.0)
    corr_max = round(inputs.corr_max_rad / ANGLE_LSB)
    if corr_max > INT16_MAX or corr_max * 2**inputs.pi_i_frac > INT32_MAX:
        raise ValueError(
            f"pi.corr_max_deg with format.pi_i_frac = {inputs.pi_i_frac}: the integrator "
            "limit corr_max * 2^pi_i_frac does not fit int32"
        )
    return pi_int, pi_err, eshift, corr_max


def conversion_constants(inputs: DesignInputs) -> tuple[dict[str, int], dict[str, float]]:
    """The core's unit conversions and limits as integers (``OMB_*`` of the header).

    Parameters
    ----------
    inputs : DesignInputs

    Returns
    -------
    consts : dict of str to int
        ``VX_MUL``, ``VX_SHIFT``, ... ``N_Q8``, ``FALL_LIMIT``, ``VEL_MAX_X``, ...
    const_error : dict of str to float
        Relative error of each multiply-and-shift.
    """
    p, dt = inputs.plant, inputs.dt
    counts_per_rad = ENC_COUNTS / (2 * math.pi)
    n = p.n
    n_q8 = round(n * 256)
    if not 0 < n_q8 <= 16383:
        raise ValueError(f"plant.n = {n}: must fit Q8 with n * 256 <= 16383")
    consts: dict[str, int] = {}
    const_err: dict[str, float] = {}

    def put(name: str, factor: float, max_mul: int = INT16_MAX) -> None:
        m, s = mul_shift(factor, max_mul)
        consts[f"{name}_MUL"], consts[f"{name}_SHIFT"] = m, s
        const_err[name] = m / 2**s / factor - 1.0

    put("VX", VEL_LSB / p.R / WRATE_LSB)  # psidot1 = vx / R
    put("VY", VEL_LSB / p.r / WRATE_LSB)  # psidot2 = vy / r
    put("REFINC", WRATE_LSB * dt * counts_per_rad * 256)  # psidot -> 2^-8 counts / period
    put("SPEED", _motor.SPEED_UNIT_RAD_S / WRATE_LSB, max_mul=2**20)  # 0.114 rpm (38)
    put("DIFF", 2 * math.pi / ENC_COUNTS / dt / WRATE_LSB, max_mul=2**19)  # |d| <= 2^11
    if inputs.mode == "wheel":  # the goal word is Moving Speed (32): 0.114 rpm per unit
        goal_unit = _motor.SPEED_UNIT_RAD_S  # rad/s per unit; u is Q5.10 rad/s
    else:  # Goal Torque (71): N m per unit of 4.5 mA
        goal_unit = MX64.torque_per_amp_Nm_per_A * GOAL_UNIT_A
    put("TAU", TORQUE_LSB / goal_unit, max_mul=2**13)  # |tau| < 2^17 LSB
    put("GOAL_TO_TAU", goal_unit / TORQUE_LSB)
    consts["N_Q8"] = n_q8
    const_err["N"] = n_q8 / 256 / n - 1.0
    for k in ("SPEED", "DIFF"):
        if consts[f"{k}_MUL"] > INT16_MAX:  # keep every literal an int on 16-bit int
            consts[f"{k}_MUL"], consts[f"{k}_SHIFT"] = mul_shift(
                consts[f"{k}_MUL"] / 2 ** consts[f"{k}_SHIFT"]
            )
    # the schema bounds fall_limit_deg to 60 degrees, inside Q2.13's 4 rad
    consts["FALL_LIMIT"] = round(inputs.fall_limit_rad / ANGLE_LSB)
    if consts["FALL_LIMIT"] > INT16_MAX:
        raise ValueError("supervisor.fall_limit_deg: beyond Q2.13 (229 degrees)")
    for name, pair, frac in (("VEL_MAX", inputs.vel_max, 1), ("ACC_STEP", inputs.acc_max, dt)):
        vals = [round(v * frac / VEL_LSB) for v in pair]
        if any(v < 1 or v > INT16_MAX for v in vals):
            raise ValueError(f"trapezoid: {name.lower()} {list(pair)} outside Q3.12 (1..32767 LSB)")
        consts[f"{name}_X"], consts[f"{name}_Y"] = vals
    # torque mode's Coulomb feed-forward: F x clamp(w / w0, -1, 1) with F in Q5.10 N m, w0
    # in Q7.8 rad/s and the slope F / w0 in Q8, so that the step forms it as one 16-bit
    # product of the clamped speed (|w0 x slope| < 2^15: checked)
    ff = round(inputs.friction_ff_Nm / TORQUE_LSB) if inputs.mode != "wheel" else 0
    w0 = max(1, round(inputs.friction_ff_speed_rad_s / WRATE_LSB))
    slope = round(ff / w0 * 256)
    if w0 * slope > INT16_MAX or w0 > INT16_MAX:
        raise ValueError("motor.friction_ff_Nm / friction_ff_speed_rad_s: slope beyond 16 bits")
    consts["FRICTION_FF"], consts["FRICTION_W0"], consts["FRICTION_SLOPE"] = ff, w0, slope
    return consts, const_err
