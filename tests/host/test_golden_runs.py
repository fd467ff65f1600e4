"""Recorded golden runs: the CSV log of a realistic and an ideal station-keeping run on the
host target (the whole firmware against the simulated servos and IMU, lockstep) and one on
sil, each byte for byte as recorded (tests/vectors/golden_runs.json holds the commands and
the sha256 of their logs, one set per actuation mode: the build's, ``ACTUATION_MODE``). A
change to the simulated devices, the engine's advance, the firmware or the runner that was
meant to leave behaviour alone leaves these digests alone; one that means to change a run
records them again (``python tests/host/test_golden_runs.py --record``, the build's mode;
``OMBURO_ACTUATION=MODE`` for the other, after ``python -m omburo.host.design.variant``)
and says why in its commit.

Planted bug: adding 1e-6 rad to the pitch offset of the IMU (host/targets/robot.py
``imu_angle_offset_rad``) fails all three (1e-12 rad did not: the firmware reads its
angles in Q2.13, 1.2e-4 rad a step, and the log's states did not move)."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest

from omburo.host.cli import main
from omburo.host.firmware.facts import ACTUATION_MODE

pytestmark = [pytest.mark.ffi]

GOLDEN = Path(__file__).resolve().parents[1] / "vectors" / "golden_runs.json"


def _digest(args: list[str], folder: Path) -> str:
    log = folder / "run.csv"
    # exit status 0 or 1: a criterion of the paper's may fail; the log is what is judged
    assert main([*args, "--log", str(log)]) in (0, 1)
    return hashlib.sha256(log.read_bytes()).hexdigest()


RUNS = json.loads(GOLDEN.read_text())["runs"][ACTUATION_MODE]


@pytest.mark.parametrize("run", RUNS, ids=lambda r: " ".join(r["args"][1:]))
def test_the_run_is_the_recorded_one(run: dict, tmp_path: Path) -> None:
    assert _digest(run["args"], tmp_path) == run["sha256"], (
        "the log differs from the recorded run: if the change means to change it, record "
        "again (python tests/host/test_golden_runs.py --record) and say why in the commit"
    )


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    import tempfile

    data = json.loads(GOLDEN.read_text())
    with tempfile.TemporaryDirectory() as tmp:
        for r in data["runs"][ACTUATION_MODE]:
            r["sha256"] = _digest(r["args"], Path(tmp))
    GOLDEN.write_text(json.dumps(data, indent=2) + "\n")
