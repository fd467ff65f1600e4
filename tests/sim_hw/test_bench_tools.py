"""The bench tools on the ATmega2560 image (docs/debugging.md): simavr's gdb stub driven by
avr-gdb in batch mode, and the value-change dump (sim_hw/avr/vcd.py) read back with an
independent VCD parser (vcdvcd)."""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest
from test_avr_board import _missing

from omburo.host.experiments.scenarios import station_keeping

PS_PER_CYCLE = 62_500  # 1 ps timescale at 16 MHz


@pytest.fixture(scope="module")
def elf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    reason = _missing()
    if reason:
        pytest.skip(reason)
    from omburo.host.targets.simavr import build_elf

    # a copy: another test's `make firmware` relinking the ELF must not pull it from under gdb
    copy = tmp_path_factory.mktemp("fw") / "omburo.elf"
    shutil.copyfile(build_elf(), copy)
    return copy


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.skipif(shutil.which("avr-gdb") is None, reason="needs avr-gdb (Debian: gdb-avr)")
def test_avr_gdb_stops_at_the_control_step_and_reads_the_firmware_by_name(elf: Path) -> None:
    """A lockstep run held by avr-gdb: a breakpoint on omb_core_step (the control step) is
    hit, the app's telemetry frame counter read by its ELF name goes up by one from one
    step to the next (one frame a step: firmware/app/app.c), and the run, held for as long
    as the debugger took in wall time, gives exactly the run without a debugger (simulated
    time stood still while it was held). Planted bug: without the CPU held at reset
    (omb_avr_gdb_start's cpu_Stopped) avr-gdb attached to a chip already in
    omb_core_reset instead of at the reset vector."""
    from omburo.host.targets.simavr import run_simavr

    sc = station_keeping().with_(duration_s=0.4)
    port = _free_port()
    held: dict[str, object] = {}
    thread = threading.Thread(
        target=lambda: held.update(run=run_simavr(sc, seed=0, elf=elf, gdb_port=port)),
        daemon=True,
    )
    thread.start()
    gdb = subprocess.run(
        ["avr-gdb", "-q", "-batch", "-nx", "-ex", f"target remote 127.0.0.1:{port}",
         "-ex", "break omb_core_step", "-ex", "continue", "-ex", "print app.seq",
         "-ex", "continue", "-ex", "print app.seq", "-ex", "bt 1", str(elf)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    thread.join(timeout=120)  # gdb quit: the stub resumes the chip and the run finishes
    assert not thread.is_alive()
    out = gdb.stdout
    assert "0x00000000 in __vectors ()" in out, out  # held at the reset vector until attached
    assert out.count("Breakpoint 1, omb_core_step") == 2, out + gdb.stderr
    seq = [int(v) for v in re.findall(r"^\$\d+ = (\d+)$", out, re.M)]
    assert len(seq) == 2 and seq[1] == seq[0] + 1, out
    assert "firmware/core/controller.c" in out  # the ELF's line table: source-level stops
    free = run_simavr(sc, seed=0, elf=elf)
    run = held["run"]
    assert np.array_equal(run.t, free.t) and np.array_equal(run.state, free.state)  # type: ignore[attr-defined]


def _frames(line: list[tuple[int, str]], bit_ps: float) -> list[tuple[int, int]]:
    """Decode an 8N1 line as a UART decoder does: a falling edge from idle starts a frame,
    each data bit is sampled in its middle; (start time, byte)."""
    times = [t for t, _ in line]
    values = [v for _, v in line]

    def level(t: float) -> str:
        i = int(np.searchsorted(times, t, side="right")) - 1
        return values[i]

    out = []
    i = 1
    while i < len(line):
        t0, v = line[i]
        if v == "0" and values[i - 1] == "1":
            byte = sum((level(t0 + (1.5 + k) * bit_ps) == "1") << k for k in range(8))
            assert level(t0 + 9.5 * bit_ps) == "1"  # the stop bit
            out.append((t0, byte))
            end = t0 + 9.5 * bit_ps
            while i < len(line) and line[i][0] <= end:
                i += 1
            continue
        i += 1
    return out


def test_the_trace_holds_the_bus_bytes_and_the_direction_pin_around_each_write(
    elf: Path, tmp_path: Path
) -> None:
    """The VCD of a co-simulated run, read with vcdvcd: the servo USART's byte wire and its
    drawn TXD line (decoded as a logic analyser's UART decoder would) carry exactly the bytes
    the chip handed the servos, and the rx wire exactly the servos' replies; the RS-485
    direction pin (PA0, robots/omburo.toml) is high at every byte the chip writes, low
    whenever a reply arrives (half duplex), and each of its high spans holds a write.
    Planted bugs: data bits drawn MSB first (the decoded TXD bytes differ), the tx byte held
    without z between bytes (FF FF merged into one change: the byte wire fell short)."""
    import vcdvcd

    from omburo.host.targets.robot import engine_config, robot_for
    from omburo.sim_hw.avr.bridge import AvrDeviceBridge
    from omburo.sim_hw.avr.chip import Mega2560
    from omburo.sim_hw.avr.vcd import SIMAVR_BITS_PER_BYTE, watch_trace_pins, write_vcd
    from omburo.sim_hw.devices.engine import Engine
    from omburo.sim_hw.robot_file import DEFAULT_ROBOT, load_robot

    robot = load_robot(DEFAULT_ROBOT)
    chip = Mega2560(elf)
    pins = watch_trace_pins(chip, robot, ["PH5"])
    eng = Engine(engine_config(robot_for(station_keeping(), 0)))
    AvrDeviceBridge(chip, eng, dxl_uart=1, imu_uart=2).run_to(0.5)
    path = write_vcd(tmp_path / "t.vcd", chip, pins, {u: r for r, u in robot.roles().items()})

    vcd = vcdvcd.VCDVCD(str(path))
    bus = "atmega2560.usart1_dynamixel."
    sent = chip.uart_received(1)
    replies = chip.uart_delivered(1)
    assert len(sent) > 300 and len(replies) > 100  # the boot and some 60 periods' reads

    def wire(name: str) -> list[int]:
        return [int(v, 2) for _, v in vcd[bus + name].tv if "z" not in v]

    assert wire("tx[7:0]") == [b for _, b in sent]
    assert wire("rx[7:0]") == [b for _, b in replies]
    bit_ps = chip.uart_cycles_per_byte(1) * PS_PER_CYCLE / SIMAVR_BITS_PER_BYTE
    tx = _frames(vcd[bus + "txd"].tv, bit_ps)
    assert [b for _, b in tx] == [b for _, b in sent]
    assert [b for _, b in _frames(vcd[bus + "rxd"].tv, bit_ps)] == [b for _, b in replies]

    dir_tv = vcd["atmega2560.PA0_servo_direction"].tv
    assert vcd["atmega2560.PH5"].tv  # a named pin is in the dump
    highs = [(t, dir_tv[i + 1][0] if i + 1 < len(dir_tv) else np.inf)
             for i, (t, v) in enumerate(dir_tv) if v == "1"]  # fmt: skip
    assert len(highs) > 40  # 80 measured: the boot's writes, then two bursts a period

    def driving(t: float) -> bool:
        return any(rise <= t < fall for rise, fall in highs)

    for c, _ in sent:  # each byte written to UDR1 with the driver on (simavr's TXC,
        # which releases it, ticks on its own clock: sim_hw/avr/vcd.py; not the drawn frame's end)
        assert driving(c * PS_PER_CYCLE), f"byte at cycle {c}: driver off"
    byte_ps = chip.uart_cycles_per_byte(1) * PS_PER_CYCLE
    for c, _ in replies:  # half duplex: the servos answer on a released bus, but for the
        # last byte time of a span: a servo with Return Delay 0 (the boot sets it) starts
        # its reply at the write's end on simavr's clock, TXC's ISR releases the bus a few
        # cycles after (44 cycles seen at the boot's Return Delay write)
        t = c * PS_PER_CYCLE
        assert all(not rise <= t < fall - byte_ps for rise, fall in highs), f"reply at {c}"
    for rise, fall in highs:  # and no span without a byte: it toggles around the writes
        assert any(rise <= c * PS_PER_CYCLE < fall for c, _ in sent)
