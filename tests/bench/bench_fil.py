"""Firmware-in-the-loop: lockstep speed over the ptys (target >= 20x real time) and the
real-time clock's 125 Hz period (target: p99 jitter under 1 ms, no missed cycle, 60 s)."""

from __future__ import annotations

import time

import numpy as np

from omburo.host.experiments import station_keeping
from omburo.host.fil import run_fil

PERIOD_S = 0.008


def main() -> None:
    sc = station_keeping().with_(duration_s=10.0)
    start = time.perf_counter()
    run_fil(sc, seed=0, clock="lockstep")
    lock_wall = time.perf_counter() - start
    rt = run_fil(station_keeping().with_(duration_s=60.0), seed=0, clock="realtime")
    periods = np.array(rt.extra["tick_periods_s"])
    jitter = np.abs(periods - PERIOD_S)
    missed = int(np.sum(periods > 1.5 * PERIOD_S))
    m = rt.metrics()
    print("### Firmware-in-the-loop over pseudo-terminals (host/fil.py)")
    print()
    print("| metric | value | unit | target | note |")
    print("|---|---|---|---|---|")
    print(f"| lockstep speed, 10 s station keeping | {10.0 / lock_wall:.1f} | x real time | >= 20 |"
          f" {lock_wall:.1f} s wall; limited by the Python device models (sim_hw) stepped "
          "at 1 kHz and the construct codecs, not by the ptys |")  # fmt: skip
    print(f"| real time: tick period p99 jitter | {np.percentile(jitter, 99) * 1e3:.3f} | ms |"
          f" < 1 | {len(periods)} periods over 60 s |")  # fmt: skip
    print(f"| real time: median period | {np.median(periods) * 1e3:.3f} | ms | 8 | |")
    print(f"| real time: missed cycles (period > 12 ms) | {missed} | | 0 | |")
    fault = rt.extra["app_fault"]
    late = rt.extra["counters"]["dxl_timeouts"]
    print(
        f"| real time: balanced for 60 s | {not m['fell']} | | True | firmware "
        f"{rt.extra['app_state']}, fault {fault[0]}; bulk reads answered too late: {late} "
        f"of {len(periods)} periods (three in a row are a servo timeout: torque off) |"
    )
    edges = [0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, np.inf]
    counts, _ = np.histogram(jitter * 1e3, bins=edges)
    print()
    print("Histogram of |period - 8 ms| in real time:")
    print()
    print("| jitter (ms) | periods |")
    print("|---|---|")
    for lo, hi, c in zip(edges[:-1], edges[1:], counts, strict=True):
        print(f"| {lo:g} .. {hi:g} | {c} |")


if __name__ == "__main__":
    main()
