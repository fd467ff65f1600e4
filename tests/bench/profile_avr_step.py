"""Where the control step's cycles go on the simulated ATmega2560 (docs/avr.md's table).

Not a benchmark of its own (run_all.py runs bench_*.py only): it copies
firmware/core/controller.c into a temporary folder with a GPIOR0 marker between the parts
of omb_core_step, builds tests/c/core_cycles.c against the copy as bench_avr_step.py does,
and prints the median and max cycles of each part of the station-keeping steps (the firmware's
configuration: the step with it as constants), or of another case of bench_avr_step.py
(--case). Each marker costs a cycle or two and changes the
register allocation a little, so the parts add up to a little more than the whole step.
The markers are placed by the lines they follow: if controller.c changes, this script says
which line it no longer finds.

Run: .venv/bin/python tests/bench/profile_avr_step.py [--case CASE] [--json]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_avr_step import CASES as STEP_CASES
from bench_avr_step import FW, markers

# (line of core_step or of what it inlines, marker before it, marker after it)
PLACES = [
    ("    motor_speeds(c, g, kind, s, enc_fresh);", 10, 11),
    ("    if (!OMB_LIMITS_CONST(kind)) {", 12, None),
    ("    position_pi(c, g, k, kind);", 22, 14),
    ("    c->pos_err[0] = omb_clamp_pos(", 18, None),
    ("    e0 = omb_shr_round16_bounded(", 19, None),
    ("        c->theta_corr[0] = pi_axis(c, k, kind, 0, e0, lim, ilim);", 20, None),
    ("        law_rows(k, kind, c->law_form, v, out->u);", 15, 16),
    ("            torque_axis(g, kind, out, t1, lim, above, below, 1);", None, 24),
]
# (from marker, to marker): the part of the step between them (1 and 2: core_cycles.c's)
PARTS = [
    ((1, 10), "call, sensor ages, encoder unwrap (eq. 1)"),
    ((10, 11), "motor speeds"),
    ((11, 12), "supervisor (fall, stale sensors)"),
    ((12, 22), "held-body check, trapezoid, velocity references and their advance"),
    ((22, 18), "measured advance (eq. 2)"),
    ((18, 19), "position error update"),
    ((19, 20), "PI inputs scaled"),
    ((20, 14), "PI compensator, two axes (eq. 12)"),
    ((14, 15), "state vector"),
    ((15, 16), "law: [-K, H] times 8 inputs, two rows (eq. 8-11)"),
    ((16, 24), "torque map T^T u, goal-torque words, commanded torque"),
    ((24, 2), "return"),
]
# --case: (start, end) marker of bench_avr_step.py's case (its CASES: core_cycles.c)
CASES = {
    "station": STEP_CASES["station"],
    "ramp": STEP_CASES["ramp"],
    "stress": STEP_CASES["stress"],
    "gains": STEP_CASES["stress_gains"],
    "limit": STEP_CASES["stress_runtime_cfg"],
    "coupled": STEP_CASES["stress_params_coupled"],
    "saturating": STEP_CASES["stress_params_saturating"],
}
MARK_H = "#include <avr/io.h>\n#define OMB_MARK(n) (GPIOR0 = (n))\n"


def instrumented(tmp: Path) -> Path:
    text = (FW / "core/controller.c").read_text()
    for line, before, after in PLACES:
        if text.count(line) != 1:
            raise SystemExit(f"profile_avr_step: '{line.strip()}' not found once in controller.c")
        mark_before = f"OMB_MARK({before});\n" if before else ""
        mark_after = f"\nOMB_MARK({after});" if after else ""
        text = text.replace(line, mark_before + line + mark_after)
    (tmp / "mark.h").write_text(MARK_H)
    out = tmp / "controller_marked.c"
    out.write_text(text)
    return out


def main(argv: list[str] | None = None) -> None:
    """Print the parts' median cycles as a Markdown table, or with ``--json`` one object."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument(
        "--case",
        choices=list(CASES),
        default="station",
        help="the station-keeping steps (default), those while the reference ramps, or the"
        " random words of bench_avr_step.py with the firmware's configuration (stress), gains"
        " set (gains), a limit too (limit), every parameter changed (coupled) or gains of any"
        " size (saturating)",
    )
    args = ap.parse_args(argv)
    first, last = CASES[args.case]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        marks = markers(["-include", str(tmp / "mark.h")], instrumented(tmp))
    gaps: dict[tuple[int, int], list[int]] = defaultdict(list)
    inside = False  # the case's steps only: from its first marker to its last
    for (c0, v0), (c1, v1) in itertools.pairwise(marks):
        inside = v0 == first or (inside and v0 != last)
        if inside:
            gaps[(v0 if v0 != first else 1, v1 if v1 != last else 2)].append(c1 - c0)
    parts = {name: int(np.median(gaps[key])) for key, name in PARTS}
    worst = {name: int(np.max(gaps[key])) for key, name in PARTS}
    if args.json:
        print(
            json.dumps(
                {
                    "parts_cycles": parts,
                    "parts_cycles_max": worst,
                    "total_with_markers": sum(parts.values()),
                }
            )
        )
        return
    print("| part | median | max |\n|---|---|---|")
    for name, cycles in parts.items():
        print(f"| {name} | {cycles} | {worst[name]} |")
    print(f"| all parts (markers included) | {sum(parts.values())} | {sum(worst.values())} |")


if __name__ == "__main__":
    main()
