"""Firmware-in-the-loop: lockstep speed (target >= 50x real time on the realistic robot, issue
17; issue 13 asks >= 20x) on both links of the host target, and the real-time clock's 125 Hz
period (target: p99 jitter under 1 ms, no missed cycle, 60 s).

``python tests/bench/bench_fil.py [lockstep|realtime|all] [--runs N] [--profile P] [--json]``
prints Markdown (default: all), or one JSON object with ``--json``. Lockstep runs on the
host target's two links (host/targets/fil.py ``LINKS``): ``inproc``, its default (the
devices in the runner's process: issue 17's row), and ``pty`` (the forked device process
over two ptys). The machine is shared and noisy: each is timed over N runs (default 3),
reported as the median and the best, and by CPU time (over ptys the runner's and the device
process's, which take turns: their sum bounds the speed on an idle machine whatever else
runs). In-process, one more run measures the devices' share: the CPU time inside
``LockstepCore.advance`` and ``state`` (the engine, and the core's few lines around it) per
8 ms period, the rest being the runner's own (the firmware's calls, its loop and log). The
forked device process's start-up is timed apart, as it is the same for any length of run.
``--profile`` is the robot's imperfection profile (default realistic, issue 17's figure).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from typing import Any

import numpy as np

import omburo.host.targets.fil as fil
from omburo.host.experiments.scenarios import station_keeping
from omburo.host.targets.fil import LINKS, run_fil, run_lockstep
from omburo.sim_hw.runtime.client import SimHwProcess

PERIOD_S = 0.008
# Lockstep speed on the realistic robot: issue 17's target, and issue 13's floor
TARGET_X, FLOOR_X = 50, 20
DURATIONS_S = (10.0, 30.0)


def startup_s() -> float:
    start = time.perf_counter()
    with SimHwProcess(["--lockstep"], fork=True):  # as run_lockstep starts it over ptys
        return time.perf_counter() - start


def cpu_s() -> tuple[float, float]:
    """CPU seconds of this process and of its ended children (the device process)."""
    t = os.times()
    return t.user + t.system, t.children_user + t.children_system


def devices_share_s(duration: float, profile: str) -> tuple[float, float]:
    """One in-process run: (CPU s inside LockstepCore's calls, CPU s of the whole run)."""
    core = fil.LockstepCore
    spent = [0.0]
    plain = {name: getattr(core, name) for name in ("advance", "state")}

    def timed(name: str) -> Any:
        def call(*args: Any, **kw: Any) -> Any:
            c = time.thread_time()
            try:
                return plain[name](*args, **kw)
            finally:
                spent[0] += time.thread_time() - c

        return call

    sc = station_keeping().with_(duration_s=duration, profile=profile)
    try:
        for name in plain:
            setattr(core, name, timed(name))
        c0 = time.thread_time()
        run_lockstep(sc, 0, link="inproc")
        total = time.thread_time() - c0
    finally:
        for name, f in plain.items():
            setattr(core, name, f)
    return spent[0], total


def lockstep(runs: int, profile: str) -> dict[str, Any]:
    start = statistics.median(startup_s() for _ in range(3))
    out: dict[str, Any] = {"profile": profile, "startup_s": start, "runs": runs, "rows": []}
    for link in LINKS:
        for duration in DURATIONS_S:
            walls, runner, device = [], [], []
            sc = station_keeping().with_(duration_s=duration, profile=profile)
            for _ in range(runs):
                c0, t0 = cpu_s(), time.perf_counter()
                run_lockstep(sc, 0, link=link)
                walls.append(time.perf_counter() - t0)
                c1 = cpu_s()
                runner.append(c1[0] - c0[0])
                device.append(c1[1] - c0[1])
            med, best = statistics.median(walls), min(walls)
            cpu = statistics.median(r + d for r, d in zip(runner, device, strict=True))
            row = {
                "link": link, "duration_s": duration, "speed_median": duration / med,
                "speed_best": duration / best, "wall_median_s": med,
                "cpu_runner_s": statistics.median(runner),
                "cpu_device_s": statistics.median(device), "speed_cpu": duration / cpu,
                "target": TARGET_X, "floor": FLOOR_X,
            }  # fmt: skip
            if link == "inproc":
                devices, total = devices_share_s(duration, profile)
                periods = duration / PERIOD_S
                row["devices_us_per_period"] = devices / periods * 1e6
                row["runner_us_per_period"] = (total - devices) / periods * 1e6
            out["rows"].append(row)
    return out


def lockstep_table(out: dict[str, Any]) -> None:
    print("| metric | value | unit | target | note |")
    print("|---|---|---|---|---|")
    start, runs = out["startup_s"], out["runs"]
    for r in out["rows"]:
        duration, med, link = r["duration_s"], r["wall_median_s"], r["link"]
        if link == "inproc":
            print(
                f"| lockstep speed, {duration:g} s station keeping, {out['profile']} robot |"
                f" {r['speed_median']:.1f} | x real time | >= {TARGET_X} | issue 17's target"
                f" (issue 13: >= {FLOOR_X}): the host target's default link, in-process;"
                f" median of {runs}; best {r['speed_best']:.1f}x; {med:.2f} s wall"
                " |"
            )
            print(
                f"| lockstep speed by CPU time, {duration:g} s | {r['speed_cpu']:.1f} | x real"
                f" time | - | {r['cpu_runner_s']:.2f} s of CPU, one process |"
            )
            print(
                f"| lockstep in-process, {duration:g} s: devices / runner per 8 ms period |"
                f" {r['devices_us_per_period']:.0f} / {r['runner_us_per_period']:.0f} | us"
                f" of CPU | <= 160 together | inside LockstepCore (the engine) / the rest"
                f" (firmware calls, loop, log); one run |"
            )
        else:
            print(
                f"| lockstep speed over ptys, {duration:g} s station keeping,"
                f" {out['profile']} robot | {r['speed_median']:.1f} | x real time | - |"
                f" --link pty: the forked device process; median of {runs}; best"
                f" {r['speed_best']:.1f}x; {med:.2f} s wall, of which {start:.2f} s the"
                f" device process's start-up ({duration / (med - start):.1f}x without"
                " it) |"
            )
            print(
                f"| lockstep speed over ptys by CPU time, {duration:g} s | {r['speed_cpu']:.1f}"
                f" | x real time | - | runner {r['cpu_runner_s']:.2f} s + device process"
                f" {r['cpu_device_s']:.2f} s of CPU (they take turns) |"
            )


def realtime(as_json: bool = False) -> dict[str, Any]:
    rt = run_fil(station_keeping().with_(duration_s=60.0), seed=0, clock="realtime")
    periods = np.array(rt.extra["tick_periods_s"])
    jitter = np.abs(periods - PERIOD_S)
    missed = int(np.sum(periods > 1.5 * PERIOD_S))
    m = rt.metrics()
    figures = {
        "p99_jitter_ms": float(np.percentile(jitter, 99) * 1e3),
        "median_period_ms": float(np.median(periods) * 1e3),
        "missed": missed,
        "periods": len(periods),
        "balanced": not m["fell"],
    }
    if as_json:
        return figures
    print("| metric | value | unit | target | note |")
    print("|---|---|---|---|---|")
    print(
        f"| real time: tick period p99 jitter | {np.percentile(jitter, 99) * 1e3:.3f} | ms |"
        f" < 1 | {len(periods)} periods over 60 s |"
    )
    print(f"| real time: median period | {np.median(periods) * 1e3:.3f} | ms | 8 | |")
    print(f"| real time: missed cycles (period > 12 ms) | {missed} | | 0 | |")
    fw = rt.firmware
    fault = fw.fault.name if fw.fault else "none"
    late = [fw.counters["dxl_timeouts_1"], fw.counters["dxl_timeouts_2"]]
    print(
        f"| real time: balanced for 60 s | {not m['fell']} | | True | firmware "
        f"{fw.state}, fault {fault}; bulk reads answered too late: {late} "
        f"of {len(periods)} periods (three in a row are a servo timeout: torque off) |"
    )
    tuning = rt.extra.get("realtime_tuning")
    if tuning:
        print(f"| real time: scheduling | {tuning} | | | |")
    edges = [0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, np.inf]
    counts, _ = np.histogram(jitter * 1e3, bins=edges)
    print()
    print("Histogram of |period - 8 ms| in real time:")
    print()
    print("| jitter (ms) | periods |")
    print("|---|---|")
    for lo, hi, c in zip(edges[:-1], edges[1:], counts, strict=True):
        print(f"| {lo:g} .. {hi:g} | {c} |")
    return figures


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("what", nargs="?", choices=("lockstep", "realtime", "all"), default="all")
    p.add_argument("--runs", type=int, default=3, help="lockstep runs per duration")
    p.add_argument("--profile", default="realistic", help="the robot's imperfections")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    if args.runs < 1:
        p.error(f"--runs: at least 1, got {args.runs}")
    figures: dict[str, Any] = {}
    if not args.json:
        print("### Firmware-in-the-loop (host/targets/fil.py)")
        print()
    if args.what in ("lockstep", "all"):
        figures["lockstep"] = lockstep(args.runs, args.profile)
        if not args.json:
            lockstep_table(figures["lockstep"])
            print()
    if args.what in ("realtime", "all"):
        figures["realtime"] = realtime(args.json)
    if args.json:
        print(json.dumps(figures))


if __name__ == "__main__":
    main()
