"""The fixed-point law of firmware/core against the float reference.

The reference: host/firmware/reference_law.py.

Error bound of the law (derived from the Q formats, fixed.h): with integer inputs v_j (LSB
l_j: 2^-13 rad, 2^-11 rad/s, 2^-8 rad/s) and gains g_ij = round(G_ij l_j / l_u 2^G), each
gain is off by at most half its LSB, l_u / (2 l_j 2^G) in SI, which times the input
|v_j| l_j gives |v_j| l_u / 2^(G+1); the final rounding of the accumulator costs at most
l_u / 2 (l_u = 2^-10 N m). The int32 accumulator is exact (the
design refuses gain rows with sum |g| > 65535, so |acc| < 2^31). Hence

    |u_fix - clip(u_float)| <= l_u (sum_j |v_j| / 2^(G+1) + 1/2)   (<= 0.033 N m at the extremes)

(clip: to the int16 range of u, where u_fix saturates instead of wrapping). A few ulp of
float64 (1e-9 N m) are added for the float sum itself.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from omburo.host.design import gains as gd
from omburo.host.firmware.core import Core, goal_word_to_units
from omburo.host.firmware.facts import ACTUATION_MODE
from omburo.host.firmware.loader import ffi, lib
from omburo.host.firmware.reference_law import ReferenceController

pytestmark = pytest.mark.ffi

DESIGN = gd.design(gd.load_inputs(mode=ACTUATION_MODE))  # the build's design
REF = ReferenceController(DESIGN)
LSB = np.array(gd.COLUMN_LSB)
U_LSB = gd.TORQUE_LSB
G = DESIGN.inputs.gain_frac
I16 = st.integers(-32768, 32767)
U_MAX = 32767 * U_LSB


def c_law(cfg: object, x: list[int], corr: list[int], psi: list[int]) -> list[int]:
    u = ffi.new("int16_t[2]")
    lib.omb_law(
        cfg, ffi.new("int16_t[6]", x), ffi.new("int16_t[2]", corr), ffi.new("int16_t[2]", psi), u
    )
    return [u[0], u[1]]


CORE = Core()


@given(
    x=st.lists(I16, min_size=6, max_size=6),
    corr=st.lists(st.integers(-715, 715), min_size=2, max_size=2),
    psi=st.lists(I16, min_size=2, max_size=2),
)
def test_fixed_law_within_q_format_bound(x: list[int], corr: list[int], psi: list[int]) -> None:
    # keep theta - corr inside int16 so the input subtraction does not saturate
    x[0] = max(-32768 + 715, min(32767 - 715, x[0]))
    x[1] = max(-32768 + 715, min(32767 - 715, x[1]))
    u_fix = np.array(c_law(ffi.addressof(CORE.raw.cfg), x, corr, psi)) * U_LSB
    xs = np.array(x, dtype=float) * LSB[:6]
    cs = np.array(corr, dtype=float) * LSB[0]
    ps = np.array(psi, dtype=float) * LSB[6:]
    u_float = np.clip(REF.law(xs, cs, ps), -32768 * U_LSB, U_MAX)
    v = np.array([x[0] - corr[0], x[1] - corr[1], *x[2:], *psi], dtype=float)
    bound = np.sum(np.abs(v)) * U_LSB / 2 ** (G + 1) + U_LSB / 2 + 1e-9
    assert np.all(np.abs(u_fix - u_float) <= bound), (u_fix, u_float, bound)


@pytest.mark.torque_law  # u in N m, G = 11: wheel mode's u are speeds at its own G (8)
def test_bound_is_not_vacuous() -> None:
    # at 1 rad / 1 rad/s the bound is ~5.6e-3 N m (format.gain_frac = 11), three orders
    # below the ~1..30 N m outputs: the comparison above would catch a wrong gain, sign or
    # shift
    v = np.array([8192, 8192, 2048, 2048, 256, 256, 256, 256], dtype=float)
    bound = np.sum(v) * U_LSB / 2 ** (G + 1) + U_LSB / 2
    assert bound < 6e-3
    assert np.max(np.abs(DESIGN.K_used)) > 1.0


@pytest.mark.parametrize("sign", [1, -1])
def test_extremes_saturate_not_wrap(sign: int) -> None:
    # every input at its extreme, in the direction that drives u the same way: u must sit
    # at the int16 end with the float's sign, never wrap to the other side
    g = [[CORE.raw.cfg.gain[i][j] for j in range(8)] for i in range(2)]
    for row in range(2):
        ext = [32767 if (g[row][j] >= 0) == (sign > 0) else -32768 for j in range(8)]
        x, psi = ext[:6], ext[6:]
        u = c_law(ffi.addressof(CORE.raw.cfg), x, [0, 0], psi)
        assert u[row] == (32767 if sign > 0 else -32768)


@given(
    st.lists(I16, min_size=6, max_size=6),
    st.lists(I16, min_size=2, max_size=2),
    st.lists(I16, min_size=2, max_size=2),
)
def test_no_input_wraps(x: list[int], corr: list[int], psi: list[int]) -> None:
    # over the whole representable range (saturating theta - corr included) the output has
    # the sign of the exact integer sum, or is zero: no wrap-around anywhere
    u = c_law(ffi.addressof(CORE.raw.cfg), x, corr, psi)
    v = [
        max(-32768, min(32767, x[0] - corr[0])),
        max(-32768, min(32767, x[1] - corr[1])),
        *x[2:],
        *psi,
    ]
    g = CORE.raw.cfg.gain
    for row in range(2):
        exact = sum(g[row][j] * v[j] for j in range(8))
        expect = max(-32768, min(32767, (exact + 2 ** (G - 1)) // 2**G))
        assert u[row] == expect


@given(st.integers(-(2**20), 2**20))
def test_goal_torque_word_encoding(units: int) -> None:
    limit = 1023
    w = lib.omb_goal_torque_word(units, limit)
    mag = min(abs(units), limit)
    assert w & 0x3FF == mag
    assert bool(w & 0x400) == (units < 0)  # bit 10 = CW = negative (addr 71)
    assert w & ~0x7FF == 0
    assert goal_word_to_units(w) == max(-limit, min(limit, units))


def test_goal_torque_word_examples() -> None:
    assert lib.omb_goal_torque_word(0, 1023) == 0
    assert lib.omb_goal_torque_word(-1, 1023) == 0x401
    assert lib.omb_goal_torque_word(5000, 1023) == 1023
    assert lib.omb_goal_torque_word(-5000, 300) == 0x400 | 300
    assert lib.omb_signmag_to_int(0x400 | 17) == -17
    assert lib.omb_signmag_to_int(17) == 17


@pytest.mark.torque_law  # tau = T^T u to Goal Torque units: the torque mode's output map
@given(u=st.lists(st.integers(-8000, 8000), min_size=2, max_size=2))
def test_torque_map_matches_reference(u: list[int]) -> None:
    # tau = T^T u then goal units; the C rounds twice (n u2 to Q10, units): n = 4 is exact in
    # Q8 so only the units rounding (0.5) and the multiplier's relative error (design's
    # const_error['TAU'], ~1e-4 of |units|) remain: bound 0.5 + 1e-4 |units| + 0.5 for the
    # final integer compare, i.e. the words differ by at most one unit below ~5000 units
    core = Core()
    # route u straight through the law: a gain of exactly 2^G on theta makes u_int = theta_int
    core.configure(
        gain=[[2**G, 0, 0, 0, 0, 0, 0, 0], [0, 2**G, 0, 0, 0, 0, 0, 0]],
        corr_max=0,  # PI output pinned to zero
        fall_limit=32767,  # theta carries u here, not a lean
    )
    core.arm()
    th1, th2 = u[0], u[1]
    out = core.step_raw(th1, th2, 0, 0, 0, 0, 0, 0)
    res = core.last_output()
    assert out[2] == 0
    assert res.u == (th1 * U_LSB, th2 * U_LSB)
    units_ref = REF.goal_units(np.array(res.u))
    for i in range(2):
        got = goal_word_to_units(res.goal_torque[i])
        assert abs(got - units_ref[i]) <= 0.5 + 1e-4 * abs(units_ref[i]) + 1e-9
