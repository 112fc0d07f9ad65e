"""Closest points on a triangulated surface: keeping a remeshed surface on its input.

For each query point the exact closest point on the ``k`` triangles whose
centroids are nearest (a k-d tree from SciPy), by the vectorised
point-triangle routine of Ericson, *Real-Time Collision Detection*, 5.1.5.
The triangle of the nearest centroid is measured first; of the others, only
those that can be nearer (centroid distance minus the triangle's radius below
that distance: on a remeshed image, about 6 of 24) are measured.
A triangle beyond the ``k`` nearest centroids is at least its centroid's
distance minus its radius away.  The search goes on where that does not rule
one out, class by class: the triangles are grouped by radius (classes a factor
of 2 apart, each with a k-d tree of its centroids), and of a class of largest
radius ``R`` only the triangles whose centroids lie within the found distance
plus ``R`` are measured, and none if the ``k``-th nearest centroid is farther than
that.  Where the mesh is finer than its median (a scan's dense region:
``igl-camelhead``'s polishing), the few larger triangles nearby are all that is
left to measure (before, one search among all triangles within the found
distance plus twice the median radius measured 57 per point).
So the search is exact.
The points are processed in chunks of
:data:`CHUNK`, so the memory is that of ``CHUNK * k`` candidates, not of
``k`` times the number of points (24 GB for 1M points).

Repeated projections of slowly moving points (the sweeps of a smoother) can
start from the triangles of the previous closest points (``start``): the start
triangle is measured first, then a walk over edge-adjacent triangles (each
step measures a triangle and its three neighbours, at most
:data:`WALK_STEPS` steps) takes the points it does not settle.  A point is
taken from the walk when the closest point it found is interior to its
triangle and farther from the triangle's edges (within its plane) than twice
the point's distance ``d``: then any nearer surface point would lie within
``2 d`` of that closest point yet off the triangle, which takes another sheet
of the surface (or a fold) within ``2 d``.  The walk assumes there is none: where
two sheets of the input come that close, its point is on the surface but may not
be the closest (``igl-camelhead``, whose sheets come within 3e-4 of its size:
9 of the 121k points its polishing walked, by up to 9e-5; a distance is then an
upper bound).  The points it does not settle walk
again from the triangle of their nearest centroid (a remeshed vertex has often
moved beyond three steps from its own triangle); the rest go to the k-d tree
search.  On the 128 smoothing sweeps of the 80k-cell kitten scan's map
the walk takes all but 0.3% of the points and the positions are exactly the
tree's; the sweeps take 7.3 s, against 32.7 s projecting by the tree alone.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

#: Query points per chunk of :func:`closest_points`.
CHUNK = 32768

#: Steps of the walk from the ``start`` triangles of :func:`closest_points`.
WALK_STEPS = 3

#: Two triangles whose distances from a point differ by at most ``TIE`` times the
#: distance (and :data:`ROUND` times the point's coordinates) are as near: the
#: lower-numbered one is taken (:func:`tie_tolerance`).  Where a point is as near to
#: two sheets (a smoothed vertex on the bisector of a crease, ``intersection.off``),
#: the round-off of the two distances chose before, and with it the partition.
TIE = 1e-12

#: The round-off of a distance, as a share of the coordinates (:data:`TIE`).
ROUND = 64.0 * float(np.finfo(np.float64).eps)

#: Centroids per point a search beyond the nearest ones gets as arrays; a point with
#: more within its reach gets the rest from SciPy's ball search (Python lists).
BALL_K = 8


def tie_tolerance(points: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Per point, how much farther than ``dist`` (its nearest triangle's distance) another
    triangle may be and still be as near (:data:`TIE`, :data:`ROUND`)."""
    return TIE * dist + ROUND * np.abs(points).max(axis=1, initial=0.0)


def nearest_lowest(
    rows: np.ndarray, dist: np.ndarray, ids: np.ndarray, points: np.ndarray
) -> np.ndarray:
    """Of candidates ``(rows, dist, ids)`` (a row of ``points``, a distance, a triangle),
    the index of each point's answer, in increasing point order: of the candidates as
    near as the point's nearest (:func:`tie_tolerance`), the lowest triangle index."""
    order = np.lexsort((dist, rows))
    r = rows[order]
    head = np.concatenate([[True], r[1:] != r[:-1]]) if r.size else np.empty(0, dtype=bool)
    nearest = dist[order][np.flatnonzero(head)][np.cumsum(head) - 1]
    tied = dist[order] <= nearest + tie_tolerance(np.take(points, r, axis=0), nearest)
    chosen = order[np.lexsort((ids[order], ~tied, r))]
    return chosen[head]  # the groups keep their sizes and order


