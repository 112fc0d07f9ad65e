"""The pairs of cells where a surface crosses itself (qcfem.geometry.intersections)."""

from __future__ import annotations

import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

import qcfem
from qcfem.examples import shapes
from qcfem.geometry.intersections import self_intersections

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "lsqc"))
from test_quads import quad_grid, rotation  # noqa: E402

X0 = 0.4137  # where the second sheet crosses the first: off every grid line


def _standing_sheet(perturb: float, bend: float = 0.0) -> np.ndarray:
    """The vertices of a 5 x 6 grid standing across z = 0 near x = X0 (y in [0.04, 1.04],
    off the flat grid's lines; z in [-0.3, 0.7]), bent by ``bend`` along z."""
    p, _ = shapes.rectangle(5, 6, perturb=perturb, seed=4)
    return np.stack([X0 + bend * p[:, 0] ** 2, p[:, 1] + 0.0371, p[:, 0] - 0.3], axis=1)


def _trace(corners: np.ndarray) -> np.ndarray | None:
    """The segment where the triangle ``corners`` meets the plane z = 0, as its two end
    points' (x, y) (``None`` if it does not)."""
    ends = []
    for i in range(3):
        p, q = corners[i], corners[(i + 1) % 3]
        if p[2] * q[2] < 0:
            ends.append(p[:2] + p[2] / (p[2] - q[2]) * (q[:2] - p[:2]))
    return np.array(ends) if len(ends) == 2 else None


def _meets(segment: np.ndarray, triangle: np.ndarray) -> bool:
    """Whether the segment (two (x, y) points) meets the triangle (three), clipped
    against the triangle's half-planes (Cyrus-Beck)."""
    p, d = segment[0], segment[1] - segment[0]
    a, b, c = triangle
    sign = np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
    lo, hi = 0.0, 1.0
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        f0 = sign * (e[0] * (p[1] - u[1]) - e[1] * (p[0] - u[0]))  # >= 0 inside
        df = sign * (e[0] * d[1] - e[1] * d[0])
        if df == 0.0:
            if f0 < 0.0:
                return False
        elif df > 0.0:
            lo = max(lo, -f0 / df)
        else:
            hi = min(hi, -f0 / df)
    return lo < hi


def _expected(points: np.ndarray, flat: np.ndarray, standing: np.ndarray) -> set[tuple[int, int]]:
    """The pairs (flat, standing) of triangles (of the sheet in z = 0 and of the one
    crossing it) where the standing one's trace in z = 0 meets the flat one."""
    pairs = set()
    for b, cell in enumerate(standing):
        trace = _trace(points[cell])
        if trace is None:
            continue
        for a, other in enumerate(flat):
            if _meets(trace, points[other][:, :2]):
                pairs.add((a, b))
    return pairs


@pytest.mark.parametrize("perturb", [0.0, 0.3])
def test_two_crossing_sheets_cross_where_one_meets_the_others_trace(perturb: float) -> None:
    """A grid in z = 0 and a grid standing across it, as one mesh: the pairs of
    cells found are those where a standing cell's trace in z = 0 meets a flat one."""
    pa, ca = shapes.rectangle(7, 6, perturb=perturb, seed=3)
    pb = _standing_sheet(perturb)
    cb = shapes.rectangle(5, 6)[1]
    points, cells = np.concatenate([pa, pb]), np.concatenate([ca, cb + pa.shape[0]])
    expected = {(a, ca.shape[0] + b) for a, b in _expected(points, ca, cb + pa.shape[0])}
    found = {tuple(p) for p in self_intersections(points, cells).tolist()}
    assert len(expected) > 10
    assert found == expected


def test_a_surface_that_does_not_meet_itself_has_no_crossing() -> None:
    """A sphere, a torus and a perturbed grid (cells that share a vertex are no pair)."""
    for points, cells in (
        shapes.icosphere(3),
        shapes.torus(),
        shapes.rectangle(12, 12, perturb=0.3),
    ):
        assert self_intersections(points, cells).shape == (0, 2)


def test_the_two_sides_of_a_seam_cut_open_do_not_cross(data_meshes) -> None:
    """`gpp-eight.open` is cut open along a seam (its vertices there duplicated): the
    cells on the two sides meet along it but do not cross (by vertex index alone,
    338 pairs met at the seam)."""
    data = qcfem.read_surface(data_meshes / "gpp-eight.open.off")
    distinct = np.unique(data.points, axis=0).shape[0]
    assert distinct < data.points.shape[0]  # the seam's copies
    assert self_intersections(data.points, data.cells).shape == (0, 2)


def _orient(a: list, b: list, c: list, d: list) -> Fraction:
    """The sign-exact orientation of ``d`` against the plane ``a b c`` (rationals)."""
    u = [b[i] - a[i] for i in range(3)]
    v = [c[i] - a[i] for i in range(3)]
    w = [d[i] - a[i] for i in range(3)]
    return (
        u[0] * (v[1] * w[2] - v[2] * w[1])
        - u[1] * (v[0] * w[2] - v[2] * w[0])
        + u[2] * (v[0] * w[1] - v[1] * w[0])
    )


