"""Integration: the firmware application (host build) against sim_hw's simulated robot
in-process (sim_hw.devices.Engine: the plant, two MX-64 on a 1 Mbps bus, a 3DM-GX4-25 at
115200, all with wire timing), on a 100 us grid: boot from power-on, then seconds of
balancing from a tilted release. Skips if sim_hw.devices is not there."""

from __future__ import annotations

import math

import pytest

from omburo.host.firmware.app import PORT_DXL, PORT_IMU, PORT_TELEMETRY, FirmwareApp
from omburo.host.firmware.facts import ACTUATION_WHEEL
from omburo.host.firmware.telemetry import TelemetryStream

engine = pytest.importorskip("omburo.sim_hw.devices.engine")

pytestmark = [pytest.mark.ffi, pytest.mark.slow]

DT_US = 100
PERIOD_US = 8000


class Loop:
    def __init__(self, theta0_deg: tuple[float, float], seconds: float, **cfg: object) -> None:
        state = [math.radians(theta0_deg[0]), math.radians(theta0_deg[1])] + [0.0] * 6
        self.eng = engine.Engine(engine.EngineConfig(seed=3, initial_state=tuple(state), **cfg))
        self.fw = FirmwareApp()
        self.tel = TelemetryStream()
        self.frames: list = []
        self.imu_ends: list[float] = []  # end of each filter packet on the IMU wire (s)
        self.sync_starts: list[float] = []  # when each SYNC_WRITE was handed to the bus
        self.tilt: list[tuple[float, float, float]] = []
        self._imu: list[tuple[int, float]] = []  # IMU bytes not yet in a whole packet
        self.t_us = 0
        self.run(seconds)

    def _imu_bytes(self, t: float) -> bytes:
        """The IMU's bytes arrived by t; the arrival of each filter packet's last byte
        noted (a MIP packet: 75 65, set, length, payload, two checksum bytes)."""
        data, times = self.eng.imu_link.take_output(t)
        buf = self._imu
        buf += zip(data, times, strict=True)
        while len(buf) >= 4:
            if (buf[0][0], buf[1][0]) != (0x75, 0x65):
                buf.pop(0)
                continue
            n = buf[3][0] + 6
            if len(buf) < n:
                break
            if buf[2][0] == 0x82:
                self.imu_ends.append(buf[n - 1][1])
            del buf[:n]
        return data

    def run(self, seconds: float) -> None:
        end = self.t_us + round(seconds * 1e6)
        fw, eng = self.fw, self.eng
        while self.t_us < end:
            self.t_us += DT_US
            t = self.t_us * 1e-6
            eng.advance_to(t)
            fw.push(PORT_DXL, eng.take_dxl())
            fw.push(PORT_IMU, self._imu_bytes(t))
            fw.set_time_us(self.t_us)
            if self.t_us % PERIOD_US == 0:
                fw.add_ticks(1)
            fw.poll()
            out = fw.pop(PORT_DXL)
            if out:
                if out[4] == 0x83:  # a SYNC_WRITE first: the cycle's torque command
                    self.sync_starts.append(t)
                eng.feed_dxl(out, start=t)
            imu_out = fw.pop(PORT_IMU)
            if imu_out:
                eng.feed_imu(imu_out, start=t)
            self.frames += self.tel.feed(fw.pop(PORT_TELEMETRY))
            if self.t_us % PERIOD_US == 0:
                s = eng.state
                self.tilt.append((t, math.degrees(s[0]), math.degrees(s[1])))


def test_boot_and_balance_against_the_simulated_robot() -> None:
    loop = Loop((2.0, -2.0), seconds=3.0)
    fw = loop.fw
    assert fw.state == "run", fw.fault
    assert loop.eng.fallen is False
    steps = [f for f in loop.frames if f.is_step]
    # boot took a few periods; then one step per IMU packet (125 Hz)
    assert len(steps) >= 125 * 3 - 30
    assert all(f.flags & 0x07 == 0x07 for f in steps[5:])  # IMU + encoders fresh, torque on
    # the released tilt is caught: under 1 degree over the last second (from 2 degrees)
    late = [max(abs(a), abs(b)) for t, a, b in loop.tilt if t > 2.0]
    assert max(late) < 1.0, max(late)
    # the servos were configured as the app says, for the build's actuation mode: torque
    # control mode on (Goal Torque 71), or off with both Angle Limits 0 (wheel mode: Moving
    # Speed 32; docs/controller.md, "Actuation mode")
    for s in loop.eng.servos:
        assert s.get("torque_control_mode_enable") == (0 if ACTUATION_WHEEL else 1)
        if ACTUATION_WHEEL:
            assert s.get("cw_angle_limit") == 0 and s.get("ccw_angle_limit") == 0
        assert s.get("status_return_level") == 1
        assert s.get("return_delay_time") == 0
    counters = steps[-1].counters
    assert counters["dxl_checksum"] == 0 and counters["imu_checksum"] == 0
    assert counters["imu_missed"] == 0 and counters["dxl_timeouts_1"] == 0
    # latency in this loop: the app answers in the poll after the packet's last byte, so
    # the SYNC_WRITE is queued within one grid step (the app's own compute time, zero
    # here, is measured on the chip)
    t_end = loop.t_us * 1e-6
    ends = [e for e in loop.imu_ends if 1.0 < e < t_end - 0.001]  # packets fully arrived
    assert len(ends) > 100
    for e in ends:
        first = min(s for s in loop.sync_starts if s >= e - 1e-9)
        assert first - e <= DT_US * 1e-6 + 1e-9


def test_imu_stream_stopping_in_flight_turns_torque_off() -> None:
    faults = (engine.DeviceFault(1.5, "imu_stop_streaming"),)
    loop = Loop((1.0, 0.0), seconds=2.0, device_faults=faults)
    assert loop.fw.fault == ("core", 0, 3)  # OMB_FAULT_IMU_STALE
    assert all(not s.torque_on for s in loop.eng.servos)
