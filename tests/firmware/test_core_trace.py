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
now and then) and the digest took its counter; and again when the held check's jump moved
from Present Speed to the counts' advance (controller.c advance_dir: the trace's random
speed words no longer hold the body, its random positions do); the Coulomb
feed-forward (controller.c friction_ff) is off in the design, and the digests are those of
the step without it (with it on they change).

The trace depends on the actuation mode (motor.mode: the gains, formats and output map of
gains_generated.h), so there is one pair of digests per mode, for the build the trace is
compiled for (host/gains.toml's mode, or OMBURO_ACTUATION's: host/design/variant.py). The
wheel mode's were recorded from the step as it is at their commit (the step's wheel branch
had no digest before), so they guard it from there on; recorded again when the [wheel] gains
changed (X's body-rate gain and ki, for the 25 deg slope: the step with the old gains still
gave the old digest).
"""

from __future__ import annotations

import shutil
import subprocess

import pytest
from avr_vectors import C_DIR, FIRMWARE, FLAGS, ROOT, build_and_run

from omburo.host.design import variant

CORE_SOURCES = sorted((FIRMWARE / "core").glob("*.c"))
BUILD = ROOT / "build" / "core-trace"
# (steps, digest) as the program prints them, in hex (vp_hex ends each number with a space)
# per actuation mode: (3,000 steps: host and ATmega2560; 300,000 steps: host, ASan and UBSan)
RECORDED = {
    "torque": ("00000bb8  6fb94e06", "000493e0  6a599799"),
    "wheel": ("00000bb8  c30f6d41", "000493e0  1d8e3753"),
}
RECORDED_SHORT, RECORDED_LONG = RECORDED[variant.requested() or variant.file_mode()]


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
