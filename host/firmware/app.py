"""Thin Python driver of the firmware application's host build (firmware/app over
firmware/board/host): push the bytes a port received, pop the bytes the app transmitted, set
the clock, add 125 Hz ticks, poll.

The host board keeps its buffers in file-scope statics (board/host/hal_host.c), so there is
one board per process: creating a ``FirmwareApp`` resets it (``hal_init``) and then the app
(``app_init``). The app itself lives in the ``app_t`` this object owns.

    app = FirmwareApp()
    app.push(PORT_IMU, reply_bytes)
    app.advance_us(500)
    app.poll()
    sent = app.pop(PORT_DXL)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from omburo.host.firmware.facts import APP_FAULT_NAMES, APP_STATE_NAMES
from omburo.host.firmware.loader import ffi, lib

PORT_TELEMETRY = int(lib.HAL_PORT_TELEMETRY)
PORT_DXL = int(lib.HAL_PORT_DXL)
PORT_IMU = int(lib.HAL_PORT_IMU)
PORTS = (PORT_TELEMETRY, PORT_DXL, PORT_IMU)
HOST_BUFFER = int(lib.HAL_HOST_BUFFER)
EEPROM_SIZE = int(lib.HAL_HOST_EEPROM)

# The application's state and fault names, from the C enums (app.h) through facts.
STATE_NAMES = APP_STATE_NAMES
FAULT_NAMES = APP_FAULT_NAMES


@dataclass(frozen=True)
class AppConfig:
    """The compile-time configuration of the build (firmware/options.h)."""

    servo_ids: tuple[int, int]
    dxl_baud: int
    imu_baud: int
    telemetry_baud: int
    dxl_reply_timeout_us: int
    dxl_bulk_timeout_us: int
    dxl_retries: int
    servo_miss_limit: int
    servo_fatal_errors: int
    return_delay: int
    torque_limit: int
    mip_reply_timeout_us: int
    mip_retries: int
    imu_decimation: int
    imu_first_sample_us: int
    watchdog_us: int
    rx_budget: int


def app_config() -> AppConfig:
    c = ffi.new("app_config_t *")
    lib.app_config_get(c)
    return AppConfig(
        servo_ids=(int(c.servo_id[0]), int(c.servo_id[1])),
        dxl_baud=int(c.dxl_baud),
        imu_baud=int(c.imu_baud),
        telemetry_baud=int(c.telemetry_baud),
        dxl_reply_timeout_us=int(c.dxl_reply_timeout_us),
        dxl_bulk_timeout_us=int(c.dxl_bulk_timeout_us),
        dxl_retries=int(c.dxl_retries),
        servo_miss_limit=int(c.servo_miss_limit),
        servo_fatal_errors=int(c.servo_fatal_errors),
        return_delay=int(c.return_delay),
        torque_limit=int(c.torque_limit),
        mip_reply_timeout_us=int(c.mip_reply_timeout_us),
        mip_retries=int(c.mip_retries),
        imu_decimation=int(c.imu_decimation),
        imu_first_sample_us=int(c.imu_first_sample_us),
        watchdog_us=int(c.watchdog_us),
        rx_budget=int(c.rx_budget),
    )


class FirmwareApp:
    """One app on the host board. Time is in microseconds (the HAL's clock, 32 bits)."""

    def __init__(self, start_us: int = 0, eeprom: bytes | None = None) -> None:
        # the board's EEPROM: erased (every run starts on the compiled defaults), or the
        # image given (a board that was saved to: firmware/app/params.h)
        if eeprom is None:
            lib.hal_host_eeprom_erase()
        else:
            lib.hal_host_eeprom_load(eeprom, min(len(eeprom), EEPROM_SIZE))
        lib.hal_init()
        self.now_us = start_us
        lib.hal_host_set_micros(start_us & 0xFFFFFFFF)
        self.app: Any = ffi.new("app_t *")
        lib.app_init(self.app)
        self._buf = ffi.new(f"uint8_t[{HOST_BUFFER}]")
        # the parsers' byte counts, kept as cdata views into the app (poll reads them)
        self._dxl, self._mip = self.app.dxl, self.app.mip
        # what omb_host_instant empties the three transmit rings into (``instant``)
        self._out = ffi.new(f"uint8_t[{3 * HOST_BUFFER}]")
        self._out_view = ffi.buffer(self._out)
        self._n_out = ffi.new("uint16_t[3]")

    def eeprom(self) -> bytes:
        """The board's EEPROM now (HAL_HOST_EEPROM bytes)."""
        out = ffi.new(f"uint8_t[{EEPROM_SIZE}]")
        lib.hal_host_eeprom_copy(out, EEPROM_SIZE)
        return bytes(out)

    @staticmethod
    def eeprom_writes() -> int:
        """Bytes programmed into the EEPROM since this app's board was made."""
        return int(lib.hal_host_eeprom_writes())

    # --- the wires
    def push(self, port: int, data: bytes) -> int:
        """Bytes that arrived on a port; returns how many fit in the board's buffer."""
        if not data:
            return 0
        return int(lib.hal_host_rx_push(port, data, len(data)))

    def pop(self, port: int) -> bytes:
        """Everything the app has transmitted on a port since the last pop."""
        buf = self._buf
        n = lib.hal_host_tx_pop(port, buf, HOST_BUFFER)
        if n < HOST_BUFFER:  # the ring is empty now (hal_host.c ring_get): the usual case
            return ffi.buffer(buf, n)[:] if n else b""
        out = bytearray(ffi.buffer(buf, n))
        while n := lib.hal_host_tx_pop(port, buf, HOST_BUFFER):
            out += ffi.buffer(buf, n)[:]
        return bytes(out)

    # --- the clock and the tick
    def set_time_us(self, t_us: int) -> None:
        self.now_us = t_us
        lib.hal_host_set_micros(t_us & 0xFFFFFFFF)

    def advance_us(self, dt_us: int) -> None:
        self.set_time_us(self.now_us + dt_us)

    def add_ticks(self, n: int = 1) -> None:
        while n > 0:
            k = min(n, 255)
            lib.hal_host_add_ticks(k)
            n -= k

    # --- running
    def poll(self, max_polls: int = 64) -> int:
        """app_poll until a pass reads no byte (each pass reads at most rx_budget bytes per
        port); returns the passes made."""
        a, d, m, app_poll = self.app, self._dxl, self._mip, lib.app_poll
        for k in range(1, max_polls + 1):
            before_d, before_m = d.n_bytes, m.n_bytes
            app_poll(a)
            if d.n_bytes == before_d and m.n_bytes == before_m:
                return k
        return max_polls

    def instant(
        self, t_us: int, from_dxl: bytes, from_imu: bytes, ticks: int = 0, from_pc: bytes = b""
    ) -> tuple[bytes, bytes, bytes]:
        """One instant of a runner's board, the calls a board's instant makes in its order:
        the bytes that arrived on the bus and the IMU ports (``push``), the clock
        (``set_time_us``), ``ticks`` 125 Hz ticks (0..255, ``add_ticks``), bytes from the PC
        on the telemetry port, ``poll``, and what the app sent since (``pop``), in one C
        call (host/firmware/csrc/runner.c): ~1 us instead of ~4 us of Python's calls.

        Returns
        -------
        tuple of bytes
            What the app sent on the telemetry, bus and IMU ports.
        """
        self.now_us = t_us
        n = self._n_out
        lib.omb_host_instant(self.app, t_us & 0xFFFFFFFF, from_dxl, len(from_dxl),
                             from_imu, len(from_imu), ticks, from_pc, len(from_pc), 64,
                             self._out, n)  # fmt: skip
        out, h = self._out_view, HOST_BUFFER
        a, b, c = n[0], n[1], n[2]
        return (
            out[:a] if a else b"",
            out[h : h + b] if b else b"",
            out[2 * h : 2 * h + c] if c else b"",
        )

    def poll_once(self) -> None:
        lib.app_poll(self.app)

    # --- what the app shows
    @property
    def state(self) -> str:
        return STATE_NAMES.get(int(self.app.state), f"unknown({self.app.state})")

    @property
    def fault(self) -> tuple[str, int, int]:
        """(fault name, id, info): see enum app_fault in firmware/app/app.h."""
        a = self.app
        name = FAULT_NAMES.get(int(a.fault), f"unknown({a.fault})")
        return name, int(a.fault_id), int(a.fault_info)

    @property
    def core_fault(self) -> int:
        return int(self.app.core.fault)

    @property
    def imu_step(self) -> int:
        return int(self.app.imu.step)

    @property
    def dxl_step(self) -> int:
        return int(self.app.bus.step)

    def counters(self) -> dict[str, int]:
        c = self.app.cnt
        return {
            "dxl_timeouts_1": int(c.dxl_timeouts[0]),
            "dxl_timeouts_2": int(c.dxl_timeouts[1]),
            "servo_errors_1": int(c.servo_errors[0]),
            "servo_errors_2": int(c.servo_errors[1]),
            "dxl_unexpected": int(c.dxl_unexpected),
            "imu_timeouts": int(c.imu_timeouts),
            "imu_rejected": int(c.imu_rejected),
            "imu_missed": int(c.imu_missed),
            "tx_dropped": int(c.tx_dropped),
        }
