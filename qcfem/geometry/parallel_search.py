"""Closest points on a surface distributed over the ranks (issue 27).

Each rank holds a part of the surface (its triangles, numbered globally by
``ids``) and asks about its own points.  A point is first searched on the
rank's own part, exactly (:func:`qcfem.geometry.projection.searched_closest_points`);
a point the k-d tree search answered at distance ``d`` is then sent to every
other rank with a box of its part within ``d``, which searches its own part
exactly, and the nearest answer wins (the lower global triangle index of those as
near to round-off, :func:`qcfem.geometry.projection.tie_tolerance`).  So the answer is
the closest point on the whole surface, as in one process: the same triangle and the
same bits.
A point the walk from a ``start`` triangle settled is taken as the walk found
it, as in one process.

The boxes (:class:`Boxes`): each rank's triangles are split by the median of
their centroids, along the longest side, into :data:`LEAVES` groups; every rank
knows every group's bounding box (``MPI_Allgather``, ``6 * LEAVES`` numbers per
rank), so that a point near its own part is seldom sent anywhere.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from qcfem.geometry.projection import (
    _tree_search,
    _walk,
    centroid_tree,
    nearest_lowest,
    searched_closest_points,
    walk_from_nearest,
)
from qcfem.parallel import exchange

__all__ = ["LEAVES", "Boxes", "DistributedSurface"]

#: Bounding boxes per rank in :class:`Boxes`.
LEAVES = 64

#: Points per chunk when measuring their distances to the boxes.
CHUNK = 4096


def _leaves(lo: np.ndarray, hi: np.ndarray, leaves: int) -> np.ndarray:
    """``(<= leaves, 6)`` bounding boxes of groups of the boxes ``lo``-``hi``, split at
    the median of their centres along the longest side of each group."""
    groups = [np.arange(lo.shape[0])]
    # coordinates as rows: reductions along a row are contiguous (10x faster)
    centres = np.ascontiguousarray((0.5 * (lo + hi)).T)
    while len(groups) < leaves:
        widest = max(range(len(groups)), key=lambda i: groups[i].size)
        members = groups[widest]
        if members.size < 2:
            break
        centre = np.take(centres, members, axis=1)
        axis = int(np.argmax(centre.max(axis=1) - centre.min(axis=1)))
        half = members.size // 2
        split = np.argpartition(centre[axis], half)
        groups[widest : widest + 1] = [members[split[:half]], members[split[half:]]]
    low, high = np.ascontiguousarray(lo.T), np.ascontiguousarray(hi.T)
    boxes = [
        np.concatenate([np.take(low, g, axis=1).min(axis=1), np.take(high, g, axis=1).max(axis=1)])
        for g in groups
        if g.size
    ]
    return np.array(boxes).reshape(-1, 6)


class Boxes:
    """Every rank's :data:`LEAVES` bounding boxes of its part of a surface (collective).

    Args:
        comm: The ranks.
        corners: ``(m, 3, 3)`` the corners of this rank's triangles.
    """

    def __init__(self, comm: MPI.Comm, corners: np.ndarray) -> None:
        self.comm = comm
        mine = None
        if corners.size:
            a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
            lo, hi = np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)
            mine = _leaves(lo, hi, LEAVES)
        self.boxes = comm.allgather(mine)

    def near(self, points: np.ndarray, bound: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (point, rank) pairs of the other ranks with a box within ``bound`` of the
        point: ``(rows, ranks)``.  Each rank's bounding box sorts out most pairs first."""
        rows, ranks = [], []
        for rank, boxes in enumerate(self.boxes):
            if rank == self.comm.rank or boxes is None or points.shape[0] == 0:
                continue
            whole = np.concatenate([boxes[:, :3].min(axis=0), boxes[:, 3:].max(axis=0)])
            maybe = np.flatnonzero(_box_distance2(points, whole[None]) <= bound * bound)
            for start in range(0, maybe.size, CHUNK):
                part = maybe[start : start + CHUNK]
                d2 = _box_distance2(points[part], boxes)
                hit = part[d2 <= bound[part] * bound[part]]
                rows.append(hit)
                ranks.append(np.full(hit.size, rank, dtype=np.int64))
        if not rows:
            empty = np.empty(0, dtype=np.int64)
            return empty, empty
        return np.concatenate(rows), np.concatenate(ranks)


