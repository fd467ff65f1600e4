"""Step 0 of the design: ``host/gains.toml`` read and checked into :class:`DesignInputs`.

Every section and key of the file is listed in :data:`SCHEMA` with its type and range; an
unknown section or key (a typo such as ``[lqrr]`` or ``qq``), a wrong type or a value out of
range is refused with a ``ValueError`` naming the key, before any design is made (the
command line prints it as one line and exits 2). Ranges carry their reason beside them.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from omburo.sim_hw.plant.params import PlantParams

HERE = Path(__file__).resolve().parent.parent  # host/: gains.toml sits there
DEFAULT_TOML = HERE / "gains.toml"
HEADER_PATH = HERE.parent / "firmware" / "core" / "gains_generated.h"
"""The generated gains header the design writes (``omburo design --write``)."""

Check = Callable[[str, Any], Any]


# ------------------------------------------------------------------------------ value checks
def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def number(low: float, high: float, *, low_open: bool = False) -> Check:
    """A finite number in [low, high] (or (low, high] with ``low_open``), as float."""

    def check(key: str, v: Any) -> float:
        if not _is_number(v) or not math.isfinite(v):
            raise ValueError(f"{key}: need a finite number, got {v!r}")
        if v < low or v > high or (low_open and v == low):
            lo = "(" if low_open else "["
            raise ValueError(f"{key}: {v!r} is outside {lo}{low:g}, {high:g}]")
        return float(v)

    return check


def integer(low: int, high: int) -> Check:
    """An integer (not a bool, not a float) in [low, high]."""

    def check(key: str, v: Any) -> int:
        if not isinstance(v, int) or isinstance(v, bool):
            raise ValueError(f"{key}: need an integer, got {v!r}")
        if not low <= v <= high:
            raise ValueError(f"{key}: {v} is outside {low}..{high}")
        return v

    return check


def choice(*options: str) -> Check:
    def check(key: str, v: Any) -> str:
        if v not in options:
            raise ValueError(f"{key}: one of {', '.join(map(repr, options))}, got {v!r}")
        return str(v)

    return check


def boolean(key: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise ValueError(f"{key}: need true or false, got {v!r}")
    return v


def pair(item: Check) -> Check:
    """Two values [X, Y], each checked by ``item``."""

    def check(key: str, v: Any) -> tuple[Any, Any]:
        if not isinstance(v, list) or len(v) != 2:
            raise ValueError(f"{key}: need two values [X, Y], got {v!r}")
        return item(f"{key}[0]", v[0]), item(f"{key}[1]", v[1])

    return check


def triple(item: Check) -> Check:
    """Three values, each checked by ``item``."""

    def check(key: str, v: Any) -> tuple[Any, Any, Any]:
        if not isinstance(v, list) or len(v) != 3:
            raise ValueError(f"{key}: need three values, got {v!r}")
        return item(f"{key}[0]", v[0]), item(f"{key}[1]", v[1]), item(f"{key}[2]", v[2])

    return check


def weights(n: int) -> Check:
    """n diagonal weights or an n x n matrix of finite numbers, as an (n, n) array."""

    def check(key: str, v: Any) -> np.ndarray:
        rows = v if isinstance(v, list) else []
        flat = [x for r in rows for x in (r if isinstance(r, list) else [r])]
        arr = None
        if flat and all(_is_number(x) and math.isfinite(x) for x in flat):
            try:
                arr = np.asarray(v, dtype=float)
            except ValueError:  # ragged rows
                arr = None
        if arr is not None and arr.shape == (n,):
            arr = np.diag(arr)
        if arr is None or arr.shape != (n, n):
            raise ValueError(f"{key}: need {n} finite diagonal weights or an {n}x{n} matrix")
        return arr

    return check


# The file's keys: section -> key -> (check, required). Ranges and their reasons:
SCHEMA: dict[str, dict[str, tuple[Check, bool]]] = {
    "design": {
        # the step runs once per IMU filter packet; the GX4-25's base rate is 1000 Hz
        # (docs/reference/mip-gx4-25.md), so no faster than that; below 1 Hz nothing balances
        "rate_hz": (number(1.0, 1000.0), True),
        "method": (choice("discrete", "continuous"), False),
    },
    "plant": {},  # overrides of sim_hw.plant.params.PlantParams, checked by it (names and types)
    "lqr": {"q": (weights(6), True), "r": (weights(2), True)},
    "format": {
        # binary points of int16 gains: beyond 24 no gain of this robot is representable
        "gain_frac": (integer(1, 24), True),
        "pi_p_frac": (integer(1, 24), True),
        "pi_i_frac": (integer(1, 24), True),
    },
    "pi": {
        "method": (choice("lqr", "manual"), False),
        "q_position": (pair(number(0.0, 1e12)), False),
        "q_integral": (pair(number(0.0, 1e12)), False),
        "kp": (pair(number(-1e6, 1e6)), False),
        "ki": (pair(number(-1e6, 1e6)), False),
        # a correction of the lean larger than the fall limit would lean the robot into a
        # fall; the cross-check with supervisor.fall_limit_deg is below (60 degrees at most)
        "corr_max_deg": (number(0.0, 60.0, low_open=True), True),
        # kept by the PI as int32 2^-8 encoder counts: 10 m is far beyond any station keeping
        "pos_err_max_m": (pair(number(0.0, 10.0, low_open=True)), True),
    },
    "trapezoid": {
        # Q3.12 m/s holds up to 8 m/s (docs/fixed-point.md); the design checks the LSBs
        "vel_max": (pair(number(0.0, 7.99, low_open=True)), True),
        "acc_max": (pair(number(0.0, 100.0, low_open=True)), True),
    },
    "supervisor": {
        # |theta| beyond this: a fall. Q2.13 would hold up to 229 degrees, but a tilt past
        # 60 degrees is a body on its way to the floor (it lies there at 90): a larger
        # value would mean "never", so it is refused (a value of 230 once silently was)
        "fall_limit_deg": (number(0.0, 60.0, low_open=True), True),
        "imu_stale_periods": (integer(1, 200), True),
        "enc_stale_periods": (integer(1, 200), True),
    },
    "motor": {
        # what the law's output drives: "torque" (Goal Torque 71, torque control mode 70 = 1)
        # or "wheel" (Moving Speed 32, both Angle Limits 0: the servo's own speed loop)
        "mode": (choice("torque", "wheel"), False),
        # the goal word's magnitude limit: Goal Torque (71) or Moving Speed (32), both
        # bits 0-9 (docs/reference/dynamixel-mx64.md); also written to Torque Limit (34)
        "torque_limit_units": (integer(1, 1023), True),
        "dir": (pair(integer(-1, 1)), True),
        "speed_from_servo": (boolean, True),
        # torque mode: the gearbox's Coulomb friction fed forward on each motor's torque,
        # N m (at most 0.5: three times the largest sourced breakaway, docs/model.md), with
        # a linear sign below friction_ff_speed_rad_s (> 0; 10 rad/s is near the no-load
        # speed); 0 turns it off
        "friction_ff_Nm": (number(0.0, 0.5), False),
        "friction_ff_speed_rad_s": (number(0.0, 10.0, low_open=True), False),
    },
    "wheel": {
        # motor.mode = "wheel": the law's gains per axis, [theta, dtheta, dphi] of c = -k x
        # (rad/s of speed command per rad, per rad/s, per rad/s), tuned by
        # `omburo design --tune` (host/design/robust.py); |k| bounded by the int16 gains
        "k_x": (triple(number(-1e4, 1e4)), False),
        "k_y": (triple(number(-1e4, 1e4)), False),
        # in wheel mode these replace pi.kp, pi.ki (the PI over the speed-commanded loop),
        # format.gain_frac (the speed commands' gains are larger: fewer frac bits) and the
        # trapezoid's acc_max and pi.corr_max_deg (same checks as those keys)
        "kp": (pair(number(-1e6, 1e6)), False),
        "ki": (pair(number(-1e6, 1e6)), False),
        "gain_frac": (integer(1, 24), False),
        "acc_max": (pair(number(0.0, 100.0, low_open=True)), False),
        "corr_max_deg": (number(0.0, 60.0, low_open=True), False),
    },
}


def check_document(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Every section and key of the TOML document checked against :data:`SCHEMA`.

    Parameters
    ----------
    data : dict
        The parsed TOML document.

    Returns
    -------
    dict
        ``{section: {key: checked value}}`` for the keys present (numbers as float or int,
        pairs as tuples, weights as arrays); ``plant`` as given.

    Raises
    ------
    ValueError
        An unknown section or key, a missing required key, a wrong type or a value out of
        range, with the key named (``lqr.q``, ``supervisor.fall_limit_deg``).
    """
    unknown = sorted(set(data) - set(SCHEMA))
    if unknown:
        raise ValueError(
            f"[{unknown[0]}]: unknown section of the design file (known: {', '.join(SCHEMA)})"
        )
    out: dict[str, dict[str, Any]] = {}
    for section, keys in SCHEMA.items():
        given = data.get(section, {})
        if not isinstance(given, dict):
            raise ValueError(f"[{section}]: must be a table, got {given!r}")
        if section == "plant":
            known = {f.name for f in fields(PlantParams)}
            bad = sorted(set(given) - known)
            if bad:
                raise ValueError(
                    f"plant.{bad[0]}: unknown plant parameter (sim_hw/plant/params.py)"
                )
            out[section] = dict(given)
            continue
        bad = sorted(set(given) - set(keys))
        if bad:
            raise ValueError(f"{section}.{bad[0]}: unknown key (known: {', '.join(keys)})")
        checked: dict[str, Any] = {}
        for key, (check, required) in keys.items():
            if key not in given:
                if required:
                    raise ValueError(f"{section}.{key}: missing")
                continue
            checked[key] = check(f"{section}.{key}", given[key])
        out[section] = checked
    return out


