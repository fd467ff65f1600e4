"""The ATmega2560 board layer (firmware/board/avr) in the libsimavr harness (sim_hw/simavr).

The self-test programs (firmware/board/avr/selftest_*.c, built by `make firmware-selftest`)
run on a simulated ATmega2560 at 16 MHz; everything is measured in simulated cycles.
simavr times every 8N1 byte as 11 bits (it always counts a parity bit), so a byte takes
11 * 8 * (UBRR + 1) cycles in double-speed mode here, 10/11 of that on the chip.
"""

from __future__ import annotations

import fcntl
import itertools
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BUILD = ROOT / "build" / "avr"
F_CPU = 16_000_000
TICK = F_CPU // 125  # 128,000 cycles

# hal port -> (USART, baud rate, UBRR with U2X): pins.h and the datasheet's formula
PORTS = {"telemetry": (0, 115200, 16), "dxl": (1, 1_000_000, 1), "imu": (2, 115200, 16)}


def simavr_cycles_per_byte(ubrr: int) -> int:
    return 11 * 8 * (ubrr + 1)


def _missing() -> str | None:
    if shutil.which("avr-gcc") is None or shutil.which("make") is None:
        return "needs avr-gcc and make (Debian: gcc-avr avr-libc binutils-avr)"
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        return "needs libsimavr headers (Debian: libsimavr-dev)"
    if not Path("/usr/include/gelf.h").exists():
        return "needs libelf headers (Debian: libelf-dev)"
    return None


def build(target: str) -> str:
    """Run `make <target>` once at a time across test workers; returns its output."""
    BUILD.mkdir(parents=True, exist_ok=True)
    with open(BUILD / ".test-lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        proc = subprocess.run(
            ["make", "--no-print-directory", target],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=300,
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


@pytest.fixture(scope="module")
def selftests() -> dict[str, Path]:
    reason = _missing()
    if reason:
        pytest.skip(reason)
    build("firmware-selftest")
    return {name: BUILD / f"selftest_{name}.elf" for name in ("echo", "baud", "tick", "hang")}


def target(elf: Path):  # -> Mega2560, imported late: the skip comes first
    from omburo.sim_hw.avr.chip import Mega2560

    return Mega2560(elf)


def test_selftests_fit_the_chip(selftests: dict[str, Path]) -> None:
    for elf in selftests.values():
        sizes = {}
        out = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True)
        for line in out.stdout.splitlines():
            parts = line.split()
            if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
                sizes[parts[0]] = int(parts[1])
        flash = sizes[".text"] + sizes.get(".data", 0)
        ram = sizes.get(".data", 0) + sizes.get(".bss", 0) + sizes.get(".noinit", 0)
        assert 1000 < flash < 256 * 1024
        assert 700 < ram < 2048  # the rings alone are 736 bytes (pins.h)


@pytest.mark.parametrize("port", sorted(PORTS))
def test_echo_at_the_ports_baud(selftests: dict[str, Path], port: str) -> None:
    usart, _baud, ubrr = PORTS[port]
    t = target(selftests["echo"])
    t.run_until(50_000)  # hal_init done
    cpb = t.uart_cycles_per_byte(usart)
    assert cpb == simavr_cycles_per_byte(ubrr)
    payload = bytes(range(0x30, 0x30 + 16)) + b"\x00\xff\x55\xaa"
    start = t.cycle + 100
    t.uart_send(usart, payload, start)
    t.run_until(start + (len(payload) + 4) * max(cpb, 700) + 5000)
    echoed = t.uart_received(usart)
    assert bytes(b for _, b in echoed) == payload
    # handed to simavr's receiver back to back, one (simavr) byte time apart; its cycle
    # timer fires at the next instruction boundary (an instruction, an interrupt entry: a
    # few cycles late, never early, and the lateness does not add up)
    delivered = t.uart_delivered(usart)
    assert bytes(b for _, b in delivered) == payload
    for k, (cycle, _) in enumerate(delivered):
        assert 0 <= cycle - (start + k * cpb) < 16
    for k, (cycle, _) in enumerate(echoed):
        arrived = start + (k + 1) * cpb  # its stop bit is in
        assert cycle > arrived  # nothing is echoed before it was received
        if cpb > 1000:  # 115200: the loop is faster than the line, the echo keeps pace
            assert cycle - arrived < 800
    if cpb > 1000:
        gaps = [b[0] - a[0] for a, b in itertools.pairwise(echoed)]
        assert abs(sum(gaps) / len(gaps) - cpb) < 0.02 * cpb
    for other in set(range(4)) - {usart}:
        assert t.uart_received(other) == []


def test_baud_change_at_run_time(selftests: dict[str, Path]) -> None:
    t = target(selftests["baud"])
    t.run_until(50_000)
    # 0xB0 | refusals: 57600 accepted on both ports, 230400 (-3.5 %) refused on the IMU
    assert [v for _, v in t.markers()][:1] == [0xB4]
    for usart in (1, 2):
        assert t.uart_cycles_per_byte(usart) == simavr_cycles_per_byte(34)  # 57600: UBRR 34
    assert t.uart_cycles_per_byte(0) == simavr_cycles_per_byte(16)
    t.uart_send(2, b"MIP", t.cycle)
    t.run_for(10 * simavr_cycles_per_byte(34))
    assert t.uart_bytes(2) == b"MIP"

    plain = target(selftests["echo"])
    plain.run_until(50_000)
    assert plain.uart_cycles_per_byte(2) == simavr_cycles_per_byte(16)  # refusal kept 115200


