"""The servo bench (sim_hw/devices/bench.py): its log format, and the servo model fitted back to a
log the simulator wrote with known values (issue 26)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from omburo.sim_hw.devices import bench, motor
from omburo.sim_hw.devices.drivetrain import ServoImperfections


def test_a_log_reads_back_as_written(tmp_path: Path) -> None:
    # the format is the contract with a real bench: every row and the bench's load and
    # supply survive a write and a read exactly (repr floats)
    log = bench.simulate(ServoImperfections.realistic(), bench.goal_steps(), duration=0.5)
    path = tmp_path / "bench.csv"
    bench.write_log(log, path)
    back = bench.read_log(path)
    assert np.array_equal(back.goal, log.goal) and np.array_equal(back.speed, log.speed)
    assert np.array_equal(back.position_count, log.position_count)
    assert (back.load_inertia_kgm2, back.voltage_V) == (log.load_inertia_kgm2, log.voltage_V)
    # the wheel turns, and the counts wrap at 4096 into an unwrapped angle that follows it
    assert np.max(np.abs(back.angle() - log.true_angle)) <= bench.COUNT_RAD


def test_a_bench_log_holds_present_position_as_the_servo_reports_it() -> None:
    """The log's counts are Present Position (36) itself, from its one definition (the C's
    servo_position_counts: 2048 at angle 0, a turn per 4096, wrapped): the bus, the position
    law and the bench read alike. A real bench's horn starts anywhere: the angle the fit
    compares is from the first row on, so the same motion logged from another start gives
    the same angle to the count (planted: the bench's own formula without the 2048 fails
    the first assertion; angle() without its first row taken off fails the last)."""
    # 5 rad/s for 1.5 s: past half a turn, where the count from 2048 wraps at 4096
    log = bench.simulate(ServoImperfections.realistic(), lambda t: 5.0, duration=1.5)
    assert log.true_angle is not None
    want = [motor.position_counts(b) for b in log.true_angle]
    assert np.array_equal(log.position_count, want) and log.position_count[0] == 2048
    assert np.ptp(log.true_angle) > np.pi and np.min(np.diff(log.position_count)) < -4000
    elsewhere = replace(log, position_count=(log.position_count + 1234) % 4096)
    assert np.allclose(elsewhere.angle(), log.angle(), rtol=0.0, atol=1e-12)  # to rounding
    # counts are rounded: one count apart from the true angle at most, the start exact
    assert np.max(np.abs(elsewhere.angle() - log.true_angle)) <= bench.COUNT_RAD / 2 + 1e-12


@pytest.mark.parametrize(
    ("text", "word"),
    [
        ("", "line 1"),
        ("# omburo servo bench: wheel mode, load_inertia_kgm2=0.01, voltage_V=14.4\nt,x\n1\n",
         "columns"),
        ("# omburo servo bench: wheel mode, load_inertia_kgm2=0.01, voltage_V=14.4\n"
         + ",".join(bench.COLUMNS) + "\n0.0,1,2,x\n", "line 3"),
        ("# omburo servo bench: wheel mode, load_inertia_kgm2=0.01, voltage_V=14.4\n"
         + ",".join(bench.COLUMNS) + "\n0.0,1,2,3\n0.5,1,2,3\n", "millisecond"),
        ("# omburo servo bench: wheel mode, load_inertia_kgm2=0, voltage_V=14.4\n"
         + ",".join(bench.COLUMNS) + "\n0.0,1,2,3\n0.001,1,2,3\n", "> 0"),
    ],
)  # fmt: skip
def test_a_bad_log_is_refused_naming_the_line(tmp_path: Path, text: str, word: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=word):
        bench.read_log(path)


@pytest.mark.slow
def test_the_fit_recovers_known_servo_values_from_a_simulated_log(tmp_path: Path) -> None:
    # a log the simulator writes with known values (Coulomb friction, the breakaway's
    # excess, viscous friction, backlash, armature, the wheel-mode loop's gain, all off the
    # realistic profile's, inside their ranges), through the file format a bench writes:
    # the fit must give each back within 10 % (the bound; the log's quantisation
    # to counts is the only noise). Measured: worst 7.4 % (viscous, traded against Coulomb).
    import math

    from omburo.sim_hw.devices.drivetrain import ServoImperfections

    known = {"coulomb_Nm": 0.09, "breakaway_excess_Nm": 0.04, "viscous_Nm_s": 0.0117,
             "backlash_rad": math.radians(0.5), "armature_kgm2": 0.0095,
             "wheel_duty_gain_s": 0.08}  # fmt: skip
    assert set(known) == set(bench.FIT_FIELDS)
    given = {k: v for k, v in known.items() if k != "breakaway_excess_Nm"}
    servo = replace(ServoImperfections.realistic(), **given, static_Nm=0.09 + 0.04)
    path = tmp_path / "bench.csv"
    bench.write_log(bench.simulate(servo, bench.goal_steps()), path)
    result = bench.fit(bench.read_log(path))
    for key, value in known.items():
        assert result["values"][key] == pytest.approx(value, rel=0.10), key
