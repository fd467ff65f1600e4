"""The paper's controller (examples/paper-controller, an Arduino sketch that busy-waits: no
sleep) in simavr against the realistic robot, as `omburo compare` runs it: 30 s of station
keeping, held upright until 0.3 s. Its speed with the harness's fast-forward over busy-wait
passes (sim_hw/simavr/harness.c) and, over the first 5 s, without it (the same run to the
cycle: tests/sim_hw/test_avr_fast_forward.py). Wall time and CPU time (a shared machine
slows the first only). ``--json`` prints the figures as one JSON object instead of Markdown.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from omburo.host.arduino.sketch import build_sketch
from omburo.host.experiments.scenarios import station_keeping
from omburo.host.targets.simavr import run_simavr
from omburo.sim_hw.robot_file import load_robot

ROOT = Path(__file__).resolve().parents[2]  # the checkout (tests/bench/ is two below)
EXAMPLE = ROOT / "examples" / "paper-controller"
HOLD_S = 0.3  # the sketch's boot, 0.26 s (tests/host/test_paper_controller.py)
PERIOD_S = 0.008  # its 125 Hz pass


def _timed(duration: float, fast_forward: bool, elf: Path) -> dict[str, float]:
    import omburo.sim_hw.avr.bridge as bridge

    meetings: list[int] = []
    plain = bridge.AvrDeviceBridge.run_to

    def counted(self: bridge.AvrDeviceBridge, t_end: float) -> None:
        plain(self, t_end)
        meetings[:] = [self.meetings]

    sc = station_keeping().with_(duration_s=duration, profile="realistic", hold_s=HOLD_S)
    robot = load_robot(EXAMPLE / "robot.toml")
    bridge.AvrDeviceBridge.run_to = counted  # type: ignore[method-assign]
    try:
        cpu0, wall0 = time.process_time(), time.perf_counter()
        run = run_simavr(sc, elf=elf, robot_file=robot, fast_forward=fast_forward)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    finally:
        bridge.AvrDeviceBridge.run_to = plain  # type: ignore[method-assign]
    return {
        "wall": duration / wall,
        "cpu": duration / cpu,
        "jumped": run.extra["chip_fast_forward_fraction"],
        "meetings": meetings[0] * PERIOD_S / duration if meetings else float("nan"),
        "circle_cm": run.metrics()["circle_diameter_m"] * 100,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    elf = build_sketch(EXAMPLE, ROOT / "build" / "sketch" / "paper-controller").elf
    on = _timed(30.0, True, elf)
    short_on = _timed(5.0, True, elf)
    short_off = _timed(5.0, False, elf)
    figures = {
        "simulated_s_per_wall_s": on["wall"], "simulated_s_per_cpu_s": on["cpu"],
        "jumped_fraction": on["jumped"], "meetings_per_period": on["meetings"],
        "circle_cm": on["circle_cm"], "without_s_per_cpu_s": short_off["cpu"],
        "with_s_per_cpu_s_5s": short_on["cpu"],
    }  # fmt: skip
    if args.json:
        print(json.dumps(figures))
        return
    print("### The paper's controller in simavr, 30 s of station keeping (bench_avr_paper.py)")
    print()
    print("| metric | value | unit | target | note |")
    print("|---|---|---|---|---|")
    print(
        f"| paper's controller simavr speed | {on['wall']:.1f} | simulated s per wall s | >= 4 |"
        " examples/paper-controller, busy-waiting; chip, harness and Python devices together |"
    )
    print(
        f"| paper's controller simavr speed by CPU time | {on['cpu']:.1f} | simulated s per CPU"
        f" s | - | {on['meetings']:.1f} meetings of chip and devices a period |"
    )
    print(
        f"| paper's controller cycles jumped over | {100 * on['jumped']:.0f} | % of the cycles |"
        " - | busy-wait passes whose state repeats (sim_hw/simavr/harness.c fast-forward) |"
    )
    print(
        f"| paper's controller without the fast-forward, 5 s | {short_off['cpu']:.1f} |"
        f" simulated s per CPU s | - | with it over the same 5 s: {short_on['cpu']:.1f};"
        " the same run to the cycle |"
    )
    print(
        f"| paper's controller station keeping circle | {on['circle_cm']:.2f} | cm | <= 4.5 |"
        " the same metric as this firmware's |"
    )


if __name__ == "__main__":
    main()
