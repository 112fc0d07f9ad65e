"""Closest points on a triangulated surface: keeping a remeshed surface on its input.

For each query point the exact closest point on the ``k`` triangles whose
centroids are nearest (a k-d tree from SciPy), by the vectorised
point-triangle routine of Ericson, *Real-Time Collision Detection*, 5.1.5.
The triangle of the nearest centroid is measured first; of the others, only
those that can be nearer (centroid distance minus the triangle's radius below
that distance: on a remeshed image, about 6 of 24) are measured.
Exact for points near the surface, such as the vertices of a remeshed or
normal-constrained image, which is what it is for; a point far from a surface
whose cells differ much in size can miss a large triangle whose centroid is
farther than ``k`` others.  The points are processed in chunks of
:data:`CHUNK`, so the memory is that of ``CHUNK * k`` candidates, not of
``k`` times the number of points (24 GB for 1M points).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: Query points per chunk of :func:`closest_points`.
CHUNK = 32768


def closest_point_on_triangles(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Closest point to ``p`` on the triangle ``(a, b, c)``, row by row.

    Args:
        p, a, b, c: ``(m, 3)`` query points and triangle corners.

    Returns:
        ``(m, 3)`` closest points.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        closest = a + ab * v[:, None] + ac * w[:, None]  # interior
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    cases = [
        ((d1 <= 0) & (d2 <= 0), a),
        ((d3 >= 0) & (d4 <= d3), b),
        ((d6 >= 0) & (d5 <= d6), c),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t_ab[:, None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t_ac[:, None]),
        ((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + (c - b) * t_bc[:, None]),
    ]
    done = np.zeros(p.shape[0], dtype=bool)
    out = closest.copy()
    for mask, q in cases:
        sel = mask & ~done
        out[sel] = q[sel]
        done |= sel
    return out


class CentroidTree(cKDTree):
    """The k-d tree of a surface's triangle centroids, with each triangle's radius.

    Attributes:
        radii: ``(m,)`` the largest distance of each triangle's corners from its
            centroid: a triangle whose centroid is ``d`` from a point is at
            least ``d - radius`` from it.
    """

    def __init__(self, surf_points: np.ndarray, triangles: np.ndarray) -> None:
        corners = surf_points[triangles]
        centroids = corners.mean(axis=1)
        super().__init__(centroids)
        self.radii = np.linalg.norm(corners - centroids[:, None], axis=2).max(axis=1)


def centroid_tree(surf_points: np.ndarray, triangles: np.ndarray) -> CentroidTree:
    """The :class:`CentroidTree` of a surface, for repeated :func:`closest_points`."""
    return CentroidTree(surf_points, triangles)


def closest_points(
    points: np.ndarray,
    surf_points: np.ndarray,
    triangles: np.ndarray,
    k: int = 24,
    tree: cKDTree | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on a triangle surface and their distances.

    Args:
        points: ``(n, 3)`` query points.
        surf_points: ``(v, 3)`` surface vertices.
        triangles: ``(m, 3)`` surface triangles.
        k: Candidate triangles per point (those with the nearest centroids).
        tree: :func:`centroid_tree` of the surface, when projecting repeatedly.

    Returns:
        ``(n, 3)`` closest points and ``(n,)`` distances.
    """
    tree = centroid_tree(surf_points, triangles) if tree is None else tree
    k = min(k, triangles.shape[0])
    closest = np.empty((points.shape[0], 3))
    dist = np.empty(points.shape[0])
    for start in range(0, points.shape[0], CHUNK):
        chunk = points[start : start + CHUNK]
        n = chunk.shape[0]
        d_centroid, near = tree.query(chunk, k=k)
        d_centroid, near = d_centroid.reshape(n, k), near.reshape(n, k)
        d = np.full((n, k), np.inf)
        q = np.empty((n, k, 3))
        q[:, 0] = _on_triangles(chunk, surf_points, triangles[near[:, 0]])
        d[:, 0] = np.linalg.norm(q[:, 0] - chunk, axis=1)
        if k > 1:
            maybe = np.ones((n, k - 1), dtype=bool)  # a plain k-d tree: measure all
            if isinstance(tree, CentroidTree):
                maybe = d_centroid[:, 1:] - tree.radii[near[:, 1:]] <= d[:, :1]
            rows, cols = np.nonzero(maybe)
            cols += 1
            q[rows, cols] = _on_triangles(chunk[rows], surf_points, triangles[near[rows, cols]])
            d[rows, cols] = np.linalg.norm(q[rows, cols] - chunk[rows], axis=1)
        best = d.argmin(axis=1)
        index = np.arange(n)
        closest[start : start + CHUNK] = q[index, best]
        dist[start : start + CHUNK] = d[index, best]
    return closest, dist


def _on_triangles(points: np.ndarray, surf_points: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Closest points to ``points`` on the triangles ``t`` ``(m, 3)``, row by row."""
    return closest_point_on_triangles(points, *(surf_points[t[:, i]] for i in range(3)))
