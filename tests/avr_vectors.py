"""Build a vector program of tests/c for the host and the ATmega2560 and run both.

Shared by test_core_avr.py and test_protocol_avr.py (pytest puts tests/ on sys.path). The
program prints through tests/c/vec_print.c: stdout on the host, USART0 on the AVR, which
the simavr command line prints on stderr, each line coloured. Both runs are under a
timeout; without gcc, avr-gcc or simavr the calling test is skipped with the reason.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FIRMWARE = ROOT / "firmware"
C_DIR = ROOT / "tests" / "c"
FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror"]
# simavr 1.6 colours each line of UART output: ESC[32m text ESC[0m, its '\n' shown as "."
_AVR_LINE = re.compile(r"\x1b\[32m(.*?)\.?$")


def skip_without_tools() -> None:
    missing = [t for t in ("gcc", "avr-gcc", "simavr") if shutil.which(t) is None]
    if missing:
        pytest.skip(f"needs {', '.join(missing)} (Debian: gcc-avr avr-libc simavr)")


def host_lines(text: str) -> list[str]:
    return [line.strip() for line in text.splitlines() if line.strip()]


def avr_lines(text: str) -> list[str]:
    """The program's lines in simavr's stderr (its own messages are not coloured)."""
    out = []
    for raw in text.replace("\x1b[0m", "\n").splitlines():
        m = _AVR_LINE.match(raw.strip())
        if m and m[1].strip():
            out.append(m[1].strip())
    return out


def build_and_run(
    program: str, sources: Sequence[Path], build: Path, timeout: float = 60
) -> tuple[list[str], list[str]]:
    """gcc -O2 and avr-gcc -Os -mmcu=atmega2560 of tests/c/<program>.c, vec_print.c and
    sources (headers from firmware/ and build/); (host lines, AVR lines)."""
    skip_without_tools()
    includes = [f"-I{FIRMWARE}", f"-I{build}", f"-I{C_DIR}"]
    files = [str(C_DIR / f"{program}.c"), str(C_DIR / "vec_print.c"), *map(str, sources)]
    host = build / f"{program}_host"
    elf = build / f"{program}.elf"
    subprocess.run(["gcc", *FLAGS, "-O2", *includes, *files, "-o", str(host)], check=True)
    subprocess.run(
        ["avr-gcc", "-mmcu=atmega2560", *FLAGS, "-Os", *includes, *files, "-o", str(elf)],
        check=True,
    )
    h = subprocess.run([str(host)], capture_output=True, text=True, check=True, timeout=timeout)
    a = subprocess.run(
        ["simavr", "-m", "atmega2560", "-f", "16000000", str(elf)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return host_lines(h.stdout), avr_lines(a.stderr + a.stdout)
