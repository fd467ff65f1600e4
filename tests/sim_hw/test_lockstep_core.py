"""LockstepCore (sim_hw/runtime/lockstep.py): what a lockstep request does to the devices, the same
called directly (a runner's own process) as through the device process's control socket."""

from __future__ import annotations

import math
import os

import pytest

from omburo.protocol import dynamixel as dxl
from omburo.protocol import mip
from omburo.sim_hw.devices.engine import Engine
from omburo.sim_hw.runtime.cli import add_arguments, config_from_args
from omburo.sim_hw.runtime.client import LockstepClient, SimHwProcess
from omburo.sim_hw.runtime.device_process import Devices
from omburo.sim_hw.runtime.lockstep import (
    ADVANCE_STATE_AT_T,
    ADVANCE_UNTIL_OUTPUT,
    LockstepCore,
    brief_snapshot,
)

ARGS = ["--lockstep", "--seed", "6", "--theta0-deg", "2,-1", "--profile", "realistic"]
SETUP = (
    mip.filter_message_format([(0x05, 4), (0x0E, 4)])
    + mip.stream_enable(mip.StreamDevice.FILTER)
    + mip.resume()
)


def _script():
    """The runner's kinds of advance: (t, state_at or None, dxl bytes, imu bytes, flags),
    built as it goes from the answers' times and quiet (``step``)."""
    t = 0.02
    for k in range(30):
        req = dxl.bulk_read([(1, 36, 8), (2, 36, 8)]) if k % 2 else b""
        if k % 5 == 3:
            req += dxl.sync_write(71, 2, {1: b"\x10\x00", 2: b"\x20\x04"})
        answer = yield t + 0.004, None, (t, req), ADVANCE_UNTIL_OUTPUT | ADVANCE_STATE_AT_T
        t, quiet = answer
        if quiet > t + 0.004:  # the runner's skipped advance: state_at on the way
            t, _ = yield t + 0.008, t + 0.004, (t, b""), ADVANCE_UNTIL_OUTPUT


def _direct() -> list:
    core = LockstepCore(Devices(config_from_args(_parsed(ARGS)), quiet=True))
    first = core.advance(0.02, imu=[(0.0, SETUP)], snapshot=Engine.snapshot)
    out = [(first.t, first.dxl, first.imu, first.dxl_times, first.imu_times, first.state)]
    script = _script()
    step = next(script)
    while True:
        t, t_at, (start, req), flags = step
        r = core.advance(t, math.nan if t_at is None else t_at, [(start, req)], (), flags,
                         Engine.snapshot)  # fmt: skip
        out.append((r.t, r.dxl, r.imu, r.dxl_times, r.imu_times, r.state_at, r.state, r.quiet))
        try:
            step = script.send((r.t, r.quiet))
        except StopIteration:
            break
    out.append(core.state())
    return out


def _read_n(fd: int, n: int) -> bytes:
    import select

    buf = b""
    while len(buf) < n:
        assert select.select([fd], [], [], 5.0)[0]
        buf += os.read(fd, n - len(buf))
    return buf


def _served() -> list:
    import termios
    import tty

    with SimHwProcess(ARGS, fork=True) as p:
        fds = []
        for key in ("dynamixel", "imu"):
            fd = os.open(p.info[key], os.O_RDWR | os.O_NOCTTY)
            tty.setraw(fd, termios.TCSANOW)
            fds.append(fd)
        fd_d, fd_i = fds
        with LockstepClient(p.info["control"]) as client:
            os.write(fd_i, SETUP)
            rep = client.advance(0.02, imu=[[0.0, len(SETUP)]], times=True)
            out = [(rep["t"], _read_n(fd_d, rep["dxl"]), _read_n(fd_i, rep["imu"]),
                    rep["dxl_times"], rep["imu_times"], rep["state"])]  # fmt: skip
            script = _script()
            step = next(script)
            while True:
                t, t_at, (start, req), flags = step
                os.write(fd_d, req)
                rep = client.advance(t, dxl=[[start, len(req)]], times=True,
                                     until_output=bool(flags & ADVANCE_UNTIL_OUTPUT),
                                     state="at_t" if flags & ADVANCE_STATE_AT_T else "always",
                                     state_at=t_at)  # fmt: skip
                out.append((rep["t"], _read_n(fd_d, rep["dxl"]), _read_n(fd_i, rep["imu"]),
                            rep["dxl_times"], rep["imu_times"], rep.get("state_at"),
                            rep.get("state"), rep["quiet"]))  # fmt: skip
                try:
                    step = script.send((rep["t"], rep["quiet"]))
                except StopIteration:
                    break
            out.append(client.request(op="state"))
            client.request(op="stop")
        for fd in fds:
            os.close(fd)
    return out


def test_the_core_called_directly_answers_as_the_server() -> None:
    """Every byte, every arrival time, every snapshot (Engine.snapshot's, through JSON: its
    floats read back exactly), quiet and the final counts: the same."""
    direct, served = _direct(), _served()
    assert len(direct) == len(served) > 30
    for a, b in zip(direct, served, strict=True):
        assert a == b
    assert any(r[5] is not None for r in direct[1:-1])  # a state_at was taken
    assert sum(len(r[1]) for r in direct[1:-1]) > 300  # the servos answered


def test_the_core_refuses_before_anything_happens() -> None:
    core = LockstepCore(Devices(config_from_args(_parsed([])), quiet=True))
    core.advance(0.01)
    before = brief_snapshot(core.engine)
    for t, t_at, match in ((0.005, math.nan, "present time"), (math.inf, math.nan, "present"),
                           (100.0, math.nan, "at most"), (0.02, 0.03, "state_at"),
                           (0.02, 0.001, "state_at")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            core.advance(t, t_at, [(0.01, dxl.ping(1))])
    assert brief_snapshot(core.engine) == before
    assert core.engine.dxl_link.next_input_time() == math.inf  # no byte was fed
    with pytest.raises(TypeError):
        core.fault(3)
    with pytest.raises(ValueError, match="no servo"):
        core.fault("servo_mute", 9)


def _parsed(args: list[str]):
    import argparse

    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(args)
