"""cffi (API mode) builder for the libsimavr harness: omburo.sim_hw._simavr.

Sources: sim_hw/simavr/harness.c on Debian's libsimavr (libsimavr-dev 1.6: headers in
/usr/include/simavr) and libelf. Declarations: harness.h between the cffi markers.
Out of tree: ``ffibuilder.compile(tmpdir=...)`` (sim_hw/avr/chip.py does this when the module
is not installed); ``python sim_hw/ffi/simavr_build.py --outdir DIR [--sanitize]`` builds
``DIR/_simavr*.so`` (``--sanitize``: harness.c with ASan and UBSan, extensions.SANITIZE;
libsimavr itself stays as Debian built it), which the import uses when
``OMBURO_FFI_DIR=DIR`` (``make test-sanitized``).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import cffi

HERE = Path(__file__).resolve().parent  # sim_hw/ffi
CSRC = HERE.parent / "simavr"
ROOT = HERE.parents[1]
SIMAVR_INCLUDE = "/usr/include/simavr"


def _cdef(header: Path) -> str:
    text = header.read_text()
    return text.split("// @cffi-begin", 1)[1].split("// @cffi-end", 1)[0]


def _extensions() -> ModuleType:
    """sim_hw/ffi/extensions.py (stamps), by path: the package is not importable while pip
    builds."""
    spec = importlib.util.spec_from_file_location("_omb_extensions", HERE / "extensions.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def sources_present() -> bool:
    """True where the harness's sources are beside this script (a checkout or a full install)."""
    return (CSRC / "harness.h").is_file()


def source_stamp() -> str:
    """Hash of what the extension is compiled from: the harness's C files, this script."""
    # the Dynamixel framer it shares with the servos' bus (csrc/dxl_frame.h)
    framer = HERE.parent / "csrc" / "dxl_frame.h"
    files = [*sorted(CSRC.glob("*.[ch]")), framer, Path(__file__).resolve()]
    return _extensions().source_stamp(files, ROOT)


def make_builder(
    module_name: str = "omburo.sim_hw._simavr", absolute: bool = False, sanitize: bool = False
) -> cffi.FFI:
    """The builder; ``absolute`` paths for builds outside the checkout's root, ``sanitize``
    for ASan and UBSan (extensions.SANITIZE)."""

    def path(p: Path) -> str:
        return str(p if absolute else p.relative_to(ROOT))

    ext = _extensions()
    ffi = cffi.FFI()
    ffi.cdef(_cdef(CSRC / "harness.h"))
    ffi.cdef(ext.STAMP_CDEF)
    ffi.set_source(
        module_name,
        '#include "harness.h"' + ext.stamp_source(source_stamp()),
        sources=[path(CSRC / "harness.c")],
        include_dirs=[path(CSRC), SIMAVR_INCLUDE],
        extra_compile_args=["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]
        + (list(ext.SANITIZE) if sanitize else []),
        extra_link_args=list(ext.SANITIZE) if sanitize else [],
        libraries=["simavr", "elf"],
    )
    return ffi


ffibuilder = make_builder()

if __name__ == "__main__":
    raise SystemExit(_extensions().out_of_tree_main(sys.modules[__name__], "omburo.sim_hw._simavr"))
