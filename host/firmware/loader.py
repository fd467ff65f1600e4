"""Load the firmware's C (built with cffi): the package's extension, or the sanitized build.

Tests run once against the extension and once, with ``OMBURO_FFI_DIR`` naming an
out-of-tree build of the same sources with ASan and UBSan and libasan preloaded (Makefile,
target test-sanitized). ``OMBURO_FFI_DIR`` also serves developers who rebuild only the C.

Either way the build must be of the checkout's sources (``omburo.sim_hw.ffi.extensions``): after
an edit of ``firmware/**`` (``omburo design --write`` rewrites ``gains_generated.h``) the
installed extension is compiled again into ``build/ffi/`` with a note on stderr; an
``OMBURO_FFI_DIR`` build of other sources is refused (``StaleExtensionError``, naming the
command that rebuilds it).
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType

from omburo.sim_hw.ffi import extensions

BUILDER = "omburo.host.firmware.build"
StaleExtensionError = extensions.StaleExtensionError


def _load() -> ModuleType:
    outdir = os.environ.get("OMBURO_FFI_DIR")
    if outdir:
        if outdir not in sys.path:
            sys.path.insert(0, outdir)
        module = importlib.import_module("_firmware_ext")
        extensions.check_out_of_tree(
            str(module.__file__), BUILDER, f"python host/firmware/build.py --outdir {outdir}"
        )
        return module
    return extensions.load("omburo.host._firmware", BUILDER)


_module = _load()
ffi = _module.ffi
lib = _module.lib
SOURCE_STAMP: str = ffi.string(lib.omb_source_stamp()).decode()
"""The stamp of the sources the loaded build was compiled from (``extensions.source_stamp``)."""