@dataclass(frozen=True)
class DesignInputs:
    """What the design starts from, checked: SI units unless the name says otherwise.

    ``Q`` is (6, 6) on x = [theta1, theta2, dtheta1, dtheta2, dphi1, dphi2] (rad, rad/s),
    ``R`` (2, 2) on u = [u1, u2] (N m); pairs are (X, Y) axes.
    """

    rate_hz: float
    method: str
    plant: PlantParams
    Q: np.ndarray
    R: np.ndarray
    gain_frac: int
    pi_p_frac: int
    pi_i_frac: int
    kp: tuple[float, float]
    ki: tuple[float, float]
    pi_method: str
    q_position: tuple[float, float]
    q_integral: tuple[float, float]
    corr_max_rad: float
    pos_err_max_m: tuple[float, float]
    vel_max: tuple[float, float]
    acc_max: tuple[float, float]
    fall_limit_rad: float
    imu_stale_periods: int
    enc_stale_periods: int
    torque_limit_units: int
    motor_dir: tuple[int, int]
    speed_from_servo: bool
    mode: str = "torque"
    friction_ff_Nm: float = 0.0
    friction_ff_speed_rad_s: float = 0.19
    wheel_k: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    source: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def dt(self) -> float:
        """The control period, s."""
        return 1.0 / self.rate_hz

    @property
    def period_us(self) -> int:
        """The control period in whole microseconds (OMB_CONTROL_PERIOD_US)."""
        return round(1e6 / self.rate_hz)


