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
vertices are duplicated).  :func:`distributed_self_intersections` finds the same
pairs on a surface distributed over the ranks (the crossing check of a remesh under
MPI, :func:`qcfem.remeshing.passes.uncross_image`).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from qcfem.geometry.metrics import triangulate
from qcfem.geometry.parallel_search import Boxes
from qcfem.geometry.projection import CentroidTree
from qcfem.parallel import exchange

__all__ = ["crossing_note", "distributed_self_intersections", "self_intersections"]

#: Triangles whose candidate pairs are found at once (about 15 pairs per triangle on
#: a mesh of well-shaped cells, hundreds on one of needles).
CHUNK = 50_000

#: Candidate pairs tested at once (about 1 kB each).
TESTED = 200_000


def self_intersections(
    points: np.ndarray, cells: np.ndarray, among: np.ndarray | None = None
) -> np.ndarray:
    """The pairs of cells that intersect without sharing a vertex.

    Args:
        points: ``(n, 3)`` vertex positions.
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals (each as its two
            triangles along the diagonal 0-2).
        among: ``(m,)`` bool: only the pairs with at least one of these cells
            (default: every pair).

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
    chosen = None if among is None else np.asarray(among, dtype=bool)[owner]
    boxes = (tree.box[:, :3], tree.box[:, 3:])
    found = [np.empty((0, 2), dtype=np.int64)]
    for a, b in _candidates(tree, corners, owner, chosen, boxes):
        for start in range(0, a.size, TESTED):  # bounded memory, however many
            rows = slice(start, start + TESTED)
            hit = _crossing(points, triangles[a[rows]], triangles[b[rows]])
            found.append(np.stack([owner[a[rows][hit]], owner[b[rows][hit]]], axis=1))
    pairs = np.sort(np.concatenate(found), axis=1)
    return np.unique(pairs, axis=0) if pairs.size else np.empty((0, 2), dtype=np.int64)


def distributed_self_intersections(
    comm: MPI.Comm,
    points: np.ndarray,
    cells: np.ndarray,
    cell_ids: np.ndarray,
    owned_cells: np.ndarray,
    among: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`self_intersections` of a surface distributed over the ranks (collective).

    Each rank holds a part (its cells, numbered globally by ``cell_ids``; every cell
    is owned by one rank).  Each rank sends its owned cells to every other rank
    with a box of its part (:class:`qcfem.geometry.parallel_search.Boxes`) that a
    cell's bounding sphere reaches, and tests its own cells against its own and
    the received ones; a pair of crossing cells is therefore found on every rank
    that holds one of them, whatever the partition (the tests are those of one
    process, pair by pair).  Shared vertices are recognised by position.

    Args:
        comm: The ranks.
        points: ``(n, 3)`` this rank's vertex positions.
        cells: ``(m, k)`` this rank's cells (local vertex indices).
        cell_ids: ``(m,)`` their global indices.
        owned_cells: ``(m,)`` bool, the cells this rank owns (each cell owned once).
        among: ``(m,)`` bool: only the pairs with at least one of these cells (the
            same cells wherever they are held).

    Returns:
        ``(p, 2)`` global cell indices, the lower first, sorted: the crossing pairs
        with at least one cell of this rank.
    """
    points = np.asarray(points, dtype=np.float64)
    cells = np.asarray(cells, dtype=np.int64)
    cell_ids = np.asarray(cell_ids, dtype=np.int64)
    k = cells.shape[1] if cells.ndim == 2 else 3
    corners = points[cells].reshape(-1, k, 3)
    boxes = Boxes(comm, points[triangulate(cells)])
    mine = np.flatnonzero(owned_cells)
    centre = corners[mine].mean(axis=1)
    reach = np.linalg.norm(corners[mine] - centre[:, None], axis=2).max(axis=1, initial=0.0)
    rows, ranks = boxes.near(centre, reach)
    chosen = np.ones(cells.shape[0], dtype=bool) if among is None else np.asarray(among, bool)
    _, (their_ids, their_corners, their_among) = exchange(
        comm, ranks, cell_ids[mine[rows]], corners[mine[rows]], chosen[mine[rows]]
    )
    new = ~np.isin(their_ids, cell_ids)
    their_ids, their_corners, their_among = their_ids[new], their_corners[new], their_among[new]
    n = points.shape[0]
    all_points = np.concatenate([points, their_corners.reshape(-1, 3)])
    their_cells = n + np.arange(their_ids.size * k, dtype=np.int64).reshape(-1, k)
    all_cells = np.concatenate([cells, their_cells]) if cells.size else their_cells
    ids = np.concatenate([cell_ids, their_ids])
    local = np.concatenate([np.ones(cells.shape[0], bool), np.zeros(their_ids.size, bool)])
    wanted = np.concatenate([chosen, their_among])
    # the pairs of a cell of this rank: without ``among``, those with one of this rank's
    # cells; with it, those with a wanted cell (of this rank's, or one received that
    # crosses one of this rank's), then kept if a cell is this rank's (one search)
    pairs = self_intersections(all_points, all_cells, among=local if among is None else wanted)
    pairs = pairs[local[pairs[:, 0]] | local[pairs[:, 1]]]
    out = np.sort(ids[pairs], axis=1)
    return np.unique(out, axis=0) if out.size else np.empty((0, 2), dtype=np.int64)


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
        "a map does not mind; a remesh searches closest points exactly near there and "
        "adds no crossing elsewhere (docs/remeshing.md)"
    ]


