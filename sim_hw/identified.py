"""The ``identified`` profile's values: what ``omburo identify`` fitted (issue 26).

Written by ``omburo identify --write`` (host/experiments/identify.py); do not edit.
These values are not sources: they are the realistic profile's uncertain values
(docs/model.md, "Every value: its source or its range") fitted, within the ranges
the sources bound, to one set of the paper's observations (``FIT['fitted_to']``) and
validated on others (``FIT['validation']``; docs/fidelity.md).
"""

from __future__ import annotations

from typing import Any

IDENTIFIED: dict[str, float] = {
    "armature.armature_kgm2": 0.007416915808217324,
    "current_loop.wheel_duty_gain_s": 0.0374983501246874,
    "gear_friction.coulomb_Nm": 0.09113904364418235,
    "gear_friction.load_friction": 0.32622431787986966,
    "gear_friction.static_Nm": 0.1415081174320852,
    "gear_friction.viscous_Nm_s": 0.059524464063461506,
    "imu_filter.time_constant_s": 14.966426165313246,
    "roller_friction.coefficient": 0.018792674481495648,
    "speed_report.speed_filter_s": 0.023521009988431076,
}
"""``imperfection.field`` -> value, applied on top of the realistic profile."""

FIT: dict[str, Any] = {
    "controller": "build/sketch/paper-controller/paper-controller.elf",
    "fitted_to": "station keeping: circle (about 4.5 cm) and theta2/theta1 frequency ratio (2)",
    "seed": 0,
    "station_keeping_s": 20.0,
    "hold_s": 0.3,
    "result": {"circle_cm": 4.560333, "frequency_ratio": 1.003496, "cost": 3.973394},
    "validation": [
        {"experiment": "disturbance", "metric": "recovery_time_s[0]", "paper": 3.0, "sim": 8.608},
        {"experiment": "disturbance", "metric": "recovery_time_s[1]", "paper": 3.0, "sim": 1.472},
        {
            "experiment": "incline",
            "metric": "rolled_m (slope 0 deg)",
            "paper": "some distance",
            "sim": 0.089798,
        },
        {
            "experiment": "incline",
            "metric": "lean_deg (slope 0 deg)",
            "paper": 0.0,
            "sim": -0.218447,
        },
        {"experiment": "incline", "metric": "held (slope 0 deg)", "paper": True, "sim": True},
        {
            "experiment": "incline",
            "metric": "rolled_m (slope 5 deg)",
            "paper": "some distance",
            "sim": 0.05698,
        },
        {
            "experiment": "incline",
            "metric": "lean_deg (slope 5 deg)",
            "paper": 3.290223,
            "sim": 3.195456,
        },
        {"experiment": "incline", "metric": "held (slope 5 deg)", "paper": True, "sim": True},
        {
            "experiment": "incline",
            "metric": "rolled_m (slope 10 deg)",
            "paper": "some distance",
            "sim": 0.155619,
        },
        {
            "experiment": "incline",
            "metric": "lean_deg (slope 10 deg)",
            "paper": 6.566166,
            "sim": 6.78552,
        },
        {"experiment": "incline", "metric": "held (slope 10 deg)", "paper": True, "sim": True},
        {
            "experiment": "incline",
            "metric": "rolled_m (slope 15 deg)",
            "paper": "some distance",
            "sim": 0.26821,
        },
        {
            "experiment": "incline",
            "metric": "lean_deg (slope 15 deg)",
            "paper": 9.813235,
            "sim": 10.349287,
        },
        {"experiment": "incline", "metric": "held (slope 15 deg)", "paper": True, "sim": True},
        {
            "experiment": "incline",
            "metric": "rolled_m (slope 20 deg)",
            "paper": "some distance",
            "sim": 0.38226,
        },
        {
            "experiment": "incline",
            "metric": "lean_deg (slope 20 deg)",
            "paper": 13.016202,
            "sim": 13.07649,
        },
        {"experiment": "incline", "metric": "held (slope 20 deg)", "paper": True, "sim": True},
        {
            "experiment": "incline",
            "metric": "rolled_m (slope 25 deg)",
            "paper": "some distance",
            "sim": 0.484622,
        },
        {
            "experiment": "incline",
            "metric": "lean_deg (slope 25 deg)",
            "paper": 16.158884,
            "sim": 15.831151,
        },
        {"experiment": "incline", "metric": "held (slope 25 deg)", "paper": True, "sim": True},
        {
            "experiment": "incline",
            "metric": "rolled_m (slope 30 deg)",
            "paper": "some distance",
            "sim": 1.46342,
        },
        {
            "experiment": "incline",
            "metric": "lean_deg (slope 30 deg)",
            "paper": 19.22382,
            "sim": 9.470044,
        },
        {"experiment": "incline", "metric": "held (slope 30 deg)", "paper": True, "sim": False},
    ],
    "not_validated": [
        {
            "experiment": "path-following",
            "reason": "target 'simavr' cannot honour scenario field "
            "'velocity': the robot file wires no telemetry_usart: "
            "nothing on this board takes a velocity reference",
        },
        {
            "experiment": "velocity-tracking",
            "reason": "target 'simavr' cannot honour scenario field "
            "'velocity': the robot file wires no telemetry_usart: "
            "nothing on this board takes a velocity reference",
        },
    ],
}
"""What the values were fitted to, with what result, and the held-out validation."""
