"""The sharp creases a remesh keeps (qcfem.geometry.creases): a box's 12 edges, in any
position, orientation, size and numbering; nothing on a smooth or coarse round surface;
a fold found only when its crease is long enough."""

import numpy as np
import pytest

from qcfem.examples import shapes
from qcfem.geometry.creases import CREASE_EDGES, sharp_edges
from qcfem.geometry.creases import crease_vertex_ids as _crease_vertex_ids
from qcfem.geometry.metrics import extent


def crease_vertex_ids(points: np.ndarray, cells: np.ndarray, **kwargs) -> np.ndarray:
    """The crease vertices of a one-component mesh (its size: its extent)."""
    return _crease_vertex_ids(points, cells, extent(points), **kwargs)


def jittered_box(n: int = 8, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`qcfem.examples.shapes.box` with each face's interior vertices moved within
    the face by up to 0.3 of the grid spacing."""
    points, cells = shapes.box(n)
    rng = np.random.default_rng(seed)
    on_side = (points == 0.0) | (points == 1.0)
    interior = on_side.sum(axis=1) == 1
    step = 0.3 / n * rng.uniform(-1, 1, points.shape)
    points[interior] += np.where(on_side[interior], 0.0, step[interior])
    return points, cells


def box_edge_vertices(points: np.ndarray) -> np.ndarray:
    """The vertices on the box's edges: two coordinates at 0 or 1."""
    return np.flatnonzero(((points == 0.0) | (points == 1.0)).sum(axis=1) >= 2)


def test_a_box_has_its_twelve_edges_as_creases():
    points, cells = jittered_box()
    expected = box_edge_vertices(points)
    assert expected.size == 12 * 7 + 8
    assert np.array_equal(crease_vertex_ids(points, cells), expected)
    assert sharp_edges(points, cells).shape == (12 * 8, 2)


def test_the_creases_do_not_depend_on_position_orientation_size_or_numbering():
    points, cells = jittered_box(seed=3)
    expected = box_edge_vertices(points)
    rng = np.random.default_rng(1)
    turn, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    moved = 1e-3 * points @ turn.T + np.array([1e4, -3e3, 7e2])
    order = rng.permutation(points.shape[0])  # new vertex i is old order[i]
    renumbered = np.argsort(order)[cells][rng.permutation(cells.shape[0])]
    found = crease_vertex_ids(moved[order], renumbered)
    assert np.array_equal(np.sort(order[found]), expected)


def test_round_surfaces_have_none():
    """A fine sphere, and the coarsest one (an icosahedron: its faces meet at 41.8
    degrees, below the 60 of a crease)."""
    for level in (0, 3):
        points, cells = shapes.icosphere(level)
        assert crease_vertex_ids(points, cells).size == 0
    points, cells = jittered_box()
    assert crease_vertex_ids(points, cells, angle_deg=180.0).size == 0


@pytest.mark.parametrize(
    ("n", "width", "crease"),
    [
        (CREASE_EDGES - 2, 2.0, False),
        (CREASE_EDGES + 4, 2.0, True),
        (CREASE_EDGES + 4, 60.0, False),
    ],
)
def test_a_fold_is_a_crease_when_it_is_long_enough(n, width, crease):
    """A strip folded through 45 degrees along a line of ``n`` edges: a crease from
    :data:`CREASE_EDGES` edges and 0.3 of the strip's size on (a shorter sharp line is a
    bump, not a feature: the strip 60 wide is 60 across, its fold 10 long)."""
    points, cells = shapes.rectangle(int(2 * width), n, width=width, height=float(n))
    x = points[:, 0].copy()
    half = width / 2
    beyond = np.maximum(x - half, 0.0)  # the faces beyond the middle turned by 45 degrees
    points[:, 0] = np.minimum(x, half) + beyond * np.cos(np.pi / 4)
    points[:, 2] = beyond * np.sin(np.pi / 4)
    assert sharp_edges(points, cells, 40.0).shape[0] == n  # the fold's edges, each case
    found = crease_vertex_ids(points, cells, angle_deg=40.0)
    fold = np.flatnonzero(np.isclose(x, half))
    if crease:
        assert np.array_equal(found, fold)
    else:
        assert found.size == 0
    assert crease_vertex_ids(points, cells, angle_deg=50.0).size == 0  # 45 < 50


def test_the_sharp_edges_of_a_noisy_scan_are_no_crease():
    """An icosphere with radial noise of 0.6 of its edge length: about 2000 of its 30720
    edges are sharp, in connected sets long enough to be creases, but they zigzag
    (turning by more than 60 degrees at a third to a half of their vertices): no crease
    (at 20480 cells, before the zigzag rule: 5553 of 10242 vertices pinned)."""
    points, cells = shapes.icosphere(4)
    edge = np.linalg.norm(points[cells[:, 0]] - points[cells[:, 1]], axis=1).mean()
    rng = np.random.default_rng(0)
    points *= 1.0 + 0.6 * edge * rng.standard_normal(points.shape[0])[:, None]
    assert sharp_edges(points, cells).shape[0] > 1500  # measured: 2043
    assert crease_vertex_ids(points, cells).size == 0


def test_a_coarse_box_keeps_its_edges():
    """Two edges per side: the edges run straight through their midpoints."""
    points, cells = jittered_box(2)
    expected = box_edge_vertices(points)
    assert expected.size == 12 + 8
    assert np.array_equal(crease_vertex_ids(points, cells), expected)