def _candidates(
    tree: CentroidTree,
    cells: np.ndarray,
    owner: np.ndarray,
    chosen: np.ndarray | None,
    boxes: tuple[np.ndarray, np.ndarray],
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """The pairs of triangles whose bounding spheres and boxes overlap and whose cells
    (``owner``; ``cells``: their vertices) share no vertex, each once, in batches of
    up to :data:`CHUNK` triangles: ``i < j``, or with ``chosen`` (only pairs with a
    chosen triangle) ``i`` chosen and ``j`` not, or chosen and above ``i``.

    Class by class of radius (:class:`qcfem.geometry.projection.CentroidTree`), the
    centroids of a batch of one class within the two classes' largest radii of
    another's (SciPy's ``sparse_distance_matrix``, arrays throughout), then each pair's
    own radii and axis-aligned boxes ``(lo, hi)`` (``boxes``: the spheres of needles
    reach hundreds of neighbours, their boxes few: a cylinder of 9600 cells of aspect
    100 took 12 s and 2.5 GB)."""
    lo, hi = boxes
    centroids, radii = tree.data, tree.radii
    classes = tree.classes
    for i, (ids, _, radius) in enumerate(classes):
        rows_of = ids if chosen is None else ids[chosen[ids]]
        for start in range(0, rows_of.size, CHUNK):
            rows = rows_of[start : start + CHUNK]
            batch = cKDTree(centroids[rows])
            firsts, seconds = [], []
            for j, (others, where, other_radius) in enumerate(classes):
                if chosen is None and j < i:
                    continue  # found from the other class
                near = batch.sparse_distance_matrix(
                    where, radius + other_radius, output_type="ndarray"
                )
                first, second = rows[near["i"]], others[near["j"]]
                keep = (near["v"] <= radii[first] + radii[second]) & (first != second)
                if chosen is None:
                    keep &= (first < second) | (j > i)
                else:
                    keep &= ~(chosen[second] & (second < first))
                first, second = first[keep], second[keep]
                touch = np.all((lo[first] <= hi[second]) & (lo[second] <= hi[first]), axis=1)
                firsts.append(first[touch])
                seconds.append(second[touch])
            first, second = np.concatenate(firsts), np.concatenate(seconds)
            a, b = cells[owner[first]], cells[owner[second]]
            shared = (a[:, :, None] == b[:, None, :]).any(axis=(1, 2))
            yield first[~shared], second[~shared]


def _crossing(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per pair of triangles (vertex indices ``a``, ``b``), whether an edge of one
    crosses the other."""
    pa, pb = points[a], points[b]  # (k, 3, 3)
    # a triangle with every corner strictly on one side of the other's plane crosses
    # nothing of it (most candidates): only the others get the segment tests
    apart = _one_side(pa, pb) | _one_side(pb, pa)
    hit = np.zeros(a.shape[0], dtype=bool)
    rest = np.flatnonzero(~apart)
    pa, pb = pa[rest], pb[rest]
    found = np.zeros(rest.size, dtype=bool)
    for edges_of, triangle in ((pa, pb), (pb, pa)):
        for i in range(3):
            found |= _segment_hits(edges_of[:, i], edges_of[:, (i + 1) % 3], triangle)
    hit[rest] = found
    return hit


def _one_side(plane: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Per pair, whether every corner of ``other`` is strictly on one side of the plane
    of ``plane`` (corners ``(k, 3, 3)`` each), by more than round-off."""
    normal = np.cross(plane[:, 1] - plane[:, 0], plane[:, 2] - plane[:, 0])
    side = np.einsum("ijk,ik->ij", other - plane[:, :1], normal)
    size = np.abs(other - plane[:, :1]).max(axis=(1, 2)) * np.abs(normal).max(axis=1)
    tiny = 1e-12 * size[:, None]
    return (side > tiny).all(axis=1) | (side < -tiny).all(axis=1)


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
