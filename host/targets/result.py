"""What every target returns: ``Run``, the same arrays and the same firmware record whatever
ran the firmware (host/targets/), and the metrics of the paper's criteria computed from it.

The firmware's faults are ``FirmwareFault`` (host/firmware/faults.py: decoded once, named
everywhere); ``firmware`` holds what the firmware reported at the end of the run in one
shape for every target that runs the whole firmware (``FirmwareRecord``), None for ``sil``
(the core alone: its faults are in ``faults``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from omburo.host.firmware.facts import ACTUATION_WHEEL
from omburo.host.firmware.faults import FirmwareFault, describe, fault_names
from omburo.host.targets.metrics import (
    CIRCLE_WINDOW_S,
    LEAN_WINDOW_S,
    circle_diameter,
    held,
    incline_lean,
    path_rms_error,
    recovery_times,
    torque_rms,
)
from omburo.host.targets.scenario import Scenario
from omburo.sim_hw.plant import kinematics
from omburo.sim_hw.plant.incline import eq13_lean
from omburo.sim_hw.plant.params import PAPER as PARAMS

# What a target may record beyond the Run's arrays, in run.extra["log"] (arrays of N rows;
# the CSV columns of host/experiments/logs.py of the same names).
TARGET_COLUMNS = (
    "goal_torque_1_word",
    "goal_torque_2_word",
    "u1_Nm",
    "u2_Nm",
    "motor_torque_1_Nm",
    "motor_torque_2_Nm",
)

Progress = Callable[[float], None]


class Watch(Protocol):
    """What a real-time run hands a watcher as it goes (host/live.py's ``LiveView``, the
    ``--foxglove`` view): each call must return at once, whatever the watcher does."""

    def offer_state(self, t_s: float, state: Sequence[float], xy: Sequence[float]) -> None:
        """The robot's state (q and its rates, docs/model.md) and contact point (m)."""

    def offer_telemetry(self, data: bytes) -> None:
        """Bytes the firmware sent on its telemetry port."""


"""Called with a run's simulated time (s), about once a simulated second (``Target.run``)."""

TILT_FELL_DEG = 45.0  # beyond this the robot is on the ground, whatever the firmware does


@dataclass(frozen=True)
class FirmwareRecord:
    """What the whole firmware reported at the end of a run, the same on every target.

    Attributes
    ----------
    state : str
        The application's state (``enum app_state``: boot, run, fault), or ``no telemetry``.
    fault : FirmwareFault or None
        Why it turned the torque off (None: it did not).
    fault_id, fault_info : int
        What the fault is about (app.h ``enum app_fault``: the servo, the MIP command, the
        error byte, the core's fault...); ``fault_detail`` says it in words.
    counters : dict of str to int
        The telemetry frame's error counters (``COUNTER_NAMES``, docs/telemetry.md), as its
        last frame carried them.
    torque_off_s : float or None
        When the firmware first turned the torque off (s of the run), None: never.
    telemetry_frames : int
        Good telemetry frames the engineer's PC received.
    """

    state: str
    fault: FirmwareFault | None
    fault_id: int
    fault_info: int
    counters: dict[str, int]
    torque_off_s: float | None
    telemetry_frames: int

    @property
    def fault_detail(self) -> str:
        """The fault with its id and info in words (``servo_error: servo 1, ...``)."""
        return describe(self.fault.app, self.fault_id, self.fault_info) if self.fault else "none"

    def to_json(self) -> dict[str, Any]:
        """The record as JSON-able data, the fault by name."""
        return {
            "app_state": self.state,
            "app_fault": self.fault.name if self.fault else "none",
            "app_fault_detail": self.fault_detail,
            "counters": dict(self.counters),
            "torque_off_s": self.torque_off_s,
            "telemetry_frames": self.telemetry_frames,
        }


