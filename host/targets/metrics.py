"""Metrics of a run, in the paper's terms (Section V)."""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from typing import Any

import numpy as np

from omburo.sim_hw.plant.params import MX64

Point = tuple[float, float]


def _circle_two(a: Point, b: Point) -> tuple[float, float, float]:
    cx, cy = (a[0] + b[0]) / 2, (a[1] + b[1]) / 2
    return cx, cy, math.hypot(a[0] - cx, a[1] - cy)


def _circle_three(a: Point, b: Point, c: Point) -> tuple[float, float, float] | None:
    ax, ay = a
    bx, by = b
    cx, cy = c
    d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    if abs(d) < 1e-18:
        return None  # collinear: the two-point circle of the farthest pair covers them
    ux = (
        (ax**2 + ay**2) * (by - cy) + (bx**2 + by**2) * (cy - ay) + (cx**2 + cy**2) * (ay - by)
    ) / d
    uy = (
        (ax**2 + ay**2) * (cx - bx) + (bx**2 + by**2) * (ax - cx) + (cx**2 + cy**2) * (bx - ax)
    ) / d
    return ux, uy, math.hypot(ax - ux, ay - uy)


def _inside(circle: tuple[float, float, float], p: Point) -> bool:
    return math.hypot(p[0] - circle[0], p[1] - circle[1]) <= circle[2] * (1 + 1e-12) + 1e-15


def smallest_enclosing_circle(points: Sequence[Point]) -> tuple[float, float, float]:
    """Centre x, centre y and radius of the smallest circle holding every point.

    Welzl's algorithm in its iterative form (expected linear time); the shuffle uses a
    fixed seed so the result does not depend on anything but the points.
    """
    pts = [(float(x), float(y)) for x, y in points]
    if not pts:
        raise ValueError("smallest_enclosing_circle: no points")
    random.Random(0).shuffle(pts)
    c = (pts[0][0], pts[0][1], 0.0)
    for i, p in enumerate(pts):
        if _inside(c, p):
            continue
        c = (p[0], p[1], 0.0)
        for j in range(i):
            q = pts[j]
            if _inside(c, q):
                continue
            c = _circle_two(p, q)
            for k in range(j):
                s = pts[k]
                if _inside(c, s):
                    continue
                three = _circle_three(p, q, s)
                if three is None:
                    pairs = [_circle_two(p, q), _circle_two(p, s), _circle_two(q, s)]
                    c = max(pairs, key=lambda cc: cc[2])
                else:
                    c = three
    return c


def circle_diameter(xy: np.ndarray) -> float:
    """Diameter (m) of the smallest circle that holds the wheel trajectory ``xy`` (N x 2)."""
    # Consecutive samples at 125 Hz are often identical to the encoder's resolution; the
    # circle only depends on the distinct points.
    unique = np.unique(np.round(np.asarray(xy, dtype=float), 9), axis=0)
    return 2.0 * smallest_enclosing_circle([tuple(p) for p in unique])[2]


# -- the paper's criteria (Section V), as pure functions of the recorded arrays ----------------
# docs/fil.md ("The criteria") gives each one from the paper's text with its tolerance.

PAPER = {
    # V-A, Fig. 5: "a nearly circular region ... with a diameter of about 4.5 cm"
    "circle_diameter_m": 0.045,
    # V-B, Fig. 6: "went back to the original position within 3 seconds"
    "recovery_time_s": 3.0,
    # V-E: "The largest feasible inclination angle is around 30 degrees"
    "max_incline_deg": 30.0,
}

# Station keeping is judged on the last 10 s of the run: the paper's robot was released out
# of balance and "quickly" corrected (Fig. 5); 10 s hold several periods of a limit cycle
# slower than 1 Hz.
CIRCLE_WINDOW_S = 10.0

