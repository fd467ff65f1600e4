"""Only the compiled parts live here; everything else is in pyproject.toml."""

from setuptools import setup

setup(
    cffi_modules=[
        "host/firmware/build.py:ffibuilder",
        "sim_hw/ffi/plant_build.py:ffibuilder",
        "sim_hw/ffi/simavr_build.py:ffibuilder",  # needs libsimavr-dev (make setup installs it)
    ],
)
