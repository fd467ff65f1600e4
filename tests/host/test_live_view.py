"""The live view (``--foxglove``, host/live.py): a Foxglove WebSocket client connects on the
loopback, subscribes, and decodes what it is sent by the schemas the server advertised
(JSON for the log's channels, protobuf for the scene and the frame transforms)."""

from __future__ import annotations

import asyncio
import base64
import itertools
import json
import math
import os
import struct
import subprocess
import sys
import time
from typing import Any

import pytest

from omburo.host.experiments.logs import MCAP_CHANNELS, STATE_COLUMNS, channel_schema
from omburo.host.firmware.telemetry import COUNTER_NAMES, TelemetryFrame, encode_frame
from omburo.host.live import LiveView

# foxglove-sdk 0.30 answers only its successor of foxglove.websocket.v1, foxglove.sdk.v1
# (the same messages); a client offers both, as the Foxglove app does
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01  # binary opcode: u32 subscription id, u64 receive time, payload


def _decoder(channel: dict[str, Any]) -> Any:
    """A function from a message's payload to a dict, by the channel's advertised schema."""
    if channel["encoding"] == "json":
        assert channel["schemaEncoding"] == "jsonschema"
        return json.loads
    assert channel["encoding"] == "protobuf"
    from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory

    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return lambda data: json_format.MessageToDict(cls.FromString(data))


