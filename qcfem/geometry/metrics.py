"""Quality figures of a map, on numpy arrays in input order.

Folds, angles, areas, the distance of the image to the source surface and
statistics of |mu|: everything a report or a plot shows.
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np

from qcfem.geometry.projection import closest_points, largest_distance, vertex_triangles
from qcfem.reports import CONFORMAL_MU


def triangulate(cells: np.ndarray) -> np.ndarray:
    """Triangles of a triangle or quad mesh (quads split along 0-2), for
    projections and distances; ``(m, 3)`` cells are returned as they are."""
    if cells.shape[1] == 3:
        return cells
    return np.concatenate([cells[:, [0, 1, 2]], cells[:, [0, 2, 3]]])


def triangle_ids(cell_ids: np.ndarray, num_cells: int, quads: bool) -> np.ndarray:
    """Global indices of the :func:`triangulate` triangles of the cells ``cell_ids``
    (of ``num_cells`` cells in all): a quadrilateral's second triangle is its index
    plus ``num_cells``, listed after every first one, as :func:`triangulate` does."""
    return np.concatenate([cell_ids, cell_ids + num_cells]) if quads else cell_ids


_triangles = triangulate


def cell_normals(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Unnormalised normals ``(p1 - p0) x (p2 - p0)`` (quads: of the diagonals)."""
    return corner_normals(np.take(points, cells, axis=0))  # 2-3x faster than points[cells]


def corner_normals(p: np.ndarray) -> np.ndarray:
    """:func:`cell_normals` of cells given by their corner positions ``(m, k, 3)``."""
    if p.shape[1] == 3:
        return np.stack(_cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=-1)
    return np.stack(_cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1]), axis=-1)


#: A cell whose image, projected onto the source cell's normal, keeps less than this
#: share of the source cell's area counts as folded (:func:`folds`): collapsed, its
#: orientation decided by round-off.  (A 1.28M-cell remesh map left one cell with a
#: smallest angle of 1e-12 degrees, folded or not by the solver's round-off, and so
#: finished differently on 1 and on 2 processes.)
COLLAPSED_AREA = 1e-10


