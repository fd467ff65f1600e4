"""The control period has one definition, and everything follows it (issue 12).

In a temporary copy of the firmware and the design inputs, ``design.rate_hz`` goes from
125 to 100 Hz through ``omburo design --write``; then the host build of the firmware (its
cffi extension, built out of tree from the copy), the Python facts read from it, and the
AVR's Timer1 TOP (avr-gcc on the copy) all give the 10 ms period, and a period the timer
cannot count stops the AVR build with the reason. About 10 s: one design, one cffi build
of the firmware (about 3 s), two avr-gcc syntax checks.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _copy_checkout(dst: Path) -> Path:
    """The parts a build and a design need: firmware/, host/gains.toml, the cffi builder (and
    the runner's C it builds in, host/firmware/csrc), the source stamps it compiles in
    (sim_hw/ffi/extensions.py) and the actuation-mode variant it may build
    (host/design/variant.py)."""
    shutil.copytree(ROOT / "firmware", dst / "firmware")
    (dst / "host" / "firmware").mkdir(parents=True)
    (dst / "sim_hw" / "ffi").mkdir(parents=True)
    shutil.copy(ROOT / "host" / "gains.toml", dst / "host" / "gains.toml")
    shutil.copy(ROOT / "host" / "firmware" / "build.py", dst / "host" / "firmware" / "build.py")
    shutil.copytree(ROOT / "host" / "firmware" / "csrc", dst / "host" / "firmware" / "csrc")
    shutil.copy(ROOT / "sim_hw" / "ffi" / "extensions.py", dst / "sim_hw" / "ffi" / "extensions.py")
    (dst / "host" / "design").mkdir(parents=True)
    shutil.copy(ROOT / "host" / "design" / "variant.py", dst / "host" / "design" / "variant.py")
    return dst


def _design(copy: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "omburo.host.cli", "design", "--config",
           str(copy / "host" / "gains.toml"), "--header",
           str(copy / "firmware" / "core" / "gains_generated.h"), *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def _set_rate(copy: Path, rate_hz: str) -> None:
    toml = copy / "host" / "gains.toml"
    text, n = re.subn(r"(?m)^rate_hz = 125\.0", f"rate_hz = {rate_hz}", toml.read_text())
    assert n == 1, "host/gains.toml: rate_hz line not found"
    toml.write_text(text)


def _avr_timer_check(copy: Path, tmp: Path, top: int, tick_us: int) -> subprocess.CompletedProcess:
    """avr-gcc on the copy's hal_avr.c, with a line that fails to compile unless TIMER1_TOP
    and TICK_US are the expected values (an array of negative size otherwise)."""
    probe = tmp / "probe.c"
    probe.write_text(
        '#include "board/avr/hal_avr.c"\n'
        f"typedef char top_is_{top}[(TIMER1_TOP == {top} && TICK_US == {tick_us}) ? 1 : -1];\n"
    )
    cmd = ["avr-gcc", "-mmcu=atmega2560", "-DF_CPU=16000000UL", "-std=c99", "-Wall",
           "-Werror", "-Wno-unused-local-typedefs", f"-I{copy / 'firmware'}", "-fsyntax-only",
           str(probe)]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_a_new_rate_reaches_the_design_the_host_build_the_facts_and_the_avr_timer(
    tmp_path: Path,
) -> None:
    copy = _copy_checkout(tmp_path / "checkout")
    _set_rate(copy, "100.0")
    done = _design(copy, "--write")
    assert done.returncode == 0, done.stderr
    header = (copy / "firmware" / "core" / "gains_generated.h").read_text()
    # the design: the period and the gains are for 100 Hz (a different discrete design)
    assert "#define OMB_CONTROL_PERIOD_US 10000\n" in header
    assert re.search(r"Gains used: .* at 100 Hz\.", header)  # either actuation mode's line
    committed = (ROOT / "firmware" / "core" / "gains_generated.h").read_text()
    refinc = re.compile(r"#define OMB_REFINC_MUL (\d+)")
    assert refinc.search(header).group(1) != refinc.search(committed).group(1)  # type: ignore[union-attr]

    # the host build of the copy, and the facts (this checkout's Python) read from it
    ext = tmp_path / "ext"
    build = [sys.executable, str(copy / "host" / "firmware" / "build.py"), "--outdir", str(ext)]
    done = subprocess.run(build, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    probe = (
        "from omburo.host.firmware import facts, telemetry\n"
        "print(facts.CONTROL_PERIOD_US, facts.CONTROL_RATE_HZ, facts.CONTROL_PERIOD_S,"
        " telemetry.PERIOD_S)"
    )
    # a build of the changed copy's sources, loaded here on purpose (sim_hw/ffi/extensions.py)
    env = {**os.environ, "OMBURO_FFI_DIR": str(ext), "OMBURO_FFI_OTHER_SOURCES": "1"}
    env.pop("LD_PRELOAD", None)  # the copy is not built with the sanitizers
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, env=env
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["10000", "100.0", "0.01", "0.01"]

    # the AVR: Timer1 counts 4 us, so 10 ms is 2500 counts, TOP 2499
    if shutil.which("avr-gcc") is None:
        pytest.skip("avr-gcc not installed (make firmware installs it)")
    done = _avr_timer_check(copy, tmp_path, 2499, 10000)
    assert done.returncode == 0, done.stderr
    # and the committed checkout's timer is the 125 Hz one (the probe itself is sound)
    done = _avr_timer_check(ROOT, tmp_path, 1999, 8000)
    assert done.returncode == 0, done.stderr


def test_a_period_the_design_or_the_timer_cannot_keep_is_refused_with_the_reason(
    tmp_path: Path,
) -> None:
    copy = _copy_checkout(tmp_path / "checkout")
    # 130 Hz is 7692.3 us: no design for a period the firmware cannot hold
    _set_rate(copy, "130.0")
    done = _design(copy, "--write")
    assert done.returncode == 2 and "design.rate_hz" in done.stderr
    assert "whole number of microseconds" in done.stderr and "Traceback" not in done.stderr
    # a header edited by hand to 8002 us: not a whole number of 4 us Timer1 counts
    if shutil.which("avr-gcc") is None:
        pytest.skip("avr-gcc not installed (make firmware installs it)")
    header = copy / "firmware" / "core" / "gains_generated.h"
    header.write_text(
        header.read_text().replace("OMB_CONTROL_PERIOD_US 8000", "OMB_CONTROL_PERIOD_US 8002")
    )
    done = _avr_timer_check(copy, tmp_path, 1999, 8000)
    assert done.returncode != 0
    assert "is not a whole number of Timer1 counts" in done.stderr
