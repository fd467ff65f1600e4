"""The smallest enclosing circle (station-keeping metric, Fig. 5)."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from omburo.host.targets.metrics import smallest_enclosing_circle

coord = st.floats(-1.0, 1.0, allow_nan=False)
points = st.lists(st.tuples(coord, coord), min_size=1, max_size=12)


def _brute_force_radius(pts: list[tuple[float, float]]) -> float:
    """The smallest circle is defined by 2 or 3 of the points: try them all."""
    best = math.inf
    cands = []
    for a, b in itertools.combinations(pts, 2):
        cands.append(((a[0] + b[0]) / 2, (a[1] + b[1]) / 2))
    for a, b, c in itertools.combinations(pts, 3):
        d = 2 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
        if abs(d) > 1e-12:
            ux = (
                sum(
                    (p[0] ** 2 + p[1] ** 2) * (q[1] - s[1])
                    for p, q, s in ((a, b, c), (b, c, a), (c, a, b))
                )
                / d
            )
            uy = (
                sum(
                    (p[0] ** 2 + p[1] ** 2) * (s[0] - q[0])
                    for p, q, s in ((a, b, c), (b, c, a), (c, a, b))
                )
                / d
            )
            cands.append((ux, uy))
    for cx, cy in cands or [pts[0]]:
        best = min(best, max(math.hypot(x - cx, y - cy) for x, y in pts))
    return best if cands else 0.0


@given(points)
def test_circle_holds_every_point_and_is_smallest(pts) -> None:
    cx, cy, r = smallest_enclosing_circle(pts)
    # 1e-9: the points are O(1), rounding in the circumcentre formula is ~1e-15 relative.
    assert all(math.hypot(x - cx, y - cy) <= r + 1e-9 for x, y in pts)
    assert r <= _brute_force_radius(pts) + 1e-9


def test_known_circle() -> None:
    pts = [(math.cos(a), math.sin(a)) for a in (0.1, 1.7, 3.0, 4.4, 5.9)]
    _, _, r = smallest_enclosing_circle(pts)
    assert abs(r - 1.0) < 1e-12


def test_collinear_points_give_the_circle_of_their_farthest_pair() -> None:
    """Points on one line (a run that only rolled back and forth along X, or along a slant),
    in both orders: the circle is the segment's, centred at its middle, its diameter the
    segment's length (no three of them have a circumcircle)."""
    for line in (
        [(0.01 * i, 0.0) for i in range(12)],
        [(0.5 - 0.1 * i, 0.2 * i) for i in range(9)],
    ):
        for pts in (line, line[::-1]):
            cx, cy, r = smallest_enclosing_circle(pts)
            (x0, y0), (x1, y1) = line[0], line[-1]
            half = math.hypot(x1 - x0, y1 - y0) / 2
            # the middle and half the length, to the float rounding of a few operations
            assert math.isclose(r, half, rel_tol=1e-12), f"radius {r} of a {2 * half} m segment"
            assert math.isclose(cx, (x0 + x1) / 2, abs_tol=1e-12)
            assert math.isclose(cy, (y0 + y1) / 2, abs_tol=1e-12)


def test_no_points_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"^smallest_enclosing_circle: no points$"):
        smallest_enclosing_circle([])
