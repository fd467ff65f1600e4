"""Software-in-the-loop: the C core (cffi) against the nonlinear plant, in lockstep."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from omburo.host.experiments.scenarios import sil_scenario as scenario
from omburo.host.targets.sil import (
    CW_BIT,
    ServoModel,
    encoder_position,
    encoder_speed,
    run_sil,
)
from omburo.sim_hw.plant.params import MX64

pytestmark = pytest.mark.ffi


def test_station_keeping_with_bias_converges_within_the_papers_circle() -> None:
    """Issue 3's 'done when': IMU bias 1 deg and a CoM offset, PI on: the robot comes back
    and stays within the 4.5 cm circle the paper's robot held (Fig. 5)."""
    m = run_sil(scenario("station-keeping-bias")).metrics()
    assert not m["fell"]
    assert m["circle_diameter_m"] < 0.045
    assert m["final_distance_m"] < 0.045  # near its start, not merely still somewhere


def test_without_pi_the_biased_robot_drifts_away() -> None:
    """Section IV-B: 'Using just LQR, OmBURo will move towards its CoM and leave away from
    its initial position'. With a 1 degree bias the LQR alone settles at a constant speed
    (eq. 12), so after 40 s it is metres away."""
    m = run_sil(scenario("station-keeping-bias").with_(pi_enabled=False)).metrics()
    assert m["final_distance_m"] > 1.0


def test_velocity_step_tracks_and_starts_retrograde() -> None:
    r = run_sil(scenario("velocity-step"))
    t, x = r.t, r.xy[:, 0]
    # Section V-C: to move forward OmBURo first moves backward, leaning into the motion.
    first = (t >= 2.0) & (t < 2.5)
    assert x[first].min() < -0.002
    # Plateau (5..8 s) mean speed within 5 % of the 0.3 m/s reference (H of eq. 11 makes
    # the steady state exact for the linear model; the rest is oscillation and quantization).
    plateau = (t > 5.0) & (t < 8.0)
    vx = np.gradient(x, t)[plateau].mean()
    assert vx == pytest.approx(0.3, rel=0.05)


def test_runs_are_repeatable_with_a_seed() -> None:
    sc = scenario("station-keeping").with_(duration_s=5.0)
    a, b = run_sil(sc, seed=7), run_sil(sc, seed=7)
    assert np.array_equal(a.state, b.state) and np.array_equal(a.imu_pitch_roll, b.imu_pitch_roll)
    c = run_sil(sc, seed=8)
    assert not np.array_equal(a.state, c.state)  # the seed drives the sensor noise


def test_servo_model_torque_units_and_speed_line() -> None:
    servo = ServoModel(MX64, wheel=False)  # the torque-control mode's map, whatever the build
    per_unit = 4.5e-3 * MX64.torque_per_amp_Nm_per_A  # goal torque (71): 4.5 mA per unit
    assert servo.torque(100, 0.0) == pytest.approx(100 * per_unit)
    assert servo.torque(100 | CW_BIT, 0.0) == pytest.approx(-100 * per_unit)
    # Driving at half the no-load speed leaves half the stall torque.
    half = MX64.no_load_speed_rad_s / 2
    assert servo.torque(1023, half) == pytest.approx(MX64.stall_torque_Nm / 2)
    assert servo.torque(1023, 2 * MX64.no_load_speed_rad_s) == 0.0
    assert servo.torque(1023 | CW_BIT, half) == pytest.approx(-1023 * per_unit)  # braking


def test_encoder_words() -> None:
    zero = encoder_position(0.0)
    assert encoder_position(2 * math.pi) == zero  # 12 bits wrap every revolution
    assert (encoder_position(math.pi) - zero) % 4096 == 2048
    assert (encoder_position(-2 * math.pi / 4096) - zero) % 4096 == 4095
    unit = 0.114 * 2 * math.pi / 60  # present speed (38): 0.114 rpm
    assert encoder_speed(10 * unit) == 10
    assert encoder_speed(-10 * unit) == 10 | CW_BIT
    assert encoder_speed(1e6) == 1023


def test_cli_sil_json(tmp_path) -> None:
    png = tmp_path / "sk.png"
    cmd = [sys.executable, "-m", "omburo.host.cli", "sil", "station-keeping", "--json",
           "--duration", "12", "--plot", str(png)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=True)
    out = json.loads(proc.stdout)
    assert {"circle_diameter_m", "max_tilt_deg", "fell"} <= out.keys()
    assert out["fell"] is False
    assert png.stat().st_size > 10_000


def test_cli_refuses_unknown_scenarios() -> None:
    cmd = [sys.executable, "-m", "omburo.host.cli", "sil", "moonwalk"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "moonwalk" in proc.stderr
