"""An image is checked before simavr loads it (sim_hw/avr/chip.py check_image, issue 27): ``--elf
/bin/ls`` segfaulted the loader, an ATmega328P program ran as a Mega's, and the project's own
HEX was refused although --help says ELF or HEX."""

from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import pytest
from test_avr_board import BUILD, build

from omburo.host.cli import main
from omburo.sim_hw.avr.chip import FLASH_BYTES, AvrError, Mega2560, check_image

needs_avr = pytest.mark.skipif(
    shutil.which("avr-gcc") is None, reason="avr-gcc not installed (make setup installs it)"
)


def _tiny(tmp_path: Path, mcu: str) -> Path:
    src = tmp_path / "t.c"
    src.write_text("int main(void) { for (;;) {} }\n")
    elf = tmp_path / f"{mcu}.elf"
    subprocess.run(["avr-gcc", f"-mmcu={mcu}", "-Os", str(src), "-o", str(elf)], check=True)
    return elf


def test_a_program_of_another_machine_is_refused() -> None:
    with pytest.raises(AvrError, match="ELF"):
        check_image("/bin/ls")
    with pytest.raises(AvrError, match="ELF"):
        Mega2560("/bin/ls")  # refused before simavr's loader (it segfaulted)


@needs_avr
def test_another_mcu_is_refused_and_the_mega_taken(tmp_path: Path) -> None:
    with pytest.raises(AvrError, match="avr5"):
        check_image(_tiny(tmp_path, "atmega328p"))
    assert check_image(_tiny(tmp_path, "atmega2560")) == "elf"


@needs_avr
def test_an_elf_larger_than_the_flash_is_refused(tmp_path: Path) -> None:
    elf = _tiny(tmp_path, "atmega2560")
    data = bytearray(elf.read_bytes())
    phoff = struct.unpack_from("<I", data, 28)[0]
    struct.pack_into("<I", data, phoff + 16, FLASH_BYTES + 1)  # the first PT_LOAD's p_filesz
    big = tmp_path / "big.elf"
    big.write_bytes(bytes(data))
    with pytest.raises(AvrError, match="bytes of flash"):
        check_image(big)


@needs_avr
def test_the_projects_hex_is_taken_and_a_broken_one_refused(tmp_path: Path) -> None:
    build("firmware")
    hexfile = BUILD / "omburo.hex"
    assert check_image(hexfile) == "hex"
    lines = hexfile.read_text().splitlines()
    (tmp_path / "cut.hex").write_text("\n".join(lines[:-1]) + "\n")  # no end-of-file record
    bad = lines[0][:-2] + f"{(int(lines[0][-2:], 16) + 1) & 0xFF:02X}"  # a wrong checksum
    (tmp_path / "sum.hex").write_text("\n".join([bad, *lines[1:]]) + "\n")
    (tmp_path / "ls.hex").write_bytes(bytes(range(256)))  # binary, not text
    for name, why in (("cut", "end-of-file"), ("sum", "line 1"), ("ls", "ASCII")):
        with pytest.raises(AvrError, match=why):
            check_image(tmp_path / f"{name}.hex")


@pytest.mark.parametrize("command", ["run", "virtual-board"])
def test_the_commands_refuse_it_in_one_line(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = (
        ["run", "station-keeping", "--target", "simavr", "--elf", "/bin/ls"]
        if command == "run"
        else ["virtual-board", "--elf", "/bin/ls"]
    )
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--elf /bin/ls" in err and "ELF" in err, err


@needs_avr
def test_the_projects_hex_runs_on_the_simavr_target(capsys: pytest.CaptureFixture[str]) -> None:
    """--help says ELF or HEX: the HEX of make firmware runs (before: a traceback, the run's
    stack figure needed the ELF's __heap_start; a HEX has no symbols, so it is None)."""
    import json

    build("firmware")
    argv = ["run", "station-keeping", "--target", "simavr", "--duration", "1",
            "--elf", str(BUILD / "omburo.hex"), "--json"]  # fmt: skip
    main(argv)
    r = json.loads(capsys.readouterr().out)
    assert r["fell"] is False and r["stack_high_water_bytes"] is None
