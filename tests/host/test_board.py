"""``omburo run --target board`` (host/targets/board.py) and ``omburo monitor`` commands,
against pty stand-ins and against the virtual board (sim_hw/avr/virtual_board.py)."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import pty
import select
import shutil
import signal
import subprocess
import sys
import termios
import threading
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest

from omburo.host.experiments.scenarios import Scenario, station_keeping
from omburo.host.firmware.telemetry import SYNC, fletcher, velocity_command
from omburo.host.targets import make_target
from omburo.host.targets.board import _Commands, board_sim_hw_args
from omburo.host.targets.robot import robot_for, sim_hw_args
from omburo.sim_hw.avr.virtual_board import PTY_DXL_TIMEOUT_US
from omburo.sim_hw.runtime.client import SimHwProcess

ROOT = Path(__file__).resolve().parents[2]
OMBURO = [sys.executable, "-m", "omburo.host.cli"]
# simavr on a loaded two-core machine: the board's servo replies travel two pty hops and
# sim-hw's real-time loop; at the default 1.6 ms bulk timeout a late reply trips the
# firmware's servo timeout (docs/hil.md, "Timing budget"). The bench option of the build
# gives them 7 ms, as a USB adapter at latency_timer 1 needs (docs/hil.md).
DXL_TIMEOUT_US = PTY_DXL_TIMEOUT_US  # the virtual board's own build (docs/hil.md)
needs_avr = pytest.mark.skipif(shutil.which("avr-gcc") is None, reason="needs avr-gcc")


def _pair() -> tuple[int, int, str]:
    master, slave = pty.openpty()
    for fd in (master, slave):
        tty.setraw(fd, termios.TCSANOW)
    return master, slave, os.ttyname(slave)


@contextlib.contextmanager
def _ptys(n: int) -> Iterator[list[tuple[int, int, str]]]:
    pairs = [_pair() for _ in range(n)]
    try:
        yield pairs
    finally:
        for m, s, _ in pairs:
            os.close(m)
            os.close(s)


def test_board_gives_sim_hw_the_scenarios_robot() -> None:
    """The device fields of a scenario reach sim-hw as the host target gives them (the same
    sim_hw_args), on the given ports, with the state log beside."""
    sc = station_keeping().with_(
        pushes=station_keeping().pushes, device_faults=("servo_mute:1@0.5",),
        byte_faults=(("dxl_tx", "corrupt=0.01"),), profile="realistic,-battery",
    )  # fmt: skip
    args = board_sim_hw_args(sc, 3, "/dev/A", "/dev/B", "state/s.bin", "r.toml")
    assert "--profile=realistic,-battery" in args
    assert args[: len(sim_hw_args(robot_for(sc, 3)))] == sim_hw_args(robot_for(sc, 3))
    assert args[-4:] == ["--dxl-port=/dev/A", "--imu-port=/dev/B", "--state-log=state/s.bin",
                         "--robot=r.toml"]  # fmt: skip


def test_commands_follow_the_scenarios_velocity() -> None:
    """SET_VELOCITY goes out when the reference changes, once; nothing without a reference."""
    sc = Scenario("v", 1.0, velocity=lambda t: (0.1, 0.0) if t >= 0.5 else (0.0, 0.0))
    c = _Commands(sc)
    assert c.due(0.0) == b""  # the board starts at zero
    assert c.due(0.5) == velocity_command(0.1, 0.0)
    assert c.due(0.6) == b""
    assert _Commands(station_keeping()).due(0.0) == b""


def _run_board(*ports: str, extra: tuple[str, ...] = ()) -> subprocess.CompletedProcess[str]:
    names = ("--board-port", "--dxl-port", "--imu-port")
    args = [a for n, p in zip(names, ports, strict=True) for a in (n, p)]
    return subprocess.run([*OMBURO, "run", "station-keeping", "--target", "board", *args,
                           "--duration", "2", *extra],
                          capture_output=True, text=True, timeout=90)  # fmt: skip


@pytest.mark.parametrize("which", [0, 1, 2])
def test_an_unplugged_port_is_one_line_naming_it(which: int) -> None:
    with _ptys(3) as pairs:
        ports = [p for _, _, p in pairs]
        ports[which] = "/dev/ttyUSB-unplugged"
        proc = _run_board(*ports)
    option = ("--board-port", "--dxl-port", "--imu-port")[which]
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and f"{option} /dev/ttyUSB-unplugged" in proc.stderr


def test_a_board_that_does_not_answer_is_refused() -> None:
    """A silent port (nothing writes to it): refused within the answer timeout, one line."""
    with _ptys(3) as pairs:
        start = time.monotonic()
        proc = _run_board(*(p for _, _, p in pairs))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "does not answer" in proc.stderr and pairs[0][2] in proc.stderr
    assert time.monotonic() - start < 30  # 3 s to answer, plus start-ups: never a hang


def test_a_board_of_another_schema_is_refused() -> None:
    """A board that sends well-formed frames of another layout (version 1, no schema hash)."""
    body = SYNC + bytes((67, 1)) + bytes(66)
    old = body + fletcher(body).to_bytes(2, "big")
    with _ptys(3) as pairs:
        stop = threading.Event()

        # Non-blocking: once the run has refused the board and closed the port, nobody reads,
        # the pty's buffer fills and a blocking write would never return (nor this test).
        os.set_blocking(pairs[0][0], False)

        def board() -> None:
            while not stop.is_set():
                with contextlib.suppress(OSError):  # BlockingIOError: a full buffer, skipped
                    os.write(pairs[0][0], old)
                time.sleep(0.008)

        th = threading.Thread(target=board, daemon=True)
        th.start()
        try:
            proc = _run_board(*(p for _, _, p in pairs))
        finally:
            stop.set()
            th.join(timeout=5)
    assert not th.is_alive(), "the fake board's writer did not stop"
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "another telemetry schema" in proc.stderr and pairs[0][2] in proc.stderr


def test_port_options_need_the_board_target() -> None:
    proc = subprocess.run([*OMBURO, "run", "station-keeping", "--target", "sil", "--dxl-port",
                           "/dev/x"], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2 and "only with --target board" in proc.stderr


def test_the_board_target_refuses_by_name_before_any_port_is_opened() -> None:
    with pytest.raises(ValueError, match="--board-port: required"):
        make_target("board").run(station_keeping().with_(duration_s=1.0))


# -- against the virtual board ---------------------------------------------------------
@pytest.fixture(scope="module")
def bench_elf() -> Path:
    """The firmware with the bench's bus timeout (make firmware DXL_TIMEOUT_US=...)."""
    subprocess.run(["make", "--no-print-directory", "-s", "firmware",
                    f"DXL_TIMEOUT_US={DXL_TIMEOUT_US}"], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    return ROOT / "build" / f"avr-dxl{DXL_TIMEOUT_US}" / "omburo.elf"


@contextlib.contextmanager
def virtual_board(elf: Path | None) -> Iterator[tuple[subprocess.Popen[str], dict[str, str]]]:
    """The virtual board running ``elf`` (None: its default image, issue 28)."""
    # SCHED_FIFO where permitted: a loaded machine would otherwise leave simavr behind
    image = [] if elf is None else ["--elf", str(elf)]
    vb = subprocess.Popen([*OMBURO, "virtual-board", *image, "--rt-priority", "40"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert vb.stdout is not None
        ports = json.loads(vb.stdout.readline())
        yield vb, ports
    finally:
        if vb.poll() is None:
            vb.send_signal(signal.SIGINT)
            try:
                vb.wait(timeout=10)
            except subprocess.TimeoutExpired:
                vb.kill()
                vb.wait()


def _wait_for(fd: int, text: str, timeout: float) -> bool:
    """Whether ``text`` appears in what ``fd`` gives within ``timeout`` seconds."""
    seen = b""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        ready, _, _ = select.select([fd], [], [], left)
        chunk = os.read(fd, 4096) if ready else b""
        if ready and not chunk:
            return False  # the writer has gone
        seen += chunk
        if text.encode() in seen:
            return True
    return False


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@needs_avr
@pytest.mark.slow
@pytest.mark.realtime
def test_station_keeping_on_the_virtual_board_in_real_time(bench_elf: Path, tmp_path) -> None:
    """The done-when of issue 15: the project's ELF in the virtual board, sim-hw on its bus
    and IMU ptys (started by the run), the run on its telemetry pty for 20 s of wall clock:
    the board arms, the robot stays up, metrics and the log are written, and afterwards no
    process is left (the run's sim-hw, and the virtual board after SIGINT). The board with
    its defaults (issue 28: they put the firmware into servo_timeout): its image is the
    build for ptys, bench_elf, made by the fixture beforehand so no make runs on the clock."""
    log = tmp_path / "board.csv"
    with virtual_board(None) as (vb, ports):
        proc = subprocess.run(
            [*OMBURO, "run", "station-keeping", "--target", "board",
             "--board-port", ports["telemetry"], "--dxl-port", ports["dynamixel"],
             "--imu-port", ports["imu"], "--duration", "20", "--json", "--log", str(log)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        vb.send_signal(signal.SIGINT)
        assert vb.wait(timeout=10) == 0
        vb_err = vb.stderr.read() if vb.stderr else ""
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert r["target"] == "board" and r["clock"] == "realtime"
    assert r["armed_s"] is not None and r["firmware"]["app_state"] == "run", (r, vb_err)
    # balanced: far from the 45 degrees the metrics call a fall, no fault, and the wheel
    # kept near where it started (a wide bound: real time on a loaded machine is noisy)
    assert not r["fell"] and r["max_tilt_deg"] < 15.0 and r["faults"] == []
    assert r["final_distance_m"] < 0.5
    rows = list(csv.DictReader(log.open()))
    assert len(rows) == r["firmware"]["telemetry_frames"]
    # Frames, judged on the board's own clock (t_s is the frame's t_us), which simavr keeps
    # cycle-exact whatever the machine's load, not on the wall clock's 20 s. Built (seq, +1
    # per frame): one per control step, a step per 8 ms period of board time, but for the
    # periods whose IMU packet came less than half a period after the last step (sim-hw
    # paces the IMU by the wall clock; on a loaded machine packets bunch): the firmware
    # skips that step and counts it, imu_early (firmware/options.h). So the periods without a
    # frame are at most imu_early, and the first and last periods cut by the log's ends.
    board_s = float(rows[-1]["t_s"]) - float(rows[0]["t_s"])
    built = (int(rows[-1]["seq_count"]) - int(rows[0]["seq_count"])) % 65536 + 1
    periods, early = board_s * 125, r["firmware"]["counters"]["imu_early"]
    assert built >= periods - early - 2, f"{built} frames in {periods:.0f} periods, {early} early"
    # Received: the reader shares the machine; the board drops what its pty cannot take, as
    # a Mega's USB bridge drops what the PC does not read. Measured: at a load of 9.5 on 2
    # cores (the run niced) 253 of 2483 frames lost (10 %), the reader at 0.81 of real
    # time. A fifth allowed: a link that loses every other frame, or a decoder that refuses
    # frames, still fails.
    assert len(rows) >= 0.8 * built, f"{len(rows)} of {built} frames received"
    # and paced: the chip ran at least half of the 20 s of wall clock (19.99 s of it at load
    # 9.5: the virtual board runs at real-time priority where permitted)
    assert board_s > 10.0, f"the board ran {board_s:.1f} s of its time in 20 s of wall clock"
    from test_first_hour import documented_columns  # tests/host is on sys.path (pytest)

    assert list(rows[0]) == documented_columns("board")  # docs/logs.md's board column
    assert _gone(r["sim_hw_pid"]), "sim-hw outlived the run"
    assert "reset (DTR dropped" in vb_err


@needs_avr
@pytest.mark.slow
@pytest.mark.realtime
def test_sigint_ends_the_run_and_its_sim_hw(bench_elf: Path) -> None:
    """Ctrl-C during a board run: one line, exit 130, sim-hw gone, the board disarmed."""
    with virtual_board(bench_elf) as (vb, ports):
        run = subprocess.Popen(
            [*OMBURO, "run", "station-keeping", "--target", "board",
             "--board-port", ports["telemetry"], "--dxl-port", ports["dynamixel"],
             "--imu-port", ports["imu"], "--duration", "30", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert vb.stderr is not None
        # the run has started sim-hw and reset the board (a run that died first: no hang)
        assert _wait_for(vb.stderr.fileno(), "reset (DTR dropped", 30.0), run.poll()
        children = subprocess.run(["pgrep", "-P", str(run.pid)], capture_output=True,
                                  text=True).stdout.split()  # fmt: skip
        time.sleep(1.0)  # the boot, a moment of the run
        run.send_signal(signal.SIGINT)
        _, err = run.communicate(timeout=30)
        assert run.returncode == 130 and err.count("\n") == 1 and "interrupted" in err, err
        assert children and all(_gone(int(p)) for p in children)
        # the board is left with its torque off (FAULT): the DISARM, or, had it come too
        # late on a loaded machine, the servos' silence once sim-hw stopped
        mon = subprocess.run([*OMBURO, "monitor", ports["telemetry"], "--duration", "0.5",
                              "--json"], capture_output=True, text=True, timeout=60)  # fmt: skip
        summary = json.loads(mon.stdout.splitlines()[-1])
        assert summary["last"]["app_state_name"] == "fault", summary["last"]
        assert summary["last"]["t_s"] < 20.0, "the board was not reset by the run"


@needs_avr
@pytest.mark.slow
@pytest.mark.realtime
def test_monitor_sends_commands_and_prints_json_lines(bench_elf: Path) -> None:
    """``omburo monitor --json --reset --velocity``: one JSON line per frame and per command
    and the summary last; the reset restarts the board (frame numbers start again) and the
    reference reaches it; a DISARM from stdin puts it in FAULT with code command."""
    with (
        virtual_board(bench_elf) as (_vb, ports),
        SimHwProcess([f"--dxl-port={ports['dynamixel']}", f"--imu-port={ports['imu']}"]),
    ):
        mon = subprocess.Popen(
            [*OMBURO, "monitor", ports["telemetry"], "--duration", "4", "--json", "--reset",
             "--velocity", "0.1,0", "--stdin"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert mon.stdin is not None and mon.stdout is not None
        head = []
        for line in mon.stdout:  # until the board runs (armed, after the reset's boot)
            head.append(line)
            if '"app_state_name": "run"' in line:
                break
        mon.stdin.write("disarm\nbogus\n")
        mon.stdin.close()
        # (not communicate(): it reads the pipe's descriptor past what stdout has buffered)
        out = mon.stdout.read()
        err = mon.stderr.read() if mon.stderr else ""
        mon.wait(timeout=60)
    assert mon.returncode == 0, err
    lines = [json.loads(x) for x in [*head, *out.splitlines()]]
    summary = lines[-1]
    sent = [x["sent"] for x in lines[:-1] if "sent" in x]
    assert sent == ["reset", "velocity", "disarm"] == [s["sent"] for s in summary["sent"]]
    frames = [x["frame"] for x in lines if "frame" in x]
    assert len(frames) == summary["frames"] > 100
    assert frames[0]["seq"] < 50  # counted from the reset
    assert frames[-1]["app_fault_name"] == "command" and frames[-1]["app_state_name"] == "fault"
    assert "stdin: 'bogus'" in err
    # the rows of the shared log layout (docs/logs.md), with the frame number
    assert set(frames[0]) >= {"seq", "t_s", "app_state_name", "imu_pitch_rad"}


def test_the_state_log_carries_the_plants_position_with_the_slid_distance(tmp_path) -> None:
    """The board target's positions come from sim-hw's state log: the plant's wheel_xy (the
    rolling constraint plus how far the contact has slid), which the 8 state values alone
    do not give; read_state_log reads back exactly the record written."""
    from omburo.host.targets.board import read_state_log
    from omburo.sim_hw.devices.engine import EngineConfig
    from omburo.sim_hw.plant.omniwheel import Omniwheel, WheelSlip
    from omburo.sim_hw.runtime.device_process import STATE_LOG_FIELDS, DeviceProcess

    cfg = EngineConfig(omniwheel=Omniwheel(slip=WheelSlip(enabled=True)))
    path = tmp_path / "state.bin"
    proc = DeviceProcess(cfg, state_log=str(path))
    try:
        plant = proc.engine.plant
        plant.set_slip((0.0, 0.0), (0.012, -0.003))  # slid 12 mm in x, -3 mm in y
        proc.log_state(123.5)
    finally:
        proc.close()
    (rec,) = read_state_log(path)
    assert len(rec) == STATE_LOG_FIELDS
    state = [float(v) for v in proc.engine.state]
    assert rec[0] == 123.5 and list(rec[2:10]) == state
    assert tuple(rec[11:13]) == plant.wheel_xy(state)  # bit for bit: float64 both ways
    assert rec[11] - cfg.params.R * (state[0] + state[2]) == pytest.approx(0.012, abs=1e-12)
