"""Fault campaign figures: the whole campaign's time, and the issue's 60 s target at a byte
error rate of 1e-4 on both links."""

from __future__ import annotations

import time

from omburo.host.campaigns.executor import make_executor, run_campaign, run_seeds
from omburo.host.campaigns.faults import Cell, CellSpec, default_cells, run_cell, summarize


def main() -> None:
    cells = default_cells()
    specs = [CellSpec(c, s, 10.0) for c, s in zip(cells, run_seeds(0, len(cells)), strict=True)]
    start = time.perf_counter()
    with make_executor("process") as ex:
        result = summarize(run_campaign(run_cell, specs, ex, progress=False))
    wall = time.perf_counter() - start
    long_ = run_cell(CellSpec(Cell("byte_error", "both", rate=1e-4), run_seeds(1, 1)[0], 60.0))
    # the telemetry frame's counters (docs/telemetry.md, COUNTER_NAMES): the corruption seen
    # as bad checksums, statuses that never came and periods without an IMU packet
    c = long_["counters"]
    seen = sum(c[n] for n in ("dxl_checksum", "imu_checksum", "dxl_timeouts_1", "dxl_timeouts_2",
                              "imu_missed"))  # fmt: skip
    print("### Fault campaign (omburo faults)")
    print()
    print("| metric | value | unit | target | note |")
    print("|---|---|---|---|---|")
    print(
        f"| campaign, {len(cells)} cells of 10 s | {wall:.0f} | s | - | process pool, 2 workers |"
    )
    print(f"| all safety rules met | {result['all_rules_met']} | | True | docs/safety.md |")
    print(
        f"| 60 s at 1e-4 corrupt bytes, both links: balanced | {long_['balanced']} | | True |"
        f" worst tilt {long_['max_tilt_deg']:.2f} deg; {seen} errors counted |"
    )
    for cell in result["cells"]:
        if not cell["torque_off_required"]:
            continue
        what = cell["duration_s"] if cell["duration_s"] is not None else cell["error"]
        off_ms = cell["torque_off_s"] * 1e3 if cell["torque_off_s"] is not None else float("nan")
        bound_ms = cell["torque_off_bound_s"] * 1e3
        print(
            f"| torque off after {cell['fault']} {cell['link']} {what} | {off_ms:.0f} | ms |"
            f" <= {bound_ms:.0f} | |"
        )


if __name__ == "__main__":
    main()
