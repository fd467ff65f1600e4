"""The live view: a real-time run served to Foxglove over its WebSocket protocol.

``--foxglove [PORT]`` on ``omburo sim-hw``, ``run --clock realtime``, ``run --target board``,
``virtual-board`` and ``monitor`` starts a ``LiveView``: a Foxglove WebSocket server (the
``foxglove-sdk`` package, subprotocol ``foxglove.sdk.v1``, the successor of
``foxglove.websocket.v1``) bound to 127.0.0.1 unless told otherwise, serving

- the MCAP log's channels (``MCAP_CHANNELS`` of host/experiments/logs.py, the same JSON
  schemas): ``/state``, ``/imu``, ``/commands``, ``/telemetry``, each from what the path
  knows (sim-hw the robot's true state, a board or the virtual board its telemetry frames);
- ``/tf`` (``foxglove.FrameTransforms``) and ``/scene`` (``foxglove.SceneUpdate``): the wheel
  and the body as 3D primitives in frames posed from the state (or, where only the
  firmware's telemetry is known, from the angles it measured and its encoders), so that
  Foxglove's 3D panel shows the robot moving.

It must not slow the loop it watches. The server and everything it formats run in a
process of their own (forked by ``LiveView``, at normal scheduling), so they never hold
the watched process's interpreter lock; the loop's part is one non-blocking
write of a few bytes to a pipe per offer (``offer_*``), atomic (a record is at most
``PIPE_BUF`` bytes) and dropped, counted, when the pipe is full. The publisher keeps the
newest record of each kind and sends it ``PUBLISH_HZ`` times a second, none while no client
is subscribed: a live plot has ``PUBLISH_HZ`` points a second and the 3D view as many poses
(every period is in the run's own log, ``--log``; the MCAP file has the same channels).
The SDK's server keeps a bounded backlog per client and drops a slow client's oldest
messages: nothing waits for a client. docs/live-view.md has what it costs, measured.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import os
import signal
import struct
import sys
import time
from collections.abc import Sequence
from typing import Any

from omburo.host.experiments.logs import (
    MCAP_CHANNELS,
    STATE_COLUMNS,
    channel_schema,
    frame_row,
    row_messages,
)
from omburo.host.firmware.telemetry import FRAME_SIZE, last_frame
from omburo.sim_hw.devices.motor import COUNTS_PER_REV
from omburo.sim_hw.plant import kinematics
from omburo.sim_hw.plant.params import PAPER, PlantParams

DEFAULT_PORT = 8765  # the Foxglove app's default for "Foxglove WebSocket" connections
DEFAULT_HOST = "127.0.0.1"  # loopback only: nothing on the network sees the run
# A record on the pipe: kind, wall time (ns) of the offer, payload length; then the payload.
HEADER = struct.Struct("<BqH")
KIND_STATE, KIND_BYTES = 1, 2
KINDS = (KIND_STATE, KIND_BYTES)
STATE_RECORD = struct.Struct("<11d")  # t_s, the 8 state values, x, y
MAX_BYTES = 512  # telemetry bytes a record carries (the newest: several frames)
PUBLISH_HZ = 30.0  # publications per second: a display's rate, a quarter of the 125 Hz loop
SCENE_EVERY_S = 1.0  # the scene's entities again, for a client that subscribed later

# Drawing sizes (m) of the 3D view: an assumption for the picture only, never physics. The
# wheel's radius is the plant's R and the body reaches 2 l above the axle (its centre of
# mass at l, Table II); widths are guesses from the paper's photo (0.02..0.1 m).
WHEEL_WIDTH_M = 0.04
BODY_WIDTH_M = 0.08

HELP = (
    "serve the run live to Foxglove (WebSocket on 127.0.0.1:PORT, default "
    f"{DEFAULT_PORT}; 0: any free port): state, commands, telemetry, a 3D scene "
    "(docs/live-view.md)"
)


def _quat_y(angle: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``angle`` about +Y."""
    return (0.0, math.sin(angle / 2), 0.0, math.cos(angle / 2))