def _crosses_exactly(p: list, q: list) -> bool:
    """Whether an edge of one triangle (three rational points) passes strictly through
    the other's interior, by exact orientation tests."""
    for edges, (a, b, c) in ((p, q), (q, p)):
        for i in range(3):
            s, t = edges[i], edges[(i + 1) % 3]
            if _orient(a, b, c, s) * _orient(a, b, c, t) < 0:
                sides = [_orient(s, t, a, b), _orient(s, t, b, c), _orient(s, t, c, a)]
                if all(x > 0 for x in sides) or all(x < 0 for x in sides):
                    return True
    return False


def test_the_crossings_of_a_real_scan_are_crossings_in_exact_arithmetic(data_meshes) -> None:
    """`moai` crosses itself at 6 pairs of cells: each one an edge through the other
    cell's interior, in rational arithmetic."""
    data = qcfem.read_surface(data_meshes / "moai.off")
    pairs = self_intersections(data.points, data.cells)
    assert pairs.shape[0] == 6

    def exact(cell: int) -> list:
        return [[Fraction(float(x)) for x in data.points[v]] for v in data.cells[cell]]

    assert all(_crosses_exactly(exact(a), exact(b)) for a, b in pairs.tolist())


def test_the_crossings_do_not_depend_on_units_position_or_orientation() -> None:
    """Scaled by 1e-6, rotated and moved: the same pairs."""
    pa, ca = shapes.rectangle(7, 6, perturb=0.3, seed=3)
    points = np.concatenate([pa, _standing_sheet(0.3)])
    cells = np.concatenate([ca, shapes.rectangle(5, 6)[1] + pa.shape[0]])
    moved = 1e-6 * (points @ rotation().T + np.array([1e3, -2e3, 5e2]))
    found = self_intersections(points, cells)
    assert found.shape[0] > 10
    np.testing.assert_array_equal(self_intersections(moved, cells), found)


def test_quadrilaterals_cross_where_their_triangles_do() -> None:
    """A flat quad grid and a bent one crossing it (its quads not planar): the pairs of
    quads one of whose triangles along the diagonal 0-2 meets one of the other's."""
    pa, _ = shapes.rectangle(7, 6)
    pb = _standing_sheet(0.3, bend=0.05)
    qa, qb = quad_grid(7, 6)[1], quad_grid(5, 6)[1] + pa.shape[0]
    points, quads = np.concatenate([pa, pb]), np.concatenate([qa, qb])
    ta = np.concatenate([qa[:, [0, 1, 2]], qa[:, [0, 2, 3]]])
    tb = np.concatenate([qb[:, [0, 1, 2]], qb[:, [0, 2, 3]]])
    expected = {
        (a % qa.shape[0], qa.shape[0] + b % qb.shape[0]) for a, b in _expected(points, ta, tb)
    }
    found = {tuple(p) for p in self_intersections(points, quads).tolist()}
    assert len(expected) > 10
    assert found == expected


def test_among_keeps_the_pairs_of_those_cells() -> None:
    """``among``: exactly the pairs with one of the chosen cells (two crossing sheets)."""
    pa, ca = shapes.rectangle(7, 6, perturb=0.3, seed=3)
    pb = _standing_sheet(0.3)
    cb = shapes.rectangle(5, 6)[1]
    points, cells = np.concatenate([pa, pb]), np.concatenate([ca, cb + pa.shape[0]])
    every = self_intersections(points, cells)
    rng = np.random.default_rng(2)
    for _ in range(3):
        among = rng.uniform(size=cells.shape[0]) < 0.3
        expected = every[among[every[:, 0]] | among[every[:, 1]]]
        assert 0 < expected.shape[0] < every.shape[0]
        assert np.array_equal(self_intersections(points, cells, among=among), expected)


def test_needles_are_tested_against_few_neighbours(monkeypatch) -> None:
    """An open cylinder of needles (aspect 100): each cell's bounding sphere reaches
    hundreds of others around the circle, its box a few; only the pairs whose boxes
    meet are tested (before: 41 pairs per cell here; 12 s and 2.4 GB at 9600 cells of
    aspect 100, now 2.0 s and 0.6 GB), and
    a needle pushed through the wall is still found."""
    import qcfem.geometry.intersections as intersections

    n = 400
    points, cells = shapes.cylinder(n, 3, length=3 * 100 * 2 * np.pi / n)  # aspect 100
    tested = []
    real = intersections._crossing
    monkeypatch.setattr(
        intersections, "_crossing", lambda p, x, y: tested.append(len(x)) or real(p, x, y)
    )
    assert self_intersections(points, cells).shape == (0, 2)
    assert sum(tested) < 10 * cells.shape[0]
    pierced = points.copy()
    pierced[n + n // 2] *= [-1.2, -1.2, 1.0]  # through the far wall
    assert self_intersections(pierced, cells).shape[0] > 0
