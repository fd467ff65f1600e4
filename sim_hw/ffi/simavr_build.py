"""cffi (API mode) builder for the libsimavr harness: omburo.sim_hw._simavr.

Sources: sim_hw/simavr/harness.c on Debian's libsimavr (libsimavr-dev 1.6: headers in
/usr/include/simavr) and libelf. Declarations: harness.h between the cffi markers.
Out of tree: ``make_builder(absolute=True).compile(tmpdir=...)`` (sim_hw/avr/chip.py does
this when the module is not installed); ``python sim_hw/ffi/simavr_build.py --outdir DIR
[--sanitize]`` builds ``DIR/_simavr*.so`` (``--sanitize``: harness.c with ASan and UBSan,
extensions.SANITIZE; libsimavr itself stays as Debian built it), which the import uses when
``OMBURO_FFI_DIR=DIR`` (``make test-sanitized``).
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path
from types import SimpleNamespace

import cffi

HERE = Path(__file__).resolve().parent  # sim_hw/ffi
CSRC = HERE.parent / "simavr"
ROOT = HERE.parents[1]
SIMAVR_INCLUDE = "/usr/include/simavr"


# sim_hw/ffi/extensions.py (stamps, the cffi builder), by path: the package is not importable
# while pip builds
ext = SimpleNamespace(**runpy.run_path(str(HERE / "extensions.py")))


def sources_present() -> bool:
    """True where the harness's sources are beside this script (a checkout or a full install)."""
    return (CSRC / "harness.h").is_file()


def source_stamp() -> str:
    """Hash of what the extension is compiled from: the harness's C files, this script and
    extensions.py (its builder)."""
    # the Dynamixel framer it shares with the servos' bus (csrc/dxl_frame.h)
    framer = HERE.parent / "csrc" / "dxl_frame.h"
    files = [*sorted(CSRC.glob("*.[ch]")), framer, Path(__file__).resolve(), HERE / "extensions.py"]
    return ext.source_stamp(files, ROOT)


def make_builder(
    module_name: str = "omburo.sim_hw._simavr", absolute: bool = False, sanitize: bool = False
) -> cffi.FFI:
    """The builder; ``absolute`` paths for builds outside the checkout's root, ``sanitize``
    for ASan and UBSan (extensions.SANITIZE)."""
    return ext.cffi_builder(
        module_name,
        headers=[CSRC / "harness.h"],
        includes='#include "harness.h"',
        sources=[CSRC / "harness.c"],
        include_dirs=[CSRC, SIMAVR_INCLUDE],
        flags=["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"],
        libraries=["simavr", "elf"],
        stamp=source_stamp(),
        root=ROOT,
        absolute=absolute,
        sanitize=sanitize,
    )


# setup.py's cffi_modules takes ``ffibuilder`` from this script, run by cffi's setuptools
# hook as ``__cffi__``; an import (the stamp check of extensions.py) does not need it.
if __name__ == "__cffi__":
    ffibuilder = make_builder()

if __name__ == "__main__":
    raise SystemExit(ext.out_of_tree_main(sys.modules[__name__], "omburo.sim_hw._simavr"))
