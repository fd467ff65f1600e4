"""The criteria's metrics at their edges (host/targets/metrics.py), written for the mutants
`make mutation` found alive: the tilt factor, the lean's window, three pushes, a push after the
run or before the robot settled, the exact recovery time, the limits themselves."""

from __future__ import annotations

import numpy as np
import pytest

from omburo.host.targets.metrics import (
    LEAN_WINDOW_S,
    PAPER,
    held,
    incline_lean,
    path_rms_error,
    recovery_times,
)

DT = 0.008
FELL_DEG = 45.0


def _t(duration_s: float) -> np.ndarray:
    return np.arange(0.0, duration_s, DT)


def _first_at(t: np.ndarray, when: float) -> float:
    """The first sample time at or after ``when``: where a recovery is read."""
    return float(t[np.searchsorted(t, when)])


def _out(t, xy, tilt, start, end, far=0.10, tilt_deg=8.0):
    away = (t >= start) & (t < end)
    xy[away] = [far, 0.0]
    tilt[away] = tilt_deg


def test_the_recovery_time_is_to_the_first_sample_back() -> None:
    """Exactly the first sample after the last one out, less the push's time."""
    t = _t(20.0)
    xy, tilt = np.zeros((len(t), 2)), np.full(len(t), 0.5)
    _out(t, xy, tilt, 8.0, 9.6)
    assert recovery_times(t, xy, tilt, [8.0]) == [_first_at(t, 9.6) - 8.0]


def test_balance_is_back_within_a_quarter_of_the_tilt_before() -> None:
    """Standing at 2 deg before the push (above the 1 deg floor): back at 2.4 deg (1.2 x),
    not at 3 deg (1.5 x)."""
    t = _t(20.0)
    for after, want in ((2.4, True), (3.0, False)):
        xy, tilt = np.zeros((len(t), 2)), np.full(len(t), 2.0)
        _out(t, xy, tilt, 8.0, 9.6)
        tilt[t >= 9.6] = after
        (rec,) = recovery_times(t, xy, tilt, [8.0])
        assert (rec is not None) is want, f"leaning {after} deg after 2 deg before: {rec}"


def test_three_pushes_each_judged_until_the_next() -> None:
    t = _t(30.0)
    xy, tilt = np.zeros((len(t), 2)), np.full(len(t), 0.5)
    for push, back in ((6.0, 7.0), (13.0, 14.5), (21.0, 23.0)):
        _out(t, xy, tilt, push, back)
    got = recovery_times(t, xy, tilt, [6.0, 13.0, 21.0])
    assert got == [_first_at(t, b) - p for p, b in ((6.0, 7.0), (13.0, 14.5), (21.0, 23.0))]


def test_pushes_after_the_run_are_never_recovered() -> None:
    t = _t(10.0)
    xy, tilt = np.zeros((len(t), 2)), np.full(len(t), 0.5)
    assert recovery_times(t, xy, tilt, [12.0, 15.0]) == [None, None]


def test_a_push_before_the_robot_settled_is_judged_against_where_it_was() -> None:
    """Pushed at 1 s, before the 3 s of standing the band is taken from: its spot then, a
    0 m circle (band: the paper's 2.25 cm), the 1 deg floor; out 10 cm until 2.6 s, upright
    (the distance alone decides)."""
    t = _t(10.0)
    xy, tilt = np.zeros((len(t), 2)), np.full(len(t), 0.5)
    _out(t, xy, tilt, 1.0, 2.6, tilt_deg=0.5)
    assert recovery_times(t, xy, tilt, [1.0]) == [_first_at(t, 2.6) - 1.0]


def test_the_lean_is_the_mean_of_its_window_only() -> None:
    """An IMU pitch of -0.2 rad before the last ``LEAN_WINDOW_S`` and -0.1 rad in it."""
    t = _t(20.0)
    pitch = np.where(t >= t[-1] - LEAN_WINDOW_S, -0.1, -0.2)
    window = t >= t[-1] - 3.0  # the window as the docs give it: 3 s
    assert incline_lean(pitch[window], 0.0, 0.0) == pytest.approx(0.1, abs=1e-12)
    assert LEAN_WINDOW_S == 3.0


def test_held_at_exactly_the_papers_circle_and_its_record() -> None:
    """A segment 4.5 cm long over the last 10 s holds (the paper's "about 4.5 cm" is the
    limit, included); the record carries the circle."""
    t = _t(20.0)
    x = np.where(t >= 10.0, PAPER["circle_diameter_m"] * (t - 10.0) / (t[-1] - 10.0), 0.0)
    out = held(t, np.column_stack([x, 0 * x]), np.ones(len(t)), FELL_DEG)
    assert out["held_circle_m"] == pytest.approx(PAPER["circle_diameter_m"], abs=2e-9)
    assert out["held"] is (out["held_circle_m"] <= PAPER["circle_diameter_m"])


def test_path_error_refuses_arrays_of_other_lengths() -> None:
    with pytest.raises(ValueError, match=r"^path_rms_error: xy and reference differ in length$"):
        path_rms_error(np.zeros(3), np.zeros((3, 2)), np.zeros((2, 2)))


def test_incline_records_after_an_unjudged_slope_and_their_limits() -> None:
    """A 30 deg slope (not judged) before a 10 deg one: the 10 deg slope is still judged; its
    held record's limit is True; a lean exactly 1 deg off eq. (13) holds."""
    from omburo.host.experiments.criteria import criteria
    from omburo.host.experiments.scenarios import incline

    base = {"max_tilt_deg": 5.0, "fell": False, "faults": []}
    runs = [
        base | {"gamma_deg": 30.0, "held": False, "lean_deg": 0.0, "lean_eq13_deg": 19.2},
        base | {"gamma_deg": 10.0, "held": True, "lean_deg": 11.0, "lean_eq13_deg": 10.0},
    ]
    got = {c["name"]: c for c in criteria("incline", runs, [incline(30.0), incline(10.0)])}
    assert got["incline-10: held"] == {
        "name": "incline-10: held", "value": True, "limit": True, "held": True,
    }  # fmt: skip
    assert got["incline-10: lean_error_deg (eq. 13)"]["held"] is True  # 1.0 deg: the limit
    assert not any(name.startswith("incline-30") for name in got)
    assert {"incline-10: max_tilt_deg", "incline-10: firmware_faults"} <= set(got)


def test_a_run_cut_short_fails_with_when_it_ended() -> None:
    """A run that stopped early (``Run.cut_short``: the firmware or the link gave out, issue
    27) never passes: its record names the run, gives when it ended against the duration
    asked, and fails; a run that lasted has no such record."""
    from omburo.host.experiments.criteria import criteria
    from omburo.host.targets.scenario import Scenario

    ok = {"max_tilt_deg": 5.0, "fell": False, "faults": []}
    two = [Scenario("a", 20.0), Scenario("b", 20.0)]
    runs = [ok | {"cut_short": False, "ended_s": 20.0}, ok | {"cut_short": True, "ended_s": 7.2}]
    got = {c["name"]: c for c in criteria("path-following", runs, two)}
    assert got["b: ended_s"] == {"name": "b: ended_s", "value": 7.2, "limit": 20.0, "held": False}
    assert "a: ended_s" not in got, "a run that lasted its duration judged as cut short"
    alone = criteria("station-keeping", [runs[1]], [Scenario("station-keeping", 10.0)])
    assert {"name": "ended_s", "value": 7.2, "limit": 10.0, "held": False} in alone
