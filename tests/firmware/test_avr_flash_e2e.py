"""`make flash` end to end against a simulated Arduino Mega 2560.

The Mega's own stk500v2 bootloader (Debian's arduino-core-avr) runs in the libsimavr
harness from its boot section (0x3E000, as the BOOTRST fuse starts it), with USART0 on a
pseudo-terminal; `make flash PORT=<pty>` runs avrdude exactly as for the board. Then the
simulated flash must hold exactly the HEX's bytes, and the flashed program must run.
"""

from __future__ import annotations

import fcntl
import shutil
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BUILD = ROOT / "build" / "avr"
BOOTLOADER = Path(
    "/usr/share/arduino/hardware/arduino/avr/bootloaders/stk500v2/stk500boot_v2_mega2560.hex"
)


def read_hex(path: Path) -> dict[int, int]:
    """Intel HEX data records (types 00, with 02/04 segment/linear bases) as addr -> byte."""
    mem: dict[int, int] = {}
    base = 0
    for line in path.read_text().split():
        raw = bytes.fromhex(line[1:])
        assert sum(raw) & 0xFF == 0, f"bad checksum in {path}: {line}"
        n, addr, kind, data = raw[0], int.from_bytes(raw[1:3], "big"), raw[3], raw[4 : 4 + raw[0]]
        if kind == 0:
            for i in range(n):
                mem[base + addr + i] = data[i]
        elif kind == 2:
            base = int.from_bytes(data, "big") * 16
        elif kind == 4:
            base = int.from_bytes(data, "big") << 16
    return mem


@pytest.fixture(scope="module")
def echo_hex() -> Path:
    missing = [t for t in ("avr-gcc", "avrdude", "make", "timeout") if shutil.which(t) is None]
    if missing:
        pytest.skip(f"needs {', '.join(missing)} (Debian: gcc-avr avr-libc avrdude)")
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        pytest.skip("needs libsimavr headers (Debian: libsimavr-dev)")
    if not BOOTLOADER.exists():
        pytest.skip(f"needs the Mega's bootloader {BOOTLOADER} (Debian: arduino-core-avr)")
    BUILD.mkdir(parents=True, exist_ok=True)
    with open(BUILD / ".test-lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        proc = subprocess.run(["make", "--no-print-directory", "firmware-selftest"], cwd=ROOT,
                              capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return BUILD / "selftest_echo.hex"


def test_bootloader_image_sits_in_the_boot_section() -> None:
    if not BOOTLOADER.exists():
        pytest.skip("needs Debian's arduino-core-avr")
    mem = read_hex(BOOTLOADER)
    # high fuse 0xD8 (boards.txt): BOOTSZ = 00, 4096 words = 8 KB boot section at 0x3E000
    assert min(mem) == 0x3E000 and max(mem) < 0x40000


def test_make_flash_through_the_bootloader_in_simavr(echo_hex: Path) -> None:
    from omburo.sim_hw.avr.chip import Mega2560, UartPty

    mega = Mega2560(BOOTLOADER)
    line = UartPty(mega, 0)
    try:
        proc = subprocess.Popen(
            ["make", "--no-print-directory", "flash", f"PORT={line.name}",
             f"FLASH_HEX={echo_hex}", "FLASH_TIMEOUT=60"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        deadline = time.monotonic() + 80
        while proc.poll() is None and time.monotonic() < deadline:
            line.pump()
        if proc.poll() is None:
            proc.kill()
        out = proc.communicate()[0]
        assert proc.returncode == 0, out
        assert "bytes of flash verified" in out

        image = read_hex(echo_hex)
        lo, hi = min(image), max(image)
        flash = mega.read_flash(lo, hi - lo + 1)
        assert all(flash[a - lo] == b for a, b in image.items())
        assert len(image) > 2000

        # avrdude's LEAVE_PROGMODE: the bootloader jumps to 0 and the new program runs
        before = len(mega.markers())
        mega.run_for(mega.frequency // 10)
        assert 0xB4 in [v for _, v in mega.markers(before)]  # selftest_echo's start marker
        mega.uart_send(0, b"flashed")
        mega.run_for(mega.frequency // 50)
        assert mega.uart_bytes(0).endswith(b"flashed")
    finally:
        line.close()
