"""The float build of the law (-DOMB_FLOAT_LAW, `make firmware FLOAT_LAW=1`) against the fixed one.

The float build exists for comparison (its AVR cycles are in tests/bench/bench_avr_step.py),
so it must compute the same law: tests/c/core_vectors.c is built both ways and run over a
seeded trajectory of sensor values near upright (tilts within 2 deg, rates within 0.3 rad/s,
a few counts per period on the encoders, velocity commands within the limits).

Tolerance, from the fixed formats (docs/fixed-point.md): the fixed law differs from the
exact one by at most sum_j |v_j| / 2^(G+1) + 1/2 LSB of u (2^-10 N m); here sum_j |v_j|
stays below ~8,000 LSB (theta_corr reaches ~2,900), so under 2.5 LSB on u1 and u2.
tau1 = n u2 multiplies that by n = 4 and tau0 = u1 + n u2 adds both: at most 12.5 LSB of
tau, i.e. 1.9 goal units (5065 / 2^15 units per LSB), plus half a unit of rounding on
each side of the comparison, plus the PI: its theta_corr is rounded to 1 LSB in the fixed
law, which the theta1 gain (3.2 LSB of u per LSB) turns into up to 1.6 LSB of u, 1.2 units
of tau0. Allowed: 4 goal units (25 mN m, 0.4 % of the 6.5 N m limit) on every step;
theta_corr within 2 LSB of Q2.13 (0.014 deg). Measured: at most 3 units, mostly 0 or 1.
"""

from __future__ import annotations

import random
import subprocess

import pytest
from avr_vectors import C_DIR, FIRMWARE, FLAGS, ROOT, host_lines, write_core_vectors

BUILD = ROOT / "build" / "core-float"
STEPS = 400


def trajectory(seed: int = 7) -> list[list[int]]:
    rng = random.Random(seed)
    rows: list[list[int]] = []
    th = [0.0, 0.0]
    pos = [1000, 3000]
    for k in range(STEPS):
        cmd, vx, vy = (1, 0, 0) if k == 0 else (0, 0, 0)
        if k in (100, 250):
            cmd, vx, vy = 2, rng.randrange(-2048, 2048), rng.randrange(-600, 600)
        th = [max(-280.0, min(280.0, t + rng.gauss(0, 20))) for t in th]  # 2 deg = 286 LSB
        rates = [rng.randrange(-600, 600) for _ in range(2)]  # 0.3 rad/s (2048 LSB = 1 rad/s)
        steps = [rng.randrange(-6, 7) for _ in range(2)]
        pos = [(p + d) % 4096 for p, d in zip(pos, steps, strict=True)]
        speeds = [abs(d) * 9 | (0x400 if d < 0 else 0) for d in steps]  # ~ the same motion
        rows.append([round(th[0]), round(th[1]), *rates, *pos, *speeds, 3, cmd, vx, vy])
    return rows


def run(define: list[str]) -> list[list[int]]:
    write_core_vectors(BUILD, trajectory(), "tests/firmware/test_core_float_law.py")
    exe = BUILD / ("core_vectors_float" if define else "core_vectors_fixed")
    sources = [C_DIR / "core_vectors.c", C_DIR / "vec_print.c", *(FIRMWARE / "core").glob("*.c")]
    cmd = ["gcc", *FLAGS, *define, "-O2", "-fsanitize=undefined", "-fno-sanitize-recover=all"]
    includes = [f"-I{FIRMWARE}", f"-I{BUILD}", f"-I{C_DIR}"]
    subprocess.run([*cmd, *includes, *map(str, sources), "-o", str(exe)], check=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True, timeout=30)
    lines = host_lines(out.stdout)
    assert lines[-1] == "E" and len(lines) == STEPS + 1
    return [[int(w, 16) for w in line.split()[1:]] for line in lines[:-1]]


def signed_units(word: int) -> int:
    return -(word & 0x3FF) if word & 0x400 else word & 0x3FF


def s16(v: int) -> int:
    return v - 0x10000 if v >= 0x8000 else v


# The trajectory is sized for the torque law's gains: on the wheel law's (about 190 rad/s
# per rad of tilt) two thirds of its steps saturate the goal word, and the comparison would
# mean little; a wheel-mode trajectory is not written yet.
pytestmark = pytest.mark.torque_law


@pytest.fixture(scope="module")
def both() -> tuple[list[list[int]], list[list[int]]]:
    return run([]), run(["-DOMB_FLOAT_LAW"])


def test_float_build_gives_the_same_torques(both: tuple[list[list[int]], ...]) -> None:
    fixed, floating = both
    worst = 0
    for k, (a, b) in enumerate(zip(fixed, floating, strict=True)):
        assert a[6] == b[6] == 0x0001, f"step {k}: fault/mode"  # running, no fault
        for i in (0, 1):
            diff = abs(signed_units(a[i]) - signed_units(b[i]))
            assert diff <= 4, f"step {k} servo {i + 1}: {a[i]:#x} vs {b[i]:#x}"
            worst = max(worst, diff)
        for i in (7, 8):  # theta_corr
            assert abs(s16(a[i]) - s16(b[i])) <= 2, f"step {k}: theta_corr"
    # the comparison means something only where the torque is not at its limit (where both
    # builds trivially agree): most steps, with torques well beyond the tolerance
    free = [r for r in fixed if all(abs(signed_units(r[i])) < 1000 for i in (0, 1))]
    assert len(free) > STEPS // 2
    assert sorted(abs(signed_units(r[0])) for r in free)[len(free) // 2] > 100
    assert worst >= 1  # the float build really is a different computation