def closest_point_on_triangles(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Closest point to ``p`` on the triangle ``(a, b, c)``, row by row.

    Args:
        p, a, b, c: ``(m, 3)`` query points and triangle corners.

    Returns:
        ``(m, 3)`` closest points.
    """
    ab, ac = b - a, c - a
    return _closest_on_triangles(p, a, ab, ac, _gram(ab, ac))[0]


def _gram(ab: np.ndarray, ac: np.ndarray) -> np.ndarray:
    """``(m, 3)`` the products ``<ab, ab>``, ``<ac, ac>`` and ``<ab, ac>`` of edge vectors."""
    return np.stack(
        [
            np.einsum("ij,ij->i", ab, ab),
            np.einsum("ij,ij->i", ac, ac),
            np.einsum("ij,ij->i", ab, ac),
        ],
        axis=1,
    )


def _closest_on_triangles(
    p: np.ndarray, a: np.ndarray, ab: np.ndarray, ac: np.ndarray, gram: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`closest_point_on_triangles` from a corner, two edge vectors and their
    :func:`_gram` products, and each closest point's distance from the triangle's
    edges within its plane (0 unless it is interior)."""
    ap = p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    d3, d4 = d1 - gram[:, 0], d2 - gram[:, 2]  # <ab, p - b>, <ac, p - b>
    d5, d6 = d1 - gram[:, 2], d2 - gram[:, 1]  # <ab, p - c>, <ac, p - c>
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    # Voronoi regions in Ericson's order (the first that holds); the corner and edge
    # regions are computed on their rows only
    regions = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (d6 >= 0) & (d5 <= d6),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),
    ]
    with np.errstate(divide="ignore", invalid="ignore"):
        # the interior (most rows) on every row, then the other regions over it; the
        # margin: barycentric coordinate times the height over the opposite edge
        denom = va + vb + vc
        v, w = vb / denom, vc / denom
        out = a + ab * v[:, None] + ac * w[:, None]
        twice_area = np.sqrt(np.maximum(gram[:, 0] * gram[:, 1] - gram[:, 2] ** 2, 0.0))
        edges = np.sqrt(
            np.stack([gram[:, 0] + gram[:, 1] - 2 * gram[:, 2], gram[:, 1], gram[:, 0]], axis=1)
        )
        bary = np.stack([1.0 - v - w, v, w], axis=1)
        margin = (bary * twice_area[:, None] / edges).min(axis=1)
        done = np.zeros(p.shape[0], dtype=bool)
        for region, mask in enumerate(regions):
            rows = np.flatnonzero(mask & ~done)
            if rows.size == 0:
                continue
            done[rows] = True
            a_r = np.take(a, rows, axis=0)
            if region == 0:
                out[rows] = a_r
            elif region < 3:
                out[rows] = a_r + np.take((ab, ac)[region - 1], rows, axis=0)
            elif region == 3:
                t = d1[rows] / (d1[rows] - d3[rows])
                out[rows] = a_r + np.take(ab, rows, axis=0) * t[:, None]
            elif region == 4:
                t = d2[rows] / (d2[rows] - d6[rows])
                out[rows] = a_r + np.take(ac, rows, axis=0) * t[:, None]
            else:
                e, f = d4[rows] - d3[rows], d5[rows] - d6[rows]
                ab_r = np.take(ab, rows, axis=0)
                b = a_r + ab_r
                out[rows] = b + (np.take(ac, rows, axis=0) - ab_r) * (e / (e + f))[:, None]
        margin[done] = 0.0
    return out, margin


