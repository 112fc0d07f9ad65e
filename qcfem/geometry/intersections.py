"""Where a triangle surface crosses itself: the pairs of cells that intersect.

A surface that meets itself (an immersed surface such as the Bohemian dome, or
a scan whose sheets were stitched through each other) is a valid input for a
map, whose result is intrinsic, but not for the closest-point searches of a
remesh, which assume no other sheet near a point (``docs/remeshing.md``, "Under
MPI").  :func:`self_intersections` finds the pairs of triangles that share no
vertex and intersect: one's edge crosses the other.

The candidates are the pairs whose bounding spheres (centroid, largest corner
distance) overlap, found class by class of radius
(:class:`qcfem.geometry.projection.CentroidTree`), so a graded mesh costs no
more than a uniform one; each candidate is tested by the six segment-triangle
tests of its edges (Moller and Trumbore), vectorised.  Two triangles in one plane
that overlap are not found (no edge crosses the other's plane); nor are cells
that share a vertex (next to each other on the surface; a quadrilateral's two
triangles among them), or a position (the two sides of a seam cut open, whose
vertices are duplicated).
"""

from __future__ import annotations

import numpy as np

from qcfem.geometry.metrics import triangulate
from qcfem.geometry.projection import CentroidTree, _ball_candidates

__all__ = ["crossing_note", "self_intersections"]

#: Triangles whose candidate pairs are found and tested at once (memory: about
#: 10 pairs of 1 kB each per triangle).
CHUNK = 50_000


def self_intersections(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The pairs of cells that intersect without sharing a vertex.

    Args:
        points: ``(n, 3)`` vertex positions.
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals (each as its two
            triangles along the diagonal 0-2).

    Returns:
        ``(k, 2)`` cell indices, each pair once, the lower first, sorted.
    """
    points = np.asarray(points, dtype=np.float64)
    cells = np.asarray(cells, dtype=np.int64)
    triangles = triangulate(cells)
    owner = np.tile(np.arange(cells.shape[0]), triangles.shape[0] // max(cells.shape[0], 1))
    if triangles.shape[0] < 2:
        return np.empty((0, 2), dtype=np.int64)
    tree = CentroidTree(points, triangles)
    # a vertex at the same position as another (a seam cut open) is one vertex here:
    # the cells on either side of the cut meet there, they do not cross
    same = np.unique(points, axis=0, return_inverse=True)[1].reshape(-1)
    corners = same[cells]
    found = []
    for start in range(0, triangles.shape[0], CHUNK):
        rows = np.arange(start, min(start + CHUNK, triangles.shape[0]))
        a, b = _candidates(tree, corners, owner, rows)
        hit = _crossing(points, triangles[a], triangles[b])
        found.append(np.stack([owner[a[hit]], owner[b[hit]]], axis=1))
    pairs = np.sort(np.concatenate(found), axis=1)
    return np.unique(pairs, axis=0) if pairs.size else np.empty((0, 2), dtype=np.int64)


def crossing_note(pairs: np.ndarray, shown: int = 5) -> list[str]:
    """The note of :func:`self_intersections`' ``pairs`` for a summary (none if empty):
    how many, the first ``shown``, and what it means for a remesh."""
    if pairs.shape[0] == 0:
        return []
    listed = ", ".join(f"{a} and {b}" for a, b in pairs[:shown].tolist())
    more = f" ... and {pairs.shape[0] - shown} more" if pairs.shape[0] > shown else ""
    count = "1 pair" if pairs.shape[0] == 1 else f"{pairs.shape[0]} pairs"
    return [
        f"the surface crosses itself: {count} of cells intersect (cells {listed}{more}); "
        "a map does not mind, but near there a remesh may put a vertex on the other "
        "sheet, differently on another number of processes (docs/remeshing.md)"
    ]


def _candidates(
    tree: CentroidTree, cells: np.ndarray, owner: np.ndarray, rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The pairs ``i < j`` (``i`` of ``rows``) of triangles whose bounding spheres overlap
    and whose cells (``owner``; ``cells``: their vertices) share no vertex."""
    centroids, radii = tree.data, tree.radii
    firsts, seconds = [], []
    for ids, where, radius in tree.classes:
        pick, near = _ball_candidates(centroids[rows], radii[rows] + radius, where)
        first, second = rows[pick], ids[near]
        reach = radii[first] + radii[second]
        close = np.linalg.norm(centroids[first] - centroids[second], axis=1) <= reach
        keep = close & (first < second)
        firsts.append(first[keep])
        seconds.append(second[keep])
    first, second = np.concatenate(firsts), np.concatenate(seconds)
    a, b = cells[owner[first]], cells[owner[second]]
    shared = (a[:, :, None] == b[:, None, :]).any(axis=(1, 2))
    return first[~shared], second[~shared]


def _crossing(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per pair of triangles (vertex indices ``a``, ``b``), whether an edge of one
    crosses the other."""
    pa, pb = points[a], points[b]  # (k, 3, 3)
    hit = np.zeros(a.shape[0], dtype=bool)
    for edges_of, triangle in ((pa, pb), (pb, pa)):
        for i in range(3):
            hit |= _segment_hits(edges_of[:, i], edges_of[:, (i + 1) % 3], triangle)
    return hit


def _segment_hits(p: np.ndarray, q: np.ndarray, triangle: np.ndarray) -> np.ndarray:
    """Whether the segment ``p``-``q`` meets the triangle (corners ``(k, 3, 3)``), row
    by row (Moller-Trumbore; a segment in the triangle's plane does not)."""
    v0 = triangle[:, 0]
    e1, e2 = triangle[:, 1] - v0, triangle[:, 2] - v0
    d = q - p
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    scale = np.linalg.norm(d, axis=1) * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    proper = np.abs(det) > 1e-12 * scale
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(proper, 1.0 / det, 0.0)
        s = p - v0
        u = inv * np.einsum("ij,ij->i", s, h)
        c = np.cross(s, e1)
        v = inv * np.einsum("ij,ij->i", d, c)
        t = inv * np.einsum("ij,ij->i", e2, c)
    return proper & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t >= 0.0) & (t <= 1.0)
