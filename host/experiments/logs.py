"""Logs that other tools open: one CSV layout for simulated runs and boards, and MCAP.

The CSV layout (``LOG_COLUMNS``, listed in docs/logs.md) is shared by ``omburo run``/``demo``
(a row per control period of a simulated run) and ``omburo monitor`` (a row per telemetry
frame of a board), so one script reads both: the columns are always in this order, and a
log holds the ones its source fills (a run's: every column one of its rows fills, the
firmware's telemetry frames decoded into theirs where the target has them; a board's: the
frame's, ``FRAME_COLUMNS``). A cell is empty where a row does not know its value. Every column name
ends in its unit (``_s``, ``_rad``, ``_rad_s``, ``_m``, ``_m_s``, ``_Nm``) or says it is a raw
register word or a count (``_word``, ``_count``, ``_name``).

``write_mcap`` writes the same run as an MCAP file (JSON-schema channels ``MCAP_CHANNELS``:
``/state``, ``/imu``, ``/commands``, ``/telemetry``, ``/faults``) that Foxglove and
PlotJuggler open; the live view (host/live.py) serves the same channels.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from omburo.host.firmware.facts import CONTROL_PERIOD_S
from omburo.host.firmware.faults import fault_names
from omburo.host.firmware.telemetry import COUNTER_NAMES, TelemetryFrame, TelemetryStream
from omburo.host.targets.result import TARGET_COLUMNS, TILT_FELL_DEG, Run

# (name, what it is); the order is the CSV's.
LOG_COLUMNS: tuple[tuple[str, str], ...] = (
    ("t_s", "time: robot time of the control period (sim), the frame's t_us / 1e6 (board)"),
    ("app_state_name", "the application's state (boot, run, fault) where known"),
    ("core_fault_name", "the core's fault (none, fall_pitch, ...) where known"),
    ("app_fault_name", "the application's fault where known"),
    ("imu_pitch_rad", "pitch as the firmware saw it (IMU, bias included)"),
    ("imu_roll_rad", "roll as the firmware saw it (IMU, bias included)"),
    ("imu_pitch_rate_rad_s", "pitch rate as the firmware saw it"),
    ("imu_roll_rate_rad_s", "roll rate as the firmware saw it"),
    ("enc_pos_1_count", "servo 1 present position, MX-64 addr 36, 0..4095"),
    ("enc_pos_2_count", "servo 2 present position, MX-64 addr 36"),
    (
        "goal_torque_1_word",
        "goal torque word to servo 1, MX-64 addr 71: bits 0-9 x 4.5 mA, bit 10 CW",
    ),
    ("goal_torque_2_word", "goal torque word sent to servo 2, MX-64 addr 71"),
    ("u1_Nm", "the firmware's generalized force u1 (before motor saturation)"),
    ("u2_Nm", "the firmware's generalized force u2"),
    ("motor_torque_1_Nm", "torque the simulated servo 1 applied"),
    ("motor_torque_2_Nm", "torque the simulated servo 2 applied"),
    ("v_cmd_x_m_s", "commanded velocity X sent to the firmware"),
    ("v_cmd_y_m_s", "commanded velocity Y sent to the firmware"),
    ("x_m", "wheel contact point X, R psi1 (sim: plant; realtime: encoders by eq. 2)"),
    ("y_m", "wheel contact point Y, r psi2"),
    ("theta1_rad", "plant: body pitch from the ground normal"),
    ("theta2_rad", "plant: body roll from the ground normal"),
    ("phi1_rad", "plant: wheel angle relative to the body"),
    ("phi2_rad", "plant: roller angle relative to the body"),
    ("dtheta1_rad_s", "plant: pitch rate"),
    ("dtheta2_rad_s", "plant: roll rate"),
    ("dphi1_rad_s", "plant: wheel rate"),
    ("dphi2_rad_s", "plant: roller rate"),
    ("seq_count", "telemetry frame number"),
    *((f"{n}_count", "telemetry counter (docs/telemetry.md)") for n in COUNTER_NAMES),
)
LOG_FIELDS: tuple[str, ...] = tuple(name for name, _ in LOG_COLUMNS)
# The firmware's state and fault names a target records per row in run.extra["log"]
NAME_COLUMNS = ("app_state_name", "core_fault_name", "app_fault_name")
STATE_COLUMNS = LOG_FIELDS[LOG_FIELDS.index("theta1_rad") : LOG_FIELDS.index("dphi2_rad_s") + 1]


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float | np.floating):
        return f"{float(v):.9g}"
    return v


def _known(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def _frames_at(raw: bytes, t: np.ndarray) -> list[TelemetryFrame | None]:
    """The firmware's telemetry frame of each control period at ``t`` (s): the last frame
    stamped at or before it (a frame's t_us is its step's time), None before the first or
    when the last is more than two periods old (the firmware stopped sending)."""
    frames = TelemetryStream().feed(raw)
    stamps = np.array([f.t_us for f in frames], dtype=float)
    at = np.searchsorted(stamps, np.round(t * 1e6) + 0.5, side="right") - 1
    out: list[TelemetryFrame | None] = []
    for k, i in enumerate(at):
        fresh = i >= 0 and t[k] * 1e6 - stamps[i] <= 2 * CONTROL_PERIOD_S * 1e6
        out.append(frames[i] if fresh else None)
    return out


def run_rows(run: Run) -> Iterator[dict[str, Any]]:
    """One ``LOG_FIELDS`` row per control period of a simulated run: the Run's arrays, what
    the target recorded (``extra["log"]``), and the columns of the firmware's telemetry
    frame of that period where the target kept the bytes (``extra["log"]["telemetry"]``) or
    the frames themselves, one a row (a board's, ``extra["log"]["frames"]``)."""
    recorded = run.extra.get("log", {})
    raw = recorded.get("telemetry")
    kept = recorded.get("frames")  # a board's: the frame of each row, as it arrived
    if kept is not None:
        frames: list[TelemetryFrame | None] = list(kept)
    else:
        frames = _frames_at(raw, run.t) if raw else [None] * len(run.t)
    for k in range(len(run.t)):
        row: dict[str, Any] = {
            "t_s": float(run.t[k]),
            # NaN: the firmware did not say what it saw (an empty cell)
            "imu_pitch_rad": _known(run.imu_pitch_roll[k, 0]),
            "imu_roll_rad": _known(run.imu_pitch_roll[k, 1]),
            "v_cmd_x_m_s": float(run.v_cmd[k, 0]),
            "v_cmd_y_m_s": float(run.v_cmd[k, 1]),
            "x_m": float(run.xy[k, 0]),
            "y_m": float(run.xy[k, 1]),
        }
        row.update(zip(STATE_COLUMNS, (float(v) for v in run.state[k]), strict=True))
        for name, values in recorded.items():  # TARGET_COLUMNS, or a board's frame columns
            if name in ("telemetry", "frames") or name in row or k >= len(values):
                continue
            v = values[k]
            if v is None or (isinstance(v, float) and math.isnan(v)):
                continue  # the target does not know it (an empty cell)
            if isinstance(v, str):
                row[name] = v
            else:
                row[name] = int(v) if name.endswith(("_word", "_count")) else float(v)
        if frames[k] is not None:  # what the firmware said of itself, where the run does not
            row.update({c: v for c, v in frame_row(frames[k]).items() if row.get(c) is None})
        yield {c: v for c, v in row.items() if v is not None}


def frame_row(f: TelemetryFrame) -> dict[str, Any]:
    """The ``LOG_FIELDS`` row of one telemetry frame of a board (``omburo monitor``)."""
    th, dth, u = f.theta_rad, f.dtheta_rad_s, f.u_Nm
    row: dict[str, Any] = {
        "t_s": f.t_us * 1e-6,
        "app_state_name": f.state_name,
        "core_fault_name": f.core_fault_name,
        "app_fault_name": f.app_fault_name,
        "imu_pitch_rad": th[0],
        "imu_roll_rad": th[1],
        "imu_pitch_rate_rad_s": dth[0],
        "imu_roll_rate_rad_s": dth[1],
        "enc_pos_1_count": f.enc_pos[0],
        "enc_pos_2_count": f.enc_pos[1],
        "goal_torque_1_word": f.goal_torque[0],
        "goal_torque_2_word": f.goal_torque[1],
        "u1_Nm": u[0],
        "u2_Nm": u[1],
        "seq_count": f.seq,
    }
    row.update({f"{n}_count": f.counters[n] for n in COUNTER_NAMES})
    return row


FRAME_COLUMNS: tuple[str, ...] = (
    "t_s", "app_state_name", "core_fault_name", "app_fault_name", "imu_pitch_rad",
    "imu_roll_rad", "imu_pitch_rate_rad_s", "imu_roll_rate_rad_s", "enc_pos_1_count",
    "enc_pos_2_count", "goal_torque_1_word", "goal_torque_2_word", "u1_Nm", "u2_Nm",
    "seq_count", *(f"{n}_count" for n in COUNTER_NAMES),
)  # fmt: skip
"""The columns ``frame_row`` fills: a board's log (``omburo monitor``)."""


class CsvLog:
    """A CSV file in the ``LOG_FIELDS`` layout, written row by row (a board's live log):
    ``fields``, the columns it holds, in ``LOG_FIELDS``' order (default: every one)."""

    def __init__(self, path: Path, fields: Iterable[str] = LOG_FIELDS) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._fh = path.open("w", newline="")
        wanted = set(fields)
        self._w = csv.DictWriter(self._fh, fieldnames=[c for c in LOG_FIELDS if c in wanted],
                                 restval="")  # fmt: skip
        self._w.writeheader()

    def write(self, row: dict[str, Any]) -> None:
        self._w.writerow({k: _cell(v) for k, v in row.items()})

    def close(self) -> None:
        self._fh.close()


def write_csv(path: Path, rows: Iterable[dict[str, Any]]) -> Path:
    """Write rows in the ``LOG_FIELDS`` layout, the columns some row fills (a column none
    fills is one the source cannot: absent, not empty on every row); returns ``path`` (its
    folder created)."""
    rows = list(rows)
    log = CsvLog(path, {c for row in rows for c in row})
    try:
        for row in rows:
            log.write(row)
    finally:
        log.close()
    return path


def _json_type(column: str) -> str:
    """A log column's JSON type by its name's ending (the units rule above)."""
    if column.endswith("_name"):
        return "string"
    return "integer" if column.endswith(("_word", "_count")) else "number"


# Channels of the MCAP log and of the live view (host/live.py), one definition: topic ->
# (schema name, {field: JSON type}), fields named as LOG_COLUMNS.
MCAP_CHANNELS: dict[str, tuple[str, dict[str, str]]] = {
    "/state": (
        "omburo.State",
        {
            "t_s": "number",
            "x_m": "number",
            "y_m": "number",
            **dict.fromkeys(STATE_COLUMNS, "number"),
        },
    ),
    "/imu": (
        "omburo.ImuReading",
        {"t_s": "number", "imu_pitch_rad": "number", "imu_roll_rad": "number"},
    ),
    "/commands": (
        "omburo.Commands",
        {
            "t_s": "number",
            **dict.fromkeys(TARGET_COLUMNS, "number"),
            "v_cmd_x_m_s": "number",
            "v_cmd_y_m_s": "number",
        },
    ),
    # the firmware's telemetry frame as it sent it (docs/telemetry.md), where the run has it
    "/telemetry": ("omburo.Telemetry", {c: _json_type(c) for c in FRAME_COLUMNS}),
    "/faults": ("omburo.Faults", {"t_s": "number", "faults": "array", "fell": "boolean"}),
}
ROW_TOPICS = tuple(t for t in MCAP_CHANNELS if t != "/faults")
"""The channels a ``LOG_FIELDS`` row fills (``/faults`` is a run's, once at its end)."""


def channel_schema(topic: str) -> tuple[str, bytes]:
    """The schema name and JSON schema (bytes) of one of ``MCAP_CHANNELS``."""
    name, props = MCAP_CHANNELS[topic]
    schema = {"title": name, "type": "object",
              "properties": {k: {"type": t} for k, t in props.items()}}  # fmt: skip
    return name, json.dumps(schema).encode()


def row_messages(row: dict[str, Any]) -> Iterator[tuple[str, dict[str, Any]]]:
    """The messages of one ``LOG_FIELDS`` row: (topic, fields) for each of ``ROW_TOPICS``
    the row fills beyond its time (a sil run has no telemetry frame: no ``/telemetry``)."""
    for topic in ROW_TOPICS:
        msg = {k: row[k] for k in MCAP_CHANNELS[topic][1] if k in row}
        if len(msg) > ("t_s" in msg):
            yield topic, msg


def write_mcap(path: Path, run: Run) -> Path:
    """Write a simulated run as MCAP: JSON messages on ``MCAP_CHANNELS``, one per period
    (``/faults`` once, at the end: the faults the run recorded).

    Returns
    -------
    Path
        ``path``, its folder created.
    """
    from mcap.writer import Writer

    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="omburo")
        ids = {}
        for topic in MCAP_CHANNELS:
            name, data = channel_schema(topic)
            sid = w.register_schema(name=name, encoding="jsonschema", data=data)
            ids[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        rows = list(run_rows(run))
        for seq, row in enumerate(rows):
            t_ns = round(row["t_s"] * 1e9)
            for topic, msg in row_messages(row):
                w.add_message(
                    ids[topic],
                    log_time=t_ns,
                    publish_time=t_ns,
                    sequence=seq,
                    data=json.dumps(msg).encode(),
                )
        t_end = round(float(run.t[-1]) * 1e9) if len(run.t) else 0
        fell = bool(np.any(run.tilt_deg() > TILT_FELL_DEG)) if len(run.t) else False
        msg = {"t_s": t_end * 1e-9, "faults": fault_names(run.faults), "fell": fell}
        w.add_message(
            ids["/faults"],
            log_time=t_end,
            publish_time=t_end,
            sequence=0,
            data=json.dumps(msg).encode(),
        )
        w.finish()
    return path


def write_log(path: Path, run: Run) -> Path:
    """A run's log by its suffix: ``.mcap`` (``write_mcap``), else CSV (``write_csv``),
    written atomically (a temporary file beside it, then a rename: a full disk leaves no
    cut log, and its error names the path)."""
    from omburo.host.campaigns.journal import atomic_path

    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".mcap":
            write_mcap(tmp, run)
        else:
            write_csv(tmp, run_rows(run))
    return path
