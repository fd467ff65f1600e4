"""The control step's cycle budget on the ATmega2560 (issue 29: every control step at most
2,000 cycles with parameters), per kind of step that the board's parameters can select.

tests/firmware/test_core_configure.py shows that every configuration the parameters can set
runs the constant, the gains or the bounded step, never the run-time one; this measures
each of those three with tests/bench/bench_avr_step.py's cases (tests/c/core_cycles.c: the
firmware's configuration, gains set as parameters, a limit set, every parameter at the
costly end of its range, gains at the ends of theirs) on the simulated chip and fails when the worst
step of a kind is over the budget. Which kind each case ran is read from the chip (the
marker core_cycles.c writes after each omb_core_configure), not assumed. The cases are
chosen at the costly end of each range, not proven the worst (docs/avr.md).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(shutil.which("avr-gcc") is None, reason="needs avr-gcc")

# docs/avr.md: 2,000 cycles, 125 us, 1.6 % of the 8 ms period (issue 29's budget)
BUDGET = 2000
# the kinds the parameters can select (test_core_configure.py)
PARAMETER_KINDS = ["constant", "gains", "bounded"]


@pytest.fixture(scope="module")
def measured() -> tuple[dict[str, np.ndarray], dict[str, set[str]]]:
    sys.path.insert(0, str(ROOT / "tests" / "bench"))
    try:
        import bench_avr_step
    finally:
        sys.path.remove(str(ROOT / "tests" / "bench"))
    return bench_avr_step.measure_kinds([])


def test_every_case_ran_one_kind_the_parameters_can_select(
    measured: tuple[dict[str, np.ndarray], dict[str, set[str]]],
) -> None:
    """Each case's steps ran under one kind, one the parameters can select, and every such
    kind is measured (a case whose configuration stopped selecting its kind, or a kind no
    case reaches any more, would leave the budget below unchecked)."""
    cycles, kinds = measured
    for case, ran in kinds.items():
        assert len(ran) == 1 and ran <= set(PARAMETER_KINDS), (case, ran)
        assert cycles[case].size >= 16, case  # steps were measured
    assert {k for ran in kinds.values() for k in ran} == set(PARAMETER_KINDS)


@pytest.mark.parametrize("kind", PARAMETER_KINDS)
def test_the_worst_step_of_each_kind_is_within_the_budget(
    measured: tuple[dict[str, np.ndarray], dict[str, set[str]]], kind: str
) -> None:
    """The largest step of every case that ran `kind` is at most BUDGET cycles, in either
    actuation mode (the bounded step, the kind with the least margin: 1,991 at worst in
    torque mode, 1,977 in wheel mode; docs/avr.md)."""
    cycles, kinds = measured
    worst = {case: int(cycles[case].max()) for case, ran in kinds.items() if ran == {kind}}
    assert worst, f"no case ran the {kind} step"
    over = {case: c for case, c in worst.items() if c > BUDGET}
    assert not over, f"{kind} step over {BUDGET} cycles: {over}"