def _box_distance2(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """The squared distance of each point to the nearest of the ``(b, 6)`` boxes."""
    lo, hi = boxes[None, :, :3], boxes[None, :, 3:]
    p = points[:, None, :]
    gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    return np.einsum("ijk,ijk->ij", gap, gap).min(axis=1)


class DistributedSurface:
    """A triangle surface split over the ranks, for exact closest points (collective).

    Args:
        comm: The ranks.
        surf_points: ``(v, 3)`` this rank's surface vertices.
        triangles: ``(m, 3)`` this rank's triangles (indices into ``surf_points``).
        ids: ``(m,)`` their global indices (the same triangle on two ranks: the same
            index).
        tree: The :func:`qcfem.geometry.projection.centroid_tree` of the triangles
            (built here if not given).
    """

    def __init__(
        self,
        comm: MPI.Comm,
        surf_points: np.ndarray,
        triangles: np.ndarray,
        ids: np.ndarray,
        tree: cKDTree | None = None,
    ) -> None:
        self.comm, self.points, self.triangles, self.ids = comm, surf_points, triangles, ids
        self.tree = centroid_tree(surf_points, triangles) if tree is None else tree
        self.boxes = Boxes(comm, np.take(surf_points, triangles, axis=0))

    def _exact(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact closest points on this rank's part, distances and global triangles."""
        if self.triangles.shape[0] == 0 or points.shape[0] == 0:
            n = points.shape[0]
            return np.full((n, 3), np.nan), np.full(n, np.inf), np.full(n, -1, dtype=np.int64)
        q, d, t = _tree_search(points, self.points, self.triangles, 24, self.tree)
        return q, d, self.ids[t]

    def _nearer_elsewhere(
        self,
        points: np.ndarray,
        rows: np.ndarray,
        closest: np.ndarray,
        dist: np.ndarray,
        feet: np.ndarray,
        gid: np.ndarray,
        rank: np.ndarray,
    ) -> None:
        """Send the points ``rows`` to the ranks with a part within their distance;
        take a nearer answer (collective; updates ``closest``, ``dist``, ``feet``
        (-1: another rank's triangle), ``gid`` and ``rank`` (the answering one) in
        place)."""
        pick, dest = self.boxes.near(points[rows], dist[rows])
        asked = rows[pick]
        source, (queries,) = exchange(self.comm, dest, points[asked])
        q, d, t = self._exact(queries)
        _, (q_back, d_back, t_back) = exchange(self.comm, source, q, d, t)
        order = np.argsort(dest, kind="stable")  # the answers come back in this order
        where = asked[order]
        if where.size == 0:
            return
        # of a point's answers and its own: the lowest triangle index of the nearest
        # (as near within round-off, tie_tolerance)
        found = np.flatnonzero(np.isfinite(d_back))
        own = np.unique(where)
        own = own[np.isfinite(dist[own])]
        rows = np.concatenate([own, where[found]])
        d_all = np.concatenate([dist[own], d_back[found]])
        t_all = np.concatenate([gid[own], t_back[found]])
        t_key = np.where(t_all >= 0, t_all, np.iinfo(np.int64).max)
        chosen = nearest_lowest(rows, d_all, t_key, points) - own.size
        chosen = chosen[chosen >= 0]  # another rank's answer
        first = found[chosen]
        w = where[first]
        closest[w], dist[w], feet[w], gid[w] = q_back[first], d_back[first], -1, t_back[first]
        rank[w] = dest[order][first]

    def closest_points(
        self,
        points: np.ndarray,
        *,
        start: np.ndarray | None = None,
        within: float | np.ndarray | None = None,
        return_ranks: bool = False,
    ) -> tuple[np.ndarray, ...]:
        """As :func:`qcfem.geometry.projection.closest_points` with ``return_triangles``,
        on the whole surface (collective: every rank calls it, with its own points).

        Returns:
            Closest points, distances and this rank's triangle of each (-1 where the
            closest point is on another rank's triangle); with ``return_ranks``, also
            the rank whose triangle it is.
        """
        n = points.shape[0]
        if self.triangles.shape[0]:
            closest, dist, feet, searched = searched_closest_points(
                points, self.points, self.triangles, 24, self.tree, start=start, within=within
            )
            gid = np.where(feet >= 0, self.ids[np.maximum(feet, 0)], -1)
        else:
            closest, dist = np.full((n, 3), np.nan), np.full(n, np.inf)
            feet, gid, searched = (np.full(n, -1, dtype=np.int64) for _ in range(3))
            searched = np.arange(n)
        rank = np.full(n, self.comm.rank, dtype=np.int64)
        if self.comm.size > 1:
            self._nearer_elsewhere(points, np.asarray(searched), closest, dist, feet, gid, rank)
        return (closest, dist, feet, rank) if return_ranks else (closest, dist, feet)

    def evaluate(
        self,
        points: np.ndarray,
        ranks: np.ndarray,
        func: Callable[[np.ndarray, np.ndarray], np.ndarray],
    ) -> np.ndarray:
        """``func(points, triangles)`` of each point on the rank ``ranks`` names, with that
        rank's own triangle closest to it (collective: a point's closest point is on
        another rank's triangle, and that rank evaluates what needs it)."""
        source, (asked,) = exchange(self.comm, ranks, points)
        answer = func(asked, self._exact_triangles(asked))
        _, (back,) = exchange(self.comm, source, answer)
        out = np.empty((points.shape[0], *back.shape[1:]), dtype=back.dtype)
        out[np.argsort(ranks, kind="stable")] = back
        return out

    def _exact_triangles(self, points: np.ndarray) -> np.ndarray:
        """This rank's triangle closest to each point (-1 without triangles)."""
        if self.triangles.shape[0] == 0 or points.shape[0] == 0:
            return np.full(points.shape[0], -1, dtype=np.int64)
        return _tree_search(points, self.points, self.triangles, 24, self.tree)[2]

    def largest_distance(self, points: np.ndarray, start: np.ndarray | None = None) -> float:
        """The largest distance of any rank's ``points`` from the surface (collective),
        with :func:`qcfem.geometry.projection.largest_distance`'s shortcut: only the
        points whose walk bound exceeds the largest exact distance are searched."""
        n = points.shape[0]
        bounds = np.full(n, np.inf)
        largest = 0.0
        if start is not None and self.triangles.size:
            done, _, d, _ = _walk(
                points,
                np.asarray(start, dtype=np.int64),
                self.points,
                self.triangles,
                self.tree,
                bounds=bounds,
            )
            largest = float(d.max(initial=0.0))
            bounds[done] = -np.inf
        largest = float(self.comm.allreduce(largest, op=MPI.MAX))
        rest = np.flatnonzero(bounds > largest)
        if start is not None and self.triangles.size:
            largest = walk_from_nearest(
                points, rest, self.points, self.triangles, self.tree, bounds, largest
            )
        largest = float(self.comm.allreduce(largest, op=MPI.MAX))
        rest = rest[bounds[rest] > largest]
        exact = self.closest_points(points[rest])[1]
        mine = float(exact.max(initial=0.0))
        return max(largest, float(self.comm.allreduce(mine, op=MPI.MAX)))
