"""Wheel mode on the 25 degree slope (docs/controller.md, "The 25 degree slope in wheel
mode"): the committed [wheel] gains hold it on the realistic robot, and the gains before
them, which let the release drive both motors to their speed limit, do not.

A test of the wheel law (marked ``wheel_law``): on a torque-mode build it is skipped and
``make test-modes`` runs it on the wheel build (OMBURO_ACTUATION=wheel), so it runs in CI
whichever mode host/gains.toml's motor.mode chooses.
"""

from __future__ import annotations

from typing import Any

import pytest

from omburo.host.design.tune_wheel import configured_host, core_config, wheel_doc
from omburo.host.experiments.scenarios import incline
from omburo.host.targets import fil
from omburo.host.targets.metrics import LEAN_TOLERANCE_DEG

pytestmark = pytest.mark.wheel_law

# The [wheel] X-axis gains before this design (docs/controller.md): the body-rate gain
# -0.0732 and the integral 0.15 rad per (m s).
BEFORE = {"k_x": [-190.1, -0.0732, -0.4], "ki": [0.15, 0.3484]}


def _core_config(**wheel: Any) -> dict[str, Any]:
    """The core's run-time configuration for host/gains.toml with ``wheel`` changed (the
    file's mode may be torque: this is the wheel build)."""
    return core_config(wheel_doc(wheel))


def _slope(seed: int) -> dict[str, Any]:
    sc = incline(25.0).with_(profile="realistic")
    return fil.run_fil(sc, seed=seed).metrics()


@pytest.mark.parametrize("seed", [0, 1])
def test_the_committed_wheel_gains_hold_the_25_degree_slope(seed: int) -> None:
    """Held (no fall, the last 10 s within the paper's 4.5 cm: criteria.py) with the lean
    within the criterion's 1 degree of eq. (13); two seeds, since the gains before held
    some seeds' slopes and fell on others."""
    m = _slope(seed)
    assert not m["fell"] and m["held"]
    assert abs(m["lean_deg"] - m["lean_eq13_deg"]) <= LEAN_TOLERANCE_DEG


def test_the_gains_before_fall_on_it() -> None:
    """The same run with the gains before, set in the core at boot (omb_core_configure, as
    a parameter change does): the release drives the wheel motor to its speed limit and the
    robot falls (docs/controller.md: core fault fall_pitch at 2.1 s). The check above would
    not catch a design that went back to them if this did not fall."""
    with configured_host(_core_config(**BEFORE)):
        m = _slope(0)
    assert m["fell"] and not m["held"]
