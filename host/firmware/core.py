"""Thin Python wrapper of the firmware's fixed-point controller core (firmware/core).

Two ways in:

- ``Core.step_raw(...)``: the sensor words exactly as the firmware gets them (Q2.13 angles,
  Q4.11 rates, MX-64 present position/speed words, freshness flags) -> the two goal-torque
  words and the fault code. No numpy, no allocation: a few microseconds per call, for the
  software-in-the-loop runner.
- ``Core.step(...)``: SI floats in, a ``StepResult`` with SI torques out (conversion through
  the same formats; slower, for tests and scripts).

Formats: firmware/core/fixed.h and docs/fixed-point.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from omburo.host.firmware.facts import (
    ANGLE_FRAC,
    BRATE_FRAC,
    FAULT_NAMES,
    MODE_NAMES,
    TORQUE_FRAC,
    VEL_FRAC,
    WRATE_FRAC,
)
from omburo.host.firmware.loader import ffi, lib
from omburo.protocol import mx64

__all__ = [
    "ANGLE_FRAC",
    "BOTH_FRESH",
    "BRATE_FRAC",
    "ENC_FRESH",
    "FAULT_NAMES",
    "IMU_FRESH",
    "MODE_NAMES",
    "TORQUE_FRAC",
    "VEL_FRAC",
    "WRATE_FRAC",
    "Core",
    "StepResult",
    "configure",
    "from_fix",
    "goal_word_to_units",
    "to_fix",
    "units_to_word",
]

IMU_FRESH = int(lib.OMB_IMU_FRESH)
ENC_FRESH = int(lib.OMB_ENC_FRESH)
BOTH_FRESH = IMU_FRESH | ENC_FRESH


def to_fix(value: float, frac: int) -> int:
    """value * 2^frac rounded half away from zero, saturated to int16 (as imu_input.c)."""
    if math.isnan(value):
        raise ValueError("NaN has no fixed-point value")
    scaled = value * (1 << frac)
    if scaled >= 32767.0:
        return 32767
    if scaled <= -32768.0:
        return -32768
    return int(scaled + 0.5) if scaled >= 0 else -int(-scaled + 0.5)


def from_fix(value: int, frac: int) -> float:
    return value / (1 << frac)


def goal_word_to_units(word: int) -> int:
    """MX-64 goal torque / present speed word -> signed units (bit 10 = CW = negative)."""
    return mx64.from_sign_magnitude(word)


def units_to_word(units: int) -> int:
    """Signed units (|units| <= 1023) -> sign + magnitude word."""
    if not -1023 <= units <= 1023:
        raise ValueError(f"MX-64 word magnitude is 10 bits, got {units}")
    return mx64.to_sign_magnitude(units)


def _assign(target: Any, name: str, value: object) -> None:
    """``target.name = value``, element by element for arrays (nested lists for gain)."""
    if isinstance(value, Sequence):
        field = getattr(target, name)
        if len(value) != len(field):
            raise ValueError(f"cfg.{name} has {len(field)} elements, got {len(value)}")
        for k, v in enumerate(value):
            if isinstance(v, Sequence):
                if len(v) != len(field[k]):
                    raise ValueError(f"cfg.{name}[{k}] has {len(field[k])} elements")
                for j, w in enumerate(v):
                    field[k][j] = int(w)
            else:
                field[k] = int(v)
    else:
        setattr(target, name, int(value))  # type: ignore[call-overload]


def configure(core: Any, **fields: object) -> None:
    """Change a C core's configuration, the one way the core allows (omb_core_configure).

    The core's ``cfg`` is read only: the step derives from it when it is written (whether
    it is the compiled-in configuration, which the step then has as constants), so a field
    written directly would not be seen consistently.

    Parameters
    ----------
    core : cdata ``omb_core_t *`` or ``omb_core_t``
        A core of the firmware extension (``Core.raw``, or ``app.core`` of the application).
    **fields
        ``omb_config_t`` fields and their new values: integers, pairs for the per-axis
        fields (``pi_kp=(0, 0)``), two rows of eight for ``gain``. The others are kept.

    Raises
    ------
    AttributeError
        For a name that is not a field of ``omb_config_t``.
    ValueError
        For an array of the wrong length.
    """
    if ffi.typeof(core).kind == "struct":
        core = ffi.addressof(core)  # a field of another struct (``app.core``)
    cfg = ffi.new("omb_config_t *", core.cfg)
    for name, value in fields.items():
        _assign(cfg, name, value)
    lib.omb_core_configure(core, cfg)


@dataclass(frozen=True)
class StepResult:
    goal_torque: tuple[int, int]  # MX-64 goal torque words (address 71)
    u: tuple[float, float]  # generalized forces, N m (before motor saturation)
    tau: tuple[float, float]  # motor torques commanded, N m (after saturation)
    torque_on: bool
    fault: int
    mode: int

    @property
    def fault_name(self) -> str:
        return FAULT_NAMES.get(self.fault, f"unknown({self.fault})")


class Core:
    """One instance of omb_core_t; the C owns all state (reset/arm bring it back)."""

    def __init__(self) -> None:
        self._c = ffi.new("omb_core_t *")
        self._o = ffi.new("omb_output_t *")
        lib.omb_core_init(self._c)
        self._step = lib.omb_core_step_raw

    # --- lifecycle
    def reset(self) -> None:
        lib.omb_core_reset(self._c)

    def arm(self) -> None:
        lib.omb_core_arm(self._c)

    def disarm(self) -> None:
        lib.omb_core_disarm(self._c)

    def configure(self, **fields: object) -> None:
        """Change configuration fields (``configure`` of this module: the core's setter)."""
        configure(self._c, **fields)

    def set_velocity(self, vx: float, vy: float) -> None:
        """Commanded velocity, m/s (clamped to cfg.vel_max by the core)."""
        lib.omb_core_set_velocity(self._c, to_fix(vx, VEL_FRAC), to_fix(vy, VEL_FRAC))

    # --- stepping
    def step_raw(
        self,
        theta1: int,
        theta2: int,
        dtheta1: int,
        dtheta2: int,
        pos1: int,
        pos2: int,
        speed1: int,
        speed2: int,
        flags: int = BOTH_FRESH,
    ) -> tuple[int, int, int]:
        """Raw words in; (goal word 1, goal word 2, fault) out."""
        o = self._o
        self._step(self._c, theta1, theta2, dtheta1, dtheta2, pos1, pos2, speed1, speed2, flags, o)
        g = o.goal_torque
        return g[0], g[1], o.fault

    def step(
        self,
        theta: tuple[float, float],
        dtheta: tuple[float, float],
        pos: tuple[int, int],
        speed: tuple[int, int] = (0, 0),
        imu_fresh: bool = True,
        enc_fresh: bool = True,
    ) -> StepResult:
        """SI body angles/rates, raw encoder words."""
        flags = (IMU_FRESH if imu_fresh else 0) | (ENC_FRESH if enc_fresh else 0)
        self._step(
            self._c,
            to_fix(theta[0], ANGLE_FRAC),
            to_fix(theta[1], ANGLE_FRAC),
            to_fix(dtheta[0], BRATE_FRAC),
            to_fix(dtheta[1], BRATE_FRAC),
            pos[0],
            pos[1],
            speed[0],
            speed[1],
            flags,
            self._o,
        )
        return self.last_output()

    def last_output(self) -> StepResult:
        o = self._o
        return StepResult(
            goal_torque=(o.goal_torque[0], o.goal_torque[1]),
            u=(from_fix(o.u[0], TORQUE_FRAC), from_fix(o.u[1], TORQUE_FRAC)),
            tau=(from_fix(o.tau[0], TORQUE_FRAC), from_fix(o.tau[1], TORQUE_FRAC)),
            torque_on=bool(o.torque_on),
            fault=int(o.fault),
            mode=int(o.mode),
        )

    # --- inspection (SI)
    @property
    def raw(self) -> object:
        """The omb_core_t cdata (the state is writable, e.g. for tests; cfg only through
        ``configure``)."""
        return self._c

    @property
    def mode(self) -> int:
        return int(self._c.mode)

    @property
    def fault(self) -> int:
        return int(self._c.fault)

    @property
    def theta_corr(self) -> tuple[float, float]:
        c = self._c.theta_corr
        return from_fix(c[0], ANGLE_FRAC), from_fix(c[1], ANGLE_FRAC)

    @property
    def vel_ref(self) -> tuple[float, float]:
        v = self._c.vel_ref
        return from_fix(v[0], VEL_FRAC), from_fix(v[1], VEL_FRAC)

    @property
    def psidot_ref(self) -> tuple[float, float]:
        v = self._c.psidot_ref
        return from_fix(v[0], WRATE_FRAC), from_fix(v[1], WRATE_FRAC)

    @property
    def enc_count(self) -> tuple[int, int]:
        e = self._c.enc_count
        return int(e[0]), int(e[1])
