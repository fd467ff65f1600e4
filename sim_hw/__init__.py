"""omburo.sim_hw: the simulated OmBURo, its plant model and its simulated devices."""

from omburo.sim_hw.ffi import extensions as _extensions

# Every import of the compiled plant and simavr harness, wherever it is written, gets a
# build of the checkout's sources (sim_hw/ffi/extensions.py), never a stale one.
_extensions.install_finder(
    {
        "omburo.sim_hw._plant": "omburo.sim_hw.ffi.plant_build",
        "omburo.sim_hw._simavr": "omburo.sim_hw.ffi.simavr_build",
    }
)
