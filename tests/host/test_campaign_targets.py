"""Campaigns on every target (issue 17): ``omburo montecarlo --target`` and ``omburo faults
--target`` run the same seeded draws through the host build over ptys or the AVR ELF in
simavr, and a run is as deterministic there as in software-in-the-loop, so the serial,
process-pool and Dask executors must give bit-identical records, not merely close ones.

Runs are short (1 s of robot time: the criterion then judges the last 0.5 s), as the
executors are compared, not the controller.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from omburo.host.campaigns.executor import run_seeds
from omburo.host.campaigns.faults import Cell, CellSpec, run_cell
from omburo.host.campaigns.montecarlo import Spread, check_target, parse_bounds, run_montecarlo

# only the host target loads the firmware's C through cffi (ffi: rerun under ASan + UBSan);
# the ELF runs in simavr
pytestmark = [pytest.mark.slow]

needs_avr = pytest.mark.skipif(
    shutil.which("avr-gcc") is None, reason="avr-gcc not installed (make setup installs it)"
)
SHORT = Spread(duration_s=1.0)
FIXED_PLANT = Spread(parse_bounds(["all=0"]), duration_s=1.0)  # Table II: runs differ by bias, tilt
TIMING = {"executor", "workers", "wall_s", "runs_per_s"}


def _untimed(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMING}


@needs_avr
def test_simavr_campaign_is_identical_on_serial_process_and_dask() -> None:
    serial_summary, serial = run_montecarlo(2, 5, SHORT, executor="serial", progress=False,
                                            target="simavr")  # fmt: skip
    pooled_summary, pooled = run_montecarlo(2, 5, SHORT, executor="process", workers=2,
                                            progress=False, target="simavr")  # fmt: skip
    dask_summary, dasked = run_montecarlo(2, 5, SHORT, executor="dask", workers=2,
                                          progress=False, target="simavr")  # fmt: skip
    assert pooled == serial and dasked == serial
    assert _untimed(pooled_summary) == _untimed(serial_summary) == _untimed(dask_summary)
    assert serial_summary["target"] == "simavr"
    assert all("--target simavr" in w["replay"] for w in serial_summary["worst"])
    # the drawn robots differ from run to run, and so do their outcomes
    assert len({r["circle_m"] for r in serial}) == 2


@pytest.mark.ffi
def test_host_campaign_is_identical_on_serial_and_process() -> None:
    serial_summary, serial = run_montecarlo(2, 3, FIXED_PLANT, executor="serial",
                                            progress=False, target="host")  # fmt: skip
    pooled_summary, pooled = run_montecarlo(2, 3, FIXED_PLANT, executor="process", workers=2,
                                            progress=False, target="host")  # fmt: skip
    assert pooled == serial
    assert _untimed(pooled_summary) == _untimed(serial_summary)
    assert serial[0]["circle_m"] != serial[1]["circle_m"]  # other IMU bias, CoM, tilt


def test_the_host_target_takes_drawn_plant_parameters() -> None:
    """sim-hw takes them as --param (host/targets/robot.py): a drawn robot is simulated,
    not refused, on every target; an unknown target still is."""
    for target in ("sil", "host", "simavr"):
        check_target(target, SHORT)
    with pytest.raises(ValueError, match="--target"):
        check_target("board", SHORT)


@needs_avr
def test_a_servo_alarm_on_the_elf_turns_the_torque_off_within_the_rule() -> None:
    # rule 2 (docs/safety.md): a servo alarm turns the torque off by the next bulk read;
    # on the chip the torque off is the SYNC WRITE of 0 to Torque Enable it sends
    cell = Cell("servo_error", "dynamixel", error="overload")
    rec = run_cell(CellSpec(cell, run_seeds(7, 1)[0], 3.5, target="simavr"))
    assert rec["app_fault"] == "servo_error"
    assert rec["torque_off_s"] is not None and 0.0 <= rec["torque_off_s"] <= 2 * 0.008
    assert rec["rule_met"]


def test_the_fault_campaign_refuses_sil_in_one_line() -> None:
    cmd = [sys.executable, "-m", "omburo.host.cli", "faults", "--target", "sil"]
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert "--target sil" in bad.stderr and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


@needs_avr
def test_faults_cli_on_simavr_reports_its_target() -> None:
    cmd = [sys.executable, "-m", "omburo.host.cli", "faults", "--target", "simavr", "--only",
           "servo_error", "--duration", "3.5", "--executor", "serial", "--json"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    out = json.loads(proc.stdout)
    assert out["target"] == "simavr" and out["all_rules_met"], proc.stderr
    assert proc.returncode == 0
