"""The actuation mode host/gains.toml does not choose, built beside the one it does.

``motor.mode`` decides what the firmware is built for (firmware/core/gains_generated.h,
``OMB_ACTUATION_WHEEL``). The other mode's law has tests of its own (marked ``torque_law`` or
``wheel_law``, tests/conftest.py), which must run whatever the default is. So each mode gets
its own generated header, from the same file with only ``motor.mode`` replaced
(:func:`omburo.host.design.inputs.load_inputs` ``mode=``), into
``build/modes/MODE/core/gains_generated.h`` (never tracked: generated from gains.toml).

With ``OMBURO_ACTUATION=MODE`` (:data:`ENV`) in the environment, the firmware's cffi
extension is compiled with that header in place of the checkout's (host/firmware/build.py:
``-include`` of it, whose include guard then keeps the checkout's out) into the build cache
(build/ffi/, once per source stamp) and every import of the firmware's C in that process and
its children takes it; the C programs the tests build (tests/firmware/avr_vectors.py) take
the same flags (:func:`cflags`). ``make test-modes`` writes both headers
(``python -m omburo.host.design.variant``, which prints the mode the file does not choose)
and runs the tests of that mode's law on its build.

This module uses only the standard library at import: the firmware's build script loads it
by path while pip builds the package.
"""

from __future__ import annotations

import argparse
import os
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MODES = ("torque", "wheel")
ENV = "OMBURO_ACTUATION"
"""The environment variable naming the actuation mode to build the firmware's C for."""


def header_path(mode: str) -> Path:
    """Where the generated header of ``mode``'s variant goes (under build/)."""
    return ROOT / "build" / "modes" / mode / "core" / "gains_generated.h"


def file_mode() -> str:
    """The mode host/gains.toml chooses (``motor.mode``, default ``"torque"``)."""
    with open(ROOT / "host" / "gains.toml", "rb") as fh:
        return str(tomllib.load(fh).get("motor", {}).get("mode", "torque"))


def requested() -> str | None:
    """The mode :data:`ENV` asks for, or None when unset.

    Raises
    ------
    ValueError
        :data:`ENV` names no mode.
    """
    mode = os.environ.get(ENV)
    if not mode:
        return None
    if mode not in MODES:
        raise ValueError(f"{ENV}={mode!r}: one of {', '.join(MODES)}")
    return mode


def variant_header() -> Path | None:
    """The header the firmware's C is built with in place of the checkout's: that of the mode
    :data:`ENV` asks for, or None (the checkout's own).

    Raises
    ------
    FileNotFoundError
        The variant's header was not written, or is older than host/gains.toml.
    """
    mode = requested()
    if mode is None:
        return None
    header = header_path(mode)
    toml = ROOT / "host" / "gains.toml"
    if not header.is_file() or header.stat().st_mtime < toml.stat().st_mtime:
        raise FileNotFoundError(
            f"{ENV}={mode}: {header.relative_to(ROOT)} is missing or older than host/gains.toml: "
            "write it with `python -m omburo.host.design.variant` (make test-modes does)"
        )
    return header


def cflags() -> list[str]:
    """The compiler flags that build the firmware's C for :data:`ENV`'s mode (none when unset)."""
    header = variant_header()
    return [] if header is None else ["-include", str(header)]


def write(mode: str) -> Path:
    """Write ``mode``'s header from host/gains.toml (only if its text changed); its path."""
    from omburo.host.design import gains

    text = gains.render_header(gains.design(gains.load_inputs(mode=mode)))
    path = header_path(mode)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.is_file() or path.read_text() != text:
        path.write_text(text)
    else:
        path.touch()  # current: newer than gains.toml (variant_header's check)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m omburo.host.design.variant",
                                 description=__doc__.splitlines()[0])  # fmt: skip
    ap.parse_args(argv)
    if requested() is not None:
        print(f"unset {ENV}: the headers are designed on the checkout's build", file=sys.stderr)
        return 2
    for mode in MODES:
        write(mode)
    print(next(m for m in MODES if m != file_mode()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
