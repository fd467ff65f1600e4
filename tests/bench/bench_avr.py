"""Benchmark of the ATmega2560 target: flash/RAM use, harness speed, chip-side cycles.

Run: .venv/bin/python tests/bench/bench_avr.py  (prints one Markdown section)
Needs avr-gcc and libsimavr (Debian: gcc-avr avr-libc binutils-avr libsimavr-dev libelf-dev).
"""

from __future__ import annotations

import itertools
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BUILD = ROOT / "build" / "avr"
F_CPU = 16_000_000
TICK = F_CPU // 125
sys.path.insert(0, str(ROOT))


def make(target: str) -> str:
    proc = subprocess.run(
        ["make", "--no-print-directory", target], cwd=ROOT, capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise SystemExit(proc.stdout + proc.stderr)
    return proc.stdout


def sizes(out: str, elf: str) -> tuple[int, int]:
    m = re.search(rf"{re.escape(elf)}: flash (\d+) of \d+ bytes .*RAM (\d+) of", out)
    assert m, out
    return int(m[1]), int(m[2])


def wall_speed(elf: Path, seconds: float) -> float:
    from omburo.sim_hw.avr.chip import Mega2560

    t = Mega2560(elf)
    t.run_until(F_CPU // 10)
    t0 = time.perf_counter()
    t.run_for(int(seconds * F_CPU))
    return seconds / (time.perf_counter() - t0)


def main() -> None:
    from omburo.sim_hw.avr.chip import Mega2560

    fw_out = make("firmware")
    flash, ram = sizes(fw_out, "build/avr/omburo.elf")
    st_out = make("firmware-selftest")
    st_flash, st_ram = sizes(st_out, "build/avr/selftest_echo.elf")
    mk_out = make("firmware-markers")
    _ = sizes(mk_out, "build/avr/omburo-markers.elf")

    rows: list[tuple[str, str, str, str, str]] = []
    rows.append(("firmware flash (.text + .data)", f"{flash}", "bytes", "< 253,952",
                 "boards.txt upload.maximum_size (256 KB less the 8 KB bootloader)"))  # fmt: skip
    rows.append(("firmware static RAM (.data + .bss + .noinit)", f"{ram}", "bytes", "< 8,192",
                 "the stack gets the rest"))  # fmt: skip

    # the real firmware idle for 2 s of simulated time: no servo, no IMU answering
    fw = Mega2560(BUILD / "omburo.elf")
    fw.run_until(2 * F_CPU)
    stack = fw.stack_high_water()
    rows.append(("firmware stack high-water, 2 s idle", f"{stack}", "bytes",
                 f"< {8192 - ram}", "painted RAM between _end and RAMEND"))  # fmt: skip
    rows.append(("board layer alone (selftest_echo) flash / RAM", f"{st_flash} / {st_ram}",
                 "bytes", "", "hal_avr.c + a 30-line echo loop; rings 736 bytes"))  # fmt: skip

    # app_poll per pass, with GPIOR0 markers 1 (before) and 2 (after) around it
    mt = Mega2560(BUILD / "omburo-markers.elf")
    mt.run_until(2 * F_CPU)
    marks = mt.markers()
    polls = [b[0] - a[0] for a, b in itertools.pairwise(marks) if a[1] == 1 and b[1] == 2]
    polls.sort()
    rows.append(("app_poll cycles per pass, median (idle)", f"{statistics.median(polls):.0f}",
                 "cycles", "", f"{len(polls)} passes in 2 s"))  # fmt: skip
    rows.append(("app_poll cycles per pass, max (idle, ISRs included)",
                 f"{polls[-1]}", "cycles", f"< {TICK:,}",
                 f"{100 * polls[-1] / TICK:.1f} % of the 8 ms period"))  # fmt: skip

    # the board layer's own costs, from the self-test programs
    tick = Mega2560(BUILD / "selftest_tick.elf")
    tick.watch_pin("A", 0)
    tick.run_until(4 * TICK)
    de = tick.pin_changes("A", 0)[1:]
    sent = [c for c, _ in tick.uart_received(1)]
    cpb = tick.uart_cycles_per_byte(1)
    late = [de[2 * k + 1][0] - (sent[8 * k] + 8 * cpb) for k in range(3)]
    rows.append(("RS-485 DE release after the last stop bit", f"{max(late)}", "cycles",
                 "< 160 (1 byte at 1 Mbps)", "TXC interrupt latency, worst of 3"))  # fmt: skip
    rows.append(("simavr byte time at 1 Mbps / 115200", f"{cpb} / "
                 f"{tick.uart_cycles_per_byte(0)}", "cycles", "160 / 1,360 on the chip",
                 "simavr counts 11 bits per 8N1 byte"))  # fmt: skip

    rows.append(("harness speed, real firmware idle", f"{wall_speed(BUILD / 'omburo.elf', 2):.1f}",
                 "simulated s per wall s", "> 1", "single-threaded, no wall sleep"))  # fmt: skip
    rows.append(("harness speed, selftest_echo idle",
                 f"{wall_speed(BUILD / 'selftest_echo.elf', 2):.1f}", "simulated s per wall s",
                 "", ""))  # fmt: skip

    print("### ATmega2560 target (avr-gcc 5.4 -Os, simavr 1.6)\n")
    print("| metric | value | unit | target | note |")
    print("|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
