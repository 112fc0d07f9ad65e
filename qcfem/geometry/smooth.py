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
closer to the sphere (mean distance).  A vertex whose normal is more than
``feature_deg`` from one of its triangles' normals (on a crease, a corner, a
boundary fan) does not pull: with ``alpha_i`` per vertex,

    q* = q + sum_i b_i alpha_i (pi_i(q) - q),

0 at such a vertex, so an edge between two of them stays straight and Phong
does not round off the feature.  (With every ``alpha_i = alpha`` this is the
formula above.)  On an edge only its two vertices pull, so the surface is
continuous: a point on an edge lifts alike through either triangle, whichever
the closest-point search found (with a flat triangle instead, the lift of a
point on its edge depended on that choice, and a remesh under MPI differed from
one process by up to 0.9% of the size on a jittered quad torus).

Nothing here needs dolfinx.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PhongSurface", "feature_vertices", "vertex_normals"]

#: Boubekeur and Alexa's shape factor.
ALPHA = 0.75

#: A vertex whose normal is farther than this (degrees) from one of its triangles'
#: normals does not pull (:func:`feature_vertices`).
FEATURE_DEG = 30.0


class PhongSurface:
    """The Phong surface of a triangle mesh, to lift points of its triangles onto.

    Args:
        points: ``(n, 3)`` vertices.
        triangles: ``(m, 3)`` triangles.
        alpha: Shape factor (0: the flat triangles).
        feature_deg: A vertex whose normal is farther than this from one of its
            triangles' normals does not pull (:func:`feature_vertices`).
        normals: ``(n, 3)`` the unit vertex normals, when they are not those of
            ``triangles`` (a rank's part of a mesh: its ghosts' normals come from
            their owners, :func:`vertex_normals`).
        features: ``(n,)`` bool, the vertices that do not pull, when they are not
            those of ``triangles`` (a rank's part: its ghosts' from their owners).

    Attributes:
        alpha: ``(n,)`` the shape factor of each vertex (0 at a feature).
    """

    def __init__(
        self,
        points: np.ndarray,
        triangles: np.ndarray,
        alpha: float = ALPHA,
        feature_deg: float = FEATURE_DEG,
        normals: np.ndarray | None = None,
        features: np.ndarray | None = None,
    ) -> None:
        self.points, self.triangles = points, triangles
        self.normals = vertex_normals(points, triangles) if normals is None else normals
        if features is None:
            features = feature_vertices(points, triangles, self.normals, feature_deg)
        self.alpha = np.where(features, 0.0, alpha)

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
        out = points.copy()
        for i in range(3):
            corner, normal = self.points[tri[:, i]], self.normals[tri[:, i]]
            height = np.einsum("ij,ij->i", points - corner, normal)
            pull = bary[:, i] * self.alpha[tri[:, i]] * height
            out -= pull[:, None] * normal  # b_i alpha_i (pi_i(q) - q)
        return out


def feature_vertices(
    points: np.ndarray,
    triangles: np.ndarray,
    normals: np.ndarray,
    feature_deg: float = FEATURE_DEG,
) -> np.ndarray:
    """``(n,)`` bool: the vertices whose (unit) normal is farther than ``feature_deg``
    from the normal of one of their ``triangles`` (exact for a vertex whose star is
    complete: under MPI, an owned one)."""
    corners = points[triangles]
    own = _unit(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]))
    cosines = np.einsum("tij,tj->ti", normals[triangles], own)
    lowest = np.full(points.shape[0], np.inf)
    for i in range(3):
        np.minimum.at(lowest, triangles[:, i], cosines[:, i])
    return lowest < np.cos(np.radians(feature_deg))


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
