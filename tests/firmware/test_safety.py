"""The firmware's safety rules (docs/safety.md), each with its fault injected through the
simulated hardware over pseudo-terminals (host build, lockstep).

Times are simulated and exact (lockstep), so the bounds are the rules' own arithmetic, not
tolerances: a period is 8 ms (125 Hz)."""

from __future__ import annotations

import itertools

import pytest

from omburo.host.experiments.scenarios import Push, station_keeping
from omburo.host.firmware.facts import ACTUATION_WHEEL
from omburo.host.targets.fil import run_fil

pytestmark = [pytest.mark.ffi, pytest.mark.slow]

PERIOD = 0.008
FAULT_AT = 2.0
BASE = station_keeping().with_(duration_s=3.0, theta0_deg=(1.0, -1.0))


def run(**changes):
    return run_fil(BASE.with_(**changes), seed=0)


def test_imu_stream_stops_torque_off_within_the_stale_bound() -> None:
    """Rule 1: the tick's watchdog runs the step without a fresh IMU sample 12 ms after the
    last one, and the core's IMU-stale fault comes on the 4th such period: at most
    12 ms + 4 x 8 ms = 44 ms after the last sample, which came at most a period before
    the stream stopped."""
    r = run(device_faults=(f"imu_stop_streaming@{FAULT_AT}",))
    assert r.firmware.fault.name == "core:imu_stale"  # OMB_FAULT_IMU_STALE
    assert r.faults == {r.firmware.fault}
    assert 0.0 < r.firmware.torque_off_s - FAULT_AT <= 0.044 + PERIOD
    assert r.extra["servo_tau_end_Nm"] == [0.0, 0.0]


@pytest.mark.parametrize("kind, bit", [("servo_overload", 0x20), ("servo_overheat", 0x04)])
def test_servo_error_bit_torque_off_at_the_next_read(kind: str, bit: int) -> None:
    """Rule 2: overload or overheating (the MX-64's shutdown set, register 18) in the next
    bulk-read status is a fault at once, naming the servo and its error byte."""
    r = run(device_faults=(f"{kind}:1@{FAULT_AT}",))
    fw = r.firmware
    assert (fw.fault.name, fw.fault_id) == ("servo_error", 1) and fw.fault_info & bit
    assert fw.fault_detail.startswith("servo_error: servo 1, status error")
    assert 0.0 < fw.torque_off_s - FAULT_AT <= 2 * PERIOD
    assert r.extra["servo_tau_end_Nm"] == [0.0, 0.0]


def test_a_servo_that_stops_answering_is_named_and_the_other_turned_off() -> None:
    """Rule 3: three bulk reads in a row without that servo's status (the 3rd is at most
    3 periods after it went silent, plus the 1.6 ms window). A servo that stops answering
    may have stopped hearing too: the firmware turns off what still listens."""
    r = run(device_faults=(f"servo_mute:2@{FAULT_AT}",))
    fw = r.firmware
    assert (fw.fault.name, fw.fault_id, fw.fault_detail) == (
        "servo_timeout",
        2,
        "servo_timeout: servo 2",
    )
    assert 0.0 < fw.torque_off_s - FAULT_AT <= 3 * PERIOD + 0.0016 + PERIOD
    assert r.extra["servo_tau_end_Nm"][0] == 0.0


def test_corrupt_bytes_on_both_links_are_counted_and_balance_holds() -> None:
    """Rule 4: at a byte error rate of 1e-4 in every direction of both links (about one
    bad byte a second here), bad packets are counted and skipped and the controller keeps
    balancing on the last good data while it is fresh."""
    faults = tuple((link, "corrupt=1e-4") for link in ("dxl_rx", "dxl_tx", "imu_rx", "imu_tx"))
    r = run(duration_s=10.0, byte_faults=faults)
    m = r.metrics()
    c = r.firmware.counters  # the telemetry frame's (docs/telemetry.md)
    assert not m["fell"] and r.firmware.fault is None and not r.faults
    # the faults did happen on each link and were seen there (10 s x ~12 kB/s x 4 directions
    # x 1e-4 ~ 5 bad bytes; the seed fixes which): a bad servo packet is a checksum error or
    # a timeout, a bad IMU packet a checksum error or a missed packet
    servo = c["dxl_checksum"] + c["dxl_timeouts_1"] + c["dxl_timeouts_2"]
    assert servo > 0, f"no servo-link fault seen: {c}"
    assert c["imu_checksum"] + c["imu_missed"] > 0, f"no IMU-link fault seen: {c}"
    # balance holds from 1 s on, once the release from 1 degree has settled: the release
    # itself peaks at 1.98 deg in torque mode and 5.1 deg in wheel mode with or without the
    # faults (seed 0), and after 1 s stays within 0.44 and 1.29 deg, again with or without
    # them; 2 deg is a fall's start (the run's max_tilt_deg measured the release)
    assert r.tilt_deg()[r.t > 1.0].max() < 2.0