# Push recovery (V-B): "It regained its balance and went back to the original position within
# 3 seconds". The original position and the balance are what the robot did while it stood
# before the push: from 3 s (the paper's own time to recover) after the release or the
# previous push, up to the push. All of that time, not a fixed few seconds: a limit cycle's
# period can be longer than that (the realistic robot's is about 7.5 s; 3 s held less than
# half of it and its tilt's range, and the next peak of its own cycle read as "not back").
RECOVERY_SETTLE_S = PAPER["recovery_time_s"]
# Back: within the circle of that time grown by 2 cm, or within a circle of the paper's own
# 4.5 cm around its centre when that is larger (the paper's robot, back in its 4.5 cm cycle,
# was back). The 2 cm: the cycle's amplitude varies from one period to the next, and a
# centre taken from a few periods lies up to a fraction of a cycle's radius (2.25 cm for the
# paper's) off the next periods' centre.
RECOVERY_MARGIN_M = 0.02
# Balance regained: the tilt no more than 1.25 times the largest of that time (the amplitude
# of a cycle varies by less than a quarter from one period to the next in the runs of
# docs/fil.md), and at least 1 degree (the body leans about a degree to put an offset centre
# of mass over the wheel and to carry the IMU's bias, Fig. 5(b)).
RECOVERY_TILT_FACTOR = 1.25
RECOVERY_TILT_FLOOR_DEG = 1.0

# Incline (V-E): "It first rolled down the slope for some distance but was still able to
# quickly balance itself and eventually keeping its position within some area". The only area
# the paper gives a size for is station keeping's: held is station keeping's criterion on the
# slope, the circle of the last ``CIRCLE_WINDOW_S`` within the paper's 4.5 cm (and no fall).
# Not a speed limit: the realistic robot's cycle on the flat has a period of about 7.5 s
# (0.13 Hz, `omburo fidelity`), and its wheel moves at up to 2 cm/s and drifts for seconds at
# a time while its circle stays 1.9 cm. A creep of 4.5 mm/s leaves the circle within the window.
# The steady lean against eq. (13): within 1 degree, the size of the IMU bias the paper's
# robot carried into its measured lean (Fig. 5(b): both angles settle about a degree off zero;
# Fig. 9(d) compares eq. (13) with that measured range).
LEAN_TOLERANCE_DEG = 1.0
LEAN_WINDOW_S = 3.0

# The motors' torques while the robot stands (the paper gives no figure: a load the servos
# can carry, as the paper's robot's did for its whole runs). ROBOTIS: the stall torque is an
# instant's or a standstill's, and robots are designed for loads of at most a fifth of it
# (docs/reference/dynamixel-mx64.md, "Specifications"). A load here is each motor's RMS
# torque over the judged window: the winding's copper loss, what heats a motor, goes with
# the current squared and the current with the torque, so the RMS is the steady torque that
# heats it alike, a steady lean and a chatter together. At the robot's 14.4 V battery the
# MX-64's stall torque is 7.11 N m (sim_hw/plant/params.py, MX64), the limit 1.42 N m.
# Standing asks far less: the body's weight over a 5 mm offset of its centre of mass is
# m_b g d = 1.13 kg x 9.81 m/s^2 x 0.005 m = 0.06 N m, and its gravity torque at 2 degrees
# of tilt m_b g l sin(2 deg) = 0.10 N m (Table II's m_b, l); a motor whose torque swings at
# the control rate near the firmware's 6.5 N m limit (a chatter the circle does not see,
# docs/fil.md) is over it.
TORQUE_LOAD_FRACTION = 0.2
TORQUE_RMS_LIMIT_NM = TORQUE_LOAD_FRACTION * MX64.stall_torque_Nm


def torque_rms(tau: np.ndarray | None) -> list[float] | None:
    """RMS torque (N m) of each motor over the rows of ``tau`` (N x 2, NaN: unknown rows).

    Returns
    -------
    list of float or None
        ``[servo 1, servo 2]``; None when no row is known (a target that does not know the
        torques, or an empty window).
    """
    if tau is None:
        return None
    tau = np.asarray(tau, dtype=float).reshape(-1, 2)
    known = ~np.any(np.isnan(tau), axis=1)
    if not known.any():
        return None
    return [float(v) for v in np.sqrt(np.mean(tau[known] ** 2, axis=0))]


def torque_within(rms: list[float] | None, limit_Nm: float = TORQUE_RMS_LIMIT_NM) -> bool:
    """Whether both motors' RMS torques are within ``limit_Nm`` (unknown: not judged, True)."""
    return rms is None or max(rms) <= limit_Nm