def inputs_from_dict(data: dict[str, Any]) -> DesignInputs:
    """Check the TOML document (:func:`check_document`) and make the design's inputs.

    Parameters
    ----------
    data : dict
        The parsed ``gains.toml``.

    Returns
    -------
    DesignInputs

    Raises
    ------
    ValueError
        Any refused key or combination, with the key named.
    """
    c = check_document(data)
    d, pi, sv, mo = c["design"], c["pi"], c["supervisor"], c["motor"]
    method = d.get("method", "discrete")
    pi_method = pi.get("method", "lqr")
    if pi_method == "lqr" and method != "discrete":
        raise ValueError(
            "pi.method = 'lqr' designs on the sampled model: it needs "
            "design.method = 'discrete' (or use pi.method = 'manual')"
        )
    needed = ("q_position", "q_integral") if pi_method == "lqr" else ("kp", "ki")
    for key in needed:
        if key not in pi:
            raise ValueError(f"pi.{key}: missing (needed by pi.method = {pi_method!r})")
    if any(v == 0 for v in mo["dir"]):
        raise ValueError(f"motor.dir: two values, each +1 or -1, got {list(mo['dir'])!r}")
    if pi["corr_max_deg"] >= sv["fall_limit_deg"]:
        raise ValueError(
            f"pi.corr_max_deg = {pi['corr_max_deg']:g} must stay below "
            f"supervisor.fall_limit_deg = {sv['fall_limit_deg']:g}"
        )
    if abs(1e6 / d["rate_hz"] - round(1e6 / d["rate_hz"])) > 1e-6:
        # the firmware counts its period in whole microseconds: the gains are designed for
        # exactly the period it runs at, or not at all
        raise ValueError(
            f"design.rate_hz: {d['rate_hz']:g} Hz is not a whole number of microseconds per "
            f"period (1e6 / {d['rate_hz']:g} = {1e6 / d['rate_hz']:.4f} us)"
        )
    zero = (0.0, 0.0)
    mode = mo.get("mode", "torque")
    wheel = c.get("wheel", {})
    wheel_k = None
    if mode == "wheel":
        for key in SCHEMA["wheel"]:
            if key not in wheel:
                raise ValueError(f"wheel.{key}: missing (needed by motor.mode = 'wheel')")
        if method != "discrete":
            raise ValueError("motor.mode = 'wheel' is designed sampled: design.method = 'discrete'")
        if wheel["corr_max_deg"] >= sv["fall_limit_deg"]:
            raise ValueError("wheel.corr_max_deg must stay below supervisor.fall_limit_deg")
        wheel_k = (wheel["k_x"], wheel["k_y"])
        # the wheel-mode values in place of the torque design's (the [wheel] comments)
        pi_method = "manual"
        pi = {**pi, "kp": wheel["kp"], "ki": wheel["ki"], "corr_max_deg": wheel["corr_max_deg"]}
        c["format"] = {**c["format"], "gain_frac": wheel["gain_frac"]}
        c["trapezoid"] = {**c["trapezoid"], "acc_max": wheel["acc_max"]}
    return DesignInputs(
        rate_hz=d["rate_hz"],
        method=method,
        plant=PlantParams.from_dict(c["plant"]),
        Q=c["lqr"]["q"],
        R=c["lqr"]["r"],
        gain_frac=c["format"]["gain_frac"],
        pi_p_frac=c["format"]["pi_p_frac"],
        pi_i_frac=c["format"]["pi_i_frac"],
        kp=pi["kp"] if pi_method == "manual" else zero,
        ki=pi["ki"] if pi_method == "manual" else zero,
        pi_method=pi_method,
        q_position=pi["q_position"] if pi_method == "lqr" else zero,
        q_integral=pi["q_integral"] if pi_method == "lqr" else zero,
        corr_max_rad=math.radians(pi["corr_max_deg"]),
        pos_err_max_m=pi["pos_err_max_m"],
        vel_max=c["trapezoid"]["vel_max"],
        acc_max=c["trapezoid"]["acc_max"],
        fall_limit_rad=math.radians(sv["fall_limit_deg"]),
        imu_stale_periods=sv["imu_stale_periods"],
        enc_stale_periods=sv["enc_stale_periods"],
        torque_limit_units=mo["torque_limit_units"],
        motor_dir=mo["dir"],
        speed_from_servo=mo["speed_from_servo"],
        mode=mode,
        friction_ff_Nm=mo.get("friction_ff_Nm", 0.0),
        friction_ff_speed_rad_s=mo.get("friction_ff_speed_rad_s", 0.19),
        wheel_k=wheel_k,
        source=data,
    )


def read_toml(path: Path | None = None) -> dict[str, Any]:
    """The TOML document at ``path`` (default ``host/gains.toml``); a syntax error is a
    ValueError naming the file."""
    path = DEFAULT_TOML if path is None else Path(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None


def load_inputs(path: Path | None = None, mode: str | None = None) -> DesignInputs:
    """:func:`inputs_from_dict` of the file at ``path`` (default ``host/gains.toml``).

    Parameters
    ----------
    path : Path, optional
        The design file; default ``host/gains.toml``.
    mode : {"torque", "wheel"}, optional
        ``motor.mode`` in place of the file's: the same file's design for the other actuation
        mode (host/design/variant.py builds it; its tests run on it). Default: the file's.
    """
    data = read_toml(path)
    if mode is not None:
        data = {**data, "motor": {**data.get("motor", {}), "mode": mode}}
    return inputs_from_dict(data)


def default_toml_dict() -> dict[str, Any]:
    """The committed ``host/gains.toml``, parsed."""
    return read_toml(DEFAULT_TOML)
