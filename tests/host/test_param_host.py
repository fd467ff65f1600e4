"""``omburo param`` against the host build in real time (``omburo run --target host --clock
realtime --telemetry-pty``): the firmware's telemetry port on a pty, as a board's."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import serial

from omburo.host.firmware import params as prm
from omburo.host.firmware.telemetry import TelemetryStream

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.realtime
def test_parameters_of_the_host_build_on_its_telemetry_pty() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "omburo.host.cli", "run", "custom", "--target", "host",
         "--clock", "realtime", "--telemetry-pty", "--duration", "30", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert "telemetry port: " in line, line
        threading.Thread(target=proc.stderr.read, daemon=True).start()  # the rest: drained
        link = serial.Serial(line.rsplit(" ", 1)[1].strip(), timeout=0.02)
        client = prm.ParamClient(link, timeout_s=1.0)
        assert client.count() == (len(prm.PARAMS), "blank")
        stream, end = TelemetryStream(), time.monotonic() + 20
        while not any(f.state_name == "run" for f in stream.feed(link.read(512))):
            assert time.monotonic() < end, "the firmware did not arm within 20 s"
        fall = prm.by_name("FALL_LIMIT")
        with pytest.raises(prm.ParamError, match="not while the core runs"):
            client.set(fall.index, fall.default - 100)
        k = prm.by_name("K1_TH1")
        assert client.set(k.index, k.default - 50).value == k.default - 50
        assert client.get(k.index).value == k.default - 50
        link.close()
        assert proc.stdout is not None
        proc.stdout.read()  # the run's JSON: read, not left filling the pipe
        proc.wait(timeout=120)
    finally:
        proc.kill()
        proc.wait()
