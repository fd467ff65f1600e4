"""The live view: a real-time run served to Foxglove over its WebSocket protocol.

``--foxglove [PORT]`` on ``omburo sim-hw``, ``run --clock realtime``, ``run --target board``,
``virtual-board`` and ``monitor`` starts a ``LiveView``: a Foxglove WebSocket server (the
``foxglove-sdk`` package, protocol ``foxglove.websocket.v1``) bound to 127.0.0.1 unless told
otherwise, serving

- the MCAP log's channels (``MCAP_CHANNELS`` of host/experiments/logs.py, the same JSON
  schemas): ``/state``, ``/imu``, ``/commands``, ``/telemetry``, each from what the path
  knows (sim-hw the robot's true state, a board or the virtual board its telemetry frames);
- ``/tf`` (``foxglove.FrameTransforms``) and ``/scene`` (``foxglove.SceneUpdate``): the wheel
  and the body as 3D primitives in frames posed from the state (or, where only the
  firmware's telemetry is known, from the angles it measured and its encoders), so that
  Foxglove's 3D panel shows the robot moving.

It must not slow the loop it watches, which shares the interpreter (and its lock) with it:
the loop only stores what it has in a slot (``offer_*``: an assignment, nothing formatted,
the previous value replaced), and a daemon thread publishes the newest of each slot
``PUBLISH_HZ`` times a second, so its work is bounded whatever the loop's rate (about a
millisecond a drain, measured in docs/live-view.md), and none at all while no client is
subscribed. A live plot thus has ``PUBLISH_HZ`` points a second, the 3D view as many poses;
every period is in the run's own log (``--log``, the MCAP file has the same channels). The
SDK's server keeps a bounded backlog per client and drops a slow client's oldest messages:
nothing waits for a client.
"""

from __future__ import annotations

import math
import threading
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
from omburo.host.firmware.telemetry import FRAME_SIZE, TelemetryFrame, last_frame
from omburo.sim_hw import kinematics
from omburo.sim_hw.devices.motor import COUNTS_PER_REV
from omburo.sim_hw.params import PAPER, PlantParams

DEFAULT_PORT = 8765  # the Foxglove app's default for "Foxglove WebSocket" connections
DEFAULT_HOST = "127.0.0.1"  # loopback only: nothing on the network sees the run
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
    0..4095, wrapping): unwrapped by the shortest step, then eq. (2) (sim_hw/kinematics.py)."""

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


class LiveView:
    """A Foxglove WebSocket server publishing a real-time run (module docstring).

    Parameters
    ----------
    port : int
        TCP port (0: any free one; ``port`` says which).
    host : str
        Address to bind; loopback by default.
    params : PlantParams
        The robot drawn (its R and l) and the one eq. (2) maps encoders with.

    Raises
    ------
    OSError
        The port cannot be bound (one line naming it).
    """

    def __init__(
        self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, params: PlantParams = PAPER
    ) -> None:
        import foxglove
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

        self.params = params
        self._ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="omburo", host=host, port=port,
                                                 context=self._ctx)  # fmt: skip
        except Exception as exc:  # the SDK's own error type for a bind failure
            raise OSError(f"--foxglove {port}: cannot serve on {host}:{port} ({exc})") from None
        self.host = host
        self._channels = {}
        for topic in MCAP_CHANNELS:
            name, data = channel_schema(topic)
            schema = foxglove.Schema(name=name, encoding="jsonschema", data=data)
            self._channels[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding="json", context=self._ctx
            )
        self._tf = FrameTransformsChannel("/tf", context=self._ctx)
        self._scene = SceneUpdateChannel("/scene", context=self._ctx)
        # the newest of each kind the loop offered, (kind, wall ns, payload); None: taken
        self._slots: dict[str, tuple[str, int, Any] | None] = dict.fromkeys(
            ("row", "frame", "bytes", "state")
        )
        self._tail = b""  # the telemetry port's last bytes (a frame may span two offers)
        self._last_seq: int | None = None  # the last frame published from the bytes
        self._encoders = _Encoders(params)
        self._stop = threading.Event()
        self._next_scene = 0.0
        self.published = 0  # rows sent on the data channels
        self._thread = threading.Thread(target=self._run, name="foxglove", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        """The TCP port the server listens on."""
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # -- what the watched loop calls: one assignment each, nothing else -----------------
    def offer_row(self, row: dict[str, Any]) -> None:
        """A ``LOG_FIELDS`` row (names and units of docs/logs.md)."""
        self._slots["row"] = ("row", time.time_ns(), row)

    def offer_frame(self, frame: TelemetryFrame) -> None:
        """A telemetry frame the firmware sent."""
        self._slots["frame"] = ("frame", time.time_ns(), frame)

    def offer_telemetry(self, data: bytes) -> None:
        """Bytes of the firmware's telemetry port: the newest frame in them is decoded on
        the publisher's thread (bytes that hold no frame's end are kept with the next)."""
        if data:
            old = self._slots["bytes"]
            # the bytes not yet taken, cut to two frames: the newest frame is in them
            kept = data if old is None else (old[2] + data)[-2 * FRAME_SIZE :]
            self._slots["bytes"] = ("bytes", time.time_ns(), kept)

    def offer_state(self, t_s: float, state: Sequence[float], xy: Sequence[float]) -> None:
        """The plant's state (q and its rates, docs/model.md) and the contact point (m)."""
        self._slots["state"] = ("state", time.time_ns(), (t_s, state, xy))

    # -- the publisher's thread -----------------------------------------------------------
    def _row(self, kind: str, payload: Any) -> dict[str, Any] | None:
        if kind == "row":
            return payload
        if kind == "frame":
            return frame_row(payload)
        if kind == "bytes":
            data = self._tail + payload
            f = last_frame(data)
            self._tail = data[-FRAME_SIZE:]  # a frame cut at the end is whole next time
            if f is None or f.seq == self._last_seq:  # none, or the one already sent
                return None
            self._last_seq = f.seq
            return frame_row(f)
        t_s, state, xy = payload
        row = {"t_s": t_s, "x_m": float(xy[0]), "y_m": float(xy[1])}
        row.update(zip(STATE_COLUMNS, (float(v) for v in state), strict=True))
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
        newest: tuple[int, dict[str, float]] | None = None
        for kind, t_ns, payload in sorted(taken, key=lambda e: e[1]):
            row = self._row(kind, payload)
            if row is None:
                continue
            for topic, msg in row_messages(row):
                self._channels[topic].log(msg, log_time=t_ns)
            self.published += 1
            newest = (t_ns, pose_of(row, self._encoders.xy(row)))
        if newest is not None:
            self._publish_pose(*newest)
        now = time.monotonic()
        if now >= self._next_scene:
            self._next_scene = now + SCENE_EVERY_S
            self._publish_scene()

    def _run(self) -> None:
        period = 1.0 / PUBLISH_HZ
        while not self._stop.wait(period):
            self._drain()
        self._drain()  # what came before close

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

    def close(self) -> None:
        """Publish what is queued, then stop the server (idempotent)."""
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(timeout=2.0)
            self._server.stop()
