"""The finishing passes of quadrilateral meshes (:mod:`qcfem.remeshing.quads`).

Jittered quad grids of the unit square (flat: "on the input surface" is
z = 0 exactly) and of a quarter cylinder: the polish raises the smallest
corner angle, folds nothing, keeps the boundary and keeps every vertex on
the input; the finish is never worse; both are free of scale and rotation.
"""

import numpy as np
import pytest

from qcfem.geometry import metrics
from qcfem.geometry.projection import centroid_tree, closest_points
from qcfem.remeshing import quads
from qcfem.remeshing.quads import finish_quads, polish_quad_angles

N = 16  # quads per side
JITTER = 0.35  # of the grid spacing


def _grid(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit square's ``n`` by ``n`` quads (counter-clockwise), in parameters
    ``(u, v, 0)``, and its boundary vertices."""
    u, v = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    points = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1)
    i, j = (g.ravel() for g in np.meshgrid(np.arange(n), np.arange(n)))
    k = j * (n + 1) + i
    cells = np.stack([k, k + 1, k + n + 2, k + n + 1], axis=1)
    boundary = np.any((points[:, :2] == 0) | (points[:, :2] == 1), axis=1)
    return points, cells, boundary


def _jitter(points: np.ndarray, movable: np.ndarray, seed: int) -> np.ndarray:
    out = points.copy()
    rng = np.random.default_rng(seed)
    out[movable, :2] += JITTER / N * rng.uniform(-1, 1, (int(movable.sum()), 2))
    return out


def _on_cylinder(uv: np.ndarray) -> np.ndarray:
    """A quarter of the unit cylinder about z, parametrised by ``(u, v)``."""
    t = 0.5 * np.pi * uv[:, 0]
    return np.stack([np.cos(t), np.sin(t), uv[:, 1]], axis=1)


@pytest.fixture(scope="module")
def flat():
    source, cells, boundary = _grid(N)
    image = _jitter(source, ~boundary, seed=0)
    assert metrics.folds(source, image, cells).size == 0
    return source, image, cells, ~boundary


@pytest.fixture(scope="module")
def curved():
    """The regular grid on the cylinder is the input; the image is the jittered grid
    projected onto it (as a remeshing map's result is)."""
    uv, cells, boundary = _grid(N)
    source = _on_cylinder(uv)
    image = closest_points(
        _on_cylinder(_jitter(uv, ~boundary, seed=1)), source, metrics.triangulate(cells)
    )[0]
    image[boundary] = source[boundary]
    assert metrics.folds(source, image, cells).size == 0
    return source, image, cells, ~boundary


def _figures(source, image, cells):
    angles = np.degrees(metrics.interior_angles(image, cells))
    return angles.min(), int((angles < 30).sum()), metrics.folds(source, image, cells).size


def test_polish_raises_the_smallest_corner_angle(flat):
    source, image, cells, movable = flat
    low0, bad0, _ = _figures(source, image, cells)
    out, moved = polish_quad_angles(image, source, cells, movable)
    low, bad, folded = _figures(source, out, cells)
    assert low0 < 35.0  # measured: 34.6 -> 86.8 degrees, 225 vertices moved
    assert moved > 100 and low > 80.0
    assert bad <= bad0 and folded == 0
    assert np.array_equal(out[~movable], image[~movable])
    assert np.abs(out[:, 2]).max() == 0.0  # projected onto the (flat) input


def test_polish_stays_on_a_curved_input(curved):
    source, image, cells, movable = curved
    low0, bad0, _ = _figures(source, image, cells)
    out, moved = polish_quad_angles(image, source, cells, movable)
    low, bad, folded = _figures(source, out, cells)
    assert low0 < 20.0 and bad0 == 3  # measured: 18.4 -> 84.6 degrees, 224 moved
    assert moved > 100 and low > 80.0
    assert bad == 0 and folded == 0
    assert np.array_equal(out[~movable], image[~movable])
    off = metrics.distance_to_surface(out, source, cells).max()
    assert off < 1e-12 * metrics.extent(source)


def test_movers_share_no_quad(flat):
    """The vertices of one round share no quad: a diagonal's ends exclude each other."""
    source, image, cells, movable = flat
    tree = centroid_tree(source, metrics.triangulate(cells))
    state = quads._QuadPolish(image, source, cells, movable, tree, None)
    idx = state.movers()
    assert idx is not None and idx.size > 20
    mover = np.zeros(source.shape[0], dtype=bool)
    mover[idx] = True
    assert mover[cells].sum(axis=1).max() == 1


def test_finish_is_never_worse(flat, curved):
    for source, image, cells, movable in (flat, curved):
        low0, bad0, _ = _figures(source, image, cells)
        limit = 0.01 * metrics.extent(source)
        out, sweeps, polished = finish_quads(image, source, cells, movable, limit)
        low, bad, folded = _figures(source, out, cells)
        assert sweeps > 0  # measured: 128 sweeps, then no vertex polished
        assert low > 89.0 and bad == 0 and folded == 0  # measured: 89.8 and 89.7 degrees
        assert np.array_equal(out[~movable], image[~movable])


def test_finish_keeps_a_regular_grid(flat):
    """Square quads cannot get better: the input comes back with no sweep, no move."""
    source, _, cells, movable = flat
    out, sweeps, polished = finish_quads(source, source, cells, movable, np.inf)
    assert (sweeps, polished) == (0, 0) and np.array_equal(out, source)


def test_finish_without_room_keeps_the_smoothing_off(curved):
    """With no deviation allowed smoothing is inadmissible (0 sweeps); polishing
    alone still raises the smallest angle."""
    source, image, cells, movable = curved
    out, sweeps, polished = finish_quads(image, source, cells, movable, 0.0)
    assert sweeps == 0 and polished > 50  # measured: 96 moved, 18.4 -> 39.7 degrees
    low, bad, folded = _figures(source, out, cells)
    assert low > _figures(source, image, cells)[0] + 15.0 and bad == 0 and folded == 0


def test_polish_keeps_the_input_near(curved):
    """With a deviation limit no input vertex gets farther from the output than the
    limit or than it was (measured without one: 17 do)."""
    source, image, cells, movable = curved
    limit = 1e-4 * metrics.extent(source)
    before = metrics.distance_to_surface(source, image, cells)
    farther = {}
    for given in (None, limit):
        out, _ = polish_quad_angles(image, source, cells, movable, limit=given)
        after = metrics.distance_to_surface(source, out, cells)
        farther[given] = int((after > np.maximum(before, limit) * (1 + 1e-12)).sum())
    assert farther[None] > 10 and farther[limit] == 0


def test_passes_are_scale_and_rotation_free(curved):
    """Same moves and angles, up to round-off, for the input scaled by 1e3 and rotated."""
    source, image, cells, movable = curved
    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))
    big = (1e3 * source @ q.T, 1e3 * image @ q.T)
    out, moved = polish_quad_angles(image, source, cells, movable)
    out2, moved2 = polish_quad_angles(big[1], big[0], cells, movable)
    assert moved2 == moved
    angles = metrics.interior_angles(out, cells)
    assert np.abs(metrics.interior_angles(out2, cells) - angles).max() < 1e-9 * np.pi
    assert np.abs(out2 - 1e3 * out @ q.T).max() < 1e-9 * 1e3
    fin, sweeps, polished = finish_quads(image, source, cells, movable, 0.01)
    fin2, sweeps2, polished2 = finish_quads(big[1], big[0], cells, movable, 10.0)
    assert (sweeps2, polished2) == (sweeps, polished)
    assert np.abs(fin2 - 1e3 * fin @ q.T).max() < 1e-9 * 1e3


