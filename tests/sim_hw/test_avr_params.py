"""The parameters on the ATmega2560 image in simavr (firmware/app/params.h): the EEPROM
written only on save (simavr's EEPROM, writes counted at EECR's EEPE), a saved block read at
the next boot, a bad one refused with the telemetry flag; and ``omburo param`` against
``omburo virtual-board --eeprom FILE`` across a restart of the board's process."""

from __future__ import annotations

import binascii
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from omburo.host.firmware import params as prm
from omburo.host.firmware.loader import lib
from omburo.host.firmware.telemetry import TelemetryStream
from omburo.sim_hw.avr.chip import F_CPU, Mega2560

ROOT = Path(__file__).resolve().parents[2]
RAM_START = 0x200  # the ATmega2560's internal SRAM starts after the extended I/O (datasheet)
TELEMETRY = 0  # USART0, the Mega's USB serial (robots/omburo.toml)
CORR = prm.by_name("CORR_MAX")

pytestmark = pytest.mark.skipif(shutil.which("avr-gcc") is None, reason="needs avr-gcc")


@pytest.fixture(scope="module")
def elf() -> Path:
    from omburo.host.targets.simavr import build_elf

    return build_elf()


def ask(t: Mega2560, frame: bytes, cmd: int, seconds: float = 0.05) -> prm.Reply:
    """One command on the telemetry USART, `seconds` of the chip's time, its one reply."""
    start = t.uart_count(TELEMETRY)
    t.uart_send(TELEMETRY, frame)
    t.run_until(t.cycle + int(seconds * F_CPU))
    sent = bytes(b for _, b in t.uart_received(TELEMETRY, start))
    (reply,) = [r for r in prm.ReplyStream().feed(sent) if r.cmd == cmd]
    return reply


def block(values: list[int]) -> bytes:
    body = b"OP" + bytes((prm.VERSION, len(values)))
    body += b"".join(v.to_bytes(2, "little", signed=True) for v in values)
    return body + binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "little")


def booted(elf: Path, eeprom: bytes | None = None) -> Mega2560:
    t = Mega2560(elf)
    if eeprom is not None:
        t.load_eeprom(eeprom)
    t.run_until(int(0.1 * F_CPU))  # boot reads the block; nothing answers: boot retries
    return t


def test_the_eeprom_is_written_only_on_save_and_read_at_the_next_boot(elf: Path) -> None:
    t = booted(elf)
    r = ask(t, prm.count_command(), prm.CMD_PARAM_COUNT)
    assert prm.LOAD_NAMES[r.data[1]] == "blank"
    for p in prm.PARAMS[:4]:
        assert prm.decode_value(ask(t, prm.get_command(p.index), prm.CMD_PARAM_GET)).value == (
            p.default
        )
    assert ask(t, prm.set_command(CORR.index, 2000), prm.CMD_PARAM_SET).ok
    assert prm.RESULT_NAMES[ask(t, prm.set_command(CORR.index, -5), prm.CMD_PARAM_SET).result] == (
        "range"
    )
    assert ask(t, prm.reset_command(), prm.CMD_PARAM_RESET).ok
    assert ask(t, prm.set_command(CORR.index, 2000), prm.CMD_PARAM_SET).ok
    assert t.eeprom_writes == 0  # gets, sets and a reset program nothing
    # a save: the block's bytes that differ from the erased 0xFF, each programmed once
    # (3.4 ms each on the chip: the reply comes after them)
    values = [p.default for p in prm.PARAMS]
    values[CORR.index] = 2000
    expected = block(values)
    r = ask(t, prm.save_command(), prm.CMD_PARAM_SAVE, seconds=0.5)
    assert r.ok and r.data[0] == sum(b != 0xFF for b in expected) == t.eeprom_writes
    assert t.eeprom(0, len(expected)) == expected
    assert ask(t, prm.save_command(), prm.CMD_PARAM_SAVE, seconds=0.1).data[0] == 0
    assert t.eeprom_writes == r.data[0]  # the same values again: nothing programmed
    # the budget of static RAM and stack (docs/benchmarks.md: < 2 KB) holds with every
    # command's deepest path taken (a GET reply, a set through omb_core_configure, a save)
    static = t.symbol("_end") - RAM_START  # .data, .bss, .noinit
    assert static + t.stack_high_water() < 2048, (static, t.stack_high_water())
    again = booted(elf, t.eeprom())
    r = ask(again, prm.get_command(CORR.index), prm.CMD_PARAM_GET)
    assert prm.decode_value(r).value == 2000
    assert prm.LOAD_NAMES[ask(again, prm.count_command(), prm.CMD_PARAM_COUNT).data[1]] == "loaded"


def test_a_bad_block_boots_on_the_defaults_with_the_flag(elf: Path) -> None:
    values = [p.default for p in prm.PARAMS]
    values[CORR.index] = 2000
    bad = bytearray(block(values))
    bad[4 + 2 * CORR.index] ^= 0x01  # one bit of the value: the CRC no longer matches
    t = booted(elf, bytes(bad))
    assert prm.decode_value(ask(t, prm.get_command(CORR.index), prm.CMD_PARAM_GET)).value == (
        CORR.default
    )
    assert prm.LOAD_NAMES[ask(t, prm.count_command(), prm.CMD_PARAM_COUNT).data[1]] == "bad_crc"
    frames = TelemetryStream().feed(t.uart_bytes(TELEMETRY))
    assert frames and all(f.flags & int(lib.APP_FLAG_PARAM_DEFAULTS) for f in frames)


def _board(eeprom: Path) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "omburo.host.cli", "virtual-board", "--eeprom", str(eeprom),
         "--duration", "600"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT,
    )  # fmt: skip
    assert proc.stdout is not None
    ports = json.loads(proc.stdout.readline())
    return proc, ports["telemetry"]


def _client(tty: str) -> tuple[Any, prm.ParamClient]:
    import serial

    link = serial.Serial(tty, timeout=0.02)
    return link, prm.ParamClient(link, timeout_s=1.0)


@pytest.mark.slow
def test_param_commands_on_the_virtual_board_keep_a_save_across_restarts(tmp_path: Path) -> None:
    """The client in this process for most requests (each ``omburo param`` process takes
    seconds to start on a loaded machine), the command for a refusal: its one-line reason."""
    eeprom = tmp_path / "board.eeprom"
    proc, tty = _board(eeprom)
    try:
        link, client = _client(tty)
        assert client.set(CORR.index, CORR.word("0.25")).value == round(0.25 * 2**13)
        link.close()
        refused = subprocess.run(
            [sys.executable, "-m", "omburo.host.cli", "param", "set", tty, "CORR_MAX", "20000"],
            capture_output=True, text=True, timeout=300, cwd=ROOT,
        )  # fmt: skip
        assert refused.returncode == 1
        assert refused.stderr.strip() == (
            "omburo param: CORR_MAX = 20000: refused by the board: outside its range [0, 12868]"
        )
        link, client = _client(tty)
        assert client.save() > 0
        link.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    assert eeprom.stat().st_size == Mega2560.EEPROM_SIZE
    proc, tty = _board(eeprom)  # a new process: the board's EEPROM from the file
    try:
        link, client = _client(tty)
        assert client.count() == (len(prm.PARAMS), "loaded")
        assert client.get(CORR.index).value == round(0.25 * 2**13)
        link.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    assert not any(p.name.endswith(".tmp") for p in tmp_path.iterdir())
    os.remove(eeprom)
