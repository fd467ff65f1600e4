"""Load the firmware's C (built with cffi): the package's extension, or the sanitized build.

Tests run once against the extension and once, with ``OMBURO_FFI_SANITIZED_DIR`` set and
libasan preloaded, against the same sources built with ASan and UBSan (see the Makefile).
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType


def _load() -> ModuleType:
    sanitized = os.environ.get("OMBURO_FFI_SANITIZED_DIR")
    if sanitized:
        if sanitized not in sys.path:
            sys.path.insert(0, sanitized)
        return importlib.import_module("_firmware_asan")
    return importlib.import_module("omburo.host._firmware")


_module = _load()
ffi = _module.ffi
lib = _module.lib
SANITIZED = bool(os.environ.get("OMBURO_FFI_SANITIZED_DIR"))
