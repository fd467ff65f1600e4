"""What the firmware fixes, for every Python module that needs it: one import site.

Python code that needs the control period, a Q format or the firmware's fault and state
names imports them from here, never writes them again. The values are the firmware's own,
read from the cffi extension (host/firmware/build.py exports the ``// @cffi-begin``
regions of the headers, integer ``#define``s included, with their values taken from the C
compiler), so that a change in C reaches Python without an edit here:

- the control period: ``OMB_CONTROL_PERIOD_US`` of firmware/core/gains_generated.h (written
  by ``omburo design --write`` from host/gains.toml's ``design.rate_hz``);
- the Q formats: ``OMB_*_FRAC`` of firmware/core/fixed.h;
- the core's modes and faults: ``enum omb_mode``, ``enum omb_fault`` of
  firmware/core/controller.h; the application's states and faults: ``enum app_state``,
  ``enum app_fault`` of firmware/app/app.h (names are the enumerators' without their
  prefix, in lower case).
"""

from __future__ import annotations

from omburo.host.firmware.loader import ffi, lib


def enum_names(c_type: str, prefix: str) -> dict[int, str]:
    """The enumerators of a C enum of the extension as ``{value: name}``.

    Parameters
    ----------
    c_type : str
        The enum's C type, e.g. ``"enum omb_fault"``.
    prefix : str
        The prefix the enumerators share (``"OMB_FAULT_"``), dropped from the names.

    Returns
    -------
    dict of int to str
        Values in increasing order, names in lower case (``{1: "fall_pitch", ...}``).
    """
    elements: dict[int, str] = ffi.typeof(c_type).elements
    return {v: elements[v].removeprefix(prefix).lower() for v in sorted(elements)}


def _constant(name: str) -> int:
    try:
        return int(getattr(lib, name))
    except AttributeError:
        raise ImportError(
            f"the firmware's cffi extension has no {name}: it was built from older C "
            "sources than this checkout's; rebuild it with `make setup`"
        ) from None


CONTROL_PERIOD_US: int = _constant("OMB_CONTROL_PERIOD_US")
"""The control period in microseconds (gains_generated.h, from host/gains.toml's rate_hz)."""
CONTROL_PERIOD_S: float = CONTROL_PERIOD_US * 1e-6
"""The control period in seconds."""
CONTROL_RATE_HZ: float = 1e6 / CONTROL_PERIOD_US
"""The control rate in hertz (Section II-D: 125 Hz)."""
ACTUATION_WHEEL: bool = bool(_constant("OMB_ACTUATION_WHEEL"))
"""True: the core's goal words are Moving Speed (32, wheel mode); False: Goal Torque (71)
(gains_generated.h, from host/gains.toml's motor.mode)."""
ACTUATION_MODE: str = "wheel" if ACTUATION_WHEEL else "torque"
"""The build's actuation mode by its motor.mode name: the design of this build is
``load_inputs(mode=ACTUATION_MODE)`` (host/design/inputs.py; host/design/variant.py builds the
mode host/gains.toml does not choose)."""

ANGLE_FRAC: int = _constant("OMB_ANGLE_FRAC")
"""theta, theta_corr: Q2.13 rad (fixed.h)."""
BRATE_FRAC: int = _constant("OMB_BRATE_FRAC")
"""dtheta: Q4.11 rad/s (fixed.h)."""
WRATE_FRAC: int = _constant("OMB_WRATE_FRAC")
"""dphi, psidot, motor speeds: Q7.8 rad/s (fixed.h)."""
VEL_FRAC: int = _constant("OMB_VEL_FRAC")
"""Velocities: Q3.12 m/s (fixed.h)."""
TORQUE_FRAC: int = _constant("OMB_TORQUE_FRAC")
"""u, tau: Q5.10 N m (fixed.h)."""

MODE_NAMES: dict[int, str] = enum_names("enum omb_mode", "OMB_MODE_")
"""The core's modes: 0 disarmed, 1 running, 2 fault (controller.h)."""
FAULT_NAMES: dict[int, str] = enum_names("enum omb_fault", "OMB_FAULT_")
"""The core's supervisor faults: none, fall_pitch, fall_roll, imu_stale, enc_stale."""
APP_STATE_NAMES: dict[int, str] = enum_names("enum app_state", "APP_STATE_")
"""The application's states: boot, run, fault (app.h)."""
APP_FAULT_NAMES: dict[int, str] = enum_names("enum app_fault", "APP_FAULT_")
"""Why the application stopped: none, core, imu_timeout, ... (app.h)."""

__all__ = [
    "ACTUATION_MODE",
    "ACTUATION_WHEEL",
    "ANGLE_FRAC",
    "APP_FAULT_NAMES",
    "APP_STATE_NAMES",
    "BRATE_FRAC",
    "CONTROL_PERIOD_S",
    "CONTROL_PERIOD_US",
    "CONTROL_RATE_HZ",
    "FAULT_NAMES",
    "MODE_NAMES",
    "TORQUE_FRAC",
    "VEL_FRAC",
    "WRATE_FRAC",
    "enum_names",
]
