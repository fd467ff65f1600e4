"""cffi (API mode) builder for the firmware's portable C: core, protocol, app, host board.

The same C files that avr-gcc compiles for the ATmega2560 are compiled here for the host.
Declarations come from the firmware's own headers, not from a copy: every header marks the
part of itself that cffi can parse between the lines ``// @cffi-begin`` and ``// @cffi-end``
(no preprocessor lines there; constants are enums).

Two ways to build:
- by the package build (``pip install``, through ``cffi_modules`` in setup.py) into the
  extension ``omburo.host._firmware``;
- out of tree: ``python host/firmware/build.py --outdir DIR [--sanitize]`` builds the same sources
  (with ``--sanitize``: ``-fsanitize=address,undefined``) into ``DIR/_firmware_ext*.so``; the
  loader (``omburo.host.firmware.loader``) uses it when ``OMBURO_FFI_DIR`` names that folder. The
  tests run that way a second time under the sanitizers (libasan preloaded, see Makefile).

With ``OMBURO_ACTUATION=MODE`` set, either way compiles the firmware for that actuation mode:
its generated header (host/design/variant.py) goes in with ``-include`` and into the stamp.
"""

from __future__ import annotations

import argparse
import re
import runpy
import shlex
import subprocess
import sys
import sysconfig
from pathlib import Path
from types import SimpleNamespace

import cffi

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
# Portable code plus the host board; the AVR board layer is for avr-gcc only. In dependency
# order: a header's cffi declarations may use types of the folders before it.
SOURCE_DIRS = ["core", "protocol", "board", "board/host", "app"]
# the firmware build's warnings (mk/firmware.mk: -Wall -Wextra -Werror and STRICT_CFLAGS)
WARNINGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-Wconversion", "-Wcast-qual", "-Wundef",
            "-Wshadow", "-pedantic"]  # fmt: skip
# Host only, beside the firmware: the runner's instant in one call (csrc/runner.h), built
# with the app (it drives app_poll and the host board as the runner's Python would).
RUNNER_DIR = Path(__file__).resolve().parent / "csrc"
RUNNER = [RUNNER_DIR / "runner.c", RUNNER_DIR / "runner.h"]


def firmware_sources(dirs: list[str] = SOURCE_DIRS) -> list[Path]:
    return [p for d in dirs for p in sorted((FIRMWARE / d).glob("*.c"))]


_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.MULTILINE)


def firmware_headers(dirs: list[str] = SOURCE_DIRS) -> list[Path]:
    """The headers of ``dirs``, by folder and name, each after the headers of the list it
    includes (its cffi declarations use their types: app.h after app/app_state.h)."""
    found = [p for d in dirs for p in sorted((FIRMWARE / d).glob("*.h"))]
    known = set(found)
    ordered: list[Path] = []
    started: set[Path] = set()  # an include circle (tests/test_layout.py refuses one) ends

    def visit(header: Path) -> None:
        if header in started:
            return
        started.add(header)
        for name in _INCLUDE.findall(header.read_text()):
            for included in (header.parent / name, FIRMWARE / name):
                if included in known:
                    visit(included)
                    break
        ordered.append(header)

    for header in found:
        visit(header)
    return ordered


# sim_hw/ffi/extensions.py (stamps), by path: the package is not importable while pip builds
ext = SimpleNamespace(**runpy.run_path(str(ROOT / "sim_hw" / "ffi" / "extensions.py")))


# ASan and UBSan: the one definition of the flags, shared with the simulator's extensions
SANITIZE = list(ext.SANITIZE)

# The other actuation mode's build (OMBURO_ACTUATION=MODE): its generated gains header
# in place of the checkout's (host/design/variant.py), by path like the stamps
variant = SimpleNamespace(**runpy.run_path(str(ROOT / "host" / "design" / "variant.py")))


def sources_present() -> bool:
    """True where the firmware's sources are beside this script (a checkout)."""
    return bool(firmware_sources())


def source_stamp(dirs: list[str] = SOURCE_DIRS) -> str:
    """Hash of what the extension is compiled from: C files, headers (those of firmware/ itself
    too: options.h, static_assert.h), this script."""
    files = [*firmware_sources(dirs), *firmware_headers(dirs), *sorted(FIRMWARE.glob("*.h"))]
    files.append(Path(__file__).resolve())
    header = variant.variant_header()  # OMBURO_ACTUATION's mode: its header is a source too
    files += [] if header is None else [header]
    files += RUNNER if "app" in dirs else []
    return ext.source_stamp(files, ROOT)


def make_builder(module_name: str, absolute: bool = True) -> cffi.FFI:
    """The FFI of the host extension under another name (a rebuild of a changed checkout)."""
    return make_ffi(module_name, sanitize=False, absolute=absolute)


