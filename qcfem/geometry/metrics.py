"""Quality figures of a map, on numpy arrays in input order.

Folds, angles, areas, the distance of the image to the source surface and
statistics of |mu|: everything a report or a plot shows.
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np
from mpi4py import MPI

from qcfem.geometry.projection import closest_points, largest_distance, vertex_triangles


def triangulate(cells: np.ndarray) -> np.ndarray:
    """Triangles of a triangle or quad mesh (quads split along 0-2), for
    projections and distances; ``(m, 3)`` cells are returned as they are."""
    if cells.shape[1] == 3:
        return cells
    return np.concatenate([cells[:, [0, 1, 2]], cells[:, [0, 2, 3]]])


_triangles = triangulate


def cell_normals(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Unnormalised normals ``(p1 - p0) x (p2 - p0)`` (quads: of the diagonals)."""
    return corner_normals(np.take(points, cells, axis=0))  # 2-3x faster than points[cells]


def corner_normals(p: np.ndarray) -> np.ndarray:
    """:func:`cell_normals` of cells given by their corner positions ``(m, k, 3)``."""
    if p.shape[1] == 3:
        return np.stack(_cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=-1)
    return np.stack(_cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1]), axis=-1)


def folds(source: np.ndarray, image: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Indices of cells whose image orientation disagrees with the source normal.

    A cell folds when ``n_image . n_source <= 0``: it is flipped over, or
    collapsed to zero area.
    """
    dots = np.einsum("ij,ij->i", cell_normals(image, cells), cell_normals(source, cells))
    return np.flatnonzero(dots <= 0.0)


def interior_angles(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Interior angles ``(m, k)`` in radians."""
    return corner_angles(np.take(points, cells, axis=0))


def corner_angles(p: np.ndarray) -> np.ndarray:
    """:func:`interior_angles` of cells given by their corner positions ``(m, k, 3)``."""
    a = np.roll(p, -1, axis=1) - p
    b = np.roll(p, 1, axis=1) - p
    cross = np.sqrt(sum(c * c for c in _cross(a, b)))
    return np.arctan2(cross, np.einsum("ijk,ijk->ij", a, b))


def _cross(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The components of ``np.cross(a, b)`` (the same arithmetic, 3x faster on the
    small last axis of corner arrays)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


#: Angles below this (degrees) count as bad in the remeshing figures.
BAD_ANGLE_DEG = 30.0


def angle_statistics(points: np.ndarray, cells: np.ndarray) -> dict[str, float]:
    """Smallest, largest, spread and share below 30 degrees of the interior angles."""
    angles = np.degrees(interior_angles(points, cells))
    return {
        "min_angle_deg": float(angles.min()),
        "max_angle_deg": float(angles.max()),
        "angle_std_deg": float(angles.std()),
        "share_below_30_deg": float(np.mean(angles < BAD_ANGLE_DEG)),
    }


def surface_area(points: np.ndarray, cells: np.ndarray) -> float:
    """Total area (quads as two triangles)."""
    tri = _triangles(cells)
    return 0.5 * float(np.linalg.norm(cell_normals(points, tri), axis=1).sum())


def distance_to_surface(
    points: np.ndarray,
    surf_points: np.ndarray,
    surf_cells: np.ndarray,
    k: int = 24,
    *,
    near: np.ndarray | None = None,
    within: float | None = None,
    comm: MPI.Comm | None = None,
) -> np.ndarray:
    """Distance from each point to a triangulated surface (:mod:`qcfem.geometry.projection`).

    ``near``: ``(len(points),)`` a vertex of the surface near each point (e.g.
    the same vertex of a remeshed image: each projection starts from a
    triangle of it); the distances are the same, found faster.  ``within``
    (with ``near``): distances of at most ``within`` may be upper bounds
    (:func:`qcfem.geometry.projection.closest_points`); which points are farther is
    exact, and so are their distances.  ``comm``: ranks that share the work
    (:func:`qcfem.geometry.projection.closest_points`).
    """
    triangles, start = _starts(surf_points, surf_cells, near)
    found = closest_points(
        points, surf_points, triangles, k=k, start=start, within=within, comm=comm
    )
    return found[1]


def largest_distance_to_surface(
    points: np.ndarray,
    surf_points: np.ndarray,
    surf_cells: np.ndarray,
    k: int = 24,
    *,
    near: np.ndarray | None = None,
    comm: MPI.Comm | None = None,
) -> float:
    """``distance_to_surface(...).max()`` (0 for no points), with fewer searches
    (:func:`qcfem.geometry.projection.largest_distance`; ``comm`` shares them)."""
    triangles, start = _starts(surf_points, surf_cells, near)
    return largest_distance(points, surf_points, triangles, k=k, start=start, comm=comm)


def _starts(
    surf_points: np.ndarray, surf_cells: np.ndarray, near: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """The surface's triangles and, for ``near`` vertices, a triangle of each."""
    triangles = _triangles(surf_cells)
    if near is None:
        return triangles, None
    return triangles, vertex_triangles(triangles, surf_points.shape[0])[near]


def extent(points: np.ndarray) -> float:
    """The size of a point set: twice the largest distance of a point from the centroid.

    Like the bounding-box diagonal it lies between the diameter ``D`` and
    ``2 D``; unlike it, it does not change when the points are rotated.
    """
    if points.shape[0] == 0:
        return 0.0
    return 2.0 * float(np.linalg.norm(points - points.mean(axis=0), axis=1).max())


class MuStatistics(TypedDict):
    """``|mu|`` of a field (:func:`mu_statistics`)."""

    mu_abs_mean: float
    mu_abs_max: float
    mu_abs_min: float
    mu_abs_std: float


class MapQuality(TypedDict):
    """The figures of :func:`map_quality`."""

    folds: int
    fold_cells: list[int]
    min_angle_deg: float
    max_angle_deg: float
    area_ratio: float
    max_deviation: float


def mu_statistics(mu: np.ndarray) -> MuStatistics:
    """``mu_abs_mean``, ``mu_abs_max``, ``mu_abs_std`` and ``mu_abs_min`` of a field."""
    a = np.abs(mu)
    return {
        "mu_abs_mean": float(a.mean()),
        "mu_abs_max": float(a.max()),
        "mu_abs_min": float(a.min()),
        "mu_abs_std": float(a.std()),
    }


def map_quality(
    source: np.ndarray,
    image: np.ndarray,
    cells: np.ndarray,
    used: np.ndarray | None = None,
) -> MapQuality:
    """Folds, angles, area ratio and deviation of ``image`` from ``source``.

    Args:
        source: ``(n, 3)`` input positions.
        image: ``(n, 3)`` mapped positions (same vertices).
        cells: ``(m, k)`` consistently oriented cells.
        used: ``(n,)`` bool, vertices referenced by cells (default: all).
    """
    used = np.ones(source.shape[0], dtype=bool) if used is None else used
    fold_cells = folds(source, image, cells)
    angles = np.degrees(interior_angles(image, cells))
    size = extent(source[used])
    dev = largest_distance_to_surface(image[used], source, cells, near=np.flatnonzero(used))
    return {
        "folds": int(fold_cells.size),
        "fold_cells": fold_cells[:100].tolist(),
        "min_angle_deg": float(angles.min()),
        "max_angle_deg": float(angles.max()),
        "area_ratio": surface_area(image, cells) / surface_area(source, cells),
        "max_deviation": dev / size if size > 0 else 0.0,
    }
