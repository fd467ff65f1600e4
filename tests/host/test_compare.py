"""``omburo compare`` (host/experiments/compare.py): firmware side by side in simavr."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from omburo.host.experiments import compare

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "paper-controller"

needs_avr = pytest.mark.skipif(
    shutil.which("avr-g++") is None, reason="needs Debian's gcc-avr and arduino-core-avr"
)


def test_firmwares_pair_each_robot_file_with_its_image() -> None:
    fws = compare.firmwares([Path("a/x.elf"), Path("b/y.elf")], [Path("x.toml"), Path("y.toml")])
    assert [(f.label, f.elf, f.robot) for f in fws] == [
        ("omburo", None, None),  # this project's first, with its own wiring
        ("x", Path("a/x.elf"), Path("x.toml")),
        ("y", Path("b/y.elf"), Path("y.toml")),
    ]
    assert [f.robot for f in compare.firmwares([Path("x.elf")], [])] == [None, None]
    with pytest.raises(ValueError, match="--robot: one per --elf"):
        compare.firmwares([Path("x.elf"), Path("y.elf")], [Path("x.toml")])
    with pytest.raises(ValueError, match="same name"):
        compare.firmwares([Path("a/x.elf"), Path("b/x.elf")], [])
    held = compare.firmwares([Path("x.elf")], [], [0.0, 0.3])
    assert [f.hold_s for f in held] == [0.0, 0.3]
    assert [f.hold_s for f in compare.firmwares([Path("x.elf")], [], [0.3])] == [0.3, 0.3]
    with pytest.raises(ValueError, match="--hold-s: one for all or one per firmware"):
        compare.firmwares([Path("x.elf")], [], [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="nothing to compare"):
        compare.firmwares([], [], ours=False)


@pytest.fixture(scope="module")
def paper_elf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from omburo.host.arduino.sketch import build_sketch

    return build_sketch(EXAMPLE, tmp_path_factory.mktemp("paper")).elf


@needs_avr
def test_one_table_with_a_column_per_firmware_and_refusals_in_their_cells(
    paper_elf: Path, tmp_path: Path
) -> None:
    """Both firmwares run station keeping (2 s, the same robot and seed); the paper's
    controller has no command port, so velocity tracking is refused in its cell, not run,
    while this project's runs it. One figure per experiment."""
    fws = compare.firmwares([paper_elf], [EXAMPLE / "robot.toml"], [0.0, 0.3])
    r = compare.compare(fws, ["station-keeping", "velocity-tracking"], duration=2.0,
                        out=tmp_path)  # fmt: skip
    sk, vt = r["experiments"]
    assert set(sk["results"]) == {"omburo", "paper-controller"}
    assert all("refused" not in v for v in sk["results"].values())
    assert "refused" in vt["results"]["paper-controller"]
    assert "refused" not in vt["results"]["omburo"]
    text = compare.table(r)
    assert "| omburo | paper-controller | paper |" in text
    assert "telemetry_usart" in text  # the refusal's reason, in the cell
    assert all(Path(e["plot"]).is_file() for e in r["experiments"])


def test_a_robot_file_count_that_does_not_pair_is_one_line(tmp_path: Path) -> None:
    elf = tmp_path / "x.elf"
    elf.write_bytes(b"")
    out = subprocess.run(
        [sys.executable, "-m", "omburo.host.cli", "compare", "--elf", str(elf), "--elf",
         str(elf), "--robot", str(EXAMPLE / "robot.toml")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2 and "--robot" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.skipif(
    shutil.which("avr-gdb") is None or shutil.which("avr-gcc") is None,
    reason="needs Debian's gdb-avr and gcc-avr",
)
def test_gdb_holds_the_run_until_avr_gdb_attaches_and_continues(tmp_path: Path) -> None:
    """``compare --gdb PORT``: the run's chip waits at its reset vector for avr-gdb (batch
    mode), which stops it at the control step and reads a variable by its ELF name; once
    the debugger quits, the comparison finishes with the run's cell. Planted bug: the port
    not handed to the target (the run does not wait: gdb finds no stub)."""
    import socket
    import threading

    from omburo.host.targets.simavr import build_elf

    elf = tmp_path / "fw.elf"  # a copy: another test's `make firmware` may relink the ELF
    shutil.copyfile(build_elf(), elf)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    fws = compare.firmwares([elf], [], ours=False)
    done: dict[str, object] = {}
    thread = threading.Thread(
        target=lambda: done.update(r=compare.compare(fws, ["station-keeping"], duration=0.3,
                                                     gdb=port)),
        daemon=True,
    )  # fmt: skip
    thread.start()
    gdb = subprocess.run(
        ["avr-gdb", "-q", "-batch", "-nx", "-ex", "set tcp connect-timeout 120",
         "-ex", f"target remote 127.0.0.1:{port}", "-ex", "break omb_core_step",
         "-ex", "continue", "-ex", "print app.seq", str(elf)],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    thread.join(timeout=120)  # gdb quit: the stub lets the chip run on, the run finishes
    assert not thread.is_alive()
    out = gdb.stdout
    assert "0x00000000 in __vectors ()" in out, out + gdb.stderr  # held until attached
    assert "Breakpoint 1, omb_core_step" in out, out + gdb.stderr
    (sk,) = done["r"]["experiments"]  # type: ignore[index]
    assert "refused" not in sk["results"]["fw"]
