"""Speed of the Python protocol layer: stream-decoder packets per second, both protocols.

Run as a script with the venv's python; prints one Markdown section. Targets are 10x what
a real-time firmware-in-the-loop run needs, so the codecs are never its bottleneck:
Dynamixel at the paper's 125 Hz loop (Sec. II) with two servos, an instruction and a
status packet each, is 500 packets/s; the GX4-25 filter data at its 500 Hz base rate
(reference sheet) is 500 packets/s. Both targets: 5000 packets/s.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable

from omburo.protocol import dynamixel as dxl
from omburo.protocol import mip

CHUNK = 64  # bytes per feed(), about what a USB-serial read returns at 1 Mbps
TARGET = 5000.0


def _rate(fn: Callable[[], int], min_time: float = 0.5) -> float:
    """Items per second of ``fn`` (which returns the number of items it processed)."""
    fn()  # warm up
    n, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < min_time:
        n += fn()
    return n / elapsed


def _feed_all(make: Callable[[], object], stream: bytes, expected: int) -> Callable[[], int]:
    def run() -> int:
        dec = make()
        got = 0
        for i in range(0, len(stream), CHUNK):
            got += len(dec.feed(stream[i : i + CHUNK]))  # type: ignore[attr-defined]
        assert got == expected
        return got

    return run


def main() -> None:
    n = 200
    dxl_status = [
        dxl.build_status(1 + (k % 2), 0, (2048 + k).to_bytes(2, "little") + bytes(2))
        for k in range(n)
    ]
    dxl_stream = b"".join(dxl_status)
    dxl_instr = b"".join(dxl.bulk_read([(1, 36, 4), (2, 36, 4)]) for _ in range(n))
    mip_filter = [mip.filter_data([0.01 * k, -0.02, 1.5], 1, [0.1, 0.0, -0.1], 1) for k in range(n)]
    mip_stream = b"".join(mip_filter)
    mip_imu = b"".join(
        mip.imu_data([0, 0, -1], [0.1, 0.2, 0.3], [0.1, -0.2, 1.5]) for _ in range(n)
    )
    # 20 % of the bytes garbage: one corrupt packet after every four good ones
    bad = bytearray(mip_filter[0])
    bad[8] ^= 0xFF
    noisy = b"".join(mip_filter[k] + (bytes(bad) if k % 4 == 3 else b"") for k in range(n))

    rows = [
        ("Dynamixel status stream (10 B BULK_READ replies)", _rate(_feed_all(
            lambda: dxl.StreamDecoder("status"), dxl_stream, n))),
        ("Dynamixel instruction stream (BULK_READ x2)", _rate(_feed_all(
            lambda: dxl.StreamDecoder("instruction"), dxl_instr, n))),
        ("MIP filter data stream (0x82: Euler + rate)", _rate(_feed_all(
            mip.StreamDecoder, mip_stream, n))),
        ("MIP IMU data stream (0x80: accel, gyro, Euler)", _rate(_feed_all(
            mip.StreamDecoder, mip_imu, n))),
        ("MIP filter stream, 1 corrupt per 4 good", _rate(_feed_all(
            mip.StreamDecoder, noisy, n))),
    ]  # fmt: skip
    build = [
        ("Dynamixel build_status", _rate(lambda: len([dxl.build_status(1, 0, b"\0\x08\0\0")]))),
        ("MIP filter_data build", _rate(lambda: len([mip.filter_data([0.1, 0.2, 0.3])]))),
    ]
    print("### Python protocol layer (omburo.protocol)")
    print()
    print(f"Python {platform.python_version()}, {CHUNK}-byte chunks, 0.5 s per figure.")
    print()
    print("| metric | value | unit | target | note |")
    print("|---|---:|---|---:|---|")
    for name, rate in rows:
        note = "stream decoder, valid packets out"
        print(f"| {name} | {rate:,.0f} | packets/s | >= {TARGET:,.0f} | {note} |")
    for name, rate in build:
        print(f"| {name} | {rate:,.0f} | packets/s | | builder |")
    ratio = rows[0][1] / rows[2][1]
    print(f"| Dynamixel / MIP stream rate | {ratio:.2f} | ratio | | same run |")


if __name__ == "__main__":
    main()
