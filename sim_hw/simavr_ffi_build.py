"""cffi (API mode) builder for the libsimavr harness: omburo.sim_hw._simavr.

Sources: sim_hw/simavr/harness.c on Debian's libsimavr (libsimavr-dev 1.6: headers in
/usr/include/simavr) and libelf. Declarations: harness.h between the cffi markers.
Out of tree: ``ffibuilder.compile(tmpdir=...)`` (sim_hw/avr.py does this when the module
is not installed).
"""

from __future__ import annotations

from pathlib import Path

import cffi

HERE = Path(__file__).resolve().parent
CSRC = HERE / "simavr"
ROOT = HERE.parent
SIMAVR_INCLUDE = "/usr/include/simavr"


def _cdef(header: Path) -> str:
    text = header.read_text()
    return text.split("// @cffi-begin", 1)[1].split("// @cffi-end", 1)[0]


def make_builder(absolute: bool = False) -> cffi.FFI:
    """The builder; ``absolute`` paths for builds outside the checkout's root."""

    def path(p: Path) -> str:
        return str(p if absolute else p.relative_to(ROOT))

    ffi = cffi.FFI()
    ffi.cdef(_cdef(CSRC / "harness.h"))
    ffi.set_source(
        "omburo.sim_hw._simavr",
        '#include "harness.h"',
        sources=[path(CSRC / "harness.c")],
        include_dirs=[path(CSRC), SIMAVR_INCLUDE],
        extra_compile_args=["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"],
        libraries=["simavr", "elf"],
    )
    return ffi


ffibuilder = make_builder()

if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--outdir", type=Path, required=True)
    args = parser.parse_args()
    make_builder(absolute=True).compile(tmpdir=str(args.outdir))