def folds(source: np.ndarray, image: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Indices of cells whose image orientation disagrees with the source normal.

    A cell folds when ``n_image . n_source <= c |n_source|^2``, ``c`` =
    :data:`COLLAPSED_AREA`: it is flipped over, or collapsed to (nearly) zero area,
    relative to its own source area (so in any units).
    """
    normals = cell_normals(source, cells)
    dots = np.einsum("ij,ij->i", cell_normals(image, cells), normals)
    return np.flatnonzero(dots <= COLLAPSED_AREA * np.einsum("ij,ij->i", normals, normals))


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

#: A cell with an angle below this (degrees) is a sliver in the remeshing figures.
SLIVER_ANGLE_DEG = 10.0


def angle_statistics(points: np.ndarray, cells: np.ndarray) -> dict[str, float]:
    """Smallest, largest, spread and share below 30 degrees of the interior angles,
    and the cells with an angle below 10 and below 30 degrees.

    Returns:
        ``min_angle_deg``, ``max_angle_deg``, ``angle_std_deg`` (degrees),
        ``share_below_30_deg`` (fraction of all the cells' angles), and
        ``cells_below_10_deg``, ``cells_below_30_deg`` (``int`` counts of the
        cells whose smallest angle is below :data:`SLIVER_ANGLE_DEG`,
        :data:`BAD_ANGLE_DEG`).
    """
    angles = np.degrees(interior_angles(points, cells))
    smallest = angles.min(axis=1)
    return {
        "min_angle_deg": float(smallest.min()),
        "max_angle_deg": float(angles.max()),
        "angle_std_deg": float(angles.std()),
        "share_below_30_deg": float(np.mean(angles < BAD_ANGLE_DEG)),
        "cells_below_10_deg": int(np.count_nonzero(smallest < SLIVER_ANGLE_DEG)),
        "cells_below_30_deg": int(np.count_nonzero(smallest < BAD_ANGLE_DEG)),
    }


def cell_angle_range(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The smallest and the largest interior angle of each cell, in degrees.

    Args:
        points: ``(n, 3)`` vertex positions.
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals listed cyclically.

    Returns:
        ``(min_angle, max_angle)``, two ``(m,)`` arrays (the cell fields
        ``min_angle`` and ``max_angle`` of :func:`qcfem.post.output.map_fields`).
    """
    angles = np.degrees(interior_angles(points, cells))
    return angles.min(axis=1), angles.max(axis=1)


def radius_ratio(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The radius ratio ``2 r / R`` of each triangle: 1 equilateral, 0 degenerate.

    ``r`` is the inradius and ``R`` the circumradius; with side lengths ``a, b,
    c`` and area ``A``, ``2 r / R = 16 A^2 / ((a + b + c) a b c)``, computed
    from the cross product of two sides (no cancellation for thin triangles).
    A triangle with a side of length zero gets 0.

    Args:
        points: ``(n, 3)`` vertex positions.
        cells: ``(m, 3)`` triangles.

    Returns:
        ``(m,)`` in ``[0, 1]``.
    """
    p = np.take(points, cells, axis=0)
    sides = np.linalg.norm(np.roll(p, -1, axis=1) - p, axis=2)  # (m, 3)
    cross2 = sum(c * c for c in _cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))  # (2 A)^2
    denominator = sides.sum(axis=1) * sides.prod(axis=1)
    ok = denominator > 0
    return np.where(ok, 4.0 * cross2 / np.where(ok, denominator, 1.0), 0.0)


def quad_shape(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The shape quality of each quadrilateral: 1 for a square, <= 0 when not convex.

    The smallest over the four corners of ``2 (e1 x e2) . n / (|e1|^2 +
    |e2|^2)``, where ``e1``, ``e2`` are the corner's two edges (to the next and
    from the previous corner) and ``n`` the cell's unit normal
    (:func:`cell_normals`): 2 over the Frobenius condition number of the
    corner's Jacobian ``[e1, e2]`` (Knupp's *shape* metric; VTK's quad
    ``Shape`` is the same, with 0 where this is negative).  It is ``1`` at a
    corner of a square, ``sin(angle)`` at a corner of a rhombus, ``2 h / (1 +
    h^2)`` at a corner of a ``1 x h`` rectangle, and negative at a reflex
    corner; so it sees both the corner angles and the aspect ratio, as the
    radius ratio does for triangles.

    Args:
        points: ``(n, 3)`` vertex positions.
        cells: ``(m, 4)`` quadrilaterals listed cyclically.

    Returns:
        ``(m,)`` at most 1 (0 for a cell with a collapsed edge or zero normal).
    """
    p = np.take(points, cells, axis=0)
    normal = corner_normals(p)
    length = np.linalg.norm(normal, axis=1)
    unit = normal / np.where(length > 0, length, 1.0)[:, None]
    e1 = np.roll(p, -1, axis=1) - p
    e2 = np.roll(p, 1, axis=1) - p
    det = np.einsum("ijk,ik->ij", np.stack(_cross(e1, e2), axis=-1), unit)
    norms = np.einsum("ijk,ijk->ij", e1, e1) + np.einsum("ijk,ijk->ij", e2, e2)
    ok = norms > 0
    corner = np.where(ok, 2.0 * det / np.where(ok, norms, 1.0), 0.0)
    return np.where(length > 0, corner.min(axis=1), 0.0)


def shape_quality(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The shape quality of each cell, 1 for the ideal shape and 0 for a degenerate cell.

    Triangles: :func:`radius_ratio` (1 equilateral); quadrilaterals:
    :func:`quad_shape` (1 square).  The cell field ``quality`` of
    :func:`qcfem.post.output.map_fields`.
    """
    return radius_ratio(points, cells) if cells.shape[1] == 3 else quad_shape(points, cells)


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
) -> np.ndarray:
    """Distance from each point to a triangulated surface (:mod:`qcfem.geometry.projection`).

    ``near``: ``(len(points),)`` a vertex of the surface near each point (e.g.
    the same vertex of a remeshed image: each projection starts from a
    triangle of it); the distances are the same, found faster.  ``within``
    (with ``near``): distances of at most ``within`` may be upper bounds
    (:func:`qcfem.geometry.projection.closest_points`); which points are farther is
    exact, and so are their distances.
    """
    triangles, start = _starts(surf_points, surf_cells, near)
    found = closest_points(points, surf_points, triangles, k=k, start=start, within=within)
    return found[1]


def largest_distance_to_surface(
    points: np.ndarray,
    surf_points: np.ndarray,
    surf_cells: np.ndarray,
    k: int = 24,
    *,
    near: np.ndarray | None = None,
) -> float:
    """``distance_to_surface(...).max()`` (0 for no points), with fewer searches
    (:func:`qcfem.geometry.projection.largest_distance`)."""
    triangles, start = _starts(surf_points, surf_cells, near)
    return largest_distance(points, surf_points, triangles, k=k, start=start)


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
    normal_turn_max_deg: float


def normal_turns(source: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Per cell of corner positions ``(m, k, 3)``, the angle (degrees) between the source
    cell's normal and its image's: how far the map turns the tangent plane (a folded
    cell: more than 90)."""
    a, b = corner_normals(source), corner_normals(image)
    cos = np.einsum("ij,ij->i", a, b)
    sin = np.linalg.norm(np.cross(a, b), axis=1)
    return np.degrees(np.arctan2(sin, cos))


def largest_turn(turns: np.ndarray) -> float:
    """The largest of :func:`normal_turns` below 90 degrees (0 for none): a folded cell's
    turn is counted as a fold."""
    return float(turns[turns < 90.0].max(initial=0.0))


#: A cell's ``|mu|`` up to this many times :func:`round_off_mu` is round-off: the
#: stop rule's "exact" and the summary's "conformal" allow for it.
ROUND_OFF = 10.0


def round_off_mu(corners: np.ndarray, magnitude: float) -> np.ndarray:
    """Per cell of corner positions ``(m, k, 3)``, the ``|mu|`` round-off in its
    positions alone can give: ``eps * X / h``.

    ``eps`` is the machine epsilon, ``X`` (``magnitude``) the largest coordinate
    magnitude of the data (it grows with the distance from the origin: 1e7 from
    it, positions hold a shape to 1e-9 of its size only), and ``h`` the cell's
    height (twice the area of its first corner triangle over that triangle's
    longest edge); ``inf`` for a cell of no area.
    """
    area2 = np.linalg.norm(corner_normals(corners[:, :3]), axis=1)
    e1, e2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    edges = np.stack([e1, e2, corners[:, 2] - corners[:, 1]])
    longest = np.linalg.norm(edges, axis=2).max(axis=0)
    eps = np.finfo(np.float64).eps * magnitude
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(area2 > 0, eps * longest / area2, np.inf)


def within_round_off(mu_abs: np.ndarray, corners: np.ndarray, magnitude: float) -> bool:
    """Whether every cell's ``|mu|`` is at most :data:`CONFORMAL_MU` or
    :data:`ROUND_OFF` times its :func:`round_off_mu`: a conformal map, to the
    precision of its data."""
    bound = np.maximum(CONFORMAL_MU, ROUND_OFF * round_off_mu(corners, magnitude))
    return bool(np.all(mu_abs <= bound))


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
    """Folds, angles, area ratio, deviation and the largest turn of a cell's tangent
    plane (:func:`normal_turns`) of ``image`` from ``source``.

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
        "normal_turn_max_deg": largest_turn(
            normal_turns(np.take(source, cells, axis=0), np.take(image, cells, axis=0))
        ),
    }
