"""The core's conversion tables hold, entry by entry, what the arithmetic they replaced
computes (docs/avr.md): tests/c/core_tables.c on the host and the ATmega2560."""

from __future__ import annotations

from avr_vectors import FIRMWARE, ROOT, build_and_run

CORE_SOURCES = sorted((FIRMWARE / "core").glob("*.c"))
BUILD = ROOT / "build" / "core-tables"


def test_tables_equal_the_arithmetic_on_host_and_avr() -> None:
    host, avr = build_and_run("core_tables", CORE_SOURCES, BUILD, timeout=120)
    # 3 configurations (each motor mirrored through omb_core_configure, and the defaults,
    # which the step runs with as constants) x 4096 words checked, no speed mismatch; all
    # 2047 goal-torque values -1023..1023 reached (limit 0..1023, leaning either way), no
    # torque mismatch; every encoder difference -2048..2048 (4097, either motor direction)
    # differenced into a speed, no mismatch; every torque -6656..6655 (the bounds of the
    # largest torque limit, +-6621 in torque mode, lie within) converted to goal units by
    # the bounded step, running, no mismatch
    assert host == [
        f"{3 * 4096:08x} {0:08x} {2047:08x} {0:08x} {4097:08x} {0:08x} {13312:08x} {0:08x}"
    ]
    assert avr == host