def test_a_fall_turns_the_torque_off() -> None:
    """Rule 5: beyond the fall limit (25 degrees) the core turns the torque off; arming
    again restarts the PI and the trapezoid from zero (tests/firmware/test_core_behaviour.py)."""
    r = run(pushes=(Push(FAULT_AT, 0.3, (40.0, 0.0, 0.0)),))
    assert r.firmware.fault.name in ("core:fall_pitch", "core:fall_roll")
    assert r.extra["servo_tau_end_Nm"] == [0.0, 0.0]


def test_nan_values_in_valid_imu_packets_never_reach_the_core() -> None:
    """Rule 6: the GX4 keeps streaming well-formed packets whose Euler and rate fields are
    NaN (a diverged filter): they are rejected before the core, so it sees the IMU as stale
    and rule 1's bound applies."""
    r = run(device_faults=(f"imu_nan@{FAULT_AT}",))
    assert r.firmware.fault.name == "core:imu_stale"  # not a fall or garbage torque
    assert r.firmware.counters["imu_rejected"] > 0
    assert 0.0 < r.firmware.torque_off_s - FAULT_AT <= 0.044 + PERIOD
    assert r.extra["servo_tau_end_Nm"] == [0.0, 0.0]


def test_a_too_fast_imu_stream_gets_one_step_per_period() -> None:
    """Issue 18: filter packets every 0.5 ms (a GX4 misconfigured to 2 kHz) made the app step
    16 times per period (before the fix this test saw a step every 0.5 ms). Now a packet
    earlier than half a period after the step schedule is skipped and counted (imu_early),
    and the schedule advances by a period less the 64 us slew (firmware/options.h): 0.8 % fast
    at most, every step a period apart to within the packet spacing (0.5 ms) and the
    slew."""
    from test_app_rig import Rig, filter_packet

    from omburo.host.firmware.app import PORT_IMU
    from omburo.protocol import dynamixel as dxl

    rig = Rig()
    rig.boot()
    start = rig.t_us
    steps_before = len(rig.bus.packets())
    n_packets = 0
    duration_us = 400_000
    next_tick = (start // 8000 + 1) * 8000
    for t in range(start + 500, start + duration_us + 1, 500):
        rig.t_us = t
        rig.fw.set_time_us(t)
        if t >= next_tick:
            rig.fw.add_ticks(1)
            next_tick += 8000
        rig.fw.push(PORT_IMU, filter_packet())
        n_packets += 1
        rig.exchange()
    times = [
        t
        for t, p in rig.bus.log[steps_before:]
        if isinstance(p.command, dxl.SyncWrite)
        and p.command.address == (32 if ACTUATION_WHEEL else 71)
    ]
    c = rig.fw.counters()
    assert rig.fw.state == "run"
    assert c["imu_missed"] == 0  # no watchdog step: the packets did drive the steps
    gaps = [b - a for a, b in itertools.pairwise(times)]
    # the first fast packet half a period after the last step of the 125 Hz stream is due
    # (the tolerance); from then on the schedule holds the steps a period apart
    assert gaps[0] >= 4000
    assert all(7500 <= g <= 8000 for g in gaps[1:]), sorted(set(gaps))
    # 400 ms at 8 ms less the slew: 50.4 steps, one more or less at the ends
    assert abs(len(times) - duration_us / (8000 - 64)) <= 1.5
    assert int(rig.fw.app.cnt.imu_early) == n_packets - len(times)
