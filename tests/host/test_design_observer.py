"""The motor-speed observer's design (host/design/observer.py): on its own model, fed the
quantized positions one period late, its speed estimate converges to the true speed and
stays within a small fraction of what differencing the same counts gives. (Planted: the
correction M set to zero leaves the model's own prediction, whose position error grows
with the unknown torque: the test fails.)"""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np

from omburo.host.design import observer


def test_the_observer_tracks_the_motor_speeds_of_its_model_from_quantized_positions() -> None:
    obs = observer.design(drift_sd_Nm=0.0, speed_sd_rad_s=0.0)
    assert np.all(obs.poles() < 1.0)  # the estimation error decays
    rng = np.random.default_rng(0)
    q_step = 2.0 * math.pi / 4096
    s = np.zeros(4)  # true [w1, w2, q1, q2]
    est = np.zeros(4)  # the observer's prediction, as estimator.c keeps it
    est[:2] = [3.0, -3.0]  # started wrong by 3 rad/s
    err, diff = [], []
    q_prev = np.zeros(2)
    for k in range(400):
        xb = rng.normal(0.0, [0.02, 0.02, 0.2, 0.2])
        tau = rng.normal(0.0, 0.3, 2)
        y = q_step * np.round(s[2:] / q_step)  # Present Position, read a period later
        est = est + obs.M @ (y - est[2:])
        est = obs.As @ est + obs.Ex @ xb + obs.Bs @ tau
        diff.append(np.abs((y - q_prev) / 0.008 - s[:2]))  # differenced counts, same data
        q_prev = y
        d = rng.normal(0.0, observer.TORQUE_SD_NM, 2)  # the torque the model does not know
        s = obs.As @ s + obs.Ex @ xb + obs.Bs @ (tau + d)
        if k >= 100:  # after 0.8 s: the start's 3 rad/s error gone (poles <= 0.84)
            err.append(np.abs(est[:2] - s[:2]))
    # One count per period is 0.19 rad/s; on its own model the observer's error is a
    # fraction of that (its correction averages the quantization over several periods):
    # under a third of differencing's mean error, and under 0.1 rad/s at worst.
    assert np.mean(err) < np.mean(diff[100:]) / 3
    assert np.max(err) < 0.1


def test_the_observer_loop_is_stable_on_its_model_and_loses_it_to_imu_lag_on_a_lighter_robot() -> (
    None
):
    """What docs/controller.md reports of the lifted loop (observer.loop_radius): with the
    robot's armature as the observer assumes it, the law on the observer's speeds is as
    stable as on the true speeds (radius within 0.001: the same slowest mode, 0.967); on a
    robot without the armature (the ideal profile) the margin goes as the IMU lags more,
    lost at 9 ms. (Planted: the law on the true speeds whatever with_observer says makes
    the last two figures equal, and the test fails.)"""
    from omburo.host.design import gains

    obs = observer.design()
    K = gains.design(gains.load_inputs(mode="torque")).K_used  # a torque-mode build's law
    true_speeds = observer.loop_radius(obs, K, with_observer=False)
    assert true_speeds < 0.98
    assert abs(observer.loop_radius(obs, K) - true_speeds) < 1e-3
    assert observer.loop_radius(obs, K, armature_kgm2=0.0, imu_lag_s=0.005) < 0.98
    assert observer.loop_radius(obs, K, armature_kgm2=0.0, imu_lag_s=0.009) > 1.0


def test_the_observer_build_still_compiles() -> None:
    # estimator.c is compiled only when OMB_SPEED_OBSERVER is 1, which no other test builds:
    # without this a change to the core's state or to observer_generated.h would leave the
    # measurement build broken unseen (planted: a misspelt field of omb_est_t fails it)
    root = Path(__file__).resolve().parents[2]
    cmd = ["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-fsyntax-only",
           "-DOMB_SPEED_OBSERVER=1", f"-I{root / 'firmware'}",
           str(root / "firmware" / "core" / "estimator.c")]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