def _quat_x(angle: float) -> tuple[float, float, float, float]:
    return (math.sin(angle / 2), 0.0, 0.0, math.cos(angle / 2))


def pose_of(row: dict[str, Any], encoder_xy: tuple[float, float] | None) -> dict[str, float]:
    """The robot's pose drawn from one ``LOG_FIELDS`` row: pitch, roll (rad), the contact
    point x, y (m). The plant's state where the row has it, else what the firmware
    measured (``imu_*`` angles, ``encoder_xy``: eq. 2 from its encoders); 0 where neither."""
    pitch = row.get("theta1_rad", row.get("imu_pitch_rad", 0.0))
    roll = row.get("theta2_rad", row.get("imu_roll_rad", 0.0))
    if "x_m" in row:
        x, y = row["x_m"], row["y_m"]
    else:
        x, y = encoder_xy if encoder_xy is not None else (0.0, 0.0)
    return {"pitch": float(pitch), "roll": float(roll), "x": float(x), "y": float(y)}


class _Encoders:
    """The wheel's position from a board's raw encoder words (MX-64 Present Position,
    0..4095, wrapping): unwrapped by the shortest step, then eq. (2) (sim_hw/plant/kinematics.py).
    Sampled at ``PUBLISH_HZ``, the shortest step is the true one below half a turn in
    1/30 s, 15 rev/s: the MX-64 turns at most about 1.3 rev/s (78 rpm no-load at 14.8 V,
    docs/reference/dynamixel-mx64.md)."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        self.last: list[int] | None = None
        self.turns = [0, 0]

    def xy(self, row: dict[str, Any]) -> tuple[float, float] | None:
        try:
            now = [int(row["enc_pos_1_count"]), int(row["enc_pos_2_count"])]
        except KeyError:
            return None
        if self.last is not None:
            for k in range(2):
                step = (now[k] - self.last[k] + COUNTS_PER_REV // 2) % COUNTS_PER_REV
                self.turns[k] += step - COUNTS_PER_REV // 2
        else:
            self.turns = list(now)
        self.last = now
        beta = [2 * math.pi * c / COUNTS_PER_REV for c in self.turns]
        x, y = kinematics.position_from_motor_angles(self.params, beta)
        return float(x), float(y)


class _Publisher:
    """The Foxglove server and its channels, in the publisher process: ``read`` stores the
    records from the pipe (the newest of each kind), ``run`` publishes them."""

    def __init__(self, port: int, host: str, params: PlantParams = PAPER) -> None:
        import foxglove
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

        self.params = params
        self._ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="omburo", host=host, port=port,
                                                 context=self._ctx)  # fmt: skip
        except Exception as exc:  # the SDK's own error type for a bind failure
            raise OSError(f"--foxglove {port}: cannot serve on {host}:{port} ({exc})") from None
        self._channels = {}
        for topic in MCAP_CHANNELS:
            name, data = channel_schema(topic)
            schema = foxglove.Schema(name=name, encoding="jsonschema", data=data)
            self._channels[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding="json", context=self._ctx
            )
        self._tf = FrameTransformsChannel("/tf", context=self._ctx)
        self._scene = SceneUpdateChannel("/scene", context=self._ctx)
        # the newest record of each kind, (kind, wall ns, payload); None: published
        self._slots: dict[int, tuple[int, int, bytes] | None] = dict.fromkeys(KINDS)
        self._tail = b""  # the telemetry port's last bytes (a frame may span two records)
        self._last_seq: int | None = None  # the last frame published
        self._has_state = False  # a state record came: the pose is the state's from then on
        self._encoders = _Encoders(params)
        self._next_scene = 0.0
        self.port = int(self._server.port)
        self._buf = b""  # a record cut by the end of a read

    def read(self, fd: int) -> bool:
        """Store the records waiting in the pipe ``fd`` (non-blocking; the newest of each
        kind kept); False once the pipe ended (the watched process closed it or ended).
        Read between publications, not as they come: a writer never wakes a reader."""
        while True:
            try:
                chunk = os.read(fd, 65536)
            except BlockingIOError:
                return True
            if not chunk:
                return False
            self._buf += chunk
            buf = self._buf
            while len(buf) >= HEADER.size:
                kind, t_ns, n = HEADER.unpack_from(buf)
                if len(buf) < HEADER.size + n:
                    break
                payload, buf = buf[HEADER.size : HEADER.size + n], buf[HEADER.size + n :]
                if kind == KIND_BYTES:  # all of them count: a frame may span records
                    old = self._slots[KIND_BYTES]
                    payload = payload if old is None else (old[2] + payload)[-2 * FRAME_SIZE :]
                self._slots[kind] = (kind, t_ns, payload)
            self._buf = buf

    def _row(self, kind: int, payload: bytes) -> dict[str, Any] | None:
        if kind == KIND_BYTES:
            data = self._tail + payload
            f = last_frame(data)
            self._tail = data[-FRAME_SIZE:]  # a frame cut at the end is whole next time
            if f is None or f.seq == self._last_seq:  # none, or the one already sent
                return None
            self._last_seq = f.seq
            return frame_row(f)
        t_s, *state, x, y = STATE_RECORD.unpack(payload)
        row = {"t_s": t_s, "x_m": x, "y_m": y}
        row.update(zip(STATE_COLUMNS, state, strict=True))
        return row

    def _subscribed(self) -> bool:
        return self._tf.has_sinks() or any(c.has_sinks() for c in self._channels.values())

    def _drain(self) -> None:
        taken = []
        for kind in self._slots:
            entry, self._slots[kind] = self._slots[kind], None
            if entry is not None:
                taken.append(entry)
        if not self._subscribed():
            self._next_scene = 0.0  # the scene at once for the next client
            return
        poses: dict[int, tuple[int, dict[str, float]]] = {}
        for kind, t_ns, payload in sorted(taken, key=lambda e: e[1]):
            row = self._row(kind, payload)
            if row is None:
                continue
            for topic, msg in row_messages(row):
                self._channels[topic].log(msg, log_time=t_ns)
            poses[kind] = (t_ns, pose_of(row, self._encoders.xy(row)))
        # the state's pose on a path that has one (the truth, or the runner's estimate:
        # never a jump to the frames' encoder count), else the telemetry's
        self._has_state = self._has_state or KIND_STATE in poses
        pose = poses.get(KIND_STATE if self._has_state else KIND_BYTES)
        if pose is not None:
            self._publish_pose(*pose)
        now = time.monotonic()
        if now >= self._next_scene:
            self._next_scene = now + SCENE_EVERY_S
            self._publish_scene()

    def run(self, fd: int) -> None:
        """Read the pipe ``fd`` and publish, ``PUBLISH_HZ`` times a second, until it ends."""
        os.set_blocking(fd, False)
        period = 1.0 / PUBLISH_HZ
        while self.read(fd):
            self._drain()
            time.sleep(period)
        self._drain()  # what came before the end
        self._server.stop()

    def _publish_pose(self, t_ns: int, pose: dict[str, float]) -> None:
        """Frames world -> wheel (the contact point, rolled; roll leans towards +Y: about
        -X, docs/model.md) -> body (the axle at R, pitched about +Y: towards +X) and
        wheel -> rim (the wheel's absolute angle psi1 = x / R, rolling without slip)."""
        from foxglove.messages import (
            FrameTransform,
            FrameTransforms,
            Quaternion,
            Timestamp,
            Vector3,
        )

        def tf(parent: str, child: str, xyz: tuple[float, ...], q: tuple[float, ...]) -> Any:
            return FrameTransform(
                timestamp=Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000),
                parent_frame_id=parent, child_frame_id=child,
                translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
                rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
            )  # fmt: skip

        R = self.params.R
        self._tf.log(
            FrameTransforms(transforms=[
                tf("world", "wheel", (pose["x"], pose["y"], 0.0), _quat_x(-pose["roll"])),
                tf("wheel", "body", (0.0, 0.0, R), _quat_y(pose["pitch"])),
                tf("wheel", "rim", (0.0, 0.0, R), _quat_y(pose["x"] / R)),
            ]),
            log_time=t_ns,
        )  # fmt: skip

    def _publish_scene(self) -> None:
        """The wheel (a cylinder across Y and a spoke that shows it turn) in frame ``rim``,
        the body (a box from the axle to 2 l) in ``body``: locked to their frames."""
        from foxglove.messages import (
            Color,
            CubePrimitive,
            CylinderPrimitive,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            Vector3,
        )

        R, l = self.params.R, self.params.l
        ident = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        across_y = Quaternion(x=math.sin(math.pi / 4), y=0.0, z=0.0, w=math.cos(math.pi / 4))

        def at(z: float, q: Any = ident) -> Any:
            return Pose(position=Vector3(x=0.0, y=0.0, z=z), orientation=q)

        wheel = SceneEntity(
            frame_id="rim", id="wheel", frame_locked=True,
            cylinders=[CylinderPrimitive(pose=at(0.0, across_y),
                                         size=Vector3(x=2 * R, y=2 * R, z=WHEEL_WIDTH_M),
                                         bottom_scale=1.0, top_scale=1.0,
                                         color=Color(r=0.2, g=0.2, b=0.2, a=1.0))],
            cubes=[CubePrimitive(pose=at(0.0),
                                 size=Vector3(x=0.01, y=WHEEL_WIDTH_M * 1.1, z=1.9 * R),
                                 color=Color(r=1.0, g=0.6, b=0.0, a=1.0))],
        )  # fmt: skip
        body = SceneEntity(
            frame_id="body", id="body", frame_locked=True,
            cubes=[CubePrimitive(pose=at(l), size=Vector3(x=BODY_WIDTH_M, y=BODY_WIDTH_M,
                                                          z=2 * l),
                                 color=Color(r=0.3, g=0.5, b=0.9, a=0.9))],
        )  # fmt: skip
        self._scene.log(SceneUpdate(entities=[wheel, body]))


