"""The engine's advance (sim_hw/csrc/engine.c with the bus, the links and the grid in C)
against recorded sessions (tests/vectors/engine_sessions.json): host bytes on both links
(firmware periods of SYNC WRITE and BULK READ; random valid and invalid bus packets with
writes to ID and Baud Rate, REG_WRITE of an ID then ACTION, factory resets, bad checksums
and garbage; MIP commands: idle, resume, formats, stream enable, polls, a baud change),
advances of both kinds and device faults of the servos and the IMU, on the ideal and the
realistic robot with a push and an incline, another IMU mounting, and byte faults on every
link. Each must give, to the bit, the output bytes and their arrival times, the answers of
advance_until_output, quiet_until, next_release_time and next_output_start after every
step, the snapshots, the servos' tables and motors and the counters that were recorded.

The ideal, realistic and mounted digests were recorded with the engine before its Python
reference was removed (commit 654fa6c: C loop and bus, ID and Baud Rate writes, factory
resets and servo faults handed to the Python bus and loop): the C alone gives what the two
gave together. A change meant to change a session records again (``python
tests/sim_hw/test_engine_c.py --record``) and says why in its commit.

Planted bugs: the status of an ID write sent from the new ID (dxl_bus.c, write_deferred
not restoring the old one) fails 9 of the 36 non-fault sessions; advance_until_output
started again from the top after Python served its final advance (engine.c, ENG_R_FINAL not
resumed) fails 13. (Its event hops, ENG_R_HOP_EVENTS and ENG_R_UNTIL, started again from
the iteration's top gave the same sessions: they are resumed all the same, as the loop's
order says.)
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from omburo.protocol import dynamixel as dxl
from omburo.sim_hw.devices.engine import DeviceFault, Engine, EngineConfig, Push
from omburo.sim_hw.devices.wire import ByteFaults
from omburo.sim_hw.plant.dynamics import Incline
from omburo.sim_hw.profile import Profile, apply_profile

pytestmark = [pytest.mark.ffi]

VECTORS = Path(__file__).resolve().parents[1] / "vectors" / "engine_sessions.json"

_STREAMING = EngineConfig(seed=3, imu_stream_at_startup=True, return_delay_value=0)
_REALISTIC = apply_profile(Profile.realistic(), _STREAMING)
CONFIGS = {
    "ideal": _STREAMING,
    "realistic": apply_profile(
        Profile.realistic(),
        replace(
            _STREAMING,
            pushes=(Push(0.03, 0.05, (4.0, -2.0, 0.0)),),
            incline=Incline(math.radians(3.0), 0.5),
        ),
    ),
    "mounted": replace(_REALISTIC, imu_mounting="z-up-x-forward"),
    "faulty": replace(
        _REALISTIC,
        dxl_rx_faults=ByteFaults(corrupt=0.02, delay=0.05),
        imu_rx_faults=ByteFaults(drop=0.05),
        dxl_tx_faults=ByteFaults(drop=0.01, insert=0.01, corrupt=0.01),
        imu_tx_faults=ByteFaults(delay=0.02, delay_s=1e-4),
    ),
}


def _apply(eng: Engine, op: list[Any]) -> float | None:
    """One step of a session: host bytes (hex, the gap before them), an advance (the time
    advance_until_output reached), or a fault."""
    match op:
        case ["dxl", data, gap]:
            eng.feed_dxl(bytes.fromhex(data), start=eng.t + gap)
        case ["imu", data, gap]:
            eng.feed_imu(bytes.fromhex(data), start=eng.t + gap)
        case ["until", dt]:
            return eng.advance_until_output(eng.t + dt)
        case ["adv", dt]:
            eng.advance_to(eng.t + dt)
        case ["fault", kind, dt, sid]:
            eng.inject(DeviceFault(eng.t + dt, kind, sid))
        case _:
            raise ValueError(f"unknown session step {op!r}")
    return None


def _digest(cfg: EngineConfig, ops: list[list[Any]]) -> str:
    eng = Engine(cfg)
    got: list[Any] = []
    for op in ops:
        if (reached := _apply(eng, op)) is not None:
            got.append(reached)
        got.append((
            eng.t, eng.k, eng.quiet_until(), eng.next_release_time(),
            eng.next_output_start(math.inf), eng.next_output_start(eng.t + 5e-4),
            eng.dxl_link.take_output(eng.t), eng.imu_link.take_output(eng.t), eng.snapshot(),
        ))  # fmt: skip
    got.append((
        [bytes(s.image) for s in eng.servos], [s.registered for s in eng.servos],
        [(s.temperature, s.tau, s.current_A, s.voltage_V, s.drive_state.as_dict())
         for s in eng.servos],
        eng.bus.stats.as_dict(), vars(eng.imu.stats), eng.imu.current,
        [(x.bytes_in, x.bytes_out, x.rx_overruns, x.tx_free, x.baud)
         for x in (eng.dxl_link, eng.imu_link)],
        eng.contact, eng.state.tolist(),
    ))  # fmt: skip
    return hashlib.sha256(repr(got).encode()).hexdigest()[:16]


RECORDED = json.loads(VECTORS.read_text())


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_the_sessions_run_as_recorded(name: str) -> None:
    sessions, expected = RECORDED["sessions"], RECORDED["sha256"][name]
    got = [_digest(CONFIGS[name], ops) for ops in sessions]
    differ = [i for i, (a, b) in enumerate(zip(got, expected, strict=True)) if a != b]
    assert not differ, (
        f"{name}: sessions {differ} differ from the recorded ones: if the change means to "
        "change them, record again (python tests/sim_hw/test_engine_c.py --record) and say "
        "why in the commit"
    )


def test_the_sessions_cover_what_the_c_took_over_from_python() -> None:
    """The recorded sessions hold the packets and faults the C once handed to Python."""
    packets = [bytes.fromhex(op[1]) for s in RECORDED["sessions"] for op in s if op[0] == "dxl"]
    stream = b"".join(packets)
    ins = dxl.Instruction
    assert bytes((ins.FACTORY_RESET,)) in {stream[i + 4 : i + 5] for i in _heads(stream)}
    kinds = {op[1] for s in RECORDED["sessions"] for op in s if op[0] == "fault"}
    assert {"servo_overload", "servo_mute", "imu_nan", "imu_stop_streaming"} <= kinds
    writes = [stream[i + 5] for i in _heads(stream) if stream[i + 4] == ins.WRITE]
    assert {3, 4} <= set(writes)  # ID and Baud Rate


def _heads(stream: bytes) -> list[int]:
    return [i for i in range(len(stream) - 5) if stream[i : i + 2] == b"\xff\xff"]


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    RECORDED["sha256"] = {
        name: [_digest(cfg, ops) for ops in RECORDED["sessions"]] for name, cfg in CONFIGS.items()
    }
    VECTORS.write_text(json.dumps(RECORDED, indent=1) + "\n")
