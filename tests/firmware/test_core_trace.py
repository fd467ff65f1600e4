"""The core step computes exactly what it computed before its cycles were cut (docs/avr.md).

tests/c/core_trace.c steps the core over a seeded trace of random and edge sensors,
configurations and commands and prints one FNV-1a digest of every state and output field
after every step. The digests below were recorded with the step as it was before the AVR
speed work (commit 1d78a7b, 2,971 cycles), with this repository's gains_generated.h: the
conversion constants (OMB_*_MUL, OMB_*_SHIFT) and the default gains enter the trace, so a
deliberate change of the design changes them too (then record them again from the step of
the commit before the change: build tests/c/core_trace.c with that commit's firmware/core).
Recorded again when the step learnt the held body (controller.c, held_body: a deliberate
change of what the step computes; the trace's random rates and speed words hold the body
now and then) and the digest took its counter; and again when the held body's signature
took its speed jumps from Present Position's counts instead of Present Speed (a short servo
speed filter made Present Speed jump by more than the threshold every few periods: the
body was taken for held in station keeping; docs/controller.md, "A held start").
"""

from __future__ import annotations

import shutil
import subprocess

import pytest
from avr_vectors import C_DIR, FIRMWARE, FLAGS, ROOT, build_and_run

CORE_SOURCES = sorted((FIRMWARE / "core").glob("*.c"))
BUILD = ROOT / "build" / "core-trace"
# (steps, digest) as the program prints them, in hex (vp_hex ends each number with a space)
RECORDED_SHORT = "00000bb8  c5d286d1"  # 3,000 steps: host and ATmega2560
RECORDED_LONG = "000493e0  4ad4501f"  # 300,000 steps: host, ASan and UBSan


def test_trace_unchanged_on_host_and_avr() -> None:
    host, avr = build_and_run("core_trace", CORE_SOURCES, BUILD, timeout=120)
    assert host == [RECORDED_SHORT]
    assert avr == host


def _long_trace(name: str, *flags: str) -> list[str]:
    """The 300,000-step trace built on the host with ``flags``: its output lines."""
    if shutil.which("gcc") is None:
        pytest.skip("needs gcc")
    BUILD.mkdir(parents=True, exist_ok=True)
    exe = BUILD / name
    subprocess.run(
        ["gcc", *FLAGS, *flags, "-DTRACE_STEPS=300000L", f"-I{FIRMWARE}", f"-I{C_DIR}",
         str(C_DIR / "core_trace.c"), str(C_DIR / "vec_print.c"), *map(str, CORE_SOURCES),
         "-o", str(exe)],
        check=True,
    )  # fmt: skip
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True, timeout=120)
    return [line.strip() for line in out.stdout.splitlines() if line.strip()]


def test_trace_unchanged_with_the_defaults_read_at_run_time() -> None:
    """The step with the compiled-in configuration as constants (the firmware's) and the
    step that reads its configuration give the same digest: the defaults' blocks of the
    trace run the second way with -DTRACE_RUNTIME_CONFIG."""
    assert _long_trace("core_trace_runtime", "-O2", "-DTRACE_RUNTIME_CONFIG") == [RECORDED_LONG]


def test_long_trace_unchanged_under_sanitizers() -> None:
    flags = ("-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=all")
    assert _long_trace("core_trace_long", *flags) == [RECORDED_LONG]
