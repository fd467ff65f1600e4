"""Software-in-the-loop speed: robot seconds per wall second (target >= 200x real time).

60 s of station keeping with bias (C core + C plant through cffi, 1 kHz RK4), best of 3
runs; the plant alone is timed in the same run so the ratio says where the time goes.
"""

from __future__ import annotations

import time

import numpy as np

from omburo.host.experiments.scenarios import sil_scenario as scenario
from omburo.host.targets.sil import run_sil
from omburo.sim_hw.plant.dynamics import Plant


def main() -> None:
    sc = scenario("station-keeping-bias").with_(duration_s=60.0)
    walls = []
    for _ in range(3):
        start = time.perf_counter()
        run_sil(sc)
        walls.append(time.perf_counter() - start)
    wall = min(walls)
    plant = Plant()
    state = np.zeros(8)
    state[0] = 0.01
    start = time.perf_counter()
    for _ in range(7500):
        plant.advance(state, (0.0, 0.0), 0.008)
    plant_wall = time.perf_counter() - start
    print("### Software-in-the-loop (host/targets/sil.py)")
    print()
    print("| metric | value | unit | target | note |")
    print("|---|---|---|---|---|")
    print(
        f"| SIL speed, 60 s station keeping | {60.0 / wall:.0f} | x real time | >= 200 |"
        f" best of 3: {wall * 1000:.0f} ms wall for 60 s |"
    )
    print(
        f"| plant alone, 7,500 periods of 8 ms | {plant_wall * 1000:.0f} | ms | - |"
        f" {100 * plant_wall / wall:.0f} % of the SIL run |"
    )


if __name__ == "__main__":
    main()
