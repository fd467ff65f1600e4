"""The device engine's CPU per control period in lockstep firmware-in-the-loop (issue 17:
the engine's own share of a 30 s realistic run, target <= 40 us a period): the loop of
sim_hw/csrc/engine.c with the bus, links and grid in C.

``python tests/bench/bench_engine.py [--duration S] [--profile P] [--repeat N] [--json]``
prints Markdown, or one JSON object with ``--json``.

A lockstep run of station keeping (``--target host``'s runner) is recorded once: every call
the runner makes on the Engine (feed_dxl, feed_imu, advance_until_output, advance_to,
take_output of either link, quiet_until, snapshot) with its arguments, in the device
process (forked from this one, or this one if the runner calls the engine in process).
The calls are then replayed on a new Engine of the same configuration in this process:
the same work every time, whatever else runs on the machine, timed in this process's CPU
seconds as the best of ``--repeat`` replays. Every replay must give the same answers and
the same final snapshot (checked: the benchmark fails otherwise).
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import pickle
import sys
import tempfile
import time
from typing import Any

from omburo.host.experiments.scenarios import station_keeping
from omburo.host.targets.fil import run_fil
from omburo.sim_hw.devices import engine as engine_mod
from omburo.sim_hw.devices import wire

PERIOD_S = 0.008  # the firmware's control period (host/firmware/facts.py holds the fact)
TARGET_US = 40.0  # issue 17's share for the engine: <= 0.15 s of CPU per 30 s


def record(duration_s: float, profile: str, folder: str) -> list[tuple]:
    """The Engine calls of one lockstep run (see the module's docstring)."""
    Engine, Link = engine_mod.Engine, wire.Link
    saved = {n: getattr(Engine, n) for n in ("__init__", "feed_dxl", "feed_imu",
             "advance_until_output", "advance_to", "quiet_until", "snapshot")}  # fmt: skip
    saved_take = Link.take_output
    files: dict[int, Any] = {}

    def rec(*item: Any) -> None:
        pid = os.getpid()
        if pid not in files:
            files[pid] = open(os.path.join(folder, f"rec.{pid}"), "wb")
        pickle.dump(item, files[pid])
        files[pid].flush()

    def init(self: Any, config: Any = None) -> None:
        saved["__init__"](self, config)
        rec("init", self.config)
        self.dxl_link._bench, self.imu_link._bench = "dxl", "imu"

    def outer(name: str) -> Any:  # the runner's calls, not the engine's own inner ones
        def call(self: Any, *args: Any, **kw: Any) -> Any:
            depth = getattr(self, "_bench_depth", 0)
            if depth == 0:
                rec(name, args, kw)
            self._bench_depth = depth + 1
            try:
                return saved[name](self, *args, **kw)
            finally:
                self._bench_depth = depth

        return call

    def take(self: Any, until: float) -> Any:
        if getattr(self, "_bench", None):
            rec("take", self._bench, until)
        return saved_take(self, until)

    Engine.__init__ = init  # type: ignore[method-assign]
    for name in saved:
        if name != "__init__":
            setattr(Engine, name, outer(name))
    Link.take_output = take  # type: ignore[method-assign]
    try:
        run_fil(station_keeping().with_(duration_s=duration_s, profile=profile), seed=0)
    finally:
        for name, fn in saved.items():
            setattr(Engine, name, fn)
        Link.take_output = saved_take  # type: ignore[method-assign]
        for f in files.values():
            f.close()
    best: list[tuple] = []
    for path in glob.glob(os.path.join(folder, "rec.*")):
        with open(path, "rb") as f:
            items = []
            while True:
                try:
                    items.append(pickle.load(f))
                except EOFError:
                    break
        if items and items[0][0] == "init" and len(items) > len(best):
            best = items
    if not best:
        raise SystemExit("bench_engine: the run made no Engine calls to record")
    return best


def replay(calls: list[tuple]) -> tuple[float, str]:
    """CPU seconds of one replay on a new Engine (the calls bound beforehand: the loop
    around them is all the harness adds), and a digest of every answer."""
    eng = engine_mod.Engine(calls[0][1])
    links = {"dxl": eng.dxl_link, "imu": eng.imu_link}
    ops: list[tuple[Any, tuple, dict]] = []  # bound before the clock starts
    for name, *rest in calls[1:]:
        if name == "take":
            ops.append((links[rest[0]].take_output, (rest[1],), {}))
        else:
            ops.append((getattr(eng, name), *rest))
    answers: list[Any] = []
    keep = answers.append
    t0 = time.process_time()
    for fn, args, kw in ops:
        keep(fn(*args, **kw))
    cpu = time.process_time() - t0
    digest = hashlib.sha256(repr((answers, eng.snapshot())).encode()).hexdigest()
    return cpu, digest


def measure(duration_s: float, profile: str, repeat: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as folder:
        calls = record(duration_s, profile, folder)
    periods = duration_s / PERIOD_S
    out: dict[str, Any] = {
        "duration_s": duration_s,
        "profile": profile,
        "calls": len(calls) - 1,
        "periods": periods,
        "target_us": TARGET_US,
        "loops": {},
    }
    runs = [replay(calls) for _ in range(repeat)]
    best = min(cpu for cpu, _ in runs)
    out["loops"]["c"] = {"cpu_s": best, "us_per_period": best / periods * 1e6}
    if len({d for _, d in runs}) != 1:
        raise SystemExit("bench_engine: two replays of the same calls answered differently")
    return out


def table(out: dict[str, Any]) -> None:
    d, p, n = out["duration_s"], out["profile"], out["calls"]
    c = out["loops"]["c"]
    print("### Device engine CPU (bench_engine.py)\n")
    print("| metric | value | unit | target | note |")
    print("|---|---|---|---|---|")
    print(
        f"| engine CPU per control period, {d:g} s {p} station keeping, C loop |"
        f" {c['us_per_period']:.1f} | us | <= {out['target_us']:g} | {c['cpu_s']:.3f} s of"
        f" CPU for the {n} recorded Engine calls of a lockstep run, best replay |"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds of robot time")
    ap.add_argument("--profile", default="realistic", help="the robot's imperfections")
    ap.add_argument("--repeat", type=int, default=5, help="replays (best)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if not args.duration > 0 or args.repeat < 1:
        ap.error("--duration must be > 0 and --repeat >= 1")
    out = measure(args.duration, args.profile, args.repeat)
    if args.json:
        print(json.dumps(out))
    else:
        table(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
