"""The paper's experiments with the real AVR binary in simavr (host/targets/simavr.py)."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from omburo.host.experiments.scenarios import station_keeping

pytestmark = [pytest.mark.slow]

needs_avr = pytest.mark.skipif(
    shutil.which("avr-gcc") is None, reason="avr-gcc not installed (make setup installs it)"
)


@needs_avr
def test_the_avr_binary_balances_the_simulated_robot_and_repeats_bit_for_bit() -> None:
    """The ELF of `make firmware` boots the simulated IMU and servos over its USARTs and
    catches a 3 degree release; the chip's clock is the run's only clock, so a second run
    gives the same log."""
    from omburo.host.targets.simavr import build_elf, run_simavr

    elf = build_elf()
    sc = station_keeping().with_(duration_s=4.0)
    a = run_simavr(sc, seed=1, elf=elf)
    assert a.firmware.state == "run"
    assert a.extra["telemetry_errors"] == {}
    tilt = a.tilt_deg()
    assert tilt[a.t > 3.0].max() < 1.0  # from 3 degrees, settled within 3 s
    b = run_simavr(sc, seed=1, elf=elf)
    assert np.array_equal(a.state, b.state)
    # every IMU packet leads to a torque command (the step runs on the IMU packet)
    assert len(a.extra["imu_to_torque_latency_s"]) > 0.9 * 125 * 4
    # the bus of one period (sync write 14 B, bulk read 13 B, two 10-byte statuses, return
    # delay 0) is 47 bytes: 0.52 ms at simavr's 11-bit bytes; the harness must deliver the
    # requests to the servos within a fine slice, or the replies come up to 1 ms late
    bus = np.array(a.extra["bus_time_per_period_s"])
    assert len(bus) > 0.9 * 125 * 4
    assert 0.5e-3 < bus.min() and bus.max() < 0.6e-3
    # the chip's RAM budget (docs/benchmarks.md, "static RAM + stack": < 2 KB) over a run of
    # the experiment itself, not only an idle or a parameter session: static RAM (.data,
    # .bss, .noinit: up to _end, from the data space's 0x800200) plus the painted stack's
    # high-water. It was 2,065 B before the app's switch tables left RAM (mk/firmware.mk).
    stack = a.extra["stack_high_water_bytes"]
    nm = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True, check=True)
    end = next(int(w[0], 16) for w in map(str.split, nm.stdout.splitlines()) if w[-1] == "_end")
    static = end - 0x800200
    assert 0 < stack and static + stack < 2048, (static, stack)


@needs_avr
def test_the_avr_binary_follows_a_velocity_reference_that_changes_every_period() -> None:
    """The circle of Section V-D changes the velocity reference every period; the runner
    sends it to the chip's command port once per period, as a host would. (It once sent it
    every simulation slice: 50 commands a period queued up behind a 115200 baud line and
    the chip followed references seconds old, 1.7 m RMS off the circle.) 8 s of the circle,
    2 s of it after the start: the host build is within ~2 cm; allowed 5 cm."""
    from omburo.host.experiments.scenarios import path_circle
    from omburo.host.targets.simavr import run_simavr

    run = run_simavr(path_circle().with_(duration_s=8.0), seed=0)
    assert not run.metrics()["fell"]
    assert run.path_rms_error() < 0.05


@needs_avr
def test_simavr_honours_the_device_fields() -> None:
    """The simavr target once dropped device and byte faults in silence. 2 s runs: a
    pitch-only IMU bias shows in what the chip saw minus the true attitude (median of the
    last second; the telemetry's Q2.13 angle and the GX4 model's noise and lag are far
    below the 35 mrad asked); a servo muted at 1 s is a fault the firmware reports; an IMU
    link that drops every byte leaves the firmware waiting for its IMU, never running."""
    from omburo.host.targets import make_target

    target = make_target("simavr")
    sc = station_keeping().with_(name="bias", duration_s=2.0, imu_bias_deg=(2.0, 0.0),
                                 com_offset_m=(0.0, 0.0))  # fmt: skip
    run = target.run(sc)
    assert run.scenario.name == "bias" and len(run.t) == pytest.approx(250, abs=1)
    last = run.t > 1.0
    seen = np.median(run.imu_pitch_roll[last] - run.attitude[last], axis=0)
    assert seen == pytest.approx((np.radians(2.0), 0.0), abs=2e-3)
    assert run.firmware.state == "run" and not run.faults

    muted = target.run(sc.with_(device_faults=("servo_mute:1@1",)))
    assert muted.faults and muted.firmware.state != "run"
    deaf = target.run(sc.with_(byte_faults=(("imu_tx", "drop=1"),)))
    assert deaf.firmware.state != "run"


@needs_avr
def test_simavr_positions_include_the_slid_distance() -> None:
    """Released upright on a 30 degree slope (the paper's limit) the realistic robot's
    contact slides: the simavr target's positions are the plant's (rolling plus slid
    distance, Plant.wheel_xy), not the rolling constraint's R (psi1 + theta1), and its
    slip time counts the periods that slid, as the host target's do."""
    from omburo.host.experiments.scenarios import incline
    from omburo.host.targets.simavr import run_simavr
    from omburo.sim_hw.plant.params import PAPER

    run = run_simavr(incline(30.0).with_(duration_s=1.0, profile="realistic"), seed=0)
    s = run.state
    rolling = np.column_stack([PAPER.R * (s[:, 0] + s[:, 2]), PAPER.r * (s[:, 1] + s[:, 3])])
    slid = run.xy - rolling
    # measured: the host and simavr targets both slide ~0.25 m in this second (0.7 s of
    # sliding); 0.1 m and 0.3 s are far above zero, which is what the rolling-only
    # positions gave, and below what either target shows
    assert abs(slid[-1, 0]) > 0.1
    assert run.slip_time_s > 0.3


@needs_avr
def test_the_avr_binary_keeps_station_by_the_papers_criteria_and_its_pi_removes_the_drift() -> None:
    """The ELF judged as the host build is: 15 s of station keeping (IMU bias, CoM offset,
    released 3 degrees off) in lockstep simavr, every station-keeping criterion held (upright,
    no firmware fault, the circle of the last 10 s within the paper's 4.5 cm) and back where it
    started (within the paper's circle's 2.25 cm radius). The PI's effect: the same firmware
    on the host target without its PI ("Using just LQR, OmBURo will move towards its CoM and
    leave away from its initial position", Section IV-B) is more than 0.3 m away by then (it
    drifts about 5 cm/s here), the ELF with it within the radius."""
    from omburo.host.experiments.criteria import criteria
    from omburo.host.targets import make_target

    sc = station_keeping().with_(duration_s=15.0)
    run = make_target("simavr").run(sc, 0)
    m = run.metrics()
    got = {c["name"]: c for c in criteria("station-keeping", [m], [sc])}
    assert {"max_tilt_deg", "firmware_faults", "circle_diameter_m"} <= set(got)
    assert all(c["held"] for c in got.values()), got
    away = float(np.hypot(*run.xy[-1]))
    assert away < 0.0225, f"the ELF ended {away * 100:.1f} cm from where it started"
    drift = make_target("host").run(sc.with_(pi_enabled=False), 0)
    gone = float(np.hypot(*drift.xy[-1]))
    assert gone > 0.3, f"without its PI the host build is only {gone * 100:.1f} cm away"


def test_the_latency_leaves_out_a_packet_of_the_boot() -> None:
    """IMU packets of 38 bytes (11 us apart) ending at 1.0, 9.0 and 17.0 ms; torque commands
    at 1.7 (the first: after the boot), 9.4 and 17.4 ms. The first packet reached the chip
    while it booted, and the first step after arming answers it late: it is not a latency
    of the control loop (host/targets/simavr.py `_latencies`), the other two are 0.4 ms each.
    Exact up to float rounding of the differences (1e-12 s)."""
    from omburo.host.targets import simavr

    byte = 11e-6
    imu = sorted(end - k * byte for end in (1.0e-3, 9.0e-3, 17.0e-3) for k in range(38))
    lat = simavr._latencies(imu, [1.7e-3, 9.4e-3, 17.4e-3], byte)
    assert lat == pytest.approx([0.4e-3, 0.4e-3], abs=1e-12)
