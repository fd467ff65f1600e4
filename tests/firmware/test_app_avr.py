"""The application, the core and the protocol code compile for the ATmega2560 (avr-gcc,
16-bit int, -Wall -Wextra -Werror -Os), and fit: app_t's size on the chip, code size from
avr-size of each object, stack frames from -fstack-usage. Skips without avr-gcc."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
SOURCES = [p for d in ("app", "core", "protocol") for p in sorted((FIRMWARE / d).glob("*.c"))]
FLAGS = ["-mmcu=atmega2560", "-std=c99", "-Wall", "-Wextra", "-Werror", "-Os", f"-I{FIRMWARE}"]
RAM = 8192  # ATmega2560 SRAM, bytes

pytestmark = pytest.mark.skipif(
    shutil.which("avr-gcc") is None or shutil.which("avr-size") is None,
    reason="avr-gcc / avr-size not installed (make setup installs gcc-avr as root)",
)


@pytest.fixture(scope="module")
def objects(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    out = tmp_path_factory.mktemp("avr")
    objs = {}
    for src in SOURCES:
        obj = out / f"{src.parent.name}_{src.stem}.o"
        subprocess.run(
            ["avr-gcc", *FLAGS, "-fstack-usage", "-c", str(src), "-o", str(obj)],
            check=True,
            cwd=out,
            capture_output=True,
            text=True,
        )
        objs[f"{src.parent.name}/{src.name}"] = (obj, obj.with_suffix(".su"))
    return objs


def sizes(obj: Path) -> tuple[int, int, int]:
    text = subprocess.run(["avr-size", str(obj)], check=True, capture_output=True, text=True)
    t, d, b = text.stdout.splitlines()[1].split()[:3]
    return int(t), int(d), int(b)


def frames(su: Path) -> dict[str, int]:
    out = {}
    for line in su.read_text().splitlines():
        name, size, _kind = line.split("\t")
        out[name.rsplit(":", 1)[-1]] = int(size)
    return out


def test_every_source_compiles_for_the_chip(objects: dict[str, tuple[Path, Path]]) -> None:
    assert {"app/app.c", "app/telemetry.c"} <= set(objects)
    for _, (obj, _) in objects.items():
        assert obj.stat().st_size > 0


def test_app_has_no_static_ram_of_its_own(objects: dict[str, tuple[Path, Path]]) -> None:
    """All state is in the caller's app_t: the app's objects have no .data/.bss (the two
    servo IDs are a 2-byte constant table, .rodata, which avr-size counts as text)."""
    for name in ("app/app.c", "app/telemetry.c"):
        text, data, bss = sizes(objects[name][0])
        assert data == 0 and bss == 0, name
        assert text < 8 * 1024, name  # of the chip's 256 KB flash


def test_app_t_fits_in_the_chips_ram(tmp_path: Path) -> None:
    """sizeof(app_t) as avr-gcc lays it out (no padding on AVR), read from a constant."""
    src = tmp_path / "sz.c"
    src.write_text(
        '#include "app/app.h"\n'
        "const unsigned int sz[4] = {sizeof(app_t), sizeof(omb_core_t), sizeof(dxl_parser),"
        " sizeof(mip_parser)};\n"
    )
    obj = tmp_path / "sz.o"
    subprocess.run(["avr-gcc", *FLAGS, "-c", str(src), "-o", str(obj)], check=True)
    dump = subprocess.run(
        ["avr-objdump", "-s", "-j", ".rodata", str(obj)], check=True, capture_output=True, text=True
    ).stdout
    hexes = "".join(re.findall(r"^ [0-9a-f]{4} ((?:[0-9a-f]{8} ?){1,4})", dump, re.M)).replace(
        " ", ""
    )
    words = [int(hexes[i + 2 : i + 4] + hexes[i : i + 2], 16) for i in range(0, 16, 4)]
    app, core, dxl, mip = words
    own = app - core - dxl - mip
    # 794 bytes when written: core 132, Dynamixel parser 196, MIP parser 380, app 86; the
    # parameters (issue 29) added 4 of app_t's own (param_load, param_due, param_value)
    assert app <= 1024
    assert own <= 132
    assert app < RAM // 8


def test_stack_frames_are_small(objects: dict[str, tuple[Path, Path]]) -> None:
    """The deepest call chain of a poll: app_poll -> run_step -> send_telemetry (the 76-byte
    frame) or -> omb_core_step -> omb_law; each frame plus a 3-byte return address."""
    f: dict[str, int] = {}
    for _, su in objects.values():
        f.update(frames(su))
    poll = f["app_poll"] + f.get("run_step", 0) + 6
    chain_tel = poll + f["send_telemetry"] + f.get("app_telemetry_frame", 0) + 6
    chain_core = poll + f["omb_core_step"] + max(f["omb_law"], f.get("pi_axis", 0)) + 6
    deepest = max(chain_tel, chain_core)
    assert deepest < 512, f
    assert f["send_telemetry"] < 128  # the frame buffer is the app's biggest local