class LiveView:
    """A Foxglove WebSocket server publishing a real-time run, in a process of its own
    (module docstring); this is the watched process's end.

    Parameters
    ----------
    port : int
        TCP port (0: any free one; ``port`` says which).
    host : str
        Address to bind; loopback by default.

    Raises
    ------
    OSError
        The port cannot be bound, or the publisher did not start (one line naming why).
    """

    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST) -> None:
        r, w = os.pipe()  # the records
        answer_r, answer_w = os.pipe()  # the publisher's first word: its port, or why not
        sys.stdout.flush()
        sys.stderr.flush()
        # forked, not started afresh: the modules it needs are loaded here already (a new
        # interpreter took 1.5 s to import them on an idle machine, 20 s at a load of 13)
        pid = os.fork()
        if pid == 0:  # the publisher; it never returns
            status = 1
            try:
                os.close(w)
                os.close(answer_r)
                status = _publisher_process(r, answer_w, host, port)
            finally:
                os._exit(status)
        os.close(r)
        os.close(answer_w)
        self.pid = pid
        # normal scheduling there, whatever this process runs under (SCHED_FIFO: the
        # publisher would otherwise compete with the loop it watches at the loop's priority)
        with contextlib.suppress(OSError):
            os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
        with os.fdopen(answer_r) as fh:
            line = fh.readline()
        try:
            said = json.loads(line)
        except ValueError:
            said = {"error": f"--foxglove {port}: the live view did not start"}
        self._w = w
        if "port" not in said:
            self.close()
            raise OSError(said["error"])
        os.set_blocking(w, False)
        self.host = host
        self.port: int = said["port"]
        self.dropped = 0  # records the full pipe (a stalled publisher) did not take

    @property
    def url(self) -> str:
        """The address a client connects to (``ws://HOST:PORT``)."""
        return f"ws://{self.host}:{self.port}"

    # -- what the watched loop calls: one non-blocking write each -------------------------
    def _send(self, kind: int, payload: bytes) -> None:
        try:
            os.write(self._w, HEADER.pack(kind, time.time_ns(), len(payload)) + payload)
        except (BlockingIOError, BrokenPipeError, OSError):
            self.dropped += 1

    def offer_state(self, t_s: float, state: Sequence[float], xy: Sequence[float]) -> None:
        """The plant's state (q and its rates, docs/model.md) and the contact point (m)."""
        self._send(KIND_STATE, STATE_RECORD.pack(t_s, *state, *xy))

    def offer_telemetry(self, data: bytes) -> None:
        """Bytes of the firmware's telemetry port (its newest frame is published; a frame
        may span offers). More than a record holds: its last bytes, the newest frames."""
        if data:
            self._send(KIND_BYTES, data[-MAX_BYTES:])

    def close(self) -> None:
        """End the pipe: the publisher sends what it has and stops (idempotent)."""
        if self._w >= 0:
            os.close(self._w)
            self._w = -1
            deadline = time.monotonic() + 5.0
            while os.waitpid(self.pid, os.WNOHANG) == (0, 0):
                if time.monotonic() > deadline:  # stuck: it has nothing to lose
                    os.kill(self.pid, signal.SIGKILL)
                    os.waitpid(self.pid, 0)
                    break
                time.sleep(0.01)


