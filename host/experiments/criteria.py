"""The criteria a run of one of the paper's experiments must meet to pass (exit status 0).

Each is written down from the paper's text, with its tolerance reasoned, in docs/fil.md ("The
criteria"); the numbers and the metrics they judge are in host/targets/metrics.py. The
same criteria judge every firmware and every target.
"""

from __future__ import annotations

from typing import Any

from omburo.host.targets.metrics import (
    LEAN_TOLERANCE_DEG,
    PAPER,
    TORQUE_RMS_LIMIT_NM,
    torque_within,
)
from omburo.host.targets.result import TILT_FELL_DEG
from omburo.host.targets.scenario import Scenario

CIRCLE_JUDGED_FROM_S = 15.0
"""The shortest station-keeping run whose circle is judged: released 3 degrees off, the
robot takes a few seconds to settle, and the circle is that of the last 10 s."""


def _criterion(name: str, value: Any, limit: Any, held: bool) -> dict[str, Any]:
    return {"name": name, "value": value, "limit": limit, "held": bool(held)}


def _judged(name: str, run: dict[str, Any]) -> bool:
    """Whether a run is judged at all: not an incline at or beyond the paper's largest."""
    return not (name == "incline" and run["gamma_deg"] >= PAPER["max_incline_deg"])


def criteria(name: str, runs: list[dict[str, Any]], scenarios: list[Scenario]) -> list[dict]:
    """What must hold for a run of experiment ``name`` to pass (exit status 0).

    - every run: the robot stayed up (tilt under ``TILT_FELL_DEG`` from the vertical) and
      the run lasted its duration (one cut short is a fall: ``Run.cut_short``);
    - every run without injected faults: the firmware raised no fault (a safety rule fired
      in a healthy run; runs with injected faults are judged by ``omburo faults``);
    - station keeping (Fig. 5): the circle of the last 10 s within the paper's 4.5 cm, when
      the run is long enough to have settled (>= 15 s: released 3 degrees off, it takes a
      few seconds), and over the same 10 s each motor's RMS torque within a load the servo
      can carry (``TORQUE_RMS_LIMIT_NM``; not judged where the target knows no torques);
    - disturbance (Fig. 6): recovered from every push within the paper's 3 s;
    - incline (Fig. 9): held on every slope below the paper's "around 30 degrees", and where
      held the lean within ``LEAN_TOLERANCE_DEG`` of eq. (13); a slope of 30 degrees or more
      is beyond what the paper's robot could do: reported, not judged (nor its fall).

    Each is written down from the paper's text, with its tolerance, in docs/fil.md ("The
    criteria"); the numbers are in host/targets/metrics.py.

    Returns
    -------
    list of dict
        ``{"name", "value", "limit", "held"}`` each (values in the name's unit).
    """
    out: list[dict[str, Any]] = []
    many = len(runs) > 1
    for r, sc in zip(runs, scenarios, strict=True):
        if not _judged(name, r):
            continue
        pre = f"{sc.name}: " if many else ""
        out.append(
            _criterion(f"{pre}max_tilt_deg", r["max_tilt_deg"], TILT_FELL_DEG, not r["fell"])
        )
        if r.get("cut_short"):  # the run stopped early: never a pass (issue 27)
            out.append(_criterion(f"{pre}ended_s", r["ended_s"], sc.duration_s, False))
        if not (sc.device_faults or sc.byte_faults):
            out.append(_criterion(f"{pre}firmware_faults", r["faults"], [], not r["faults"]))
        if sc.pushes:
            for i, rec in enumerate(r.get("recovery_times_s", [])):
                out.append(
                    _criterion(
                        f"{pre}recovery_time_s (push {i + 1})",
                        rec,
                        PAPER["recovery_time_s"],
                        rec is not None and rec <= PAPER["recovery_time_s"],
                    )
                )
    if name == "station-keeping" and scenarios[0].duration_s >= CIRCLE_JUDGED_FROM_S:
        d = runs[0]["circle_diameter_m"]
        out.append(
            _criterion(
                "circle_diameter_m", d, PAPER["circle_diameter_m"], d <= PAPER["circle_diameter_m"]
            )
        )
        rms = runs[0].get("torque_rms_Nm")  # None: the target knows no torques
        if rms is not None:
            out.append(_criterion("torque_rms_Nm", rms, TORQUE_RMS_LIMIT_NM, torque_within(rms)))
    if name == "incline":
        for r, sc in zip(runs, scenarios, strict=True):
            if _judged(name, r):
                out.append(_criterion(f"{sc.name}: held", r["held"], True, r["held"]))
                if r["held"]:  # a lean is a steady state's: only where the robot stood
                    off = abs(r["lean_deg"] - r["lean_eq13_deg"])
                    out.append(
                        _criterion(
                            f"{sc.name}: lean_error_deg (eq. 13)",
                            off,
                            LEAN_TOLERANCE_DEG,
                            off <= LEAN_TOLERANCE_DEG,
                        )
                    )
    return out
