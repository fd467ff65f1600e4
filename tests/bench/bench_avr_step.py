"""Cycles of one control step on the simulated ATmega2560 (target: at most 2,000, and at
least 2x fewer than the float build of the same law measured the same way).

Builds tests/c/core_cycles.c with avr-gcc (-Os, controller.c with its flags on top: as
`make firmware`) twice, the fixed-point core and its float build (-DOMB_FLOAT_LAW,
`make firmware FLOAT_LAW=1`), and runs each in
the libsimavr harness (sim_hw/avr/chip.py), reading the GPIOR0 markers around omb_core_step
and around one float-to-fixed conversion of an IMU angle, then around the steps while the
velocity reference ramps towards a command (the case where psidot_ref is formed again), the
first steps after arming, a velocity-tracking trajectory of 1,500 steps, and the same
trajectory and random steps with configurations the board's parameters can set: gains alone
(the gains step), a limit too, every parameter at the end of its range that costs most
(decoupled gains: the board refuses coupled ones), and with the gains at the ends of their
range (the bounded step, which reads its configuration).
The target is the max over every step with the firmware's configuration; the other kinds'
maxima are reported beside it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from omburo.sim_hw.avr.chip import F_CPU, AvrError, Mega2560

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "firmware"
OPT = "-Os"  # as make firmware


def core_flags() -> list[str]:
    """controller.c's flags on top of the firmware's (mk/firmware.mk AVR_CORE_CFLAGS)."""
    out = subprocess.run(
        ["make", "-s", "--no-print-directory", "firmware-core-flags"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    )  # fmt: skip
    return out.stdout.split()


def markers(flags: list[str], controller: Path = FW / "core/controller.c") -> list[tuple[int, int]]:
    """GPIOR0 markers (cycle, value) of core_cycles.c built with flags and ``controller``
    (the core's, or an instrumented copy: tests/bench/profile_avr_step.py)."""
    cc = ["avr-gcc", "-mmcu=atmega2560", "-std=c99", OPT, "-Wall", "-Wextra", "-Werror",
          "-DF_CPU=16000000UL", *flags, f"-I{FW}"]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        elf = Path(tmp) / "core_cycles.elf"
        core = Path(tmp) / "controller.o"  # with its own flags, as make firmware builds it
        subprocess.run([*cc, *core_flags(), "-c", str(controller), "-o", str(core)], check=True)
        subprocess.run(
            [*cc, str(ROOT / "tests/c/core_cycles.c"), str(core), str(FW / "core/imu_input.c"),
             "-o", str(elf)],
            check=True,
        )  # fmt: skip
        target = Mega2560(elf)
        try:
            target.run_until(400_000_000)  # ends at its cli + sleep long before
        except AvrError:
            pass  # the program ends with cli + sleep: simavr stops there
        return target.markers()


# (start marker, end marker) of each case in core_cycles.c, and the JSON key prefix
CASES = {
    "station": (1, 2),
    "ramp": (4, 5),
    "first_after_arm": (6, 7),
    "trajectory": (8, 9),
    "trajectory_runtime_cfg": (30, 31),
    "stress": (32, 33),
    "trajectory_gains": (34, 35),
    "stress_gains": (36, 37),
    "stress_runtime_cfg": (38, 39),
    "stress_params_coupled": (40, 41),
    "stress_params_saturating": (42, 43),
}
TARGET = 2000


# core_cycles.c's marker of the kind of step omb_core_configure picked (controller.c)
KINDS = {50: "run time", 51: "constant", 52: "gains", 53: "bounded"}


def measure_kinds(defines: list[str]) -> tuple[dict[str, np.ndarray], dict[str, set[str]]]:
    """Cycles of each step of each case of core_cycles.c built with defines, and
    ``"conversion"``: each float-to-fixed angle conversion (markers 2 to 3); and the kinds
    of step each case's steps ran (the kind marked last before each of its steps)."""
    starts = {start: name for name, (start, _) in CASES.items()}
    ends = {end: name for name, (_, end) in CASES.items()}
    got: dict[str, list[int]] = {name: [] for name in [*CASES, "conversion"]}
    kinds: dict[str, set[str]] = {name: set() for name in CASES}
    open_at: dict[str, int] = {}
    last2 = None
    kind = None
    for cycle, value in markers(defines):
        if value in KINDS:
            kind = KINDS[value]
        if value in starts:
            open_at[starts[value]] = cycle
            kinds[starts[value]].add(str(kind))
        if value in ends and ends[value] in open_at:
            got[ends[value]].append(cycle - open_at.pop(ends[value]))
        if value == 2:
            last2 = cycle
        elif value == 3 and last2 is not None:
            got["conversion"].append(cycle - last2)
    return {name: np.array(v) for name, v in got.items()}, kinds


def measure_cases(defines: list[str]) -> dict[str, np.ndarray]:
    """Cycles of each step of each case of core_cycles.c built with defines (measure_kinds)."""
    return measure_kinds(defines)[0]


def measure(defines: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(cycles of each station-keeping step, cycles of each conversion) with defines."""
    m = measure_cases(defines)
    return m["station"], m["conversion"]


def figures() -> dict[str, float | int | bool | str]:
    """The step's figures: median and max cycles of each case (fixed point), the max over
    every step of the firmware's configuration against the target, the float build's
    station-keeping figures and their ratio, the conversion."""
    m, kinds = measure_kinds([])
    fstep, _ = measure(["-DOMB_FLOAT_LAW"])
    step = m["station"]
    firmware_cases = ["station", "ramp", "first_after_arm", "trajectory"]
    worst = max(int(m[c].max()) for c in firmware_cases)
    f: dict[str, float | int | bool | str] = {
        "step_cycles_median": int(np.median(step)),
        "step_cycles_max": worst,
        "step_us_median": float(np.median(step) / F_CPU * 1e6),
        "step_us_max": float(worst / F_CPU * 1e6),
        "step_target_cycles": TARGET,
        "step_target_met": bool(worst <= TARGET),
    }
    for case in CASES:
        prefix = "step" if case == "station" else case + "_step"
        if case != "station":
            f[f"{prefix}_cycles_median"] = int(np.median(m[case]))
        f[f"{prefix}_cycles_max_case"] = int(m[case].max())
        f[f"{prefix}_count"] = int(m[case].size)
        f[f"{prefix}_kind"] = " + ".join(sorted(kinds[case]))
    f.update(
        {
            "float_step_cycles_median": int(np.median(fstep)),
            "float_step_cycles_max": int(fstep.max()),
            "float_over_fixed": float(np.median(fstep) / np.median(step)),
            "imu_angle_conversion_cycles": int(np.median(m["conversion"])),
        }
    )
    return f


def main(argv: list[str] | None = None) -> None:
    """Print the figures as a Markdown table, or with ``--json`` as one JSON object."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    f = figures()
    if args.json:
        print(json.dumps(f))
        return
    print("### Control step on the simulated ATmega2560 (tests/c/core_cycles.c)")
    print()
    print("| metric | value | unit | target | note |")
    print("|---|---|---|---|---|")
    met = "met" if f["step_target_met"] else "not met"
    us, top = f["step_us_median"], f["step_cycles_max"]
    print(
        f"| core step (omb_core_step), median | {f['step_cycles_median']} | cycles | - |"
        f" {us:.0f} us of the 8 ms period, at constant velocity |"
    )
    print(
        f"| core step, max over every step measured | {top} | cycles | <= {TARGET} |"
        f" {f['step_us_max']:.0f} us; station keeping, ramping, first step after arming and a"
        f" velocity-tracking trajectory; {met} |"
    )
    sm, sx = f["stress_step_cycles_median"], f["stress_step_cycles_max_case"]
    print(
        f"| core step over random and edge sensor words, max | {sx} | cycles | - |"
        f" median {sm}, {f['stress_step_count']} steps, velocity commands in a fifth: the"
        " data-dependent paths (saturations, clamps, anti-windup) |"
    )
    rows = [
        ("ramp", "core step while the velocity reference ramps, median",
         "psidot_ref and its advance formed every step (both axes)"),
        ("first_after_arm", "core step, first after arming, median",
         "after a run, a fault or a disarm"),
        ("trajectory", "core step over a velocity-tracking trajectory, median",
         f"{f['trajectory_step_count']} steps: ramps in X, Y, both, a circle, a fall, a restart"),
        ("trajectory_runtime_cfg", "core step with the PI off (its gains 0), median",
         "the same trajectory after omb_core_configure with other gains: the gains step"),
        ("trajectory_gains", "core step with gains set as parameters, median",
         "the same trajectory, every gain about 10 % off (firmware/app/params.h): the gains"
         " step, which reads the gains and has the limits as constants"),
        ("stress_gains", "core step with gains set as parameters, random words, median",
         "the stress steps with those gains: the gains step's worst case; target <= 2000"),
        ("stress_runtime_cfg", "core step with a limit set as a parameter, random words, median",
         "the stress steps with those gains and another fall limit: the bounded step, which"
         " reads its whole configuration"),
        ("stress_params_coupled", "core step with every parameter changed, random words, median",
         "own-axis gains halved (the board refuses coupled ones), the largest velocity limits,"
         " a mirrored motor, the differenced speed: the bounded step"),
        ("stress_params_saturating", "core step with gains of any size, random words, median",
         "the same with own-axis gains at the ends of their range (rows beyond 2^16: the"
         " saturating terms), the other motor mirrored, the servo's speed: the bounded step"),
    ]  # fmt: skip
    for case, name, note in rows:
        med, mx = f[f"{case}_step_cycles_median"], f[f"{case}_step_cycles_max_case"]
        print(f"| {name} | {med} | cycles | - | max {mx}: {note} |")
    print(
        f"| same law in float (-DOMB_FLOAT_LAW), median | {f['float_step_cycles_median']} |"
        f" cycles | - | avr-libc software float; max {f['float_step_cycles_max']} |"
    )
    print(f"| float / fixed | {f['float_over_fixed']:.1f} | x | >= 2 | same program, same run |")
    print(
        f"| IMU angle float to Q2.13 | {f['imu_angle_conversion_cycles']} | cycles | - |"
        " integer work on the binary32 fields; the app does 4 per IMU sample |"
    )


if __name__ == "__main__":
    main()
