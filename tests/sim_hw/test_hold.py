"""A held start (EngineConfig.hold_s; plant_params_t.held in sim_hw/csrc/plant.c): until
the release a hand holds the body at its initial attitude, the wheel free to turn under
its motor; then the body is free."""

from __future__ import annotations

import math

import pytest

from omburo.protocol import dynamixel as dxl
from omburo.sim_hw.devices.engine import Engine, EngineConfig

THETA0 = (math.radians(3.0), math.radians(-3.0))
HOLD_S = 0.3
WHEEL_MODE = (("cw_angle_limit", 0), ("ccw_angle_limit", 0))


def _engine(hold_s: float = HOLD_S) -> Engine:
    state = (*THETA0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    return Engine(EngineConfig(initial_state=state, hold_s=hold_s, servo_eeprom=WHEEL_MODE))


def _spin_wheel(e: Engine) -> None:
    """Moving Speed (32) 300 (CCW, 3.6 rad/s) to the wheel servo: wheel mode drives it."""
    e.feed_dxl(dxl.write(1, 32, (300).to_bytes(2, "little")), start=e.t)


def test_a_held_body_keeps_its_attitude_while_its_wheel_turns() -> None:
    e = _engine()
    _spin_wheel(e)
    e.advance_to(HOLD_S - 0.01)
    assert e.held
    # held: theta exactly as released, no body rate (the attitude is integrated not at all)
    assert tuple(e.state[:2]) == THETA0 and tuple(e.state[4:6]) == (0.0, 0.0)
    # the wheel turned: the servo drives it towards 3.6 rad/s; after 0.29 s it turns at
    # more than 1 rad/s whatever the ideal servo's speed gain (it is far above that)
    assert e.state[6] > 1.0


def test_the_body_is_released_at_the_hold_time() -> None:
    e = _engine()
    e.advance_to(HOLD_S)
    assert tuple(e.state[:2]) == THETA0  # the step that ends at the release was held
    e.advance_to(HOLD_S + 0.1)
    assert not e.held
    # released unpowered 3 degrees off: it starts to fall (0.1 s of a fall from 3 deg
    # moves it by far more than 1e-4 rad)
    assert abs(e.state[0] - THETA0[0]) > 1e-4 and abs(e.state[1] - THETA0[1]) > 1e-4


def test_no_hold_is_the_free_start() -> None:
    e = _engine(hold_s=0.0)
    e.advance_to(0.05)
    assert not e.held and e.state[0] != THETA0[0]


def test_a_bad_hold_is_refused() -> None:
    with pytest.raises(ValueError, match="hold_s"):
        EngineConfig(hold_s=-1.0)
