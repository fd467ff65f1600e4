"""Firmware-in-the-loop (host/targets/fil.py): the whole host build of the firmware against the
simulated devices of `omburo sim-hw`, in lockstep (the default link, in-process;
tests/host/test_fil_links.py shows the pty link gives the same runs) and in real time."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis_budget import examples

from omburo.host.experiments.scenarios import disturbance, station_keeping, velocity_tracking
from omburo.host.targets.fil import run_fil

pytestmark = [pytest.mark.ffi, pytest.mark.slow]


def test_lockstep_runs_are_bit_for_bit_repeatable_with_a_seed() -> None:
    sc = station_keeping().with_(duration_s=2.0)
    a, b = run_fil(sc, seed=5), run_fil(sc, seed=5)
    # the whole log: plant state, what the firmware saw, timing of every row
    assert np.array_equal(a.t, b.t)
    assert np.array_equal(a.state, b.state)
    assert np.array_equal(a.imu_pitch_roll, b.imu_pitch_roll)
    c = run_fil(sc, seed=6)
    assert not np.array_equal(a.state, c.state)  # the seed drives the sensors' noise


def test_station_keeping_in_lockstep_within_the_papers_circle() -> None:
    """Issue 6's 'done when', on the default link (in-process lockstep; the ptys' link is
    tests/host/test_fil_links.py's): IMU bias and CoM offset, released out of balance; the
    wheel stays within 4.5 cm over the last 10 s (the run is 20 s: the release settles in
    ~3 s)."""
    run = run_fil(station_keeping().with_(duration_s=20.0), seed=0)
    m = run.metrics()
    assert not m["fell"]
    assert m["circle_diameter_m"] < 0.045
    assert run.firmware.state == "run" and run.firmware.fault is None and not run.faults
    counters = run.firmware.counters  # the last telemetry frame's (docs/telemetry.md)
    assert counters["dxl_checksum"] == 0 and counters["imu_checksum"] == 0
    assert counters["imu_missed"] == 0
    assert (counters["dxl_timeouts_1"], counters["dxl_timeouts_2"]) == (0, 0)
    assert run.firmware.telemetry_frames > 0.9 * 125 * 20  # a frame per period, nearly all


def test_pushes_recover_within_three_seconds() -> None:
    m = run_fil(disturbance(), seed=0).metrics()
    assert len(m["recovery_times_s"]) == 2
    assert all(t is not None and t < 3.0 for t in m["recovery_times_s"]), m["recovery_times_s"]


def test_velocity_commands_reach_the_firmware_over_its_telemetry_port() -> None:
    """The velocity reference goes to the board as SET_VELOCITY frames; the robot follows:
    after the 0.3 m/s command at 2 s it has moved forward, after a retrograde start."""
    run = run_fil(velocity_tracking().with_(duration_s=6.0), seed=0)
    x = run.xy[:, 0]
    t = run.t
    assert x[(t > 2.0) & (t < 2.5)].min() < -0.001  # retrograde start (Section V-C)
    v = np.gradient(x, t)[(t > 4.0) & (t < 6.0)].mean()
    assert v == pytest.approx(0.3, rel=0.1)


def test_cli_run_json_on_the_host_target(tmp_path) -> None:
    png = tmp_path / "sk.png"
    cmd = [sys.executable, "-m", "omburo.host.cli", "run", "station-keeping", "--json",
           "--duration", "3", "--plot", str(png), "--log", str(tmp_path / "sk.csv")]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=True)
    out = json.loads(proc.stdout)
    assert out["target"] == "host" and out["clock"] == "lockstep"
    assert {"circle_diameter_m", "max_tilt_deg", "fell"} <= out.keys()
    assert png.stat().st_size > 10_000
    rows = (tmp_path / "sk.csv").read_text().splitlines()
    assert len(rows) > 300 and rows[0].startswith("t_s,")  # the layout of docs/logs.md


def test_frames_are_counted_as_the_telemetry_decoder_counts_them() -> None:
    """The runner counts the good frames it received without decoding each one
    (host/targets/fil.py good_frames); the count is TelemetryStream's, through garbage, partial
    frames, damaged bytes and stray sync bytes."""
    import random

    from omburo.host.firmware.telemetry import (
        COUNTER_NAMES,
        TelemetryFrame,
        TelemetryStream,
        encode_frame,
    )
    from omburo.host.targets.fil import good_frames

    rnd = random.Random(3)
    for _ in range(30):
        stream = bytearray()
        for k in range(40):
            f = TelemetryFrame(k, rnd.randrange(2**32), (1, -1), (2, -2), (3, 4), (5, 6),
                               (7, 8), (9, -9), 8, 1, 6, 21, 1, 0, 0, 0, 0, (0, 0),
                               dict.fromkeys(COUNTER_NAMES, k))  # fmt: skip
            frame = bytearray(encode_frame(f))
            match rnd.randrange(6):
                case 0:
                    frame[rnd.randrange(len(frame))] ^= 1 << rnd.randrange(8)
                case 1:
                    frame = frame[: rnd.randrange(len(frame))]
                case 2:
                    stream += bytes(rnd.randrange(256) for _ in range(rnd.randrange(10)))
                case 3:
                    stream += b"\xa5\x5a"
            stream += frame
        want = len(TelemetryStream().feed(bytes(stream)))
        assert good_frames(bytes(stream)) == want


def test_realtime_scheduling_is_best_effort_and_put_back() -> None:
    import gc
    import os

    from omburo.sim_hw.runtime.scheduling import realtime_scheduling

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        affinity, policy = os.sched_getaffinity(0), os.sched_getscheduler(0)
        with realtime_scheduling(child.pid) as notes:
            assert not gc.isenabled()
            if len(affinity) >= 2:
                assert len(os.sched_getaffinity(0)) == 1
                assert os.sched_getaffinity(0) != os.sched_getaffinity(child.pid)
        text = "; ".join(notes)
        assert "SCHED_FIFO" in text  # set, or why not
        assert os.sched_getaffinity(0) == affinity and os.sched_getscheduler(0) == policy
        assert gc.isenabled()
    finally:
        child.kill()
        child.wait()


@pytest.mark.realtime
def test_a_real_time_run_reports_the_wheel_position_of_every_tick() -> None:
    """The wall-clock path keeps a position per tick as the lockstep one does (the encoders',
    eq. 2, having no plant snapshot): a 2 s real-time run's metrics are computed, with one xy
    row per logged tick (an empty xy once made every real-time run raise in metrics())."""
    run = run_fil(station_keeping().with_(duration_s=2.0), seed=0, clock="realtime")
    assert run.xy.shape == (len(run.t), 2)
    m = run.metrics()
    assert np.isfinite(m["circle_diameter_m"])


def _frame(k: int) -> bytes:
    from omburo.host.firmware.telemetry import COUNTER_NAMES, TelemetryFrame, encode_frame

    counters = dict.fromkeys(COUNTER_NAMES, k)
    f = TelemetryFrame(k % 256, k * 7919, (1, -1), (2, -2), (3, 4), (5, 6), (7, 8), (9, -9),
                       8, 1, 6, 21, 1, 0, 0, 0, 0, (0, 0), counters)  # fmt: skip
    return encode_frame(f)


@settings(max_examples=examples(200), deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=12), st.integers(0, 300),
                          st.tuples(st.integers(0, 300), st.integers(0, 75), st.integers(0, 7)),
                          st.just(b"\xa5\x5a")), max_size=30))  # fmt: skip
def test_frames_counted_for_any_stream(parts) -> None:
    """good_frames against TelemetryStream on any mix of garbage, whole frames, frames with
    a flipped bit and stray sync pairs (its sums are worked out in bulk with numpy)."""
    from omburo.host.firmware.telemetry import TelemetryStream
    from omburo.host.targets.fil import good_frames

    stream = bytearray()
    for p in parts:
        if isinstance(p, bytes):
            stream += p
        elif isinstance(p, int):
            stream += _frame(p)
        else:
            frame = bytearray(_frame(p[0]))
            frame[p[1] % len(frame)] ^= 1 << p[2]
            stream += frame
    assert good_frames(bytes(stream)) == len(TelemetryStream().feed(bytes(stream)))