async def _listen(url: str, seconds: float, poke: Any = None) -> dict[str, Any]:
    """Connect, subscribe to every channel advertised, and collect for ``seconds`` (bounded:
    the loopback only, a receive timeout on every read): {topic: [decoded message]}.
    ``poke(messages)``, once subscribed: after the subscription, each message and each
    timeout, with what has come so far (it offers what the test wants served)."""
    import websockets

    out: dict[str, Any] = {"channels": {}, "messages": {}}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, compression=None,
                                  open_timeout=10) as ws:  # fmt: skip
        out["subprotocol"] = ws.subprotocol
        subs: dict[int, dict[str, Any]] = {}
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                raw = await asyncio.wait_for(ws.recv(), min(left, 0.5))
            except TimeoutError:
                if poke is not None and subs:
                    poke(out["messages"])
                continue
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "advertise":
                    new = []
                    for c in msg["channels"]:
                        sid = len(subs) + 1
                        subs[sid] = {"topic": c["topic"], "decode": _decoder(c)}
                        out["channels"][c["topic"]] = c
                        new.append({"id": sid, "channelId": c["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    if poke is not None:
                        poke(out["messages"])
                continue
            assert raw[0] == MESSAGE_DATA
            sid, _t_ns = struct.unpack_from("<IQ", raw, 1)
            sub = subs[sid]
            out["messages"].setdefault(sub["topic"], []).append(sub["decode"](raw[13:]))
            if poke is not None:
                poke(out["messages"])
    return out


def _frame(seq: int, pitch_q: int, enc: tuple[int, int]) -> TelemetryFrame:
    return TelemetryFrame(
        seq=seq, t_us=8000 * seq, theta=(pitch_q, -410), dtheta=(100, -50), enc_pos=enc,
        enc_speed=(5, 0x405), goal_torque=(120, 0x400 | 80), u=(512, -256), flags=0x0F,
        state=1, imu_step=6, dxl_step=21, core_mode=1, core_fault=0, app_fault=0,
        fault_id=0, fault_info=0, servo_error=(0, 0),
        counters=dict.fromkeys(COUNTER_NAMES, 3),
    )  # fmt: skip


def _angle_about(q: dict[str, float], axis: str) -> float:
    """The angle of a quaternion that rotates about one axis only."""
    return 2 * math.atan2(q.get(axis, 0.0), q.get("w", 0.0))


# In the parallel pass (it judges what came, not when): it once read "invalid opcode" there,
# the SDK's log lines written into the client's TCP stream by a publisher that logged to a
# descriptor it had closed (test_the_publisher_logs_on_its_own_stderr below).
def test_a_client_decodes_the_log_channels_and_the_pose_of_what_was_offered() -> None:
    view = LiveView(0)
    state = [0.05, -0.02, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0]

    def poke(messages: dict[str, list[Any]]) -> None:
        # the state and a frame's bytes, offered again until both have come, as a running
        # loop offers every period: the publisher drops what it drains before the server
        # has taken the subscription (nothing is kept for no client), which under load
        # happened to a single offer in 3 of 40 runs (the state never came)
        if not {"/state", "/telemetry"} <= messages.keys():
            view.offer_state(1.25, state, (0.12, -0.03))
            view.offer_telemetry(encode_frame(_frame(7, 819, (2048, 2100))))

    try:
        got = asyncio.run(_listen(view.url, 2.0, poke))
    finally:
        view.close()
    assert got["subprotocol"] in SUBPROTOCOLS
    for topic in MCAP_CHANNELS:  # the MCAP log's schemas, byte for byte
        c = got["channels"][topic]
        name, data = channel_schema(topic)
        assert (c["schemaName"], c["schema"]) == (name, data.decode())
    msgs = got["messages"]
    # the same state, once or more (offered until it came); the frame once (the publisher
    # sends a frame's sequence number once)
    want = {"t_s": 1.25, "x_m": 0.12, "y_m": -0.03, **dict(zip(STATE_COLUMNS, state, strict=True))}
    assert msgs["/state"] and all(st == want for st in msgs["/state"])
    (tel,) = msgs["/telemetry"]  # the frame's bytes, decoded on the publisher's thread
    assert tel["seq_count"] == 7 and tel["enc_pos_1_count"] == 2048
    assert tel["imu_pitch_rad"] == pytest.approx(819 / 8192)  # Q2.13
    assert msgs["/imu"][0]["imu_pitch_rad"] == tel["imu_pitch_rad"]
    assert msgs["/commands"][0]["goal_torque_1_word"] == 120
    # the scene: the wheel and the body, locked to frames the transforms pose
    scene = msgs["/scene"][0]
    assert {e["id"]: e["frameId"] for e in scene["entities"]} == {"wheel": "rim", "body": "body"}
    # the pose of the newest row of a drain: here the frame (both came in one drain) or
    # the state; each pitch about +Y (positive leans towards +X, docs/model.md)
    pitches = set()
    for m in msgs["/tf"]:
        tfs = {t["childFrameId"]: t for t in m["transforms"]}
        assert tfs["wheel"]["parentFrameId"] == "world"
        pitches.add(round(_angle_about(tfs["body"]["rotation"], "y"), 9))
    assert pitches <= {round(state[0], 9), round(819 / 8192, 9)} and pitches


def test_the_publisher_logs_on_its_own_stderr(capfd: pytest.CaptureFixture[str]) -> None:
    """The root logger's handler on a stream the forked publisher closes (as
    ``configure_logging`` binds it to a test's captured ``sys.stderr``): the SDK's INFO lines
    ("Registered client ...") must reach the publisher's own descriptor 2, with the parent's
    format, and not that stream's number, which the server's sockets reuse. Before: a
    client connected after ``omburo`` had run in the same pytest worker read those lines as
    WebSocket frames, "invalid opcode" (the decode test, 25 of 25 after the Monte Carlo's
    CLI test in the same worker). Planted: without ``_own_stdio`` no line reaches
    descriptor 2."""
    import logging

    root = logging.getLogger()
    saved = (root.handlers[:], root.level)
    r, w = os.pipe()
    stream = os.fdopen(w, "w")  # the parent's handler, on a descriptor the publisher closes
    logging.basicConfig(stream=stream, level=logging.INFO, format="parent: %(message)s",
                        force=True)  # fmt: skip
    try:
        view = LiveView(0)
        try:
            asyncio.run(_listen(view.url, 0.5))
        finally:
            view.close()
    finally:
        root.handlers[:] = saved[0]
        root.setLevel(saved[1])
        stream.close()
        os.close(r)
    err = capfd.readouterr().err
    assert "parent: Registered client 127.0.0.1:" in err, err


def test_the_pose_follows_the_state_and_the_encoders() -> None:
    from omburo.host.live import _Encoders, pose_of
    from omburo.sim_hw.plant.params import PAPER

    row = {"theta1_rad": 0.1, "theta2_rad": -0.2, "x_m": 1.0, "y_m": 2.0, "imu_pitch_rad": 9}
    assert pose_of(row, (5.0, 5.0)) == {"pitch": 0.1, "roll": -0.2, "x": 1.0, "y": 2.0}
    enc = _Encoders(PAPER)
    first = enc.xy({"enc_pos_1_count": 4090, "enc_pos_2_count": 10})
    # across the wrap: 4090 -> 5 is 11 counts forward, not 4085 back
    after = enc.xy({"enc_pos_1_count": 5, "enc_pos_2_count": 10})
    assert first is not None and after is not None
    again = _Encoders(PAPER)
    again.xy({"enc_pos_1_count": 4090, "enc_pos_2_count": 10})
    ahead = again.xy({"enc_pos_1_count": 4101, "enc_pos_2_count": 10})  # unwrapped alike
    assert after == pytest.approx(ahead) and after != pytest.approx(first)


@pytest.mark.realtime
def test_sim_hw_serves_the_falling_robot_live() -> None:
    """``omburo sim-hw --foxglove 0``, nobody on its bus: the body, tilted 3 degrees, falls,
    and a client sees the state at the control rate and the body's frame pitch with it."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "omburo.host.cli", "sim-hw", "--theta0-deg", "3,0",
         "--foxglove", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        url = None
        deadline = time.monotonic() + 60
        assert proc.stderr is not None
        while url is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            assert line, "sim-hw ended before its live view started"
            if "live view on " in line:
                url = line.split("live view on ")[1].split()[0]
        assert url is not None and url.startswith("ws://127.0.0.1:")  # loopback by default
        got = asyncio.run(_listen(url, 2.5))
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    states = got["messages"]["/state"]
    # PUBLISH_HZ (30) for ~2 s once subscribed; half of it on a loaded 2-core machine
    assert len(states) > 30
    pitch = [s["theta1_rad"] for s in states]
    assert pitch[-1] > pitch[0] > math.radians(2.9)  # it falls towards +X
    assert all(b >= a for a, b in itertools.pairwise(pitch))
    body = [_angle_about({t["childFrameId"]: t for t in m["transforms"]}["body"]["rotation"],
                         "y") for m in got["messages"]["/tf"]]  # fmt: skip
    assert len(body) > 10  # a pose per publication
    assert min(pitch) - 1e-9 <= min(body) and max(body) <= max(pitch) + 1e-9
    assert got["messages"]["/scene"]


def test_a_port_in_use_is_one_line_naming_it() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(
            OSError, match=rf"^--foxglove {port}: cannot serve on 127.0.0.1:{port} "
        ):
            LiveView(port)
