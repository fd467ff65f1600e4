"""Shared test settings."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import settings
from hypothesis_budget import PROFILE

# The profiles (ci, the default; long, make test-long; dev) are in hypothesis_budget.py.
settings.load_profile(PROFILE)

# The tests that exercise the simulator's own C (the _plant extension: plant, drive train,
# IMU errors, omniwheel and slip, the MX-64 bus in C, the engine's grid step; the _simavr
# harness) besides those marked ffi: marked sim_c here, by file, so that `make
# test-sanitized` runs them again with those extensions built with ASan and UBSan
# (tests/README.md). A file named here that is gone stops the run at its start, so that
# coverage is not lost to a rename.
SIM_C_TESTS = (
    "sim_hw/test_plant.py",
    "sim_hw/test_plant_slip.py",
    "sim_hw/test_engine_c.py",  # the engine against recorded sessions (bus, loop, links)
    "sim_hw/test_link_c.py",  # the links' C queues and byte faults
    "sim_hw/test_lockstep_core.py",  # the in-process lockstep core against the server
    "sim_hw/test_sim_hw_batch.py",
    "sim_hw/test_imperfections_imu_wheel.py",
    "sim_hw/test_imperfections_servo.py",
    "sim_hw/test_sim_hw_lockstep.py",
    "sim_hw/test_sim_hw_dynamixel.py",  # the engine and its C bus over ptys
    "sim_hw/test_sim_hw_faults.py",  # corrupted bytes into the C bus
    "sim_hw/test_sim_hw_mx64_modes.py",
    "sim_hw/test_sim_hw_mip.py",
    "sim_hw/test_gx4_poll.py",
    "sim_hw/test_hold.py",  # the held start in the plant and both engines
    "sim_hw/test_device_figures.py",  # the C bus and plant through bytes, by hand
    "sim_hw/test_avr_idle.py",  # a short simavr run through the harness
    "test_sanitized.py",
)

# Left out of those files: the C they call is what the others call too, and their time is
# elsewhere (sympy's derivation, which libasan's malloc makes 3x slower; process starts).
SIM_C_LEFT_OUT = (
    "sim_hw/test_plant.py::test_c_plant_matches_the_symbolic_derivation",
    "sim_hw/test_plant_slip.py::test_c_slip_terms_and_a_sliding_step_match_the_python_reference",
    "sim_hw/test_sim_hw_faults.py::test_command_line_refuses_bad_options",
    "test_sanitized.py::test_an_out_of_tree_build_is_skipped_when_unchanged",  # a gcc run
)

HERE = Path(__file__).resolve().parent


def pytest_configure(config: pytest.Config) -> None:
    named = {*SIM_C_TESTS, *(n.split("::")[0] for n in SIM_C_LEFT_OUT)}
    missing = sorted(rel for rel in named if not (HERE / rel).is_file())
    if missing:
        raise pytest.UsageError(f"tests/conftest.py: SIM_C_TESTS names files not there: {missing}")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        path = item.path.resolve()
        if not path.is_relative_to(HERE):
            continue
        rel = path.relative_to(HERE).as_posix()
        name = f"{rel}::{item.name.split('[')[0]}"
        if rel in SIM_C_TESTS and name not in SIM_C_LEFT_OUT:
            item.add_marker(pytest.mark.sim_c)


# A test of one actuation mode's law as such (the goal-torque map, the torque law's linear
# closed loop) is marked `torque_law` or `wheel_law`; on a build of the other mode it is
# skipped here, and `make test-modes` runs it on a build of its own mode
# (OMBURO_ACTUATION=MODE, host/design/variant.py), so it runs in CI whatever
# host/gains.toml's motor.mode is.
LAW_MARKERS = {"torque_law": False, "wheel_law": True}


def pytest_runtest_setup(item: pytest.Item) -> None:
    wanted = [w for m, w in LAW_MARKERS.items() if item.get_closest_marker(m) is not None]
    if not wanted:
        return
    from omburo.host.firmware.facts import ACTUATION_WHEEL

    if wanted[0] != ACTUATION_WHEEL:
        mode = "wheel" if wanted[0] else "torque"
        pytest.skip(
            f"a test of the {mode} law: this build is of the other mode; `make test-modes` "
            f"runs it on the {mode} build (OMBURO_ACTUATION={mode})"
        )
