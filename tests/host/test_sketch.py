"""Arduino sketches built as the IDE builds them (host/arduino/sketch.py), run in simavr."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from omburo.host.arduino import sketch as sk

needs_core = pytest.mark.skipif(
    shutil.which("avr-g++") is None or not (sk.ARDUINO_AVR / "platform.txt").is_file(),
    reason="needs Debian's gcc-avr and arduino-core-avr (make setup installs them as root)",
)

HELLO = """// Functions used before they are defined: the IDE's prototypes make that legal.
void setup() {
  Serial.begin(115200);
  say("hello");
}

void loop() {
  if (millis() > 20) { Serial1.print('x'); delay(1000); }
}
"""
HELLO_B = """static int twice(int a) { return 2 * a; }

void say(const char *what) {
  Serial.print(what);   /* a brace in a comment: { */
  Serial.println(twice(21));
}
"""


def _build(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``omburo sketch build ARGS`` as a user runs it (a process of its own)."""
    argv = [sys.executable, "-m", "omburo.host.cli", "sketch", "build", *args]
    return subprocess.run(argv, capture_output=True, text=True, cwd=cwd)


def _sketch(tmp_path: Path, name: str, files: dict[str, str]) -> Path:
    d = tmp_path / name
    d.mkdir()
    for fname, text in files.items():
        (d / fname).write_text(text)
    return d


def test_prototypes_for_functions_without_one() -> None:
    src = (
        "int declared(int);\n"
        "int declared(int a) { return a; }\n"
        "void later(void) { if (x) { y(); } }\n"
        'const char *name() { return "}"; }\n'
        "static unsigned long twice(unsigned long a) { return 2 * a; }\n"
    )
    protos, first = sk.prototypes(src)
    assert protos == [
        "void later(void);",
        "const char *name();",
        "static unsigned long twice(unsigned long a);",
    ]
    assert first == src.index("int declared(int a)")


def test_the_main_file_comes_first_and_prototypes_go_before_the_first_function(
    tmp_path: Path,
) -> None:
    d = _sketch(tmp_path, "Hello", {"Hello.ino": HELLO, "b.ino": HELLO_B})
    _, inos, _ = sk.sketch_files(d)
    assert [f.name for f in inos] == ["Hello.ino", "b.ino"]
    cpp = sk.preprocess(inos)
    assert cpp.startswith("#include <Arduino.h>\n")
    assert cpp.index("void say(const char *what);") < cpp.index("void setup() {")
    # the line after the prototypes is line 2 of Hello.ino again
    assert f'#line 2 "{(d / "Hello.ino").resolve()}"\nvoid setup() {{' in cpp


def test_sketch_folders_are_checked(tmp_path: Path) -> None:
    with pytest.raises(sk.SketchError, match="no such sketch"):
        sk.sketch_files(tmp_path / "nope")
    d = _sketch(tmp_path, "Robot", {"main.ino": HELLO})
    with pytest.raises(sk.SketchError, match=r"Robot\.ino"):
        sk.sketch_files(d)
    with pytest.raises(sk.SketchError, match="folder's name"):
        sk.sketch_files(d / "main.ino")


