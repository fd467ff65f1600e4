"""The actuation mode host/gains.toml does not choose, built beside it (host/design/variant.py).

`make test-modes` runs the other mode's law tests on that build; this checks that the build
is of that mode and the file's is not changed by it. Planted: the cffi build without the
variant's ``-include`` (host/firmware/build.py) gives the file's mode under
``OMBURO_ACTUATION`` and fails the first test.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from omburo.host.design import gains, variant

pytestmark = pytest.mark.slow  # a second build of the firmware's C (cached in build/ffi)

PROBE = "from omburo.host.firmware import facts; print(facts.ACTUATION_MODE)"


def _mode_of_build(mode: str | None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMBURO_FFI_DIR", "LD_PRELOAD", variant.ENV)}  # fmt: skip
    if mode is not None:
        env[variant.ENV] = mode
    return subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                          env=env, timeout=600)  # fmt: skip


def test_the_variant_build_is_of_the_mode_asked_for() -> None:
    other = next(m for m in variant.MODES if m != variant.file_mode())
    header = variant.write(other)
    # the same file's design, only motor.mode replaced
    assert header.read_text() == gains.render_header(gains.design(gains.load_inputs(mode=other)))
    assert f"motor.mode = '{other}'" in header.read_text()
    done = _mode_of_build(other)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [other]
    # without the variable the checkout's own build, of the file's mode
    done = _mode_of_build(None)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [variant.file_mode()]


def test_a_mode_that_is_not_one_is_refused() -> None:
    done = _mode_of_build("speed")
    assert done.returncode != 0 and "OMBURO_ACTUATION='speed'" in done.stderr
