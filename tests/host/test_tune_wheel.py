"""The wheel-mode gain search's cost (host/design/tune_wheel.py): it must rank a gain set that
falls below one that holds, and judge pushes against the paper's controller's times.

The pure terms run on any build; the planted case runs the firmware and is a test of the wheel
law (marked ``wheel_law``: ``make test-modes`` runs it on the wheel build).
"""

from __future__ import annotations

import pytest

from omburo.host.design import tune_wheel as tw

# The [wheel] X gains before the 25 deg slope's step (tests/host/test_wheel_slope.py's
# BEFORE): the release drives the wheel motor to its speed limit and the robot falls there.
FALLS = {"k_x": [-190.1, -0.0732, -0.4], "ki": [0.15, 0.3484]}


def test_a_push_later_than_the_target_costs_more_than_one_before_it() -> None:
    paper = tw.PAPER_PUSH_S[0]
    ahead = [0.8 * p for p in paper]
    behind = [1.1 * p for p in paper]  # later than the paper's: past the 0.9 target
    assert 0 <= tw.push_term(ahead, 0) < tw.push_term(behind, 0)
    # the progress term alone below the target, the penalty's slope above it: 10/9 of the
    # target is 0.11 past it on both pushes
    assert tw.push_term(ahead, 0) < 2 * tw.PROGRESS_WEIGHT
    assert tw.push_term(behind, 0) > tw.PUSH_WEIGHT * 0.2
    assert tw.push_term([None, paper[1]], 0) >= tw.FAIL  # never recovered


def test_a_fall_or_a_lean_past_the_margin_costs_the_slope() -> None:
    held = {"fell": False, "held": True, "lean_deg": 16.0, "lean_eq13_deg": 16.2}
    assert tw.slope_term(held) == 0.0
    assert tw.slope_term(held | {"lean_deg": 15.0}) > 0.0  # 1.2 deg off: past 0.8
    assert tw.slope_term(held | {"fell": True}) == tw.FAIL
    assert tw.slope_term(held | {"held": False}) == tw.FAIL


@pytest.mark.ffi
@pytest.mark.slow
@pytest.mark.wheel_law
def test_gains_that_fall_on_the_slope_score_worse_than_the_committed() -> None:
    """The planted case: the slope stage alone on seed 0, the committed [wheel] gains
    (held, lean 0.13 deg off: docs/controller.md) against FALLS. A cost that did not see
    the fall would score them alike (both near 0 without the FAIL term)."""
    stages = [s for s in tw.STAGES if s[0] == "slope seed 0"]
    base = tw.searched_gains(tw.wheel_doc())
    good = tw.score(base, max_unstable=415, stages=stages)
    bad = tw.score(base | FALLS, max_unstable=415, stages=stages)
    assert good.figures["slope_0"] != "fell" and good.cost < tw.FAIL
    assert bad.figures["slope_0"] == "fell" and bad.cost >= tw.FAIL
    # and a bound below the first stage's cost stops the point there
    stopped = tw.score(base | FALLS, bound=1.0, max_unstable=415, stages=stages)
    assert stopped.stopped == "slope seed 0"
