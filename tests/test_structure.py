"""Reference structures: native, given angles, equi-angular, valence (Algorithm 5)."""

import numpy as np
import pytest

import qcfem
from qcfem import shapes
from qcfem.structure import CellFrames, triangle_angles, valence_angles


def test_valence_angles_without_leader():
    """A fan of 5 cells: wishes (2pi/5, pi/2, pi/2) have no strict maximum: shared in proportion."""
    cells = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5], [0, 5, 1]])
    boundary = np.array([False] + [True] * 5)
    wish = np.array([2 * np.pi / 5, np.pi / 2, np.pi / 2])
    expected = wish * np.pi / wish.sum()
    assert np.allclose(valence_angles(cells, boundary), expected, atol=1e-15, rtol=0)
    # the paper's rule on the boundary wishes 2 pi / 2 = pi there: no leader either
    paper = valence_angles(cells, boundary, paper_boundary=True)
    w = np.array([2 * np.pi / 5, np.pi, np.pi])
    assert np.allclose(paper, w * np.pi / w.sum(), atol=1e-15, rtol=0)


def test_valence_angles_with_leader():
    """A strictly largest wish (below pi) is granted; the rest of pi goes in proportion to
    the others.  A corner vertex of the strip (one cell) wishes pi: shared in proportion."""
    # vertex 0 in 3 cells of a closed tetrahedron (valence 3 everywhere): no leader, pi/3
    tet = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert np.allclose(valence_angles(tet, np.zeros(4, bool)), np.pi / 3)
    # a strip: vertex valences differ within a cell
    points, cells = shapes.rectangle(3, 1)
    surface = qcfem.create_surface_mesh(points, cells)
    boundary = surface.boundary_vertices
    angles = valence_angles(cells, boundary)
    valence = np.bincount(cells.ravel())
    for row, cell in zip(angles, cells, strict=True):
        wish = np.pi / valence[cell]  # all vertices are on the boundary
        if np.sort(wish)[2] > np.sort(wish)[1] and wish.max() < np.pi:
            i = np.argmax(wish)
            rest = np.delete(wish, i)
            assert row[i] == pytest.approx(wish[i], abs=1e-15)
            assert np.delete(row, i) == pytest.approx(rest * (np.pi - wish[i]) / rest.sum())
        else:
            assert row == pytest.approx(wish * np.pi / wish.sum())
    assert np.allclose(angles.sum(axis=1), np.pi)


def test_regular_torus_valence_is_equiangular():
    """A torus whose vertices all have 6 cells: Algorithm 5 gives pi/3 everywhere."""
    points, _ = shapes.torus(16, 8)
    i, j = np.meshgrid(np.arange(16), np.arange(8), indexing="xy")
    i, j = i.ravel(), j.ravel()
    v = lambda a, b: (b % 8) * 16 + (a % 16)  # noqa: E731
    cells = np.concatenate(
        [
            np.stack([v(i, j), v(i + 1, j), v(i + 1, j + 1)], 1),
            np.stack([v(i, j), v(i + 1, j + 1), v(i, j + 1)], 1),
        ]
    )
    assert set(np.bincount(cells.ravel())) == {6}
    surface = qcfem.create_surface_mesh(points, cells)
    val = qcfem.ValenceStructure().frames(surface)
    eq = qcfem.EquiangularStructure().frames(surface)
    assert np.abs(val.angles - np.pi / 3).max() < 1e-14
    assert np.abs(val.kinv - eq.kinv).max() < 1e-14


def equilateral_lattice(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A parallelogram of equilateral triangles."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="xy")
    x = i + 0.5 * j
    y = j * np.sqrt(3) / 2
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    v = lambda a, b: b * (n + 1) + a  # noqa: E731
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")
    a, b = a.ravel(), b.ravel()
    cells = np.concatenate(
        [
            np.stack([v(a, b), v(a + 1, b), v(a, b + 1)], 1),
            np.stack([v(a + 1, b), v(a + 1, b + 1), v(a, b + 1)], 1),
        ]
    )
    return points, cells


def test_equiangular_on_equilateral_mesh_is_native():
    """On equilateral triangles the equi-angular structure is the native one: identity map."""
    points, cells = equilateral_lattice()
    assert np.abs(triangle_angles(points[cells]) - np.pi / 3).max() < 1e-12
    target = points.copy()
    result = qcfem.lsqc_map(points, cells, structure=qcfem.EquiangularStructure(), target=target)
    assert np.abs(result.points - points).max() < 1e-12
    assert result.report["mu_abs_max"] < 1e-12


def test_cell_frames_reference_triangle():
    """w2 = (sin a1 / sin a2) exp(i a0); K^-1 maps the reference triangle to (0,0),(1,0),(0,1)."""
    angles = np.array([[0.5, 1.2, np.pi - 1.7]])
    frames = CellFrames.from_angles(angles)
    w2 = frames.w2[0]
    tri = np.array([[0, 0], [1, 0], [w2.real, w2.imag]])
    assert triangle_angles(np.c_[tri, np.zeros(3)][None])[0] == pytest.approx(angles[0])
    kinv = frames.kinv[0]
    assert kinv @ np.array([w2.real, w2.imag]) == pytest.approx([0.0, 1.0])
    assert frames.edge_theta[0] == pytest.approx([np.angle(w2 - 1), np.angle(w2), 0.0])


def test_valence_remeshing_of_icosphere_is_fold_free():
    """Normal-constrained QC Iteration with Algorithm 5 angles on an icosphere (valence 5
    and 6 vertices): no folds, the surface kept, |mu| reduced from its start."""
    points, cells = shapes.icosphere(2)
    result = qcfem.teichmuller_map(
        points, cells, constraint="normal", structure=qcfem.ValenceStructure(), max_iter=40
    )
    r = result.report
    assert r["folds"] == 0
    assert r["max_deviation"] < 1e-2
    assert r["history"][-1]["qc"] < r["history"][0]["qc"]