@dataclass
class Run:
    """What any target records: the same arrays whatever ran the firmware."""

    scenario: Scenario
    t: np.ndarray  # s, one row per control period
    state: np.ndarray  # N x 8 plant state
    xy: np.ndarray  # N x 2 wheel position (m)
    v_cmd: np.ndarray  # N x 2 commanded velocity (m/s)
    imu_pitch_roll: np.ndarray  # N x 2 what the IMU reported (rad), bias included
    attitude: np.ndarray  # N x 2 true pitch, roll of the body from the gravity vertical (rad)
    faults: set[FirmwareFault] = field(default_factory=set)  # every fault seen in the run
    lifted_off: bool = False
    slip_time_s: float = 0.0
    max_friction_ratio: float = 0.0
    firmware: FirmwareRecord | None = None  # None: the core alone (sil)
    # N x 2 the motors' torques (N m, servo 1 then 2): what the firmware commanded (its u
    # through the gear, tau = T^T u) where it commands torques and the target knows them,
    # else what the simulated servos applied (a firmware in wheel mode); NaN rows: unknown
    # there; None: the target knows neither (``metrics.torque_rms``, docs/fil.md's criteria)
    motor_torque: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)  # the target's own figures

    def cut_short(self) -> bool:
        """The log ends more than a control period before the scenario's duration (its last
        row is one period before the end: the rows are the periods' starts)."""
        from omburo.host.firmware.facts import CONTROL_PERIOD_S  # the firmware's C, loaded

        return float(self.t[-1]) < self.scenario.duration_s - 2.0 * CONTROL_PERIOD_S

    def tilt_deg(self) -> np.ndarray:
        """Tilt from the gravity vertical (on a slope the model's theta is from the normal)."""
        return np.degrees(np.max(np.abs(self.attitude), axis=1))

    def recovery_times(self) -> list[float | None]:
        """Per push: time until the robot is back to what it did before the push (Section
        V-B: "regained its balance and went back to the original position"), judged until
        the next push; None: never (``metrics.recovery_times``, docs/fil.md's criteria)."""
        return recovery_times(self.t, self.xy, self.tilt_deg(), [p.t for p in self.scenario.pushes])

    def released(self) -> Run:
        """The run from the release of a held start on (``Scenario.hold_s``): what the
        metrics judge. Without a hold, the run itself."""
        hold = self.scenario.hold_s
        if hold <= 0.0 or self.t[0] >= hold:
            return self
        keep = self.t >= hold
        arrays = ("t", "state", "xy", "v_cmd", "imu_pitch_roll", "attitude")
        cut = {name: getattr(self, name)[keep] for name in arrays}
        if self.motor_torque is not None:
            cut["motor_torque"] = self.motor_torque[keep]
        return replace(self, **cut)

    def metrics(self) -> dict[str, Any]:
        """The run's metrics, from the release on (``released``)."""
        return self.released()._metrics()

    def _metrics(self) -> dict[str, Any]:
        sc = self.scenario
        tilt = self.tilt_deg()
        last = self.t >= self.t[-1] - CIRCLE_WINDOW_S
        ended = float(self.t[-1])
        cut_short = self.cut_short()
        m: dict[str, Any] = {
            "circle_diameter_m": circle_diameter(self.xy[last]),
            # over the circle's window: what the motors carried while the robot stood
            "torque_rms_Nm": torque_rms(
                None if self.motor_torque is None else self.motor_torque[last]
            ),
            "max_tilt_deg": float(np.max(tilt)),
            # a run that stopped before its duration stopped because the body lay on the
            # ground (every target ends a run there; sil before logging the state that
            # crossed): a fall, whatever tilt the log kept (issue 27)
            "fell": bool(np.any(tilt > TILT_FELL_DEG)) or cut_short,
            "ended_s": ended,
            "cut_short": cut_short,
            "final_position_m": [float(self.xy[-1, 0]), float(self.xy[-1, 1])],
            "final_distance_m": float(np.hypot(*self.xy[-1])),
            "faults": fault_names(self.faults),
            "lifted_off": self.lifted_off,
            "slip_time_s": self.slip_time_s,
            "max_friction_ratio": self.max_friction_ratio,
        }
        if sc.pushes:
            m["recovery_times_s"] = self.recovery_times()
        if sc.velocity is not None:
            m["velocity_rms_error_mps"] = self.velocity_rms_error()
        if sc.reference_path is not None:
            m["path_rms_error_m"] = self.path_rms_error()
        if sc.incline.gamma > 0 or sc.name.startswith("incline"):
            m.update(self.incline_metrics())
        return m

    def velocity(self) -> np.ndarray:
        return np.gradient(self.xy, self.t, axis=0)

    def velocity_rms_error(self) -> float:
        """RMS of (wheel velocity - command) over the plateaus, once the trapezoid has ramped
        up (from 1.5 s after each change of command until the next change)."""
        v = self.velocity()
        cmd = self.v_cmd
        changes = np.nonzero(np.any(np.diff(cmd, axis=0) != 0, axis=1))[0] + 1
        plateau = np.zeros(len(self.t), dtype=bool)
        bounds = [*changes.tolist(), len(self.t)]
        for a, b in itertools.pairwise(bounds):
            if np.any(cmd[a] != 0):
                plateau[a:b] = self.t[a:b] >= self.t[a] + 1.5
        if not plateau.any():
            return float("nan")
        err = v[plateau] - cmd[plateau]
        return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))

    def path_rms_error(self) -> float:
        """RMS distance between the wheel and where the reference path is at the same time."""
        ref = np.array([self.scenario.reference_path(t) for t in self.t])  # type: ignore[misc]
        return path_rms_error(self.t, self.xy, ref)

    def incline_metrics(self) -> dict[str, Any]:
        """Steady lean of the centre of mass over the last ``LEAN_WINDOW_S`` against eq. (13),
        and whether the robot held its position (``metrics.held``). The lean is the true
        pitch's (``attitude``: the model's theta is the centre-of-mass line's angle,
        ``com_offset_tilt_rad``), as every metric is taken from the simulated robot's true
        state whatever the firmware: one that reports no attitude (a foreign one) is judged
        alike (issue 28; from the IMU's reading it was the CoM offset's tilt)."""
        sc = self.scenario
        steady = self.t >= self.t[-1] - LEAN_WINDOW_S
        lean = incline_lean(self.attitude[steady, 0], 0.0, 0.0)
        kept = held(self.t, self.xy, self.tilt_deg(), TILT_FELL_DEG)
        return {
            "gamma_deg": round(math.degrees(sc.incline.gamma), 9),
            "lean_deg": math.degrees(lean),
            "lean_eq13_deg": math.degrees(eq13_lean(PARAMS, sc.incline.gamma)),
            "rolled_m": float(np.max(np.abs(self.xy[:, 0] - self.xy[0, 0]))),
            **kept,
        }


def commanded_motor_torque(params: Any, u: np.ndarray) -> np.ndarray | None:
    """Each motor's torque the firmware commanded: its law output u through the gear.

    Parameters
    ----------
    params : PlantParams
        The robot's parameters (the gear ratio of eq. 1).
    u : numpy.ndarray
        The law's output over the run, shape (2, n), N m.

    Returns
    -------
    numpy.ndarray or None
        Motor torques, shape (n, 2), N m; None for a wheel-mode build (`motor.mode =
        "wheel"` in host/gains.toml, `ACTUATION_WHEEL`), whose u are speed commands: a run
        without motor torques is not judged by station keeping's torque criterion.
    """
    if ACTUATION_WHEEL:
        return None
    return kinematics.motor_torques_from_u(params, u).T