def recovery_times(
    t: np.ndarray, xy: np.ndarray, tilt_deg: np.ndarray, push_times_s: Sequence[float]
) -> list[float | None]:
    """Per push: the time (s) until the robot is back to what it did before it; None: never.

    Parameters
    ----------
    t : numpy.ndarray, shape (N,)
        Sample times (s).
    xy : numpy.ndarray, shape (N, 2)
        Wheel position (m).
    tilt_deg : numpy.ndarray, shape (N,)
        Tilt of the body from the gravity vertical (deg).
    push_times_s : sequence of float
        When each push starts (s), increasing.

    Returns
    -------
    list of float or None
        Per push, judged until the next push (or the end): the time from the push after which
        the wheel stays within the band of ``RECOVERY_MARGIN_M`` (and the paper's circle)
        around the circle of the time it stood before it (from ``RECOVERY_SETTLE_S`` after
        the start or the previous push), and the tilt within
        ``RECOVERY_TILT_FACTOR`` of its largest there (at least ``RECOVERY_TILT_FLOOR_DEG``);
        0.0 when it never left; None when it was still out at the end.
    """
    t = np.asarray(t, dtype=float)
    xy = np.asarray(xy, dtype=float)
    tilt = np.asarray(tilt_deg, dtype=float)
    index = np.arange(len(t))
    starts = [int(np.searchsorted(t, p)) for p in push_times_s]
    out: list[float | None] = []
    for i, push_t in enumerate(push_times_s):
        k0 = starts[i]
        k1 = starts[i + 1] if i + 1 < len(starts) else len(t)
        if k0 >= k1:
            out.append(None)
            continue
        since = push_times_s[i - 1] if i > 0 else float(t[0])
        before = (t >= since + RECOVERY_SETTLE_S) & (index < k0)
        if before.any():
            cx, cy, rad = smallest_enclosing_circle(xy[before])
            tilt_limit = max(
                RECOVERY_TILT_FLOOR_DEG, RECOVERY_TILT_FACTOR * float(np.max(tilt[before]))
            )
        else:
            # pushed before it stood 3 s: where it was the sample before the push
            (cx, cy), rad, tilt_limit = xy[max(k0 - 1, 0)], 0.0, RECOVERY_TILT_FLOOR_DEG
        band = max(rad + RECOVERY_MARGIN_M, PAPER["circle_diameter_m"] / 2)
        dist = np.hypot(xy[k0:k1, 0] - cx, xy[k0:k1, 1] - cy)
        bad = np.nonzero((tilt[k0:k1] > tilt_limit) | (dist > band))[0]
        if len(bad) == 0:
            out.append(0.0)
        elif bad[-1] == k1 - k0 - 1:
            out.append(None)
        else:
            out.append(float(t[k0 + bad[-1] + 1] - push_t))
    return out


def path_rms_error(t: np.ndarray, xy: np.ndarray, reference: np.ndarray) -> float:
    """RMS distance (m) between the wheel ``xy`` (N x 2) and the reference ``reference``
    (N x 2, where the path is at the same times ``t``)."""
    if not len(t) == len(xy) == len(reference):
        raise ValueError("path_rms_error: xy and reference differ in length")
    d = np.asarray(xy, dtype=float) - np.asarray(reference, dtype=float)
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def held(t: np.ndarray, xy: np.ndarray, tilt_deg: np.ndarray, fell_deg: float) -> dict[str, Any]:
    """Whether the robot kept its position at the end of a run (V-E), and the circle it kept.

    Parameters
    ----------
    t, xy, tilt_deg : numpy.ndarray
        Times (s), wheel position (m, N x 2), tilt from the vertical (deg) of the whole run.
    fell_deg : float
        A tilt beyond this anywhere in the run is a fall.

    Returns
    -------
    dict
        ``held_circle_m``: the diameter of the circle of the last ``CIRCLE_WINDOW_S``;
        ``held``: not fallen and that circle within the paper's station-keeping circle.
    """
    t = np.asarray(t, dtype=float)
    circle = circle_diameter(np.asarray(xy)[t >= t[-1] - CIRCLE_WINDOW_S])
    up = not bool(np.any(np.asarray(tilt_deg) > fell_deg))
    return {"held_circle_m": circle, "held": up and circle <= PAPER["circle_diameter_m"]}


def incline_lean(imu_pitch_rad: np.ndarray, imu_bias_rad: float, com_tilt_rad: float) -> float:
    """The uphill lean (rad) of the centre-of-mass line from the vertical, from the IMU.

    The IMU reads the body axis's pitch plus its bias; the centre-of-mass line lies
    ``com_tilt_rad`` (``com_offset_tilt_rad``) off the axis. On a slope that falls towards
    +X the uphill lean is a negative pitch (the frame of Fig. 9(c) and eq. (13)).
    """
    return -float(np.mean(np.asarray(imu_pitch_rad, dtype=float) - imu_bias_rad - com_tilt_rad))
