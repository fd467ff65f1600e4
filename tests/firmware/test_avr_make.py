"""`make firmware` and `make flash` (mk/firmware.mk), and the real firmware in simavr."""

from __future__ import annotations

import fcntl
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BUILD = ROOT / "build" / "avr"
APP_SOURCES = sorted((ROOT / "firmware" / "app").glob("*.c"))
F_CPU = 16_000_000


def make(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """`make ARGS`, one at a time across test workers (they share build/avr)."""
    BUILD.mkdir(parents=True, exist_ok=True)
    with open(BUILD / ".test-lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return subprocess.run(
            ["make", "--no-print-directory", *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
        )


@pytest.fixture(scope="module")
def firmware() -> tuple[Path, str]:
    if shutil.which("avr-gcc") is None:
        pytest.skip("needs avr-gcc (Debian: gcc-avr avr-libc binutils-avr)")
    if not APP_SOURCES:
        pytest.skip("firmware/app/ has no sources yet")
    proc = make("firmware")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return BUILD / "omburo.elf", proc.stdout


def test_firmware_fits_the_atmega2560(firmware: tuple[Path, str]) -> None:
    elf, out = firmware
    assert elf.exists() and elf.with_suffix(".hex").exists()
    m = re.search(r"flash (\d+) of 262144 bytes .*RAM (\d+) of 8192 bytes", out)
    assert m, out
    flash, ram = int(m[1]), int(m[2])
    assert 4000 < flash < 256 * 1024
    assert 700 < ram < 6 * 1024  # at least 2 KB left for the stack
    # the HEX is the ELF's flash image: its byte count matches .text + .data
    hex_bytes = 0
    for line in elf.with_suffix(".hex").read_text().split():
        if line[7:9] == "00":
            hex_bytes += int(line[1:3], 16)
    assert hex_bytes == flash


def test_firmware_never_links_the_host_board(firmware: tuple[Path, str]) -> None:
    elf, _ = firmware
    syms = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True).stdout
    assert "hal_host_" not in syms
    assert re.search(r" T hal_serial_write$", syms, re.M)
    assert re.search(r" T app_poll$", syms, re.M)


def test_float_law_define_passes_through() -> None:
    plain = make("-s", "firmware-flags", timeout=30)
    floaty = make("-s", "firmware-flags", "FLOAT_LAW=1", timeout=30)
    assert plain.returncode == floaty.returncode == 0
    assert "-DOMB_FLOAT_LAW" not in plain.stdout.split()
    assert "-DOMB_FLOAT_LAW" in floaty.stdout.split()
    for flag in ("-mmcu=atmega2560", "-DF_CPU=16000000UL", "-Os", "-std=c99", "-Werror"):
        assert flag in plain.stdout.split()


def test_flash_without_port_fails_fast_and_says_why() -> None:
    proc = make("flash", timeout=30)
    assert proc.returncode != 0
    assert "say which serial port" in proc.stderr and "PORT=/dev/ttyACM0" in proc.stderr
    assert "avrdude" not in proc.stdout  # it never got that far


def test_flash_with_a_missing_port_fails_fast_and_says_why(tmp_path: Path) -> None:
    port = tmp_path / "ttyACM9"
    proc = make("flash", f"PORT={port}", timeout=30)
    assert proc.returncode != 0
    assert f"PORT={port} does not exist" in proc.stderr


def test_flash_to_a_device_that_is_no_serial_port_is_refused() -> None:
    """Issue 27: /dev/null is a character device and passed the port check."""
    proc = make("flash", "PORT=/dev/null", timeout=30)
    assert proc.returncode == 2
    assert "PORT=/dev/null is not a serial port (a mem device" in proc.stderr
    assert "avrdude" not in proc.stdout


def test_firmware_runs_idle_in_simavr(firmware: tuple[Path, str]) -> None:
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        pytest.skip("needs libsimavr headers (Debian: libsimavr-dev)")
    from omburo.sim_hw.avr.chip import Mega2560

    elf, out = firmware
    t = Mega2560(elf)
    t.run_until(F_CPU // 2)  # 0.5 s with no servo and no IMU answering
    assert t.state in ("running", "sleeping")  # asleep in hal_idle between its ticks
    assert t.read_symbol("reset_flags", 1) == b"\x01"  # no watchdog reset (WDRF) so far
    assert any(t.uart_received(n) for n in range(3)), "the firmware never transmitted"
    ram = int(re.search(r"RAM (\d+) of", out)[1])  # type: ignore[index]
    assert ram + t.stack_high_water() < 8192 - 512  # half a KB of margin at least
