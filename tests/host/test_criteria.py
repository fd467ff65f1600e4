"""The paper's criteria (Section V; docs/fil.md, "The criteria") on synthetic runs whose answer
is known: each metric that decides a pass or a fail, fed a trajectory built to have a given
circle, return time, lean or start, and the criteria built from them.

Each test here was checked against a planted bug (tests/README.md, "Planted bugs"): the
radius for the diameter, a recovery band 25 times too wide, a tilt limit 10 times too loose,
a recovery always 0.0, the lean's sign flipped, a "held" 44 times too loose.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omburo.host.experiments import fidelity
from omburo.host.experiments.criteria import criteria
from omburo.host.experiments.scenarios import incline
from omburo.host.targets import metrics
from omburo.host.targets.metrics import (
    PAPER,
    RECOVERY_TILT_FLOOR_DEG,
    circle_diameter,
    held,
    incline_lean,
    path_rms_error,
    recovery_times,
)
from omburo.host.targets.result import TILT_FELL_DEG, Run
from omburo.host.targets.scenario import Push, Scenario, com_offset_tilt_rad
from omburo.sim_hw.plant.incline import eq13_lean
from omburo.sim_hw.plant.params import PAPER as PARAMS

DT = 0.008  # the control period (125 Hz): the runs' sample spacing
# circle_diameter rounds each coordinate to 1e-9 m (metrics.py) before the circle: the
# diameter can move by twice sqrt(2) x 0.5e-9 m.
ROUNDING_M = 2 * math.sqrt(2) * 0.5e-9


def _times(duration_s: float) -> np.ndarray:
    return np.arange(0.0, duration_s, DT)


def _run(scenario: Scenario, t: np.ndarray, xy: np.ndarray, **arrays: np.ndarray) -> Run:
    """A Run with the given arrays; the others at zero (what a target records, synthetic)."""
    n = len(t)
    zeros2 = np.zeros((n, 2))
    return Run(
        scenario,
        t,
        state=np.zeros((n, 8)),
        xy=xy,
        v_cmd=arrays.get("v_cmd", zeros2),
        imu_pitch_roll=arrays.get("imu_pitch_roll", zeros2),
        attitude=arrays.get("attitude", zeros2),
    )


# -- station keeping: the circle (Fig. 5) ---------------------------------------------------


def test_a_2cm_radius_circle_is_4cm_across_and_a_segment_its_length() -> None:
    a = np.linspace(0.0, 2 * math.pi, 500)
    ring = np.column_stack([0.3 + 0.02 * np.cos(a), -0.1 + 0.02 * np.sin(a)])
    d = circle_diameter(ring)
    assert d == pytest.approx(0.04, abs=ROUNDING_M), (
        f"a 2 cm-radius circle measured {d} m: not its 0.04 m diameter"
        + (" (the radius?)" if d == pytest.approx(0.02, abs=1e-6) else "")
    )
    seg = np.column_stack([np.linspace(0.0, 0.07, 300), np.linspace(0.0, 0.0, 300)])
    d = circle_diameter(seg)
    assert d == pytest.approx(0.07, abs=ROUNDING_M), f"a 7 cm segment measured {d} m"


def test_an_infinity_shaped_cycle_is_as_wide_as_its_lobes() -> None:
    """The paper's "infinity-shaped wheel trajectory" (Gerono's lemniscate x = a sin s,
    y = a sin s cos s): every point is within a of the centre (x^2 + y^2 = a^2 sin^2 s (1 +
    cos^2 s) <= a^2) and the tips are 2a apart, so the circle is 2a across."""
    s = np.linspace(0.0, 2 * math.pi, 2001)
    a = 0.0225  # the paper's 4.5 cm
    d = circle_diameter(np.column_stack([a * np.sin(s), a * np.sin(s) * np.cos(s)]))
    assert d == pytest.approx(2 * a, abs=ROUNDING_M), f"the 4.5 cm lemniscate measured {d} m"


def test_station_keeping_criterion_is_the_circle_of_the_last_10_s() -> None:
    """A robot that wanders 20 cm in its first seconds and then keeps a 4 cm circle passes;
    the same with a 5 cm circle fails: the window is the last 10 s, the limit 4.5 cm."""
    t = _times(30.0)
    for diameter, ok in ((0.04, True), (0.05, False)):
        w = 2 * math.pi * 0.4 * t
        xy = np.column_stack([diameter / 2 * np.cos(w), diameter / 2 * np.sin(w)])
        xy[t < 15.0] += [0.2, 0.0]  # the release's wander, long before the window
        run = _run(Scenario("station-keeping", 30.0), t, xy)
        m = run.metrics()
        assert m["circle_diameter_m"] == pytest.approx(diameter, abs=1e-6)
        (c,) = (c for c in criteria("station-keeping", [m], [run.scenario])
                if c["name"] == "circle_diameter_m")  # fmt: skip
        assert c["held"] is ok, f"a {diameter * 100:g} cm circle judged {c}"


def _chatter(t: np.ndarray, amplitude_Nm: float, hz: float = 25.0) -> np.ndarray:
    """The motors' torques of a chattering run: the two counter-rotating at ``hz`` (the
    observer build's 25 Hz, a period of five control steps), over a steady 0.06 N m lean
    (the body's weight over a 5 mm offset of its centre of mass, metrics.py)."""
    swing = amplitude_Nm * np.sin(2 * math.pi * hz * t)
    return np.column_stack([0.06 + swing, -swing])


def test_station_keeping_judges_each_motors_rms_torque_over_the_circles_window() -> None:
    """A robot keeping a 2 cm circle while its motors chatter at 25 Hz with a 2.7 N m swing
    (a standard deviation of 1.92 N m, the observer build's u1 in docs/controller.md) fails;
    the same circle with a 0.34 N m swing (0.24 N m sd, the firmware's on the realistic
    robot) passes, and so does a chatter before the window (the release). The RMS of a sine
    of amplitude A over whole periods is A / sqrt(2): with the 0.06 N m lean, sqrt(0.06^2 +
    A^2 / 2). The window's 1251 samples are not whole periods of 5: the one left over moves
    the mean square by at most A^2 / 1251, the RMS by 0.04 % (rel 1e-3)."""
    t = _times(30.0)
    w = 2 * math.pi * 0.4 * t
    xy = np.column_stack([0.01 * np.cos(w), 0.01 * np.sin(w)])
    for sd, ok in ((1.92, False), (0.24, True)):
        tau = _chatter(t, sd * math.sqrt(2))
        run = _run(Scenario("station-keeping", 30.0), t, xy)
        run.motor_torque = tau
        m = run.metrics()
        want = [math.hypot(0.06, sd), sd]
        assert m["torque_rms_Nm"] == pytest.approx(want, rel=1e-3), m["torque_rms_Nm"]
        (c,) = (c for c in criteria("station-keeping", [m], [run.scenario])
                if c["name"] == "torque_rms_Nm")  # fmt: skip
        assert c["held"] is ok, f"a {sd:g} N m sd chatter judged {c}"
        assert c["limit"] == metrics.TORQUE_RMS_LIMIT_NM
    run = _run(Scenario("station-keeping", 30.0), t, xy)
    run.motor_torque = np.where((t < 19.0)[:, None], _chatter(t, 5.0), 0.1)
    assert run.metrics()["torque_rms_Nm"] == pytest.approx([0.1, 0.1], abs=1e-9)


def test_the_torque_limit_is_a_fifth_of_the_mx64s_stall_torque_at_the_battery() -> None:
    """ROBOTIS: loads of at most a fifth of the stall torque (docs/reference); the MX-64's
    is 7.11 N m at the robot's 14.4 V (6.0 at 12 V, 7.3 at 14.8 V, linear in the voltage):
    1.42 N m. A standing robot needs a tenth of it (metrics.py); unknown torques (a target
    that records none) are not judged."""
    assert metrics.TORQUE_RMS_LIMIT_NM == pytest.approx(7.3 / 5 - 1.3 * 0.4 / 2.8 / 5)
    assert metrics.TORQUE_RMS_LIMIT_NM == pytest.approx(1.4229, abs=1e-4)
    assert metrics.torque_rms(None) is None
    assert metrics.torque_rms(np.full((5, 2), np.nan)) is None
    assert metrics.torque_rms(np.array([[3.0, np.nan], [1.0, 1.0]])) == [1.0, 1.0]
    assert metrics.torque_within(None) and metrics.torque_within([1.42, 0.0])
    assert not metrics.torque_within([0.0, 1.43])
    sk = Scenario("station-keeping", 30.0)
    ok = {"max_tilt_deg": 5.0, "fell": False, "faults": [], "circle_diameter_m": 0.02}
    names = [c["name"] for c in criteria("station-keeping", [ok | {"torque_rms_Nm": None}], [sk])]
    assert "torque_rms_Nm" not in names and "circle_diameter_m" in names


# -- its shape: theta2 at twice theta1's frequency (Fig. 5(b)) --------------------------------


def test_frequency_ratio_of_a_known_figure_eight() -> None:
    """theta1 at 0.53 Hz and theta2 at 1.06 Hz, about a degree off zero: ratio 2. The 20 s
    window's bins are 0.05 Hz apart; the parabolic peak of a Hann-windowed tone is within a
    tenth of a bin (0.005 Hz) off bin centres, so the ratio is within 2 x 0.005 / 0.53 + 0.005
    / 0.53 < 0.03 of 2."""
    t = _times(30.0)
    th1 = np.radians(1.0 + 0.8 * np.sin(2 * math.pi * 0.53 * t))
    th2 = np.radians(-1.0 + 0.4 * np.sin(2 * math.pi * 1.06 * t + 0.3))
    run = _run(Scenario("station-keeping", 30.0), t, np.zeros((len(t), 2)),
               attitude=np.column_stack([th1, th2]))  # fmt: skip
    shape = fidelity.station_keeping_shape(run)
    assert shape["theta1_frequency_hz"] == pytest.approx(0.53, abs=0.005)
    assert shape["theta2_frequency_hz"] == pytest.approx(1.06, abs=0.005)
    assert shape["frequency_ratio"] == pytest.approx(2.0, abs=0.03)
    # the amplitudes a reader takes off the figure, and the nonzero means (0.1 % of a
    # degree: the least-squares fit of the exact tone leaves only the window's rounding)
    assert shape["theta1_amplitude_deg"] == pytest.approx(0.8, rel=1e-2)
    assert shape["theta2_amplitude_deg"] == pytest.approx(0.4, rel=1e-2)
    assert shape["theta1_mean_deg"] == pytest.approx(1.0, abs=0.05)
    assert shape["theta2_mean_deg"] == pytest.approx(-1.0, abs=0.05)


# -- push recovery (Fig. 6) -----------------------------------------------------------------

SPOT = np.array([0.01, -0.005])  # where the robot stood before the push


def _pushed(
    t: np.ndarray,
    push_t: float,
    back_t: float,
    out_m: float,
    tilt_out_deg: float,
    settle: np.ndarray | None = None,
    tilt_after_deg: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Standing still at SPOT (tilt 0.5 deg); from the push until ``back_t`` ``out_m`` away
    in +X leaning ``tilt_out_deg``; then at ``settle`` (default SPOT) leaning
    ``tilt_after_deg``."""
    xy = np.tile(SPOT, (len(t), 1))
    tilt = np.full(len(t), 0.5)
    away = (t >= push_t) & (t < back_t)
    xy[away] += [out_m, 0.0]
    tilt[away] = tilt_out_deg
    after = t >= back_t
    if settle is not None:
        xy[after] = settle
    tilt[after] = tilt_after_deg
    return xy, tilt


def test_a_run_that_returns_at_a_known_time() -> None:
    """Out 10 cm and 8 deg from the push at 8 s until 9.6 s, then back on its spot: 1.6 s,
    to one control period (the first sample at or after 9.6 s)."""
    t = _times(20.0)
    xy, tilt = _pushed(t, 8.0, 9.6, 0.10, 8.0)
    (rec,) = recovery_times(t, xy, tilt, [8.0])
    assert rec is not None, "a robot back on its spot 1.6 s after the push: never recovered?"
    assert rec == pytest.approx(1.6, abs=DT), f"back after 1.6 s, measured {rec} s"


def test_a_run_that_never_returns_is_not_recovered() -> None:
    t = _times(20.0)
    xy, tilt = _pushed(t, 8.0, 30.0, 0.10, 8.0)  # back after the end of the run
    assert recovery_times(t, xy, tilt, [8.0]) == [None]


def test_a_drift_just_outside_the_band_is_not_recovered_and_just_inside_is() -> None:
    """Settled 1 mm beyond the band and 1 mm within it. Standing still before the push (a 0 m
    circle) the band is the paper's circle around the spot, 2.25 cm (wider than 0 + 2 cm); in
    a 3 cm cycle before the push, the cycle's 1.5 cm radius + 2 cm = 3.5 cm."""
    t = _times(20.0)
    w = 2 * math.pi * t / 2.0
    cases = (
        (0.0, 0.0225),  # still: the paper's radius
        (0.015, 0.035),  # a 1.5 cm-radius cycle: + 2 cm
    )
    for radius, band in cases:
        for off, want in ((band + 0.001, None), (band - 0.001, 1.6)):
            xy, tilt = _pushed(t, 8.0, 9.6, 0.10, 8.0, settle=SPOT + np.array([off, 0.0]))
            before = t < 8.0
            xy[before] += radius * np.column_stack([np.cos(w), np.sin(w)])[before]
            (rec,) = recovery_times(t, xy, tilt, [8.0])
            if want is None:
                assert rec is None, (
                    f"settled {off * 100:.2f} cm from the centre of a {radius * 100:g} cm-radius"
                    f" cycle (band {band * 100:.2f} cm) judged recovered after {rec} s: the"
                    " recovery band is too wide"
                )
            else:
                assert rec == pytest.approx(want, abs=DT), (
                    f"settled {off * 100:.2f} cm off, within the {band * 100:.2f} cm band: {rec}"
                )


def test_a_robot_still_leaning_is_not_back() -> None:
    """Back on its spot but leaning 2 deg where it stood at 0.5 deg (limit: the 1 deg floor):
    it has not regained its balance; at 0.9 deg it has."""
    t = _times(20.0)
    for after_deg, want in ((2.0, None), (0.9 * RECOVERY_TILT_FLOOR_DEG, 1.6)):
        xy, tilt = _pushed(t, 8.0, 9.6, 0.10, 8.0, tilt_after_deg=after_deg)
        (rec,) = recovery_times(t, xy, tilt, [8.0])
        if want is None:
            assert rec is None, (
                f"leaning {after_deg} deg for good, judged recovered ({rec} s):"
                " the tilt limit is too loose"
            )
        else:
            assert rec == pytest.approx(want, abs=DT)


def test_a_push_that_never_moved_it_out_recovers_at_once() -> None:
    t = _times(20.0)
    xy, tilt = _pushed(t, 8.0, 9.6, 0.005, 0.8)  # 5 mm and 0.8 deg: within its band
    assert recovery_times(t, xy, tilt, [8.0]) == [0.0]


def test_the_papers_robot_in_its_slow_cycle_is_back_when_it_is_in_its_cycle() -> None:
    """The paper's 4.5 cm cycle, slower than 3 s (7.5 s a period, as the realistic simulated
    robot's; the paper gives no period), tilting up to 1.2 deg with it. Pushed at 17 s (after
    a first push at 8 s), 12 cm and 9 deg away until 18.5 s, then in the same cycle again:
    back after 1.5 s. Against only the 3 s before the push, which hold 40 % of the cycle, the
    cycle's own far side and peak tilt read as not back."""
    t = _times(26.0)
    w = 2 * math.pi * t / 7.5
    r = PAPER["circle_diameter_m"] / 2
    cycle = np.column_stack([r * np.cos(w), r * np.sin(w)])
    tilt = 0.6 + 0.6 * np.cos(w)
    xy = cycle.copy()
    for p, back in ((8.0, 9.0), (17.0, 18.5)):
        away = (t >= p) & (t < back)
        xy[away] = [0.12, 0.0]
        tilt[away] = 9.0
    rec = recovery_times(t, xy, tilt, [8.0, 17.0])
    assert rec == [pytest.approx(1.0, abs=DT), pytest.approx(1.5, abs=DT)], rec


def test_run_recovery_uses_the_scenarios_pushes_and_the_true_tilt() -> None:
    """Run.recovery_times passes the scenario's push times and the tilt from the vertical."""
    t = _times(20.0)
    xy, tilt = _pushed(t, 8.0, 9.6, 0.10, 8.0)
    sc = Scenario("disturbance", 20.0, pushes=(Push(8.0, 0.1, (6.0, 0.0, 0.0)),))
    attitude = np.column_stack([np.radians(tilt), np.zeros(len(t))])
    run = _run(sc, t, xy, attitude=attitude)
    assert run.metrics()["recovery_times_s"] == [pytest.approx(1.6, abs=DT)]


# -- path error (Fig. 8) --------------------------------------------------------------------


def test_path_error_of_an_offset_and_of_a_lag() -> None:
    """3 cm beside the reference all along: 3 cm. A constant lag of 0.5 s at 0.1 m/s along a
    line: 5 cm (the reference at the same time, not the nearest point)."""
    t = _times(10.0)
    ref = np.column_stack([0.1 * t, np.zeros(len(t))])
    assert path_rms_error(t, ref + np.array([0.0, 0.03]), ref) == pytest.approx(0.03, rel=1e-12)
    lagged = np.column_stack([0.1 * np.maximum(t - 0.5, 0.0), np.zeros(len(t))])
    inside = t >= 0.5
    assert path_rms_error(t[inside], lagged[inside], ref[inside]) == pytest.approx(0.05, rel=1e-9)
    sc = Scenario("path", 10.0, reference_path=lambda s: (0.1 * s, 0.0))
    assert _run(sc, t, ref + np.array([0.0, 0.03])).metrics()["path_rms_error_m"] == pytest.approx(
        0.03
    )


# -- incline: the lean and "held" (Fig. 9) --------------------------------------------------


def test_incline_lean_is_the_true_pitch_of_the_centre_of_mass_line() -> None:
    """On 15 deg a true pitch built from a known uphill lean L (the model's theta is the
    centre-of-mass line's angle: pitch = -L, with a cycle about it that averages to zero over
    the last 3 s) gives L back, to the float rounding of a mean, whatever the IMU reported
    (here its bias and the CoM offset's atan(d / l) on top, which the lean must not take:
    issue 28, a foreign firmware reports nothing). ``incline_lean`` on the IMU's pitch, its
    bias and the CoM offset removed, gives the same L."""
    sc = incline(15.0)
    t = _times(sc.duration_s)
    lean_true = eq13_lean(PARAMS, sc.incline.gamma) + math.radians(0.3)
    offset = math.radians(sc.imu_bias_deg[0]) + com_offset_tilt_rad(sc.com_offset_m[0], PARAMS.l)
    cycle = math.radians(0.5) * np.sin(2 * math.pi * 2.0 * t)
    pitch = -lean_true + cycle
    zeros = np.zeros(len(t))
    run = _run(sc, t, np.zeros((len(t), 2)),
               attitude=np.column_stack([pitch, zeros]),
               imu_pitch_roll=np.column_stack([pitch + offset, zeros]))  # fmt: skip
    m = run.metrics()
    # the 2 Hz cycle over 3 s is 6 whole periods: its mean is zero to the sampling (< 1e-4 deg)
    assert m["lean_deg"] == pytest.approx(math.degrees(lean_true), abs=1e-3), (
        f"lean {m['lean_deg']:.3f} deg, built as {math.degrees(lean_true):.3f} deg"
        + (" (sign flipped?)" if m["lean_deg"] < 0 else "")
    )
    assert m["lean_eq13_deg"] == pytest.approx(math.degrees(eq13_lean(PARAMS, sc.incline.gamma)))
    steady = t >= t[-1] - 3.0
    assert incline_lean(pitch[steady] + offset, offset, 0.0) == pytest.approx(lean_true, abs=2e-5)
    # the bias and the CoM line's offset apart, each with its own sign: the IMU reads the
    # body axis plus its bias, and the axis lies atan(d / l) off the CoM line
    bias, com = math.radians(0.4), com_offset_tilt_rad(0.003, PARAMS.l)
    lean = incline_lean(pitch[steady] + bias + com, bias, com)
    assert lean == pytest.approx(lean_true, abs=2e-5), "the bias or the CoM offset taken wrongly"


def test_a_2cm_limit_cycle_on_flat_ground_is_held() -> None:
    """The paper's robot kept a 4.5 cm circle: a 2 cm-radius cycle (4 cm across, moving at up
    to 5 cm/s at 0.4 Hz) holds its position."""
    t = _times(20.0)
    w = 2 * math.pi * 0.4 * t
    xy = np.column_stack([0.02 * np.cos(w), 0.02 * np.sin(w)])
    out = held(t, xy, np.full(len(t), 1.0), TILT_FELL_DEG)
    assert out["held"], f"a 4 cm limit cycle judged not held: {out}"


def test_a_slowly_rolling_run_is_not_held() -> None:
    """Rolling at 6 mm/s with a 1 cm cycle on top: 6 cm over the last 10 s, out of the paper's
    4.5 cm circle; at 2 mm/s it is 3 cm and held."""
    t = _times(20.0)
    w = 2 * math.pi * 0.4 * t
    for speed, want in ((0.006, False), (0.002, True)):
        xy = np.column_stack([speed * t + 0.005 * np.cos(w), 0.005 * np.sin(w)])
        out = held(t, xy, np.full(len(t), 1.0), TILT_FELL_DEG)
        assert out["held"] is want, f"rolling at {speed * 1000:g} mm/s judged held={out}"


def test_a_fall_is_not_held_even_when_it_lies_still() -> None:
    t = _times(20.0)
    tilt = np.where(t > 5.0, 80.0, 1.0)
    assert not held(t, np.zeros((len(t), 2)), tilt, TILT_FELL_DEG)["held"]


def test_incline_criteria_judge_held_and_the_lean_against_eq_13() -> None:
    scs = [incline(10.0), incline(15.0), incline(20.0)]
    e10, e15, e20 = (math.degrees(eq13_lean(PARAMS, s.incline.gamma)) for s in scs)
    base = {"max_tilt_deg": 5.0, "fell": False, "faults": []}
    runs = [
        base | {"gamma_deg": 10.0, "held": True, "lean_deg": e10 + 0.9, "lean_eq13_deg": e10},
        base | {"gamma_deg": 15.0, "held": True, "lean_deg": e15 - 1.1, "lean_eq13_deg": e15},
        base | {"gamma_deg": 20.0, "held": False, "lean_deg": 0.0, "lean_eq13_deg": e20},
    ]
    got = {c["name"]: c["held"] for c in criteria("incline", runs, scs)}
    assert got["incline-10: lean_error_deg (eq. 13)"] is True  # 0.9 deg off
    assert got["incline-15: lean_error_deg (eq. 13)"] is False  # 1.1 deg off
    assert got["incline-20: held"] is False
    assert "incline-20: lean_error_deg (eq. 13)" not in got  # no steady lean where it rolled
    # 30 deg: "the largest feasible inclination angle is around 30 degrees": not asked
    fell = base | {"gamma_deg": 30.0, "held": False, "fell": True, "faults": [17],
                   "lean_deg": 0.0, "lean_eq13_deg": 19.2}  # fmt: skip
    assert criteria("incline", [fell], [incline(30.0)]) == []


def test_held_criterion_and_window_are_the_station_keeping_ones() -> None:
    """One criterion, station keeping's: the incline runs leave it 10 s to roll and balance."""
    assert metrics.CIRCLE_WINDOW_S == 10.0
    assert incline(15.0).duration_s >= 2 * metrics.CIRCLE_WINDOW_S


# -- velocity tracking: the retrograde start (V-C) ------------------------------------------


def test_retrograde_start_of_a_known_run() -> None:
    """Commanded 0.3 m/s in +X at 2 s: the wheel first goes 5 mm back (over 0.3 s), then
    forward: retrograde 5 mm. Going straight forward: none."""
    t = _times(6.0)
    v_cmd = np.zeros((len(t), 2))
    v_cmd[t >= 2.0] = [0.3, 0.0]
    s = np.clip(t - 2.0, 0.0, None)
    back = np.where(s < 0.3, -0.005 * np.sin(math.pi * s / 0.6), 0.0)
    x = np.where(s < 0.3, back, -0.005 + 0.3 * (s - 0.3))
    sc = Scenario("velocity-tracking", 6.0, velocity=lambda _: (0.3, 0.0))
    (start,) = fidelity.retrograde_starts(_run(sc, t, np.column_stack([x, 0 * t]), v_cmd=v_cmd))
    assert start["t_s"] == pytest.approx(2.0, abs=DT)
    # the peak at s = 0.3 s falls up to 4 ms from a sample: 5 mm x (pi / 0.6 x 4 ms)^2 / 2
    # = 1.1 um lower
    assert start["retrograde_m"] == pytest.approx(0.005, abs=2e-6)
    assert start["retrograde"] == 1.0
    forward = np.column_stack([0.3 * s, 0 * t])
    (start,) = fidelity.retrograde_starts(_run(sc, t, forward, v_cmd=v_cmd))
    assert start["retrograde_m"] == 0.0 and start["retrograde"] == 0.0


# -- the criteria's records ------------------------------------------------------------------


def test_criteria_records_name_value_limit_and_their_boundaries() -> None:
    """Each record names its run (when there are several) and its push (from 1), keeps the
    value and the limit; a recovery of exactly 3 s holds (the paper's "within 3 seconds"); the
    circle is judged from a 15 s run on (released 3 degrees off, a few seconds to settle)."""
    ok = {"max_tilt_deg": 5.0, "fell": False, "faults": []}
    pushes = (Push(8, 0.1, (6, 0, 0)), Push(17, 0.1, (0, -3, 0)))
    one = Scenario("a", 25.0, pushes=pushes)
    got = criteria("disturbance", [ok | {"recovery_times_s": [3.0, 3.001]}], [one])
    assert got == [
        {"name": "max_tilt_deg", "value": 5.0, "limit": TILT_FELL_DEG, "held": True},
        {"name": "firmware_faults", "value": [], "limit": [], "held": True},
        {"name": "recovery_time_s (push 1)", "value": 3.0, "limit": 3.0, "held": True},
        {"name": "recovery_time_s (push 2)", "value": 3.001, "limit": 3.0, "held": False},
    ]
    two = [Scenario("a", 25.0), Scenario("b", 25.0)]
    names = [c["name"] for c in criteria("path-following", [ok, ok | {"fell": True}], two)]
    assert names == ["a: max_tilt_deg", "a: firmware_faults", "b: max_tilt_deg",
                     "b: firmware_faults"]  # fmt: skip
    with pytest.raises(ValueError):
        criteria("path-following", [ok], two)  # a run without its scenario
    for duration, judged in ((15.0, True), (14.99, False)):
        sk = Scenario("station-keeping", duration)
        got = criteria("station-keeping", [ok | {"circle_diameter_m": 0.045}], [sk])
        circle = [c for c in got if c["name"] == "circle_diameter_m"]
        assert bool(circle) is judged and all(c["held"] for c in circle)  # 4.5 cm holds
