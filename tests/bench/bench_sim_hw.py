"""Benchmark of the simulated hardware in real time (run as a script; prints Markdown).

- reply latency on the MX-64 bus at 1 Mbps: from the host's last request byte written to
  the first status byte read, Return Delay Time 250 (500 us, the table's default);
- IMU stream period jitter at 125 Hz (0x80 accel, gyro, Euler at decimation 8) and at
  500 Hz (0x82 filter Euler at decimation 1), 921600 baud so the wire is not the limit.
"""

from __future__ import annotations

import os
import select
import statistics
import termios
import time
import tty

import numpy as np

from omburo.protocol import dynamixel as dxl
from omburo.protocol import mip
from omburo.sim_hw.runtime.client import SimHwProcess
from omburo.sim_hw.runtime.scheduling import realtime_scheduling

TUNING: list[str] = []  # what realtime_scheduling could do here (printed with the figures)

RETURN_DELAY_S = 250 * 2e-6


def open_raw(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd, termios.TCSANOW)
    return fd


def drain(fd: int, timeout: float) -> bytes:
    out = b""
    while select.select([fd], [], [], timeout)[0]:
        try:
            out += os.read(fd, 4096)
        except BlockingIOError:
            break
    return out


def reply_latency(n: int = 400) -> list[float]:
    lat: list[float] = []
    with SimHwProcess(["--seed", "1"]) as p, realtime_scheduling(p.proc.pid) as notes:
        TUNING.extend(notes)
        fd = open_raw(p.info["dynamixel"])
        req = dxl.ping(1)
        try:
            for _ in range(n):
                termios.tcflush(fd, termios.TCIFLUSH)
                os.write(fd, req)
                t0 = time.perf_counter()
                if not select.select([fd], [], [], 0.1)[0]:
                    continue
                t1 = time.perf_counter()
                lat.append(t1 - t0)
                got = drain(fd, 0.002)
                while len(got) < 6:  # the rest of the 6-byte status
                    got += drain(fd, 0.01)
                time.sleep(0.001)
        finally:
            os.close(fd)
    return lat


def stream_periods(dset: int, setup: list[bytes], seconds: float = 2.0) -> list[float]:
    with (
        SimHwProcess(["--seed", "1", "--imu-baud", "921600"]) as p,
        realtime_scheduling(p.proc.pid),
    ):
        fd = open_raw(p.info["imu"])
        try:
            for cmd in setup:
                os.write(fd, cmd)
                drain(fd, 0.05)
            os.write(fd, mip.resume())  # its ACK is skipped below (another descriptor set)
            dec = mip.StreamDecoder()
            stamps: list[float] = []
            end = time.perf_counter() + seconds
            for _ in range(5):  # settle: skip the first packets
                select.select([fd], [], [], 0.05)
                dec.feed(os.read(fd, 4096))
            while time.perf_counter() < end:
                if select.select([fd], [], [], 0.05)[0]:
                    chunk = os.read(fd, 4096)
                    t = time.perf_counter()
                    stamps += [t for pk in dec.feed(chunk) if pk.descriptor_set == dset]
        finally:
            os.close(fd)
    return list(np.diff(stamps))


def row(metric: str, value: float, unit: str, target: str, note: str) -> str:
    return f"| {metric} | {value:.3f} | {unit} | {target} | {note} |"


def main() -> None:
    lat_ms = [x * 1e3 for x in reply_latency()]
    med = statistics.median(lat_ms)
    p99 = float(np.percentile(lat_ms, 99))
    rows = [
        row("MX-64 reply latency, median", med, "ms", "",
            f"{len(lat_ms)} PINGs, 1 Mbps, RDT 0.5 ms"),
        row("MX-64 reply latency, p99", p99, "ms", f"< {RETURN_DELAY_S * 1e3 + 1:.1f}",
            "return delay + under 1 ms"),
        row("MX-64 reply latency beyond the return delay, p99", p99 - RETURN_DELAY_S * 1e3,
            "ms", "< 1", ""),
    ]  # fmt: skip
    for hz, dset, setup in (
        (125, 0x80, [mip.set_idle(), mip.imu_message_format([(4, 8), (5, 8), (0x0C, 8)]),
                     mip.stream_enable(mip.StreamDevice.IMU)]),
        (500, 0x82, [mip.set_idle(), mip.filter_message_format([(5, 1)]),
                     mip.stream_enable(mip.StreamDevice.FILTER)]),
    ):  # fmt: skip
        periods = np.array(stream_periods(dset, setup)) * 1e3
        dev = np.abs(periods - 1e3 / hz)
        rows += [
            row(f"IMU {hz} Hz period, mean", float(periods.mean()), "ms", f"{1e3 / hz:.3f}",
                f"{len(periods)} periods, host-side arrival"),
            row(f"IMU {hz} Hz period jitter, std", float(periods.std()), "ms", "", ""),
            row(f"IMU {hz} Hz period jitter, p99 abs", float(np.percentile(dev, 99)), "ms",
                "< 1", "abs(period - nominal)"),
        ]  # fmt: skip
    load = os.getloadavg()[0]
    print("### Simulated hardware (sim-hw, real time)\n")
    print(
        f"Real time on a shared machine (1-minute load average {load:.2f} on "
        f"{os.cpu_count()} CPUs): the tails are the scheduler's as much as the sim's. "
        f"Scheduling (sim_hw/runtime/scheduling.py): {'; '.join(TUNING)}.\n"
    )
    print("| metric | value | unit | target | note |")
    print("|---|---:|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
