"""A remesh's output does not cross itself where its input does not
(qcfem.remeshing.passes.uncross_image)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from qcfem.examples import shapes
from qcfem.geometry.intersections import self_intersections
from qcfem.geometry.metrics import folds, interior_angles
from qcfem.geometry.projection import closest_points
from qcfem.remeshing.passes import uncross_image

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))
from test_intersections import _standing_sheet  # noqa: E402


def pierced_torus() -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The torus grid (R = 1, r = 0.4), and an image of it with its outermost vertex
    pushed into the hole, through the tube's inner wall: its cells pierce the other
    side of the tube.  Returns the source, the image, the cells and the pushed vertex."""
    source, cells = shapes.torus(56, 22, major=1.0, minor=0.4)
    pushed = int(np.argmax(source[:, 0]))
    image = source.copy()
    image[pushed] = [0.45, image[pushed, 1], image[pushed, 2]]
    return source, image, cells, pushed


def _rings(cells: np.ndarray, seeds: np.ndarray, count: int) -> np.ndarray:
    """The vertices within ``count`` rings of ``seeds``."""
    near = np.zeros(cells.max() + 1, dtype=bool)
    near[seeds] = True
    for _ in range(count):
        near[cells[near[cells].any(axis=1)].ravel()] = True
    return near


def test_a_move_through_another_sheet_is_taken_back() -> None:
    """The pushed vertex's cells cross the tube's far side; afterwards nothing crosses,
    nothing folds, and only vertices of the crossing cells and next to them moved."""
    source, image, cells, pushed = pierced_torus()
    crossing = self_intersections(image, cells)
    assert crossing.shape[0] > 0
    assert self_intersections(source, cells).shape[0] == 0
    movable = np.ones(source.shape[0], dtype=bool)
    out, shrunk, left = uncross_image(image, source, cells, movable)
    assert self_intersections(out, cells).shape[0] == 0
    assert left == 0
    assert folds(source, out, cells).size == 0
    changed = np.any(out != image, axis=1)
    assert changed[pushed] and 1 <= shrunk == np.count_nonzero(changed)
    assert not changed[~_rings(cells, cells[crossing.ravel()].ravel(), 1)].any()
    assert changed.sum() < 0.05 * changed.size
    # what moved went back towards the input, onto its triangles
    assert np.linalg.norm(out[pushed] - source[pushed]) < np.linalg.norm(image - source)
    assert closest_points(out[changed], source, cells)[1].max() < 1e-12


def _crossing_sheets() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A perturbed grid in z = 0 crossed by a grid standing across it (rows of cells
    0.2 high from z = -0.3 to 0.7): the points, cells, the flat grid's points and
    which vertices may move (the flat grid's)."""
    pa, ca = shapes.rectangle(9, 8, perturb=0.3, seed=5)
    pb = _standing_sheet(0.0)
    cb = shapes.rectangle(5, 6)[1]
    source = np.concatenate([pa, pb])
    cells = np.concatenate([ca, cb + pa.shape[0]])
    movable = np.zeros(source.shape[0], dtype=bool)
    movable[: pa.shape[0]] = True
    return source, cells, pa, movable


def test_where_the_input_crosses_itself_the_line_may_move() -> None:
    """Both grids slid within their planes, the flat one by 0.6 of a cell along x, the
    standing one by 0.6 of its rows up: other cells now straddle the line where they
    cross (pairs the input does not have, some of two cells in none of its pairs), but
    next to the input's own crossings that is the line moving, not a new crossing:
    nothing is taken back."""
    source, cells, pa, movable = _crossing_sheets()
    movable[:] = True
    known = self_intersections(source, cells)
    assert known.shape[0] > 10
    rng = np.random.default_rng(3)
    image = source.copy()
    flat = np.arange(source.shape[0]) < pa.shape[0]
    image[flat, 0] += 0.6 / 8 + rng.uniform(-1, 1, np.count_nonzero(flat)) * 0.01
    image[~flat, 2] += 0.6 * 0.2 + rng.uniform(-1, 1, np.count_nonzero(~flat)) * 0.01
    moved_pairs = self_intersections(image, cells)
    outside = ~np.isin(moved_pairs, known).any(axis=1)
    assert outside.any()  # pairs of two cells of no pair of the input's
    out, moved, left = uncross_image(image, source, cells, movable)
    assert moved == 0 and np.array_equal(out, image)
    assert left == moved_pairs.shape[0]


def test_a_new_crossing_away_from_the_input_s_goes_and_no_angle_gets_sharper() -> None:
    """A flat vertex far from the standing sheet pushed up through the sheet's top row,
    three rows from the input's crossings: only the new pairs go, the input's stay, and
    no cell ends sharper than both the image's sharpest and itself in the input."""
    source, cells, pa, movable = _crossing_sheets()
    known = self_intersections(source, cells)
    out, moved, left = uncross_image(source.copy(), source, cells, movable)
    assert moved == 0 and left == known.shape[0]
    image = source.copy()
    far = int(np.argmin(np.abs(pa[:, 0] - 0.1) + np.abs(pa[:, 1] - 0.5)))
    image[far] = [0.45, image[far, 1], 0.65]
    assert self_intersections(image, cells).shape[0] > known.shape[0]
    sharpest = np.degrees(interior_angles(image, cells)).min()
    out, moved, left = uncross_image(image, source, cells, movable)
    assert np.array_equal(self_intersections(out, cells), known)
    assert left == known.shape[0] and moved >= 1
    own = np.degrees(interior_angles(source, cells)).min(axis=1)
    after = np.degrees(interior_angles(out, cells)).min(axis=1)
    assert (after >= np.minimum(sharpest, own)).all()
    assert np.array_equal(out[~movable], source[~movable])


def test_vertices_taken_back_whole_are_at_their_input_positions() -> None:
    """``whole`` (a sliding boundary's vertices, whose halved move would leave their
    loop): each changed vertex is back at its input position, not on the way."""
    source, image, cells, _ = pierced_torus()
    movable = np.ones(source.shape[0], dtype=bool)
    whole = movable.copy()
    out, moved, left = uncross_image(image, source, cells, movable, whole=whole)
    changed = np.any(out != image, axis=1)
    assert moved == np.count_nonzero(changed) >= 1 and left == 0
    assert np.array_equal(out[changed], source[changed])
    assert self_intersections(out, cells).shape[0] == 0


def test_a_halved_move_stays_off_the_surface_when_the_remesh_does_not_project() -> None:
    """``onto_input=False`` (the area constraint, ``--no-project``): each changed vertex
    ends on the segment from its input position to its image, a fraction of the move
    that is a power of 1/2 (or 0)."""
    source, image, cells, pushed = pierced_torus()
    movable = np.ones(source.shape[0], dtype=bool)
    out, moved, left = uncross_image(image, source, cells, movable, onto_input=False)
    assert left == 0 and moved >= 1
    changed = np.flatnonzero(np.any(out != image, axis=1))
    move = image[changed] - source[changed]
    fraction = np.einsum("ij,ij->i", out[changed] - source[changed], move) / np.einsum(
        "ij,ij->i", move, move
    )
    assert np.allclose(out[changed], source[changed] + fraction[:, None] * move, atol=1e-15)
    powers = 0.5 ** np.arange(5)
    assert all(np.isclose(f, 0.0) or np.isclose(powers, f).any() for f in fraction)
    assert self_intersections(out, cells).shape[0] == 0
