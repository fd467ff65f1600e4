"""Gains that take effect: after ``omburo design --write`` the next run uses the new header.

The checkout is copied (tracked files and the installed extensions) into a temporary
folder laid out as an installed package (``omburo/host``, ``omburo/sim_hw``, ...,
``omburo/firmware``), and the copy's ``omburo`` is run from there, without ``make setup``:
a gain is changed in the copy's ``gains.toml``, ``omburo design --write`` regenerates the
copy's ``gains_generated.h``, and the next ``omburo sil`` must rebuild the firmware's
extension from the copy (a note on stderr) and give other metrics; with no way to
rebuild, it must refuse in one line naming ``make setup``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from omburo.sim_hw.ffi import extensions

ROOT = Path(__file__).resolve().parents[2]
TOP = ("host", "protocol", "sim_hw", "firmware")

pytestmark = pytest.mark.slow


def _copy_checkout(dest: Path) -> Path:
    """Tracked files of the package folders and the built extensions, under dest/omburo."""
    files = subprocess.run(
        ["git", "ls-files", *TOP], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout.split()
    pkg = dest / "omburo"
    for rel in files:
        target = pkg / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, target)
    for so in [*ROOT.glob("host/_*.so"), *ROOT.glob("sim_hw/_*.so")]:
        shutil.copy2(so, pkg / so.relative_to(ROOT))
    (pkg / "__init__.py").write_text("")  # a regular package: wins over the editable finder
    return pkg


def _omburo(tmp: Path, *argv: str, env: dict[str, str] | None = None) -> Any:
    base = {k: v for k, v in os.environ.items() if k not in ("OMBURO_FFI_DIR", "LD_PRELOAD")}
    base.update({"PYTHONPATH": str(tmp), "OMBURO_FFI_CACHE": str(tmp / "cache")})
    base.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "omburo.host.cli", *argv],
        cwd=tmp,
        env=base,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _sil(tmp: Path) -> dict:
    done = _omburo(tmp, "sil", "station-keeping", "--duration", "1.5", "--json")
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _edit_and_write(pkg: Path, tmp: Path) -> None:
    toml = pkg / "host" / "gains.toml"
    text = toml.read_text()
    # half the angle weights (torque mode's gains) and 0.9 of the wheel law's pitch gain
    # (wheel mode's): another controller in either actuation mode
    old = "q = [400.0, 400.0, 4.0, 4.0, 1.0, 0.01]"
    assert old in text  # the line the test edits is still there
    text = text.replace(old, "q = [200.0, 200.0, 4.0, 4.0, 1.0, 0.01]")
    text, n = re.subn(r"^k_x = \[([0-9.eE+-]+)", lambda m: f"k_x = [{float(m[1]) * 0.9:.6g}",
                      text, count=1, flags=re.M)  # fmt: skip
    assert n == 1
    toml.write_text(text)
    done = _omburo(tmp, "design", "--write", "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["header"].endswith("gains_generated.h")


def test_design_write_takes_effect_on_the_next_run(tmp_path: Path) -> None:
    pkg = _copy_checkout(tmp_path)
    before = _sil(tmp_path)  # may itself rebuild if the install predates the stamps
    _edit_and_write(pkg, tmp_path)
    done = _omburo(tmp_path, "sil", "station-keeping", "--duration", "1.5", "--json")
    assert done.returncode == 0, done.stderr
    after = json.loads(done.stdout)
    # the note says what happened, on one line of stderr
    notes = [line for line in done.stderr.splitlines() if "omburo.host._firmware" in line]
    assert len(notes) == 1 and "rebuilt" in notes[0], done.stderr
    # the edited weights are another controller: the same seeded run must differ (the
    # lockstep SIL is deterministic, so any difference comes from the gains)
    # (max_tilt_deg is the initial 3 degrees either way; where the robot goes is not)
    assert after["final_position_m"] != before["final_position_m"]
    assert after["circle_diameter_m"] != before["circle_diameter_m"]
    # and the build that ran is stamped with the copy's edited sources
    cached = list((tmp_path / "cache").glob("firmware-*/**/_firmware*.so"))
    stamps = {extensions.stamp_of_file(p) for p in cached}
    spec = "import omburo.host.firmware.build as b; print(b.source_stamp())"
    want = subprocess.run(
        [sys.executable, "-c", spec],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(tmp_path)},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert want in stamps
    # a second run reuses that build silently
    again = _omburo(tmp_path, "sil", "station-keeping", "--duration", "1.5", "--json")
    assert again.returncode == 0 and "rebuilt" not in again.stderr
    assert json.loads(again.stdout)["final_position_m"] == after["final_position_m"]


def test_stale_extension_that_cannot_be_rebuilt_is_refused(tmp_path: Path) -> None:
    pkg = _copy_checkout(tmp_path)
    header = pkg / "firmware" / "core" / "gains_generated.h"
    header.write_text(header.read_text() + "/* edited */\n")
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")  # the cache cannot be made: no rebuild possible
    done = _omburo(tmp_path, "sil", "station-keeping", "--json", env={
        "OMBURO_FFI_CACHE": str(blocker / "ffi")})  # fmt: skip
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "make setup" in lines[0] and "Traceback" not in done.stderr
    assert done.stdout == ""


def test_the_stamp_check_compiles_nothing() -> None:
    """Every process that loads the firmware imports host/firmware/build.py for its stamp
    (sim_hw/ffi/extensions.py). That import built the package's FFI, which only the package
    build uses: the headers parsed and every firmware source compiled for its warnings, 3 to
    5 s of CPU in each such process, test subprocesses and workers included. The import and
    the stamp must start no compiler (nor any other program)."""
    probe = (
        "import subprocess\n"
        "calls = []\n"
        "for name in ('run', 'Popen', 'check_output', 'call'):\n"
        "    def spy(*a, _orig=getattr(subprocess, name), **k):\n"
        "        calls.append(a[0] if a else k.get('args'))\n"
        "        return _orig(*a, **k)\n"
        "    setattr(subprocess, name, spy)\n"
        "import omburo.host.firmware.build as b\n"
        "assert b.sources_present()\n"
        "b.source_stamp()\n"
        "print(calls)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=60
    )
    assert done.stdout.strip() == "[]", done.stdout
