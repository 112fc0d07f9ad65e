"""A smooth surface through the vertices of a triangle mesh: Phong tessellation.

A remesh moves vertices along the input (paper Section 6.2).  Projected onto
the input's flat triangles, a vertex that moved leaves the smooth surface the
mesh approximates by up to the triangles' sagitta, ``h^2 kappa / 8``: on a
unit sphere meshed with 5k triangles, 1e-3, as large as the discretisation
error of a P1 finite element solved on it.  Phong tessellation (Boubekeur and
Alexa, "Phong Tessellation", SIGGRAPH Asia 2008) lifts a point ``q`` of the
triangle ``(a, b, c)``, barycentric coordinates ``(u, v, w)``, to

    q* = (1 - alpha) q + alpha (u pi_a(q) + v pi_b(q) + w pi_c(q)),

``pi_i(q)`` the projection of ``q`` onto the tangent plane of vertex ``i`` (its
area-weighted normal), with the shape factor ``alpha = 3/4``.  It keeps every
vertex, is continuous across edges and flat where the mesh is; on the spheres
of ``benchmarks/bench_downstream.py`` the moved vertices of a remesh come 2-5x
closer to the sphere (mean distance).  A triangle with a vertex normal more
than ``feature_deg`` from its own normal (a crease, a corner, a boundary fan)
stays flat: Phong would round off the feature.

Nothing here needs dolfinx.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PhongSurface", "vertex_normals"]

#: Boubekeur and Alexa's shape factor.
ALPHA = 0.75

#: A triangle with a vertex normal farther than this (degrees) from its own normal
#: stays flat.
FEATURE_DEG = 30.0


class PhongSurface:
    """The Phong surface of a triangle mesh, to lift points of its triangles onto.

    Args:
        points: ``(n, 3)`` vertices.
        triangles: ``(m, 3)`` triangles.
        alpha: Shape factor (0: the flat triangles).
        feature_deg: Triangles with a vertex normal farther than this from their
            own normal stay flat.
        normals: ``(n, 3)`` the unit vertex normals, when they are not those of
            ``triangles`` (a rank's part of a mesh: its ghosts' normals come from
            their owners, :func:`vertex_normals`).
    """

    def __init__(
        self,
        points: np.ndarray,
        triangles: np.ndarray,
        alpha: float = ALPHA,
        feature_deg: float = FEATURE_DEG,
        normals: np.ndarray | None = None,
    ) -> None:
        self.points, self.triangles = points, triangles
        corners = points[triangles]
        areas = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        self.normals = vertex_normals(points, triangles) if normals is None else normals
        own = _unit(areas)[:, None, :]
        cosines = (self.normals[triangles] * own).sum(axis=2)
        smooth = cosines.min(axis=1) >= np.cos(np.radians(feature_deg))
        self.alpha = np.where(smooth, alpha, 0.0)

    def lift(self, points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        """Points of the mesh's triangles lifted onto the Phong surface.

        Args:
            points: ``(k, 3)`` points, each on (or near: its projection counts)
                the triangle of the same row of ``triangles``.
            triangles: ``(k,)`` indices of the triangles.

        Returns:
            ``(k, 3)`` points of the Phong surface.
        """
        tri = self.triangles[triangles]
        a, b, c = (self.points[tri[:, i]] for i in range(3))
        bary = _barycentric(points, a, b, c)
        phong = np.zeros_like(points)
        for i in range(3):
            corner, normal = self.points[tri[:, i]], self.normals[tri[:, i]]
            height = np.einsum("ij,ij->i", points - corner, normal)
            phong += bary[:, i, None] * (points - height[:, None] * normal)
        alpha = self.alpha[triangles][:, None]
        return (1.0 - alpha) * points + alpha * phong


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit area-weighted vertex normals, the triangles summed in their order."""
    corners = points[triangles]
    areas = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = np.zeros_like(points)
    for i in range(3):
        np.add.at(normals, triangles[:, i], areas)
    return _unit(normals)


def _unit(vectors: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero)."""
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.divide(vectors, norm, out=np.zeros_like(vectors), where=norm > 0)


def _barycentric(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``(k, 3)`` barycentric coordinates of the projections of ``p`` onto the planes of
    the triangles ``(a, b, c)``, row by row."""
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (np.einsum("ij,ij->i", x, y) for x, y in ((v0, v0), (v0, v1), (v1, v1)))
    d20, d21 = np.einsum("ij,ij->i", v2, v0), np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.stack([1.0 - v - w, v, w], axis=1)