def test_tick_is_125_hz_and_micros_follows_it(selftests: dict[str, Path]) -> None:
    t = target(selftests["tick"])
    t.run_until(21 * TICK)
    ticks = [(c, v) for c, v in t.markers() if 0x10 <= v <= 0x1F]
    assert 0xEE not in [v for _, v in t.markers()]  # hal_micros never went backwards
    assert len(ticks) == 20
    assert [v for _, v in ticks] == [0x10 + (k & 0x0F) for k in range(20)]
    cycles = [c for c, _ in ticks]
    gaps = [b - a for a, b in itertools.pairwise(cycles)]
    assert all(abs(g - TICK) < 1500 for g in gaps)  # the loop's latency, not drift
    assert abs((cycles[-1] - cycles[0]) / 19 - TICK) < 100
    count = struct.unpack("<H", t.read_symbol("tick_count", 2))[0]
    assert count == 20 and t.read_symbol("missed_ticks", 1) == b"\x00"
    micros = struct.unpack("<16I", t.read_symbol("tick_micros", 64))
    # tick k (k = 4..19) was stored in slot k % 16; each reading is a few us after k * 8 ms
    for k in range(4, 20):
        assert 8000 * (k + 1) <= micros[k % 16] < 8000 * (k + 1) + 150
    # and the clock agrees with the cycle counter between ticks: 16 cycles per us
    assert (micros[19 % 16] - micros[4]) == pytest.approx((cycles[19] - cycles[4]) / 16, abs=100)


def test_bursts_go_out_back_to_back(selftests: dict[str, Path]) -> None:
    t = target(selftests["tick"])
    t.run_until(4 * TICK)
    for port, (usart, _, ubrr) in PORTS.items():
        cpb = simavr_cycles_per_byte(ubrr)
        sent = t.uart_received(usart)
        assert len(sent) == 8 * 3, port
        for burst in range(3):
            stamps = [c for c, _ in sent[8 * burst : 8 * burst + 8]]
            frame = bytes(b for _, b in sent[8 * burst : 8 * burst + 8])
            assert frame == bytes([0xFF, 0xFF, burst, 0x55, 0xAA, 0x00, 0x0F, 0xF0])
            # simavr's transmit pump runs every byte time from the first UDRn write; the
            # UDRE interrupt reloads UDRn within its latency
            for k, c in enumerate(stamps):
                assert -50 < c - (stamps[0] + k * cpb) < 300, (port, burst, k)


def test_rs485_direction_pin_high_exactly_while_transmitting(selftests: dict[str, Path]) -> None:
    t = target(selftests["tick"])
    t.watch_pin("A", 0)  # PA0 = Arduino D22: MAX485 DE and /RE (pins.h)
    t.run_until(6 * TICK)
    changes = t.pin_changes("A", 0)
    assert changes[0][1] == 0  # receiving after hal_init
    edges = changes[1:]
    assert [v for _, v in edges] == [1, 0] * 5  # one burst per tick, nothing else
    cpb = simavr_cycles_per_byte(1)
    sent = [c for c, _ in t.uart_received(1)]
    for burst in range(5):
        rise, fall = edges[2 * burst][0], edges[2 * burst + 1][0]
        first = sent[8 * burst]
        last_bit_out = first + 8 * cpb  # simavr's end of the burst's last stop bit
        assert 0 < first - rise < 300  # driver on before the first start bit
        assert all(rise < c < fall for c in sent[8 * burst : 8 * burst + 8])
        assert 0 <= fall - last_bit_out < 150  # released by the TXC interrupt, promptly


def test_harness_is_deterministic(selftests: dict[str, Path]) -> None:
    def run() -> tuple[object, ...]:
        t = target(selftests["echo"])
        t.watch_pin("A", 0)
        t.run_until(40_000)
        t.uart_send(1, b"\xff\xff\x01\x02\x01\xfb", 41_000)
        t.uart_send(2, bytes(range(40)), 45_000)
        t.uart_send(0, b"omburo", 47_000)
        t.run_until(200_000)
        return (
            tuple(tuple(t.uart_received(n)) for n in range(4)),
            tuple(t.markers()),
            tuple(t.pin_changes("A", 0)),
            t.stack_high_water(),
            t.cycle,
        )

    first, second = run(), run()
    assert first == second
    assert len(first[0][1]) == 6 and len(first[0][2]) == 40  # it did something


def test_stack_high_water_is_measured(selftests: dict[str, Path]) -> None:
    t = target(selftests["tick"])
    t.run_until(30_000)  # in main's loop, before the first tick
    early = t.stack_high_water()
    t.run_until(3 * TICK)
    late = t.stack_high_water()
    # hal_init's and main's frames and the ISRs' pushes; it never shrinks
    assert 0 < early <= late < 512
    heap = t.symbol("_end")
    untouched = t.read_data(heap, t.ramend + 1 - heap - late)
    assert set(untouched) == {0xC5}  # the paint below the deepest point is intact


def test_watchdog_resets_a_hung_loop(selftests: dict[str, Path]) -> None:
    t = target(selftests["hang"])
    t.run_until(5 * F_CPU // 10)  # 0.5 s
    marks = t.markers()
    assert marks[0][1] == 0xA1  # power-on reset (PORF)
    assert [v for _, v in marks[1:]] == [0xA8] * (len(marks) - 1)  # watchdog resets (WDRF)
    assert len(marks) == 4
    # WDTO_120MS: 16K cycles of the 128 kHz watchdog oscillator = 128 ms, far beyond
    # the 8 ms loop
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(marks)]
    assert all(abs(g / F_CPU - 0.128) < 0.002 for g in gaps)

    ok = target(selftests["tick"])  # kicks every pass of its loop: never reset
    ok.run_until(5 * F_CPU // 10)
    ticks = [v for _, v in ok.markers() if 0x10 <= v <= 0x1F]
    assert len(ticks) == 62 and ok.read_symbol("reset_flags", 1) == b"\x01"
