"""The real ELF in simavr against the simulated robot for a whole experiment (issue 7's
chip-side figures): the station-keeping experiment as `omburo run station-keeping --target
simavr` runs it (its whole duration: the circle is measured over the last 10 s).

IMU-to-torque latency and bus time per period are taken on the chip's side of the harness
(host/targets/simavr.py says how); the stack is the painted high-water mark over the whole run.
The speed is given by wall time and by CPU time (a shared machine slows the first only); the
chip meets the devices at events (sim_hw/avr/bridge.py), their count a period is reported,
and the share of the cycles the chip slept (hal_idle).
``--json`` prints the figures as one JSON object instead of Markdown.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import time
from pathlib import Path

import numpy as np

from omburo.host.experiments.scenarios import PAPER, station_keeping
from omburo.host.targets.simavr import run_simavr

ROOT = Path(__file__).resolve().parents[2]  # the checkout (tests/bench/ is two below)


def static_ram() -> int:
    out = subprocess.run(["make", "--no-print-directory", "firmware"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    m = re.search(r"RAM (\d+) of", out)
    assert m, out
    return int(m[1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    ram = static_ram()
    sc = station_keeping()
    import omburo.sim_hw.avr.bridge as bridge

    meetings = []
    plain_run_to = bridge.AvrDeviceBridge.run_to

    def counted(self: bridge.AvrDeviceBridge, t_end: float) -> None:
        plain_run_to(self, t_end)
        meetings[:] = [self.meetings]

    bridge.AvrDeviceBridge.run_to = counted  # type: ignore[method-assign]
    cpu0 = time.process_time()
    run = run_simavr(sc)
    cpu = time.process_time() - cpu0
    bridge.AvrDeviceBridge.run_to = plain_run_to  # type: ignore[method-assign]
    m, e = run.metrics(), run.extra
    lat = np.array(e["imu_to_torque_latency_s"]) * 1e3
    bus = np.array(e["bus_time_per_period_s"]) * 1e3
    stack = int(e["stack_high_water_bytes"])
    circle = m["circle_diameter_m"] * 100
    paper = PAPER["circle_diameter_m"] * 100
    per_period = meetings[0] / len(run.t) if meetings and len(run.t) else float("nan")
    figures = {
        "duration_s": sc.duration_s, "circle_cm": circle, "fell": bool(m["fell"]),
        "latency_ms_median": float(np.median(lat)), "latency_ms_worst": float(lat.max()),
        "bus_ms_median": float(np.median(bus)), "bus_ms_worst": float(bus.max()),
        "stack_bytes": stack, "static_ram_bytes": ram,
        "simulated_s_per_wall_s": e["simulated_s_per_wall_s"],
        "simulated_s_per_cpu_s": sc.duration_s / cpu, "meetings_per_period": per_period,
        "chip_asleep_fraction": e["chip_asleep_fraction"],
    }  # fmt: skip
    if args.json:
        print(json.dumps(figures))
        return
    print(
        f"### The firmware ELF in simavr, {sc.duration_s:.0f} s of station keeping "
        "(host/targets/simavr.py)"
    )
    print()
    print("| metric | value | unit | target | note |")
    print("|---|---|---|---|---|")
    print(
        f"| station keeping circle | {circle:.2f} | cm | <= {paper:.1f} | fell: {m['fell']};"
        " the same metric as the host build |"
    )
    print(
        f"| IMU packet's last byte to the torque command, median / worst | {np.median(lat):.3f}"
        f" / {lat.max():.3f} | ms | < 0.5 worst | {len(lat)} packets; arrival on the chip's"
        " side (simavr's 11-bit bytes lag the wire by ~0.26 ms over a packet) |"
    )
    print(
        f"| bus time per period at 1 Mbps, median / worst | {np.median(bus):.3f} /"
        f" {bus.max():.3f} | ms | < 1 of 8 | torque sync write, bulk read, 2 statuses, return"
        " delay 0; simavr's bytes are 11 bits (0.47 ms at 10 bits) |"
    )
    print(f"| stack high-water over the run | {stack} | bytes | - | painted RAM |")
    print(f"| static RAM + stack | {ram + stack} | bytes | < 2048 | {ram} static |")
    print(
        f"| simavr speed | {e['simulated_s_per_wall_s']:.1f} | simulated s per wall s | >= 6 |"
        " chip, harness and the Python device models together |"
    )
    print(
        f"| simavr speed by CPU time | {figures['simulated_s_per_cpu_s']:.1f} | simulated s"
        f" per CPU s | - | {per_period:.1f} meetings of chip and devices a period"
        " (sim_hw/avr/bridge.py) |"
    )
    print(
        f"| chip asleep over the run | {100 * e['chip_asleep_fraction']:.0f} | % of the cycles"
        " | - | hal_idle; simavr skips slept cycles at once (docs/avr.md) |"
    )


if __name__ == "__main__":
    main()
