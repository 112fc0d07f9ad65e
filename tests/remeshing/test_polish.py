"""The finishing passes of remeshing (:mod:`qcfem.remeshing.polish`) on a jittered planar grid.

The grid is flat, so "on the input surface" is exact (z stays 0) and every
figure is easy to check: the polish raises the smallest angle, never adds an
angle below 30 degrees, never folds, and leaves the boundary where it is.
"""

import numpy as np
import pytest

from qcfem.examples import shapes
from qcfem.geometry import metrics
from qcfem.remeshing.polish import (
    best_smoothing,
    neighbour_mean,
    polish_angles,
    tangential_smoothing,
)


@pytest.fixture(scope="module")
def jittered():
    points, cells = shapes.rectangle(16, 16)
    boundary = (
        np.isclose(points[:, 0], points[:, 0].min())
        | np.isclose(points[:, 0], points[:, 0].max())
        | np.isclose(points[:, 1], points[:, 1].min())
        | np.isclose(points[:, 1], points[:, 1].max())
    )
    h = np.ptp(points[:, 0]) / 16
    rng = np.random.default_rng(3)
    image = points.copy()
    image[~boundary, :2] += 0.3 * h * rng.uniform(-1, 1, (int((~boundary).sum()), 2))
    assert metrics.folds(points, image, cells).size == 0
    return points, image, cells, ~boundary


def _figures(source, image, cells):
    angles = np.degrees(metrics.interior_angles(image, cells))
    return angles.min(), int((angles < 30).sum()), metrics.folds(source, image, cells).size


def test_polish_raises_the_smallest_angle(jittered):
    source, image, cells, movable = jittered
    low0, bad0, _ = _figures(source, image, cells)
    out, moved = polish_angles(image, source, cells, movable)
    low, bad, folded = _figures(source, out, cells)
    assert moved > 0 and low > low0 + 1.0  # measured: 0.56 -> 42.1 degrees
    assert bad < bad0 and folded == 0
    assert np.array_equal(out[~movable], image[~movable])
    assert np.abs(out[:, 2]).max() == 0.0  # projected onto the (flat) input


def test_polish_is_scale_and_rotation_free(jittered):
    """Same moves, up to round-off, for the grid scaled by 1e3 and rotated into 3D."""
    source, image, cells, movable = jittered
    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))
    out, moved = polish_angles(image, source, cells, movable)
    out2, moved2 = polish_angles(1e3 * image @ q.T, 1e3 * source @ q.T, cells, movable)
    assert moved2 == moved
    assert np.abs(out2 - 1e3 * out @ q.T).max() < 1e-9 * 1e3


def test_best_smoothing_never_worse(jittered):
    """The sweep count taken raises the smallest angle and adds no angle below 30 deg."""
    source, image, cells, movable = jittered
    low0, bad0, _ = _figures(source, image, cells)
    out, sweeps = best_smoothing(image, source, cells, movable, limit=np.inf)
    low, bad, folded = _figures(source, out, cells)
    assert sweeps >= 1 and low > low0 and bad <= bad0 and folded == 0
    again = tangential_smoothing(image, cells, movable, sweeps, reference=source)
    assert np.array_equal(again, out)


def test_best_smoothing_keeps_a_good_mesh(jittered):
    """On the regular grid (right isosceles triangles) smoothing cannot help: 0 sweeps."""
    source, _, cells, movable = jittered
    out, sweeps = best_smoothing(source, source, cells, movable, limit=np.inf)
    assert sweeps == 0 and np.array_equal(out, source)


@pytest.mark.parametrize(
    ("lows", "counts", "taken"),
    [
        # taken at 2 sweeps, then two doublings without a better one: stop (not 3)
        ((1.0, 2.0, 3.0, 2.5, 2.9, 9.0), (1, 2, 4, 8), 2),
        # none taken yet: two counts below the image's, then the rise at 4 is taken
        # (the gpp-eight meshes), and two doublings after it stop
        ((1.0, 0.5, 0.6, 4.0, 3.0, 3.5, 9.0), (1, 2, 4, 8, 16), 4),
        # none taken in three counts: stop
        ((1.0, 0.5, 0.6, 0.7, 9.0), (1, 2, 4), 0),
    ],
)
def test_best_smoothing_stops_after_its_patience(jittered, monkeypatch, lows, counts, taken):
    """The sweep counts run and the one taken, for scripted smallest angles (the first
    the image's): :data:`~qcfem.remeshing.polish.PATIENCE` counts in a row without a
    better one stop the search while none has been taken, ``PATIENCE_TAKEN`` after."""
    from qcfem.remeshing import polish

    source, image, cells, movable = jittered
    script, run = iter(lows), []
    monkeypatch.setattr(polish, "_key", lambda x, c, halo=None: (next(script), 0.0))
    sweep = polish.tangential_smoothing

    def counted(x, cells, movable, sweeps, **kw):
        run.append(sweeps)
        return sweep(x, cells, movable, sweeps, **kw)

    monkeypatch.setattr(polish, "tangential_smoothing", counted)
    out, sweeps = best_smoothing(image, source, cells, movable, limit=np.inf)
    assert tuple(np.cumsum(run)) == counts and sweeps == taken
    expected = image if taken == 0 else sweep(image, cells, movable, taken, reference=source)
    assert np.array_equal(out, expected)


def test_neighbour_mean_of_an_interior_grid_vertex(jittered):
    source, _, cells, movable = jittered
    mean = neighbour_mean(source, cells)
    assert np.allclose(mean[movable], source[movable], atol=1e-12 * np.ptp(source))


def test_sweeps_from_the_last_triangles_equal_the_tree_projection(data_meshes, monkeypatch):
    """On a real scan, smoothing sweeps that start each projection from the vertex's
    last triangle (a walk) give exactly the positions of projecting by the k-d tree."""
    import qcfem
    from qcfem.geometry import projection

    surface = qcfem.read_surface(data_meshes / "gpp-kitten.nf20k.off")
    points, cells = surface.points, surface.cells
    movable = np.ones(len(points), dtype=bool)
    feet = np.full(len(points), -1, dtype=np.int64)
    walked = tangential_smoothing(points, cells, movable, 8, feet=feet)
    assert (feet >= 0).all()
    monkeypatch.setattr(projection, "WALK_STEPS", 0)  # the walk settles nothing
    assert np.array_equal(walked, tangential_smoothing(points, cells, movable, 8))
