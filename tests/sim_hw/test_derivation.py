"""The paper's printed dynamics against a derivation from its own modelling choices.

sim_hw/plant/derivation.py derives M, C, F, G from the positions and energies of Appendix A;
here every printed entry of M, C, F, G (Appendix A) and of A, B (Appendix B) is compared
with it symbolically. Exactly the entries listed in docs/errata.md may disagree, and they
must disagree in the documented way.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import sympy as sp

from omburo.sim_hw.plant.derivation import derive, linearized_state_space, paper_printed, symbols

pytestmark = pytest.mark.slow

ERRATA = Path(__file__).resolve().parents[2] / "docs" / "errata.md"


def _flat(expr: sp.Expr) -> sp.Expr:
    s = symbols()
    return expr.subs({s.p["gamma"]: 0, s.p["beta"]: 0})


def _same(a: sp.Expr, b: sp.Expr) -> bool:
    return sp.simplify(sp.expand_trig(sp.expand(a - b))) == 0


@pytest.fixture(scope="module")
def derived() -> dict[str, sp.Expr]:
    dv = derive()
    out: dict[str, sp.Expr] = {}
    for i in range(4):
        for j in range(i, 4):
            out[f"M{i + 1}{j + 1}"] = dv.M[i, j]
        out[f"C{i + 1}"] = dv.C[i]
        out[f"F{i + 1}"] = dv.F[i]
        out[f"G{i + 1}"] = _flat(dv.G[i])
    return out


def test_mass_matrix_is_symmetric() -> None:
    M = derive().M
    assert all(_same(M[i, j], M[j, i]) for i in range(4) for j in range(4))


def test_printed_entries_agree_except_the_documented_erratum(derived) -> None:
    printed = paper_printed()
    disagree = sorted(k for k, v in derived.items() if not _same(v, printed[k]))
    assert disagree == ["G2"]
    # E1: the printed G2 has the wrong sign; the derivation gives -[m(R-r) + m_b l cos th1]
    # g sin th2, which is what Appendix B's a6 = -m_b g l - m g (R - r) linearizes.
    assert _same(derived["G2"], -printed["G2"])


def test_errata_document_lists_what_this_test_finds() -> None:
    text = ERRATA.read_text()
    assert re.search(r"^## E1\b.*G_2", text, flags=re.MULTILINE)


def test_linearization_equals_appendix_b() -> None:
    A, B = linearized_state_space()
    printed = paper_printed()
    for i in range(6):
        for j in range(6):
            want = printed.get(f"A{i + 1}{j + 1}", 1 if (i, j) in ((0, 2), (1, 3)) else 0)
            assert _same(A[i, j], want), f"A{i + 1}{j + 1}"
        for j in range(2):
            assert _same(B[i, j], printed.get(f"B{i + 1}{j + 1}", 0)), f"B{i + 1}{j + 1}"


def test_linear_coefficients_of_eq_4_to_7(derived) -> None:
    """a1..a6 and M33, M44 are the upright values of M and the gravity stiffness."""
    s = symbols()
    printed = paper_printed()
    up = {v: 0 for v in [*s.q, *s.qd]}
    assert _same(derived["M11"].subs(up), printed["a1"])
    assert _same(derived["M13"].subs(up), printed["a2"])
    assert _same(derived["M22"].subs(up), printed["a4"])
    assert _same(derived["M24"].subs(up), printed["a5"])
    assert _same(sp.diff(derived["G1"], s.q[0]).subs(up), printed["a3"])
    assert _same(sp.diff(derived["G2"], s.q[1]).subs(up), printed["a6"])


def test_phi_positions_do_not_enter_on_flat_ground() -> None:
    """Section III-B: phi1, phi2 only set the position, so eq. (3) does not depend on them."""
    dv = derive()
    s = dv.s
    rhs = dv.rhs.applyfunc(_flat)
    for k in (2, 3):
        assert all(sp.simplify(sp.diff(e, s.q[k])) == 0 for e in [*rhs, *dv.M])