class CentroidTree(cKDTree):
    """The k-d tree of a surface's triangle centroids, with each triangle's radius.

    Attributes:
        radii: ``(m,)`` the largest distance of each triangle's corners from its
            centroid: a triangle whose centroid is ``d`` from a point is at
            least ``d - radius`` from it.
        geometry: ``(m, 12)`` each triangle's first corner, its edge vectors
            to the other two and their :func:`_gram` products (for measuring
            distances).
        box: ``(m, 6)`` each triangle's axis-aligned box (lowest, then highest
            corner): a point is at least its distance from the box away, which for
            a needle is far more than its centroid's distance minus its radius.
        classes: The triangles by radius (:func:`_radius_classes`): per class its
            triangles, the k-d tree of their centroids and their largest radius.
        settles: ``(m,)`` bool, the triangles on which a walk may settle a point
            (:func:`_walk`); ``None``: every one.  A remesh leaves out those next to
            where its input crosses itself, whose points then get the exact search.
    """

    def __init__(self, surf_points: np.ndarray, triangles: np.ndarray) -> None:
        corners = surf_points[triangles]
        centroids = corners.mean(axis=1)
        super().__init__(centroids)
        self.radii = np.linalg.norm(corners - centroids[:, None], axis=2).max(axis=1)
        self.box = np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)
        self.classes = _radius_classes(centroids, self.radii)
        ab, ac = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
        # one row per triangle, gathered at once: corner, ab, ac, gram
        self.geometry = np.concatenate([corners[:, 0], ab, ac, _gram(ab, ac)], axis=1)
        self._triangles = triangles
        self._adjacency: np.ndarray | None = None
        self.settles: np.ndarray | None = None

    @property
    def adjacency(self) -> np.ndarray:
        """``(m, 3)`` the triangle across each edge (the triangle itself at a boundary
        edge; one of them at an edge of more than two), computed on first use."""
        if self._adjacency is None:
            self._adjacency = edge_adjacency(self._triangles)
        return self._adjacency


def edge_adjacency(triangles: np.ndarray) -> np.ndarray:
    """``(m, 3)`` the triangle sharing each edge ``(t[i], t[i+1])`` of each triangle.

    A boundary edge gives the triangle itself; of more than two triangles on an
    edge, consecutive ones (in index order) are paired.
    """
    m = triangles.shape[0]
    edges = np.sort(np.stack([triangles, np.roll(triangles, -1, axis=1)], axis=2), axis=2)
    edges = edges.reshape(-1, 2).astype(np.int64)
    key = edges[:, 0] * (int(triangles.max(initial=0)) + 1) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    same = np.flatnonzero(key[order][1:] == key[order][:-1])
    adjacency = np.repeat(np.arange(m), 3)
    first, second = order[same], order[same + 1]
    adjacency[first] = second // 3
    adjacency[second] = first // 3
    return adjacency.reshape(m, 3)


def vertex_triangles(triangles: np.ndarray, n: int) -> np.ndarray:
    """``(n,)`` a triangle of each vertex (-1 for a vertex of none): where to start
    projecting a point that is near that vertex (:func:`closest_points`)."""
    out = np.full(n, -1, dtype=np.int64)
    out[triangles.ravel()] = np.repeat(np.arange(triangles.shape[0]), 3)  # any of them
    return out


def centroid_tree(surf_points: np.ndarray, triangles: np.ndarray) -> CentroidTree:
    """The :class:`CentroidTree` of a surface, for repeated :func:`closest_points`."""
    return CentroidTree(surf_points, triangles)