def _own_stdio() -> None:
    """After the descriptors are closed: print and log to descriptors 1 and 2 only.

    The parent's ``sys.stdout``, ``sys.stderr`` and logging handlers may hold streams on
    descriptors just closed (a test's captured output; ``configure_logging`` binds the
    handler to the ``sys.stderr`` of its time), and the server's sockets take the lowest
    free numbers: the SDK's log lines (its connection messages at INFO, through Python's
    logging) went into a client's TCP stream, which read them as frames ("invalid opcode",
    tests/host/test_live_view.py). The handlers' level and format stay the parent's."""
    for name in ("stdout", "stderr"):
        fd = 1 if name == "stdout" else 2
        setattr(sys, name, os.fdopen(fd, "w", buffering=1, closefd=False))
    root = logging.getLogger()
    fmt = root.handlers[0].formatter if root.handlers else None
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(fmt or logging.Formatter(logging.BASIC_FORMAT))
    for old in list(root.handlers):
        root.removeHandler(old)  # not closed: its stream's descriptor is not this process's
    root.addHandler(handler)


def _publisher_process(records: int, answer: int, host: str, port: int) -> int:
    """The forked publisher: its own process group and signals (Ctrl-C and the watched
    process's handlers are not its own: it ends when the pipe ends), no other descriptor
    of its parent's (a pty held open here would outlive the watched process); says
    ``{"port": N}`` or ``{"error": "..."}`` on ``answer``, then serves until the pipe ends."""
    os.setpgid(0, 0)
    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGUSR1, signal.SIGUSR2):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    keep = sorted({0, 1, 2, records, answer})
    for lo, hi in itertools.pairwise([*keep, os.sysconf("SC_OPEN_MAX")]):
        os.closerange(lo + 1, hi)
    _own_stdio()
    try:
        pub = _Publisher(port, host)
    except OSError as exc:
        os.write(answer, (json.dumps({"error": str(exc)}) + "\n").encode())
        return 1
    os.write(answer, (json.dumps({"port": pub.port}) + "\n").encode())
    os.close(answer)
    pub.run(records)
    return 0
