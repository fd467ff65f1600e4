"""The virtual Mega (sim_hw/avr/virtual_board.py, ``omburo virtual-board``) on its ptys."""

from __future__ import annotations

import json
import os
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from omburo.protocol import mip

ROOT = Path(__file__).resolve().parents[2]
ELF = ROOT / "build" / "avr" / "omburo.elf"

pytestmark = pytest.mark.skipif(shutil.which("avr-gcc") is None, reason="needs avr-gcc")


@pytest.fixture(scope="module")
def elf() -> Path:
    subprocess.run(["make", "--no-print-directory", "-s", "firmware"], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    return ELF


def _read_for(fds: dict[str, int], seconds: float) -> dict[str, bytes]:
    got = {k: b"" for k in fds}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ready, _, _ = select.select(list(fds.values()), [], [], 0.05)
        for name, fd in fds.items():
            if fd in ready:
                got[name] += os.read(fd, 4096)
    return got


def _dxl_instructions(raw: bytes) -> set[tuple[int, int]]:
    """(ID, instruction) of every Dynamixel 1.0 packet with a good checksum in ``raw``
    (FF FF ID LEN INSTR ... CHK, CHK = ~(ID + LEN + ...) & 0xFF; e-manual)."""
    out = set()
    i = raw.find(b"\xff\xff")
    while 0 <= i and i + 4 <= len(raw):
        body = raw[i + 2 : i + 4 + raw[i + 3]]
        if len(body) == raw[i + 3] + 2 and ~sum(body[:-1]) & 0xFF == body[-1]:
            out.add((body[0], body[2]))
        i = raw.find(b"\xff\xff", i + 1)
    return out


def _mip_commands(raw: bytes) -> set[tuple[int, int]]:
    """(descriptor set, first field's descriptor) of every MIP packet with a good Fletcher
    checksum in ``raw`` (75 65 SET LEN fields CK1 CK2; DCP manual)."""
    out = set()
    i = raw.find(mip.SYNC)
    while 0 <= i and i + 6 <= len(raw):
        n = raw[i + 3]
        a = b = 0
        for x in raw[i : i + 4 + n]:
            a, b = (a + x) & 0xFF, (b + ((a + x) & 0xFF)) & 0xFF
        if n >= 2 and raw[i + 4 + n : i + 6 + n] == bytes([a, b]):
            out.add((raw[i + 2], raw[i + 5]))
        i = raw.find(mip.SYNC, i + 1)
    return out


def test_the_firmware_boots_pinging_the_servo_and_idling_the_imu_then_stops_on_sigterm(
    elf: Path,
) -> None:
    """Nothing answers on these ptys, so the boot stays at its first steps
    (docs/firmware-app.md, Boot): a PING to servo 1 on the bus pty and Set to idle (01,02)
    on the IMU pty, each a well-formed packet, tried again; telemetry frames on the telemetry
    pty: each role is on the pty the JSON line names. SIGTERM ends it, exit 0."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "omburo.host.cli", "virtual-board", "--elf", str(elf),
         "--duration", "30"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        ports = json.loads(proc.stdout.readline())
        assert set(ports) == {"telemetry", "dynamixel", "imu"}
        fds = {k: os.open(v, os.O_RDWR | os.O_NOCTTY) for k, v in ports.items()}
        got = _read_for(fds, 3.0)
        for fd in fds.values():
            os.close(fd)
        assert (1, 0x01) in _dxl_instructions(got["dynamixel"]), got["dynamixel"][:20]
        assert (0x01, 0x02) in _mip_commands(got["imu"]), got["imu"][:20]
        assert got["telemetry"], "no telemetry"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (["--elf", "/nonexistent.elf"], "--elf"),
        (["--robot", "/nonexistent.toml"], "--robot"),
        (["--duration", "-1"], "--duration"),
    ],
)
def test_bad_options_are_one_line_and_exit_2(args: list[str], word: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "omburo.host.cli", "virtual-board", *args],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and word in proc.stderr
