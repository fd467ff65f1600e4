"""``omburo sim-hw --dxl-port --imu-port``: the simulated devices on existing ttys.

A pty pair stands in for a USB-serial adapter: the pty's slave is "the adapter" sim-hw
opens, its master is the far end of the wire (the board's USART).
"""

from __future__ import annotations

import json
import os
import pty
import select
import subprocess
import sys
import termios
import time
import tty
from pathlib import Path

import pytest

from omburo.protocol import dynamixel as dxl
from omburo.sim_hw.runtime.transport import TtyEnd, tune_latency

SIM_HW = [sys.executable, "-m", "omburo.sim_hw.runtime.cli"]


def _pair() -> tuple[int, int, str]:
    master, slave = pty.openpty()
    for fd in (master, slave):
        tty.setraw(fd, termios.TCSANOW)
    return master, slave, os.ttyname(slave)


def _read_until(fd: int, n: int, timeout: float) -> bytes:
    buf = b""
    end = time.monotonic() + timeout
    while len(buf) < n and time.monotonic() < end:
        if select.select([fd], [], [], 0.05)[0]:
            buf += os.read(fd, 4096)
    return buf


def test_the_servos_answer_on_an_existing_tty_and_the_imu_stays_a_pty() -> None:
    """--dxl-port alone: the JSON line names the given device for the bus and a new pty for
    the IMU, says it found no USB adapter's latency settings on a pty, and a PING written
    at the wire's far end is answered there by servo 1."""
    master, slave, path = _pair()
    proc = subprocess.Popen([*SIM_HW, "--dxl-port", path], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        info = json.loads(proc.stdout.readline())
        assert info["dynamixel"] == path and info["imu"] != path and info["mode"] == "realtime"
        assert info["latency"]["dynamixel"]["driver"] is None  # a pty: no USB serial driver
        assert "imu" not in info["latency"]
        os.write(master, dxl.ping(1))
        answer = _read_until(master, 6, 5.0)
        assert answer[:3] == b"\xff\xff\x01", answer.hex()  # a status from ID 1
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0
        os.close(master)
        os.close(slave)
    assert "no serial driver settings" in proc.stderr.read()


def test_the_imu_alone_on_an_existing_tty() -> None:
    master, slave, path = _pair()
    proc = subprocess.Popen([*SIM_HW, "--imu-port", path], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)  # fmt: skip
    try:
        info = json.loads(proc.stdout.readline())
        assert info["imu"] == path and info["dynamixel"] != path
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize(
    ("args", "word", "status"),
    [
        (["--lockstep", "--dxl-port", "/dev/null"], "--dxl-port", 2),
        (["--lockstep", "--imu-port", "/dev/null"], "--imu-port", 2),
        (["--dxl-port", "/dev/ttyUSB-not-here"], "/dev/ttyUSB-not-here", 2),
        (["--imu-port", "/dev/null"], "/dev/null: not a serial device", 1),
        (["--robot", "/nonexistent.toml"], "--robot", 2),
    ],
)
def test_wrong_ports_are_one_line_naming_them(args: list[str], word: str, status: int) -> None:
    """Real time only; a missing device or one that is no tty: one line, never a hang."""
    proc = subprocess.run([*SIM_HW, *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == status, proc.stderr
    assert proc.stdout == "" and proc.stderr.count("\n") == 1 and word in proc.stderr


def test_the_robot_file_gives_the_servos_ids_and_the_imus_settings(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[2]
    text = (root / "robots" / "omburo.toml").read_text().replace("ids = [1, 2]", "ids = [7, 9]")
    robot = tmp_path / "r.toml"
    robot.write_text(text)
    proc = subprocess.Popen([*SIM_HW, "--robot", str(robot)], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)  # fmt: skip
    try:
        assert json.loads(proc.stdout.readline())["ids"] == [7, 9]
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_an_ftdi_latency_timer_is_read_and_lowered(tmp_path: Path) -> None:
    """A sysfs of an FTDI adapter (ftdi_sio, latency_timer 16 ms at plug-in): set to 1 ms,
    and the report says what it was; the worst added latency follows the timer."""
    master, slave, path = _pair()
    try:
        dev = tmp_path / "class" / "tty" / os.path.basename(path) / "device"
        dev.mkdir(parents=True)
        (dev / "latency_timer").write_text("16\n")
        (tmp_path / "ftdi_sio").mkdir()
        (dev / "driver").symlink_to(tmp_path / "ftdi_sio")
        rep = tune_latency(slave, path, sysfs=str(tmp_path))
        assert rep.driver == "ftdi_sio"
        assert rep.latency_timer_was_ms == 16 and rep.latency_timer_ms == 1
        assert (dev / "latency_timer").read_text().strip() == "1"
        assert rep.worst_added_s() == pytest.approx(1e-3)  # one USB frame at least
        assert any("16 -> 1 ms" in n for n in rep.notes or [])
        untouched = tune_latency(slave, path, sysfs=str(tmp_path), set_low=False)
        assert untouched.latency_timer_ms == 1
    finally:
        os.close(master)
        os.close(slave)


def test_a_tty_end_opens_raw_at_the_line_rate() -> None:
    master, slave, path = _pair()
    try:
        end = TtyEnd.open(path, 115200)
        try:
            assert termios.tcgetattr(end.master)[4] == termios.B115200
            os.write(master, b"\x00\xff\x11")  # raw: no byte is translated or eaten
            time.sleep(0.05)
            assert end.read_available() == b"\x00\xff\x11"
        finally:
            end.close()
        with pytest.raises(OSError, match="not a standard rate"):
            TtyEnd.open(path, 117647)  # an MX-64 rate (2 Mbps / 17) termios cannot set
    finally:
        os.close(master)
        os.close(slave)