def test_polish_needs_quads(flat):
    source, image, cells, movable = flat
    with pytest.raises(ValueError, match="quads"):
        polish_quad_angles(image, source, metrics.triangulate(cells), movable)


def test_remesh_finishes_a_jittered_quad_grid():
    """``qcfem.remesh`` of a jittered quad grid runs the quad finishing passes: the
    smallest corner angle rises above the map's, with nothing folded."""
    from qcfem.remeshing.driver import remesh

    grid, cells, boundary = _grid(N)
    points = _jitter(grid, ~boundary, seed=2)
    report = remesh(points, cells).report
    assert report["finish_sweeps"] + report["finish_vertices_polished"] > 0
    assert report["folds"] == 0
    # measured: input 39.38, the map 88.37, finished 89.99 degrees (128 sweeps)
    assert report["output_min_angle_deg"] > report["map_min_angle_deg"] + 1.0
    assert report["output_min_angle_deg"] > 89.0


@pytest.mark.parametrize("constraint", ["normal", "area"])
def test_remesh_of_a_non_convex_quad(constraint):
    """A grid with one dart (a corner of 300 degrees): that cell has no native reference
    quadrilateral, so every blend takes the ideal one there.  Before, ``auto`` stopped
    with "reference quadrilaterals of cells 28 are not convex": under the area
    constraint at the input's own weight (the figures of the output), and on warped
    quads already at weight 0.5."""
    from qcfem.lsqc.structure import BlendedStructure, ValenceStructure
    from qcfem.mesh.surface import create_surface_mesh
    from qcfem.remeshing.driver import remesh

    points, cells, _ = _grid(8)
    dart = 28  # interior; its corner 2 pulled past its diagonal
    points[cells[dart, 2], :2] -= 0.6 / 8
    surface = create_surface_mesh(points, cells)
    for weight in (0.0, 0.5):
        BlendedStructure(ValenceStructure(), weight).frames(surface)  # no error
    result = remesh(points, cells, constraint=constraint)
    assert result.report["folds"] == 0
    assert np.isfinite(result.mu).all()  # against the ideal reference on the dart
