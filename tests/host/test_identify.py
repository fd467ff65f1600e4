"""omburo identify's cost and the identified profile it writes (issue 26)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

from omburo.host.experiments import identify
from omburo.sim_hw.devices.engine import EngineConfig
from omburo.sim_hw.profile import Profile, apply_profile


def test_the_cost_is_zero_at_the_paper_and_about_one_at_its_bands_edges() -> None:
    # the bands the paper's words allow cost 1 at the circle's upper edge (6.5 cm) and at
    # the ratio's edges (1.5, 2.5), so that neither observation outweighs the other; the
    # circle's lower edge (2.5 cm, further from 4.5 in the logarithm) costs 2.6; a fall is
    # infinite
    at = {"fell": False, "circle_diameter_m": 0.045, "frequency_ratio": 2.0}
    assert identify.cost(at) == 0.0
    assert identify.cost({**at, "circle_diameter_m": 0.065}) == pytest.approx(1.0)
    assert identify.cost({**at, "frequency_ratio": 1.5}) == pytest.approx(1.0)
    assert identify.cost({**at, "circle_diameter_m": 0.025}) == pytest.approx(
        (math.log(2.5 / 4.5) / math.log(6.5 / 4.5)) ** 2
    )
    assert identify.cost({**at, "fell": True}) == math.inf
    assert identify.cost({**at, "frequency_ratio": math.nan}) == math.inf


def test_the_written_profile_carries_the_fitted_values(tmp_path: Path) -> None:
    # write_identified's file must be importable Python whose values, applied as
    # Profile.identified applies them, give the config the fit chose (the breakaway as
    # Coulomb + the excess); a value lost or renamed on the way would fail here
    values = {u.key: u.value(0.3) for u in identify.fitted_values()}
    result = {
        "controller": "test", "fitted_to": "station keeping", "seed": 0,
        "station_keeping_s": 20.0, "hold_s": 0.3, "values": values,
        "fit": {"circle_cm": 4.0, "frequency_ratio": 1.8, "cost": 0.2},
        "validation": [{"experiment": "disturbance", "metric": "recovery_time_s[0]",
                        "paper": 3.0, "sim": 2.0, "extra": 1}],
        "not_validated": [],
    }  # fmt: skip
    path = tmp_path / "identified.py"
    identify.write_identified(result, path)
    spec = importlib.util.spec_from_file_location("identified_test", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    settings = dict(Profile.realistic().settings)
    for key, v in mod.IDENTIFIED.items():
        name, _, fld = key.partition(".")
        settings[name] = settings[name].with_value(fld, v)
    cfg = apply_profile(Profile("identified", settings), EngineConfig())
    assert cfg.servo.static_Nm == pytest.approx(
        values["gear_friction.coulomb_Nm"] + values["gear_friction.breakaway_excess_Nm"]
    )
    assert cfg.imu.tilt_filter.time_constant_s == pytest.approx(
        values["imu_filter.time_constant_s"]
    )
    assert mod.FIT["validation"][0]["sim"] == 2.0 and mod.FIT["fitted_to"] == "station keeping"
    assert mod.FIT["hold_s"] == 0.3  # the held start it was fitted with
