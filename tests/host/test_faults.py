"""The fault campaign (host/campaigns/faults.py, omburo faults) on a few cells."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from omburo.host.campaigns.executor import make_executor, run_campaign, run_seeds
from omburo.host.campaigns.faults import (
    BYTE_RIDE_THROUGH_RATE,
    PERIOD,
    Cell,
    CellSpec,
    default_cells,
    run_cell,
    summarize,
    thresholds,
)

pytestmark = [pytest.mark.ffi, pytest.mark.slow]


def test_a_small_campaign_meets_the_safety_rules() -> None:
    cells = [
        Cell("byte_error", "both", rate=1e-4),  # rides through (rule 4)
        Cell("dropout", "imu", duration_s=0.01),  # shorter than rule 1's bound: rides through
        Cell("dropout", "imu", duration_s=0.2),  # longer: torque off within 44 ms + a period
        Cell("servo_error", "dynamixel", error="overload"),
    ]
    specs = [CellSpec(c, s, 3.5) for c, s in zip(cells, run_seeds(7, len(cells)), strict=True)]
    with make_executor("serial") as ex:
        result = summarize(run_campaign(run_cell, specs, ex, progress=False))
    byte, short, long_, servo = result["cells"]
    assert byte["balanced"] and not byte["torque_off_required"]
    assert short["balanced"] and short["torque_off_s"] is None
    assert long_["torque_off_required"] and long_["torque_off_s"] <= long_["torque_off_bound_s"]
    assert servo["app_fault"] == "servo_error"
    assert servo["app_fault_detail"].startswith("servo_error: servo 1, status error")
    assert result["all_rules_met"]


def test_cell_seeds_make_runs_repeatable() -> None:
    spec = CellSpec(Cell("byte_error", "dynamixel", rate=1e-3), run_seeds(3, 1)[0], 3.5)
    assert run_cell(spec) == run_cell(spec)


def test_cli_json_and_refusal(tmp_path) -> None:
    cmd = [sys.executable, "-m", "omburo.host.cli", "faults", "--only", "servo_error",
           "--duration", "3.5", "--executor", "serial", "--json",
           "--plot", str(tmp_path / "f.png")]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=True)
    out = json.loads(proc.stdout)
    assert {c["error"] for c in out["cells"]} == {"overload", "overheat"}
    assert out["all_rules_met"] and (tmp_path / "f.png").stat().st_size > 10_000
    bad = subprocess.run([*cmd[:4], "--duration", "2"], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "--duration" in bad.stderr


def test_the_thresholds_follow_from_the_firmware_limits() -> None:
    """docs/safety.md: IMU dropouts up to imu_stale_limit periods (24 ms) are ridden
    through, from limit + 2 periods (40 ms) the torque goes off; servo dropouts up to
    miss_limit - 1 periods (16 ms) are ridden through, from miss_limit periods (24 ms) not."""
    t = thresholds()
    assert (t.imu_stale_limit, t.servo_miss_limit) == (3, 3)  # gains.toml, firmware/options.h
    assert (t.imu_ride_through_s, t.imu_torque_off_s) == pytest.approx((0.024, 0.040))
    assert (t.servo_ride_through_s, t.servo_torque_off_s) == pytest.approx((0.016, 0.024))
    imu = {d: Cell("dropout", "imu", duration_s=d).ride_through() for d in (0.024, 0.032, 0.04)}
    assert imu == {0.024: True, 0.032: None, 0.04: False}
    dxl = {
        d: Cell("dropout", "dynamixel", duration_s=d).ride_through() for d in (0.016, 0.02, 0.024)
    }
    assert dxl == {0.016: True, 0.02: None, 0.024: False}


def test_the_default_grid_covers_each_boundary_on_both_sides() -> None:
    """Issue 18: the grid went from 10 ms to 50 ms, skipping 30-40 ms (IMU) and 20-25 ms
    (servo) where the torque does go off, and the oracle then asked for a ride-through."""
    t = thresholds()
    for link, ride, off in (
        ("imu", t.imu_ride_through_s, t.imu_torque_off_s),
        ("dynamixel", t.servo_ride_through_s, t.servo_torque_off_s),
    ):
        d = sorted(c.duration_s for c in default_cells() if c.fault == "dropout" and c.link == link)
        assert any(x == pytest.approx(ride) for x in d)  # the last one ridden through
        assert any(x == pytest.approx(off) for x in d)  # the first one off on any board
        assert any(ride < x < off for x in d)  # the band between
        assert any(x < ride for x in d) and any(x > off for x in d)
        assert all(x > PERIOD for x in d)  # no dropout shorter than a period: not one


def test_the_campaign_meets_the_ride_through_thresholds() -> None:
    """Both sides of each boundary in lockstep (fails before the fix: the old oracle asked
    a 32 ms IMU dropout and a 20 ms servo dropout to be ridden through; both turn the
    torque off)."""
    t = thresholds()
    cells = [
        Cell("dropout", "imu", duration_s=t.imu_ride_through_s),
        Cell("dropout", "imu", duration_s=0.032),
        Cell("dropout", "imu", duration_s=t.imu_torque_off_s),
        Cell("dropout", "dynamixel", duration_s=t.servo_ride_through_s),
        Cell("dropout", "dynamixel", duration_s=0.02),
        Cell("dropout", "dynamixel", duration_s=t.servo_torque_off_s),
    ]
    specs = [CellSpec(c, s, 3.0) for c, s in zip(cells, run_seeds(11, len(cells)), strict=True)]
    with make_executor("serial") as ex:
        result = summarize(run_campaign(run_cell, specs, ex, progress=False))
    imu_ride, imu_mid, imu_off, dxl_ride, dxl_mid, dxl_off = result["cells"]
    for c in (imu_ride, dxl_ride):
        assert c["ride_through_required"] and c["balanced"] and c["torque_off_s"] is None
    for c in (imu_off, dxl_off):
        assert c["torque_off_required"] and c["torque_off_s"] <= c["torque_off_bound_s"]
    # the band between: in the simulation (fixed phases) both turn the torque off, allowed
    for c in (imu_mid, dxl_mid):
        assert not c["ride_through_required"] and not c["torque_off_required"]
        assert c["torque_off_s"] is not None
    assert result["all_rules_met"]


def test_rule_4_allows_no_fault_up_to_its_bound_rate() -> None:
    """docs/safety.md, rule 4: no fault at 1e-4 corrupt bytes per byte; above it the torque
    may go off for stale data. A cell at the bound is met only if it balanced with no fault.
    The campaign's cell of `omburo faults` (seed 0, its second cell: the bus at 1e-4, 10 s)
    turns the torque off for a servo timeout (docs/safety.md): the rule must call it unmet,
    as it once did not (stale -> torque off was taken as allowed at every rate)."""
    spec = CellSpec(Cell("byte_error", "dynamixel", rate=BYTE_RIDE_THROUGH_RATE),
                    run_seeds(0, 2)[1], 10.0)  # fmt: skip
    r = run_cell(spec)
    assert r["rule_met"] == r["balanced"], r