def closest_points(
    points: np.ndarray,
    surf_points: np.ndarray,
    triangles: np.ndarray,
    k: int = 24,
    tree: cKDTree | None = None,
    *,
    start: np.ndarray | None = None,
    return_triangles: bool = False,
    within: float | np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Closest points on a triangle surface and their distances.

    Args:
        points: ``(n, 3)`` query points.
        surf_points: ``(v, 3)`` surface vertices.
        triangles: ``(m, 3)`` surface triangles.
        k: Candidate triangles per point (those with the nearest centroids).
        tree: :func:`centroid_tree` of the surface, when projecting repeatedly.
        start: ``(n,)`` a triangle near each point's closest point, e.g. from a
            previous call with ``return_triangles``, to walk from (module
            docstring; a negative entry: none).  It needs ``tree`` to be a
            :class:`CentroidTree` (or none: one is built), which has the
            triangles' adjacency; with a plain k-d tree it is not used.
        return_triangles: Also return the triangle of each closest point.
        within: With ``start``: a point for which the walk finds a surface
            point at most this far is settled by it, closest or not.  Its
            distance is then an upper bound (at most ``within``) and its point
            a surface point that near; the others are exact.  For tests of
            distances against a limit, which need no more.  One value, or one
            per point.

    Returns:
        ``(n, 3)`` closest points, ``(n,)`` distances and, with
        ``return_triangles``, ``(n,)`` their triangles.
    """
    tree = centroid_tree(surf_points, triangles) if tree is None else tree
    closest, dist, feet, _ = searched_closest_points(
        points, surf_points, triangles, k, tree, start=start, within=within
    )
    return (closest, dist, feet) if return_triangles else (closest, dist)


def searched_closest_points(
    points: np.ndarray,
    surf_points: np.ndarray,
    triangles: np.ndarray,
    k: int,
    tree: cKDTree,
    *,
    start: np.ndarray | None = None,
    within: float | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`closest_points` (in one process, ``return_triangles``), and which points the
    k-d tree search took: ``(closest, distances, triangles, searched)``, ``searched``
    the indices of the points the walk from ``start`` did not settle (all without it).

    Under MPI (:mod:`qcfem.geometry.parallel_search`) only those can have a nearer
    point on another rank's part of the surface: a walk's answer is taken as it is.
    """
    closest = np.empty((points.shape[0], 3))
    dist = np.empty(points.shape[0])
    feet = np.empty(points.shape[0], dtype=np.int64)
    search = np.arange(points.shape[0])
    if start is not None and isinstance(tree, CentroidTree):
        start = np.asarray(start, dtype=np.int64)
        n = points.shape[0]
        bound = np.full(n, -np.inf) if within is None else np.broadcast_to(within, (n,))
        walked = _walk(points, start, surf_points, triangles, tree, bound)
        done, q, d, t = walked
        closest[done], dist[done], feet[done] = q, d, t
        left = np.ones(points.shape[0], dtype=bool)
        left[done] = False
        search = np.flatnonzero(left)
        if search.size:  # again from the nearest centroid's triangle (walk_from_nearest)
            p = np.take(points, search, axis=0)
            near = np.asarray(tree.query(p, k=1)[1], dtype=np.int64)
            done, q, d, t = _walk(p, near, surf_points, triangles, tree, bound[search])
            rows = search[done]
            closest[rows], dist[rows], feet[rows] = q, d, t
            left[rows] = False
            search = np.flatnonzero(left)
    if search.size:
        q, d, t = _tree_search(np.take(points, search, axis=0), surf_points, triangles, k, tree)
        closest[search], dist[search], feet[search] = q, d, t
    return closest, dist, feet, search


def largest_distance(
    points: np.ndarray,
    surf_points: np.ndarray,
    triangles: np.ndarray,
    k: int = 24,
    tree: cKDTree | None = None,
    *,
    start: np.ndarray | None = None,
) -> float:
    """The largest distance of ``points`` from the surface: ``closest_points(...)[1].max()``.

    With ``start`` (as for :func:`closest_points`) the walk gives each point its
    exact distance or an upper bound of it (the nearest surface point it found);
    only the points whose bound exceeds the largest exact distance could hold
    the maximum, and only they go to the k-d tree search (under MPI:
    :meth:`qcfem.geometry.parallel_search.DistributedSurface.largest_distance`).
    """
    if points.shape[0] == 0:
        return 0.0
    tree = centroid_tree(surf_points, triangles) if tree is None else tree
    if start is None or not isinstance(tree, CentroidTree):
        return float(closest_points(points, surf_points, triangles, k=k, tree=tree)[1].max())
    bounds = np.full(points.shape[0], np.inf)
    start = np.asarray(start, dtype=np.int64)
    done, _, d, _ = _walk(points, start, surf_points, triangles, tree, bounds=bounds)
    largest = float(d.max(initial=0.0))
    bounds[done] = -np.inf
    rest = np.flatnonzero(bounds > largest)
    largest = walk_from_nearest(points, rest, surf_points, triangles, tree, bounds, largest)
    rest = rest[bounds[rest] > largest]
    if rest.size:
        exact = _tree_search(np.take(points, rest, axis=0), surf_points, triangles, k, tree)[1]
        largest = max(largest, float(exact.max()))
    return largest


def walk_from_nearest(
    points: np.ndarray,
    rest: np.ndarray,
    surf_points: np.ndarray,
    triangles: np.ndarray,
    tree: CentroidTree,
    bounds: np.ndarray,
    largest: float,
) -> float:
    """A second walk of the points ``rest`` (of :func:`largest_distance`), from the
    triangle of each one's nearest centroid: a point it settles gets its exact
    distance, the others a lower ``bounds`` entry (updated in place; a settled one
    ``-inf``).  Returns the largest of ``largest`` and the settled distances.

    A point of a remeshed surface has moved along the surface, often beyond the
    three steps of the walk from its own vertex's triangle; from the nearest
    centroid it is settled at once, instead of going to the k-d tree search (which
    took most of a remesh's measurements under MPI).
    """
    if rest.size == 0:
        return largest
    p = np.take(points, rest, axis=0)
    near = np.asarray(tree.query(p, k=1)[1], dtype=np.int64)
    second = np.full(rest.size, np.inf)
    done, _, d, _ = _walk(p, near, surf_points, triangles, tree, bounds=second)
    second[done] = -np.inf
    bounds[rest] = np.minimum(bounds[rest], second)
    return max(largest, float(d.max(initial=-np.inf)))


def _walk(
    points: np.ndarray,
    start: np.ndarray,
    surf_points: np.ndarray,
    triangles: np.ndarray,
    tree: CentroidTree,
    within: float | np.ndarray = -np.inf,
    bounds: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The points that a walk from ``start`` settles (module docstring), or that it
    finds a surface point for at most ``within`` away (:func:`closest_points`; one
    value, or one per point).

    Args:
        bounds: ``(n,)`` filled with ``inf``: set to the distance of the nearest
            surface point the walk measured for each point (an upper bound of its
            distance; exact for the settled ones).

    Returns:
        The indices of the settled points, their closest points, distances and
        triangles.
    """
    adjacency = tree.adjacency
    near_enough = np.broadcast_to(np.asarray(within, dtype=np.float64), (points.shape[0],))
    current = start.copy()
    todo = np.flatnonzero(start >= 0)
    settled: list[tuple[np.ndarray, ...]] = []
    if WALK_STEPS > 0 and todo.size:  # the start triangle alone settles most points
        p = np.take(points, todo, axis=0)
        q, margin = _measure(p, current[todo], surf_points, triangles, tree)
        d = np.linalg.norm(q - p, axis=1)
        if bounds is not None:
            bounds[todo] = d
        good = (margin > 2.0 * d) | (d <= near_enough[todo])
        if tree.settles is not None:
            good &= tree.settles[current[todo]]
        settled.append((todo[good], np.compress(good, q, axis=0), d[good], current[todo[good]]))
        todo = todo[~good]
    for _ in range(WALK_STEPS):
        if todo.size == 0:
            break
        here = current[todo]
        candidates = np.concatenate([here[:, None], np.take(adjacency, here, axis=0)], axis=1)
        p = np.repeat(np.take(points, todo, axis=0), 4, axis=0)
        q, margin = _measure(p, candidates.ravel(), surf_points, triangles, tree)
        d = np.linalg.norm(q - p, axis=1).reshape(-1, 4)
        best = d.argmin(axis=1)
        rows = np.arange(todo.size)
        chosen = candidates[rows, best]
        flat = 4 * rows + best
        nearest = d[rows, best]
        if bounds is not None:
            bounds[todo] = np.minimum(bounds[todo], nearest)
        good = (margin[flat] > 2.0 * nearest) | (nearest <= near_enough[todo])
        if tree.settles is not None:
            good &= tree.settles[chosen]
        settled.append((todo[good], q[flat[good]], nearest[good], chosen[good]))
        on = ~good & (chosen != current[todo])  # walk on; stuck ones go to the tree
        current[todo[on]] = chosen[on]
        todo = todo[on]
    if not settled:
        empty = np.empty(0, dtype=np.int64)
        return empty, np.empty((0, 3)), np.empty(0), empty
    index, points, distances, found = (np.concatenate(p) for p in zip(*settled, strict=True))
    return index, points, distances, found


def _tree_search(
    points: np.ndarray, surf_points: np.ndarray, triangles: np.ndarray, k: int, tree: cKDTree
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closest points among the triangles of the ``k`` nearest centroids, their
    distances and triangles (module docstring), in chunks of :data:`CHUNK`."""
    k = min(k, triangles.shape[0])
    closest = np.empty((points.shape[0], 3))
    dist = np.empty(points.shape[0])
    feet = np.empty(points.shape[0], dtype=np.int64)
    for start in range(0, points.shape[0], CHUNK):
        chunk = points[start : start + CHUNK]
        n = chunk.shape[0]
        d_centroid, near = tree.query(chunk, k=k)
        d_centroid, near = d_centroid.reshape(n, k), near.reshape(n, k)
        d = np.full((n, k), np.inf)
        q = np.empty((n, k, 3))
        q[:, 0] = _measure(chunk, near[:, 0], surf_points, triangles, tree)[0]
        d[:, 0] = np.linalg.norm(q[:, 0] - chunk, axis=1)
        if k > 1:
            maybe = np.ones((n, k - 1), dtype=bool)  # a plain k-d tree: measure all
            if isinstance(tree, CentroidTree):
                maybe = d_centroid[:, 1:] - tree.radii[near[:, 1:]] <= d[:, :1]
                rows, cols = np.nonzero(maybe)
                box = _box_distance(chunk[rows], tree.box[near[rows, cols + 1]])
                far = box > _slack(d[rows, 0])
                maybe[rows[far], cols[far]] = False
            rows, cols = np.nonzero(maybe)
            cols += 1
            q[rows, cols] = _measure(chunk[rows], near[rows, cols], surf_points, triangles, tree)[0]
            d[rows, cols] = np.linalg.norm(q[rows, cols] - chunk[rows], axis=1)
        tol = tie_tolerance(chunk, d.min(axis=1))
        tied = d <= (d.min(axis=1) + tol)[:, None]  # the lowest-numbered of the nearest
        best = np.where(tied, near, np.iinfo(np.int64).max).argmin(axis=1)
        index = np.arange(n)
        q_best, d_best, t_best = q[index, best], d[index, best], near[index, best]
        if isinstance(tree, CentroidTree) and k < triangles.shape[0]:
            # a triangle beyond the k nearest centroids is at least its centroid's
            # distance minus its radius away: search farther, class by class of
            # radius, where that does not rule one out
            beyond = d_centroid[:, -1]
            for ids, where, radius in tree.classes:
                rows = np.flatnonzero(beyond - radius <= d_best)
                rows = rows[np.argsort(d_best[rows], kind="stable")]  # parts of like reach
                for part in np.array_split(rows, max(1, rows.size // 1024)):
                    if not part.size:
                        continue
                    q_u, d_u, t_u = _ball_search(
                        chunk[part], d_best[part], radius, where, ids, surf_points, triangles, tree
                    )
                    gap, tie = d_u - d_best[part], tol[part]
                    nearer = (gap < -tie) | ((gap <= tie) & (t_u < t_best[part]))
                    hit = part[nearer]
                    q_best[hit], d_best[hit], t_best[hit] = q_u[nearer], d_u[nearer], t_u[nearer]
        closest[start : start + CHUNK] = q_best
        dist[start : start + CHUNK] = d_best
        feet[start : start + CHUNK] = t_best
    return closest, dist, feet


def _radius_classes(
    centroids: np.ndarray, radii: np.ndarray
) -> list[tuple[np.ndarray, cKDTree, float]]:
    """The triangles grouped by radius, classes a factor of 2 apart around the median
    (those below a quarter of it in one): per class, its triangles, the k-d tree of
    their centroids and their largest radius, largest class first."""
    if radii.size == 0:
        return []
    median = float(np.median(radii))
    scale = median if median > 0 else float(radii.max())
    if scale <= 0:  # every triangle a point
        return [(np.arange(radii.size), cKDTree(centroids), 0.0)]
    level = np.ceil(np.log2(np.maximum(radii, 1e-300) / scale))
    level = np.maximum(level, -2).astype(np.int64)
    out = []
    for j in np.unique(level)[::-1]:
        ids = np.flatnonzero(level == j)
        out.append((ids, cKDTree(centroids[ids]), float(radii[ids].max())))
    return out


def _ball_candidates(
    points: np.ndarray, reach: np.ndarray, where: cKDTree
) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (row, centroid of ``where``) of the centroids within ``reach`` of each
    point: the :data:`BALL_K` nearest within the largest ``reach`` first (arrays, no
    Python lists), the ball search for the rows that found that many."""
    k = min(BALL_K, where.n)
    dist, near = where.query(points, k=k, distance_upper_bound=float(reach.max(initial=0.0)))
    dist, near = dist.reshape(points.shape[0], k), near.reshape(points.shape[0], k)
    inside = dist <= reach[:, None]
    full = np.flatnonzero(inside[:, -1]) if k < where.n else np.empty(0, dtype=np.int64)
    inside[full] = False
    rows, cols = np.nonzero(inside)
    candidates = near[rows, cols]
    if full.size:
        lists = where.query_ball_point(points[full], reach[full])
        counts = np.fromiter((len(found) for found in lists), dtype=np.int64, count=len(lists))
        rows = np.concatenate([rows, np.repeat(full, counts)])
        more = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64)
        candidates = np.concatenate([candidates, more])
    return rows, candidates.astype(np.int64)


def _ball_search(
    points: np.ndarray,
    bound: np.ndarray,
    radius: float,
    where: cKDTree,
    ids: np.ndarray | None,
    surf_points: np.ndarray,
    triangles: np.ndarray,
    tree: CentroidTree,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closest points on the triangles of ``where`` (a tree of the centroids of
    the triangles ``ids``, all if ``None``, of radius at most ``radius``) that can be
    within ``bound`` of each point (centroid within ``bound + radius``, then
    ``|p - c| - r <= bound``), their distances and triangles (``inf`` and -1 where
    none is)."""
    rows, candidates = _ball_candidates(points, bound + radius, where)
    if ids is not None:
        candidates = ids[candidates]
    p = np.take(points, rows, axis=0)
    lower = (
        np.linalg.norm(p - np.take(tree.data, candidates, axis=0), axis=1) - tree.radii[candidates]
    )
    keep = lower <= bound[rows]
    rows, candidates, p = rows[keep], candidates[keep], p[keep]
    keep = _box_distance(p, tree.box[candidates]) <= _slack(bound[rows])
    rows, candidates, p = rows[keep], candidates[keep], p[keep]
    closest = np.full(points.shape, np.nan)
    dist = np.full(points.shape[0], np.inf)
    feet = np.full(points.shape[0], -1, dtype=np.int64)
    if rows.size:
        q = _measure(p, candidates, surf_points, triangles, tree)[0]
        d = np.linalg.norm(q - p, axis=1)
        first = nearest_lowest(rows, d, candidates, points)
        closest[rows[first]], dist[rows[first]], feet[rows[first]] = (
            q[first],
            d[first],
            candidates[first],
        )
    return closest, dist, feet


def _box_distance(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The distance of each point from its box (``(k, 6)``: lowest, highest corner), a
    lower bound of its distance from the box's triangle."""
    outside = np.maximum(np.maximum(box[:, :3] - points, points - box[:, 3:]), 0.0)
    return np.sqrt(np.einsum("ij,ij->i", outside, outside))


def _slack(bound: np.ndarray) -> np.ndarray:
    """``bound`` and a little more: a triangle whose box is farther than this cannot be
    nearer than ``bound`` (nor tie with it in round-off), so it need not be measured."""
    return bound * (1.0 + 1e-9)


def _measure(
    points: np.ndarray,
    index: np.ndarray,
    surf_points: np.ndarray,
    triangles: np.ndarray,
    tree: cKDTree,
) -> tuple[np.ndarray, np.ndarray]:
    """Closest points to ``points`` on the triangles ``index``, row by row, and their
    margins (:func:`_closest_on_triangles`; from the :class:`CentroidTree`'s
    geometry if it has it)."""
    if isinstance(tree, CentroidTree):
        g = np.take(tree.geometry, index, axis=0)  # 2-3x faster than g[index] here
        return _closest_on_triangles(points, g[:, 0:3], g[:, 3:6], g[:, 6:9], g[:, 9:12])
    a, b, c = (surf_points[triangles[index, i]] for i in range(3))
    ab, ac = b - a, c - a
    return _closest_on_triangles(points, a, ab, ac, _gram(ab, ac))
