"""The simulator's C under ASan and UBSan: the loader takes the out-of-tree build or fails.

``make test-sanitized`` builds ``_plant`` and ``_simavr`` (and the firmware) with the
sanitizers into ``build/asan`` and reruns the tests marked ``ffi`` or ``sim_c`` with
``OMBURO_FFI_DIR`` naming that folder (sim_hw/ffi/extensions.py). These tests check that this
is what happens: in that run the loaded builds are the sanitized ones and ASan does catch an
overflow in them; in every run a folder without a build, or with a build of other sources,
is refused in one line, never replaced by the installed, unsanitized build.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from omburo.sim_hw.ffi import extensions

HERE = Path(__file__).resolve().parent
OUTDIR = os.environ.get(extensions.OUT_OF_TREE_ENV)
SANITIZED_RUN = bool(OUTDIR) and "libasan" in os.environ.get("LD_PRELOAD", "")


def _python(code: str, env: dict[str, str], timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=timeout
    )


def _plain_env(**extra: str) -> dict[str, str]:
    """This process's environment without the sanitized run's settings, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in (extensions.OUT_OF_TREE_ENV,
                                                             "LD_PRELOAD")}  # fmt: skip
    env.update(extra)
    return env


def _is_sanitized(so: Path) -> bool:
    """An ASan and UBSan build: its dynamic symbols name the runtimes' entry points."""
    data = so.read_bytes()
    return b"__asan_init" in data and b"__ubsan_handle_" in data


@pytest.mark.parametrize(
    ("probe", "script"),
    [
        ("from omburo.sim_hw import _plant", "sim_hw/ffi/plant_build.py"),
        # sim_hw/avr/chip.py would otherwise build its own harness when the import fails
        ("from omburo.sim_hw.avr import chip; chip.load_ffi()", "sim_hw/ffi/simavr_build.py"),
    ],
)
def test_a_folder_without_the_build_is_refused_not_replaced(
    tmp_path: Path, probe: str, script: str
) -> None:
    done = _python(probe, _plain_env(OMBURO_FFI_DIR=str(tmp_path)))
    assert done.returncode != 0
    last = done.stderr.strip().splitlines()[-1]
    assert "OutOfTreeBuildError" in last and f"OMBURO_FFI_DIR={tmp_path}" in last
    assert script in last  # the command that builds it


def test_the_command_says_it_in_one_line_and_exits_2(tmp_path: Path) -> None:
    cmd = "from omburo.host.cli import main; raise SystemExit(main(['sil', '--help']))"
    done = _python(cmd, _plain_env(OMBURO_FFI_DIR=str(tmp_path)))
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "has no build of omburo.sim_hw._plant" in done.stderr


def test_a_build_of_other_sources_is_refused(tmp_path: Path) -> None:
    from omburo.sim_hw import _plant  # type: ignore[attr-defined]
    from omburo.sim_hw.ffi import plant_build  # type: ignore[attr-defined]

    loaded = Path(str(_plant.__file__))  # a build of the checkout's sources, as loaded here
    data = loaded.read_bytes()
    at = data.find(extensions.MARKER) + len(extensions.MARKER)
    assert data[at : at + extensions.STAMP_DIGITS].decode() == plant_build.source_stamp()
    other = data[:at] + b"0" * extensions.STAMP_DIGITS + data[at + extensions.STAMP_DIGITS :]
    (tmp_path / loaded.name).write_bytes(other)  # the same file, another stamp
    done = _python("from omburo.sim_hw import _plant", _plain_env(OMBURO_FFI_DIR=str(tmp_path)))
    assert done.returncode != 0
    last = done.stderr.strip().splitlines()[-1]
    assert "other C sources than the checkout's" in last and "0" * 16 in last


def test_an_out_of_tree_build_is_skipped_when_unchanged(tmp_path: Path) -> None:
    """The second build of the same sources and flags returns the first build's file."""
    from omburo.sim_hw.ffi import plant_build

    first = extensions.build_out_of_tree(plant_build, "omburo.sim_hw._plant", tmp_path, False)
    mtime = first.stat().st_mtime_ns
    again = extensions.build_out_of_tree(plant_build, "omburo.sim_hw._plant", tmp_path, False)
    assert again == first and again.stat().st_mtime_ns == mtime
    assert not _is_sanitized(first)
    assert extensions.stamp_of_file(first) == plant_build.source_stamp()


needs_sanitized_run = pytest.mark.skipif(
    not SANITIZED_RUN, reason="make test-sanitized (OMBURO_FFI_DIR and libasan preloaded)"
)


@needs_sanitized_run
def test_the_sanitized_builds_are_the_ones_loaded() -> None:
    from omburo.host.firmware import loader
    from omburo.sim_hw import _plant  # type: ignore[attr-defined]
    from omburo.sim_hw.avr import chip

    assert OUTDIR is not None
    for module in (_plant, chip.load_ffi(), loader._module):
        so = Path(str(module.__file__)).resolve()
        assert so.parent == Path(OUTDIR).resolve(), so
        assert _is_sanitized(so), so


@needs_sanitized_run
def test_asan_catches_an_overflow_in_the_plant() -> None:
    """A mass matrix written into 15 doubles instead of 16: a heap-buffer-overflow report.

    cffi keeps a small array in an object of Python's allocator; PYTHONMALLOC=malloc makes
    that a malloc block, whose red zone ASan watches.
    """
    probe = (
        "from omburo.sim_hw._plant import ffi, lib\n"
        "p = ffi.new('plant_params_t *')\n"
        "lib.plant_mass_matrix(p, ffi.new('double[4]'), ffi.new('double[15]'))\n"
    )
    done = _python(probe, {**os.environ, "PYTHONMALLOC": "malloc"})
    assert done.returncode != 0
    assert "AddressSanitizer: heap-buffer-overflow" in done.stderr
    assert "plant_mass_matrix" in done.stderr


def test_the_flags_have_one_definition() -> None:
    from omburo.host.firmware import build

    assert build.SANITIZE == list(extensions.SANITIZE)
    assert "-fno-sanitize-recover=all" in extensions.SANITIZE  # the first report ends a run


def test_the_simulators_tests_are_marked(pytestconfig: pytest.Config) -> None:
    """This file and the plant's tests carry sim_c (tests/conftest.py), so they run sanitized."""
    markers = pytestconfig.getini("markers")
    assert any(m.startswith("sim_c:") for m in markers)
