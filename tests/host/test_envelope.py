"""The envelope's design, its mapping to profiles, and Morris's indices (issue 26)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omburo.host.experiments import envelope as env
from omburo.sim_hw.devices.engine import EngineConfig
from omburo.sim_hw.plant.params import PAPER
from omburo.sim_hw.profile import Profile, apply_profile


def test_a_point_reaches_the_engine_config_and_the_plant() -> None:
    # every sampled value must land where the model reads it, at the value sampled: a key
    # mapped to the wrong field would leave the envelope flat in it
    unc = env.uncertain_values()
    values = {u.key: u.value(0.25) for u in unc}
    spec, plant = env.point_run(values)
    cfg = apply_profile(Profile.named(spec), EngineConfig())
    s = cfg.servo
    assert s.coulomb_Nm == values["gear_friction.coulomb_Nm"]
    # the breakaway is the Coulomb term plus the sampled excess: never below it
    assert s.static_Nm == pytest.approx(
        values["gear_friction.coulomb_Nm"] + values["gear_friction.breakaway_excess_Nm"]
    )
    assert s.viscous_Nm_s == values["gear_friction.viscous_Nm_s"]
    assert s.armature_kgm2 == values["armature.armature_kgm2"]
    assert s.wheel_duty_gain_s == values["current_loop.wheel_duty_gain_s"]
    assert s.speed_filter_s == values["speed_report.speed_filter_s"]
    assert cfg.imu.tilt_filter.time_constant_s == values["imu_filter.time_constant_s"]
    assert cfg.omniwheel.friction.coefficient == values["roller_friction.coefficient"]
    mu_s, _ = cfg.omniwheel.slip.coefficients(0.6)
    assert mu_s == pytest.approx(values["wheel_slip.mu_s"])
    f = values["plant.axle_viscosity"]
    assert dict(plant) == pytest.approx({"mu_1": PAPER.mu_1 * f, "mu_2": PAPER.mu_2 * f})


def test_every_range_is_inside_its_sources_and_log_ones_span_a_decade() -> None:
    for u in env.uncertain_values():
        assert u.low < u.high, u.key
        assert u.value(0.0) == pytest.approx(u.low) and u.value(1.0) == pytest.approx(u.high)
        if u.log:  # evenly in the logarithm: the middle is the geometric mean
            assert u.high / u.low >= 10 and u.value(0.5) == pytest.approx(math.sqrt(u.low * u.high))


def test_morris_indices_recover_the_effects_of_a_known_function() -> None:
    # y = 3 x0 - 2 x1 + x2^2 (x3 inert): the elementary effect of x0 is 3 everywhere, of x1
    # -2, of x2 between 2 x2 + d (d the step); x3 none. A wrong step-to-value matching (the
    # index of the moved value) would mix them up. Tolerance 1e-9: arithmetic only.
    k = 4
    design = env.morris_design(k, 6, seed=1)
    y = 3 * design[:, 0] - 2 * design[:, 1] + design[:, 2] ** 2
    mu_star, mu, sigma = env.morris_indices(design, y, k)
    assert mu_star[0] == pytest.approx(3.0, abs=1e-9) and mu[0] == pytest.approx(3.0, abs=1e-9)
    assert mu[1] == pytest.approx(-2.0, abs=1e-9) and sigma[1] == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < mu_star[2] < 2.0 + 1e-9
    assert mu_star[3] == pytest.approx(0.0, abs=1e-12)
    # a fall (NaN) leaves its two steps out, not the whole index
    y2 = y.copy()
    y2[3] = math.nan
    assert np.isfinite(env.morris_indices(design, y2, k)[0]).all()


def test_measures_and_the_paper_bands() -> None:
    station = {"fell": False, "circle_diameter_m": 0.045, "frequency_ratio": 2.0}
    push = {"fell": False, "recovery_times_s": [2.0, None]}
    m = env.measures_of(station, push)
    # a push never recovered from counts as the time left until the next push (censored)
    assert m == {"circle_cm": 4.5, "frequency_ratio": 2.0, "recovery_x_s": 2.0,
                 "recovery_y_s": 8.0}  # fmt: skip
    fell = env.measures_of({**station, "fell": True}, push)
    assert math.isnan(fell["circle_cm"]) and math.isnan(fell["frequency_ratio"])
    s = env.summarise([m, {**m, "recovery_y_s": 1.0}, fell])
    assert s["inside"] == {"circle": 2, "ratio": 2, "recovery": 1, "circle_and_ratio": 2,
                           "all": 1}  # fmt: skip
    assert s["fell"] == 1 and s["circle_cm"]["max"] == 4.5
