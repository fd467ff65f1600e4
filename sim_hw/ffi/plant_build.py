"""cffi (API mode) builder for the C plant: omburo.sim_hw._plant.

Sources: sim_hw/csrc/plant.c (integrator, Cholesky, the engine's grid step),
plant_generated.c (written by codegen.py from the symbolic derivation), drivetrain.c
(the servo's drive train, sim_hw/devices/drivetrain.py), imu_error.c (the IMU's data-sheet
errors), omniwheel.c (the discrete rollers) and dxl_bus.c (the MX-64 bus: framing,
instructions, control table, statuses, power-on and factory reset; sim_hw/devices/mx64_bus.py
configures it), link.c (a
serial link's queues, sim_hw/devices/wire.py) and engine.c (the engine's advance loop and
the GX4's streamed packets, sim_hw/devices/engine.py and gx4.py).
Declarations: servo_law.h, imu_model.h, plant.h, link.h, dxl_bus.h and engine.h between
the cffi markers.
Out of tree: ``python sim_hw/ffi/plant_build.py --outdir DIR [--sanitize]`` builds the same
sources (with ``--sanitize``: ASan and UBSan, extensions.SANITIZE) into ``DIR/_plant*.so``,
which the import uses when ``OMBURO_FFI_DIR=DIR`` (``make test-sanitized``).
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path
from types import SimpleNamespace

import cffi

HERE = Path(__file__).resolve().parent  # sim_hw/ffi
CSRC = HERE.parent / "csrc"
ROOT = HERE.parents[1]


# sim_hw/ffi/extensions.py (stamps, the cffi builder), by path: the package is not importable
# while pip builds
ext = SimpleNamespace(**runpy.run_path(str(HERE / "extensions.py")))


def sources_present() -> bool:
    """True where the C sources are beside this script (a checkout or a full install)."""
    return (CSRC / "plant.h").is_file()


def source_stamp() -> str:
    """Hash of what the extension is compiled from: every C file in csrc/, this script and
    extensions.py (its builder)."""
    files = [*sorted(CSRC.glob("*.[ch]")), Path(__file__).resolve(), HERE / "extensions.py"]
    return ext.source_stamp(files, ROOT)


# What the extension's own C includes (the declarations cdef'd below)
HEADERS = '#include "plant.h"\n#include "link.h"\n#include "dxl_bus.h"\n#include "engine.h"'

# The headers cffi reads, in order: plant.h's includes first (it uses their types), link.h
# before dxl_bus.h (the bus holds its link)
CDEF_HEADERS = ("servo_law.h", "imu_model.h", "plant.h", "link.h", "dxl_bus.h", "engine.h")

# The C files of the extension, in csrc/
SOURCES = (
    "plant.c",
    "plant_generated.c",
    "drivetrain.c",
    "imu_error.c",
    "omniwheel.c",
    "dxl_bus.c",
    "link.c",
    "engine.c",
)


def make_builder(
    module_name: str = "omburo.sim_hw._plant", absolute: bool = False, sanitize: bool = False
) -> cffi.FFI:
    """The builder; ``absolute`` paths for builds outside the checkout's root, ``sanitize``
    for ASan and UBSan (extensions.SANITIZE)."""
    return ext.cffi_builder(
        module_name,
        headers=[CSRC / h for h in CDEF_HEADERS],
        includes=HEADERS,
        sources=[CSRC / n for n in SOURCES],
        include_dirs=[CSRC],
        flags=["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-ffp-contract=off"],
        libraries=["m"],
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
    raise SystemExit(ext.out_of_tree_main(sys.modules[__name__], "omburo.sim_hw._plant"))