# An integer macro inside a cffi region: ``#define NAME value /* comment */``.
_DEFINE = re.compile(r"#\s*define\s+([A-Za-z_]\w*)\s+[^(\s].*")


# The cffi extension is one more unit, cffi's generated wrapper, which casts between function
# and object pointers and narrows Python integers by design (not -pedantic or -Wconversion
# clean): the extension compiles with the base flags, and every firmware source is first
# compiled alone with all of WARNINGS (check_firmware_warnings), so a warning fails the build.
EXTENSION_WARNINGS = WARNINGS[:4]


def cdef_text(headers: list[Path]) -> str:
    """The cffi-parseable regions of the given headers, in order.

    Preprocessor lines are left out, except ``#define NAME value`` (an integer macro that
    ``#if`` tests need, such as the control period): it becomes ``#define NAME ...``, so
    that cffi takes its value from the C compiler and the header stays its one definition.
    """
    parts: list[str] = []
    for header in headers:
        inside = False
        for line in header.read_text().splitlines():
            stripped = line.strip()
            if stripped == "// @cffi-begin":
                inside = True
            elif stripped == "// @cffi-end":
                inside = False
            elif inside and stripped.startswith("#"):
                m = _DEFINE.fullmatch(stripped)
                if m:
                    parts.append(f"#define {m.group(1)} ...")
            elif inside:
                parts.append(line)
    return "\n".join(parts)


def check_firmware_warnings(dirs: list[str] = SOURCE_DIRS) -> None:
    """Compile every firmware source of ``dirs`` alone with WARNINGS (syntax and semantics,
    no code); raise RuntimeError with the compiler's messages if any warning comes."""
    cc = shlex.split(sysconfig.get_config_var("CC") or "cc")
    runner = [str(RUNNER[0])] if "app" in dirs else []
    cmd = [*cc, *WARNINGS, *variant.cflags(), "-fsyntax-only", f"-I{FIRMWARE}",
           *map(str, firmware_sources(dirs)), *runner]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"the firmware's C fails its warnings:\n{proc.stderr}")


def make_ffi(
    module_name: str, sanitize: bool, dirs: list[str] = SOURCE_DIRS, absolute: bool = False
) -> cffi.FFI:
    """The FFI; paths relative to the checkout for setuptools, absolute for out-of-tree
    builds (cffi compiles those from inside their output folder)."""
    ffi = cffi.FFI()
    headers = firmware_headers(dirs)
    runner = "app" in dirs
    ffi.cdef(cdef_text(headers + RUNNER[1:] if runner else headers))
    ffi.cdef(ext.STAMP_CDEF)
    includes = "\n".join(f'#include "{h.relative_to(FIRMWARE)}"' for h in headers)
    includes += '\n#include "runner.h"' if runner else ""
    includes += ext.stamp_source(source_stamp(dirs))
    check_firmware_warnings(dirs)
    flags = [*EXTENSION_WARNINGS, "-O2", *variant.cflags()] + (SANITIZE if sanitize else [])
    sources = firmware_sources(dirs) + (RUNNER[:1] if runner else [])
    ffi.set_source(
        module_name,
        includes,
        sources=[str(p if absolute else p.relative_to(ROOT)) for p in sources],
        include_dirs=[str(d if absolute else d.relative_to(ROOT)) for d in (FIRMWARE, RUNNER_DIR)],
        extra_compile_args=flags,
        extra_link_args=SANITIZE if sanitize else [],
    )
    return ffi


# setup.py's cffi_modules takes ``ffibuilder`` from this script, which cffi's setuptools hook
# runs as ``__cffi__``: only there is the package's FFI built. An import of the module (the
# stamp check of sim_hw/ffi/extensions.py, in every process that loads the firmware) must
# not build it: make_ffi compiles every source for its warnings, and controller.c's tables
# are expanded by the preprocessor (`gcc -E -Ifirmware firmware/core/controller.c | wc -c`:
# 29 MB), so that check alone took 3 to 4 s of CPU in every such process.
if __name__ == "__cffi__":
    ffibuilder = make_ffi("omburo.host._firmware", sanitize=False)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--outdir", required=True, type=Path, help="where the module goes")
    parser.add_argument("--sanitize", action="store_true", help="ASan + UBSan")
    parser.add_argument(
        "--dirs", nargs="+", default=SOURCE_DIRS, help="firmware folders to include"
    )
    args = parser.parse_args(argv)
    outdir = args.outdir.resolve()
    outdir.mkdir(parents=True, exist_ok=True)
    ffi = make_ffi("_firmware_ext", sanitize=args.sanitize, dirs=args.dirs, absolute=True)
    ffi.compile(tmpdir=str(outdir), verbose=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