@needs_core
def test_a_sketch_builds_and_runs_in_simavr(tmp_path: Path) -> None:
    """Serial (USART0) says hello from setup, through a function in another .ino that is
    used before it is defined; Serial1 (USART1) prints from loop after 20 ms."""
    from omburo.sim_hw.avr.chip import F_CPU, Mega2560

    d = _sketch(tmp_path, "Hello", {"Hello.ino": HELLO, "b.ino": HELLO_B})
    b = sk.build_sketch(d, tmp_path / "build")
    assert b.elf.is_file() and b.hex.read_text().startswith(":")
    assert 0 < b.flash_bytes < 253952 and 0 < b.ram_bytes < 8192
    target = Mega2560(b.elf)
    target.run_for(F_CPU // 10)  # 100 ms
    assert target.uart_bytes(0) == b"hello42\r\n"
    assert target.uart_bytes(1) == b"x"


# A small library of the test's own, in each layout of the Arduino library specification:
# 1.5 (library.properties + src/, src/ compiled recursively) and 1.0 (flat, utility/ beside)
TWICE_H = "#pragma once\nint twice_of(int a);\n"
TWICE_CPP = (
    '#include "Twice.h"\n#include "inner/scale.h"\nint twice_of(int a) { return SCALE * a; }\n'
)
FLAT_H = "#pragma once\nint flat_of(int a);\n"
FLAT_CPP = '#include "Flat.h"\n#include "helper.h"\nint flat_of(int a) { return HELP + a; }\n'
USES_LIBS = """#include <EEPROM.h>
#include <Twice.h>
#include <Flat.h>
void setup() {
  Serial.begin(115200);
  EEPROM.write(3, twice_of(21));
  Serial.println(EEPROM.read(3) + flat_of(0));
}
void loop() {}
"""


def _libraries(tmp_path: Path) -> list[Path]:
    twice = tmp_path / "libs" / "Twice"
    (twice / "src" / "inner").mkdir(parents=True)
    (twice / "library.properties").write_text("name=Twice\nversion=1.0.0\narchitectures=*\n")
    (twice / "src" / "Twice.h").write_text(TWICE_H)
    (twice / "src" / "Twice.cpp").write_text(TWICE_CPP)
    (twice / "src" / "inner" / "scale.h").write_text("#define SCALE 2\n")
    (twice / "examples").mkdir()  # never compiled (only src/ is, in the 1.5 layout)
    (twice / "examples" / "broken.cpp").write_text("this does not compile\n")
    flat = tmp_path / "libs" / "Flat"
    (flat / "utility").mkdir(parents=True)
    (flat / "Flat.h").write_text(FLAT_H)
    (flat / "Flat.cpp").write_text(FLAT_CPP)
    (flat / "utility" / "helper.h").write_text("#define HELP 100\n")
    return [twice, flat]


def test_library_layouts() -> None:
    """1.5: src/ on the include path, its files recursively; 1.0: the root and utility/."""
    libs = {lib.name: lib for lib in sk.bundled_libraries()} if sk.ARDUINO_AVR.is_dir() else {}
    if libs:
        eeprom = libs["EEPROM"]
        assert eeprom.include == eeprom.root / "src"
        assert sk.library_for("EEPROM.h", list(libs.values())) is eeprom
    assert sk.library_for("Nope.h", list(libs.values())) is None


@needs_core
def test_libraries_given_and_bundled_are_found_from_their_headers(tmp_path: Path) -> None:
    """EEPROM (the core's own), a 1.5 library and a 1.0 one (``--library``): found by their
    headers, compiled (the 1.5 one's examples/ is not), and the program runs: 2 * 21
    written to and read back from the EEPROM, plus 100 from the flat library."""
    from omburo.sim_hw.avr.chip import F_CPU, Mega2560

    d = _sketch(tmp_path, "Libs", {"Libs.ino": USES_LIBS})
    b = sk.build_sketch(d, tmp_path / "build", _libraries(tmp_path))
    target = Mega2560(b.elf)
    target.run_for(F_CPU // 20)  # 50 ms: setup has run
    assert target.uart_bytes(0) == b"142\r\n"


@needs_core
def test_a_library_nobody_has_is_one_line_naming_the_header(tmp_path: Path) -> None:
    d = _sketch(
        tmp_path, "Miss", {"Miss.ino": "#include <Twice.h>\nvoid setup() {}\nvoid loop() {}\n"}
    )
    proc = _build(str(d), "--out", str(tmp_path / "b"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "Twice.h" in proc.stderr and "--library" in proc.stderr
    # with the folder given, it builds
    twice = _libraries(tmp_path)[0]
    proc = _build(str(d), "--out", str(tmp_path / "b"), "--library", str(twice))
    assert proc.returncode == 0, proc.stderr


HOSTILE = 'p.h" -o "q.o" -wrapper "sh,-c,touch PWNED;true" "-I.cpp'


def test_recipes_are_split_before_names_go_in() -> None:
    """Issue 27: a source named like a piece of command line stays one argument."""
    props = {
        "recipe.x": '"{compiler.path}cc" {flags} {includes} "{source_file}" -o "{object_file}"',
        "compiler.path": "/usr/bin/",
        "flags": "-c -Os",
    }
    argv = sk.command(
        "recipe.x",
        props,
        {"source_file": f"/s/{HOSTILE}", "object_file": "/b/{flags}.o"},
        {"includes": ["-I/a b", "-I/c"]},
    )
    assert argv == [
        "/usr/bin/cc", "-c", "-Os", "-I/a b", "-I/c", f"/s/{HOSTILE}", "-o", "/b/{flags}.o"
    ]  # fmt: skip


@pytest.mark.parametrize(
    "name", [HOSTILE, "a b.cpp", ".hidden.cpp", "-x.cpp", "ünï.cpp", "x" * 61 + ".cpp", "a+b.cpp"]
)
def test_names_the_ide_refuses_are_refused(tmp_path: Path, name: str) -> None:
    """Arduino sketch specification: letters, digits, _ first; then . and - too; <= 63."""
    d = _sketch(tmp_path, "Named", {"Named.ino": HELLO, name: "int x;\n"})
    with pytest.raises(sk.SketchError, match="not a name the Arduino IDE takes"):
        sk.sketch_files(d)


@pytest.mark.parametrize("name", ["_ok.cpp", "a-b.c", "v1.2.cpp", "x" * 59 + ".cpp"])
def test_names_the_ide_takes_are_taken(tmp_path: Path, name: str) -> None:
    d = _sketch(tmp_path, "Named", {"Named.ino": HELLO, name: "int x;\n"})
    assert [f.name for f in sk.sketch_files(d)[2]] == [name]


def test_a_bad_sketch_folder_name_is_refused(tmp_path: Path) -> None:
    d = _sketch(tmp_path, "my sketch", {"my sketch.ino": HELLO})
    with pytest.raises(sk.SketchError, match="'my sketch'"):
        sk.sketch_files(d)


@needs_core
def test_a_file_name_runs_no_command(tmp_path: Path) -> None:
    """Issue 27's exploit: before the fix the build ran the ``sh`` the name holds (PWNED
    appeared). Now the name is refused in one line; were it not, the recipe's argument list
    would hold it as one argument (test_recipes_are_split_before_names_go_in)."""
    d = _sketch(
        tmp_path, "Pwn", {"Pwn.ino": "void setup() {}\nvoid loop() {}\n", "p.h": "", HOSTILE: ""}
    )
    proc = _build(str(d), "--out", str(tmp_path / "b"), cwd=tmp_path)
    assert not (tmp_path / "PWNED").exists()
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "not a name the Arduino IDE takes" in proc.stderr


@needs_core
def test_a_compiler_error_points_into_the_ino_and_exits_2(tmp_path: Path) -> None:
    bad = "void setup() {\n}\n\nvoid loop() {\n  undefined_call();\n}\n"
    d = _sketch(tmp_path, "Bad", {"Bad.ino": bad})
    proc = _build(str(d), "--out", str(tmp_path / "b"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "Bad.ino:5" in proc.stderr and "undefined_call" in proc.stderr


@needs_core
def test_the_command_prints_the_paths(tmp_path: Path) -> None:
    d = _sketch(tmp_path, "Hello", {"Hello.ino": HELLO, "b.ino": HELLO_B})
    proc = _build(str(d), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert Path(out["elf"]) == Path("build/sketch/Hello/Hello.elf")
    assert (tmp_path / out["hex"]).is_file()
