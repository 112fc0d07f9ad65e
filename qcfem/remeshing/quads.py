"""Finishing passes of a remeshed quadrilateral surface: smoothing and angle polishing.

A remesh (:func:`qcfem.remesh`, paper Section 6.2) spreads the distortion of
its map evenly; the finishing passes of :mod:`qcfem.remeshing.polish` then
take care of the few worst cells, but only of triangles.  This module does the
same for quadrilateral meshes (cells ``(m, 4)``, corners in cyclic order
``a, b, c, d``), with the smallest *corner angle* of the quads, and the share
of corner angles below :data:`qcfem.geometry.metrics.BAD_ANGLE_DEG`, as the
figures.  Every vertex stays on the input surface: projections go to the
input's quads split along 0-2 (:func:`qcfem.geometry.metrics.triangulate`).

* :func:`best_quad_smoothing`: tangential Laplacian sweeps
  (:func:`qcfem.remeshing.polish.tangential_smoothing`: half-way to the mean
  of the edge neighbours, within the tangent plane, then onto the input) with
  the best admissible sweep count, as
  :func:`qcfem.remeshing.polish.best_smoothing` for triangles.
* :func:`polish_quad_angles`: accept-if-better moves of single vertices, as
  :func:`qcfem.remeshing.polish.polish_angles`.  A vertex tries positions
  towards two targets (:data:`qcfem.remeshing.polish.STEPS` of the way): the
  mean of its edge neighbours, and the mean over its quads of the position
  that would make each a parallelogram (``next + previous - opposite``; it
  helps at irregular vertices: ``double-torus-quads`` 46.5 -> 56.5 degrees,
  against 52.3 with the first target alone).  Each proposal is projected onto
  the input, and the best is taken only if it raises the smallest corner
  angle of its star by more than :data:`qcfem.remeshing.polish.MIN_GAIN`,
  adds no corner angle below 30 degrees to it, makes none of its quads
  *unsound* and, given a deviation limit, keeps the input positions of its
  star near its quads (:class:`qcfem.remeshing.polish._StarFidelity`).  A
  quad is sound when the normal of each corner, ``(next - corner) x
  (previous - corner)``, and that of its diagonals agree with the input
  quad's normal: it is convex and not reversed.  The vertices moving in one
  round share no quad: not only the ends of an edge but also the two ends of
  a diagonal exclude each other.
* :func:`finish_quads`: smoothing then polishing, kept only if neither figure
  gets worse and nothing folds.

Under MPI each rank passes its part of the arrays (``halo``,
:mod:`qcfem.remeshing.halo`) and moves its own vertices.  Nothing here needs dolfinx.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree

from qcfem.geometry.metrics import (
    BAD_ANGLE_DEG,
    cell_normals,
    corner_angles,
    corner_normals,
    triangulate,
)
from qcfem.geometry.projection import centroid_tree, closest_point_on_triangles
from qcfem.remeshing.halo import Halo, angle_statistics, closest_on_input, fold_count, update
from qcfem.remeshing.polish import (
    STEPS,
    SWEEPS,
    Slides,
    _Polish,
    _StarFidelity,
    _Stars,
    _unique_edges,
    _VertexOperators,
    best_smoothing,
    rounds,
)

__all__ = ["best_quad_smoothing", "finish_quads", "polish_quad_angles"]


class _CellStars(_Stars):
    """:class:`qcfem.remeshing.polish._Stars` of a mesh of ``k``-corner cells."""

    def __init__(self, cells: np.ndarray, n: int) -> None:
        corners = cells.ravel()
        order = np.argsort(corners, kind="stable")
        self.cells = order // cells.shape[1]  # cell of each corner, grouped by vertex
        self.degree = np.bincount(corners, minlength=n)
        self.start = np.concatenate([[0], np.cumsum(self.degree)[:-1]])


def _unsound(corners: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Per cell of corner positions ``(m, k, 3)``: whether a corner's normal
    ``(next - corner) x (previous - corner)`` or the cell's own normal
    (:func:`qcfem.geometry.metrics.corner_normals`) is not along ``normals``
    ``(m, 3)`` (the input's): a quad that is non-convex, reversed or folded."""
    m, k = corners.shape[:2]
    turns = np.stack([corners, np.roll(corners, -1, axis=1), np.roll(corners, 1, axis=1)], 2)
    at_corner = corner_normals(turns.reshape(m * k, 3, 3)).reshape(m, k, 3)
    bent = (np.einsum("ijk,ik->ij", at_corner, normals) <= 0.0).any(axis=1)
    return bent | ((corner_normals(corners) * normals).sum(axis=1) <= 0.0)


def _corner_figures(
    corners: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cell of corner positions ``(m, k, 3)``: smallest corner angle (degrees),
    corner angles below 30 degrees and whether it is :func:`_unsound`."""
    angles = np.degrees(corner_angles(corners))
    low, bad = angles.min(axis=1), (angles < BAD_ANGLE_DEG).sum(axis=1)
    return low, bad, _unsound(corners, normals)


def _cell_figures(
    points: np.ndarray, cells: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_corner_figures` of ``cells`` at ``points``."""
    return _corner_figures(np.take(points, cells, axis=0), normals)


def _parallelogram_mean(cells: np.ndarray, n: int) -> scipy.sparse.csr_matrix:
    """``(n, n)`` the mean, over each vertex's quads, of the position that would make
    the quad a parallelogram: ``next + previous - opposite`` (a vertex of no cell:
    a zero row, never used)."""
    corners = cells.ravel()
    nxt, prv, opp = (np.roll(cells, shift, axis=1).ravel() for shift in (-1, 1, 2))
    degree = np.bincount(corners, minlength=n).astype(np.float64)
    weight = 1.0 / degree[corners]
    return scipy.sparse.csr_matrix(
        (
            np.concatenate([weight, weight, -weight]),
            (np.tile(corners, 3), np.concatenate([nxt, prv, opp])),
        ),
        shape=(n, n),
    )


def _key(image: np.ndarray, cells: np.ndarray, halo: Halo | None = None) -> tuple[float, float]:
    """Smallest corner angle (degrees) and share of corner angles below 30 degrees."""
    figures = angle_statistics(halo, image, cells)
    return figures["min_angle_deg"], figures["share_below_30_deg"]


def _new_unsound(
    source: np.ndarray,
    before: np.ndarray,
    after: np.ndarray,
    cells: np.ndarray,
    halo: Halo | None = None,
) -> int:
    """The number of cells :func:`_unsound` at ``after`` that are sound at ``before``
    (of every rank's own cells, with a halo)."""
    if halo is not None:
        cells = cells[halo.owned_cells]
    normals = cell_normals(source, cells)
    was = _unsound(np.take(before, cells, axis=0), normals)
    count = int((_unsound(np.take(after, cells, axis=0), normals) & ~was).sum())
    return count if halo is None else halo.sum(count)


def best_quad_smoothing(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    limit: float | np.ndarray,
    *,
    tree: cKDTree | None = None,
    sweeps: tuple[int, ...] = SWEEPS,
    halo: Halo | None = None,
    slides: Slides | None = None,
) -> tuple[np.ndarray, int]:
    """:func:`qcfem.remeshing.polish.tangential_smoothing` of a quad mesh from ``image``
    with the best admissible sweep count (``slides``: as its).

    Admissible: no folded quad (:func:`qcfem.geometry.metrics.folds`) and no
    quad unsound (non-convex or reversed) that is sound in ``image``, every
    input vertex within ``limit`` (a distance) of the result, and no larger
    share of corner angles below 30 degrees than ``image``'s.  Best: the
    largest smallest corner angle, then the smallest share.  Zero sweeps
    (``image`` itself) compete too.

    Returns:
        The positions and the sweep count taken.
    """
    return best_smoothing(
        image,
        source,
        cells,
        movable,
        limit,
        tree=tree,
        sweeps=sweeps,
        halo=halo,
        sound=lambda x: not _new_unsound(source, image, x, cells, halo),
        slides=slides,
    )


class _QuadFidelity(_StarFidelity):
    """:class:`qcfem.remeshing.polish._StarFidelity` of quads: the distance to a quad
    is that to the nearer of its triangles (split along 0-2)."""

    @staticmethod
    def _to_cells(p: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """Distance of each point to the quad ``cells`` (corner positions) of its row:
        to the nearer of its triangles."""
        a, b, c, d = (cells[:, i] for i in range(4))
        return np.minimum(
            np.linalg.norm(p - closest_point_on_triangles(p, a, b, c), axis=1),
            np.linalg.norm(p - closest_point_on_triangles(p, a, c, d), axis=1),
        )


class _QuadPolish(_Polish):
    """The state of :func:`polish_quad_angles`; :meth:`movers` and :meth:`move` are
    :class:`qcfem.remeshing.polish._Polish`'s, on the sides and diagonals of the
    quads, so that no two movers share a quad, with the quads' figures."""

    figures = staticmethod(_cell_figures)
    corner_figures = staticmethod(_corner_figures)
    fidelity = _QuadFidelity

    def __init__(
        self,
        image: np.ndarray,
        source: np.ndarray,
        cells: np.ndarray,
        movable: np.ndarray,
        tree: cKDTree,
        halo: Halo | None,
        limit: float | np.ndarray | None = None,
    ) -> None:
        if cells.ndim != 2 or cells.shape[1] != 4:
            raise ValueError(f"polish_quad_angles needs (m, 4) quads, got {cells.shape}")
        n = source.shape[0]
        self.source, self.cells, self.tree, self.halo = source, cells, tree, halo
        self._set_limit(image, limit)
        self.triangles = triangulate(cells)
        self.out = image.copy()
        self.normals = cell_normals(source, cells)
        self.stars = _CellStars(cells, n)
        pairs = _unique_edges(np.concatenate([cells, cells[:, [0, 2, 1, 3]]]))  # and diagonals
        self.edge_u, self.edge_v = pairs
        self.targets = (_VertexOperators(cells, n).mean, _parallelogram_mean(cells, n))
        self._start(movable & (self.stars.degree > 0))
        self.cell_low, self.cell_bad, self.cell_flip = _cell_figures(self.out, cells, self.normals)
        self.low = update(halo, self.stars.minimum(self.cell_low))

    def _proposals(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each :data:`qcfem.remeshing.polish.STEPS` step of ``idx`` towards each of its
        targets (the mean of its edge neighbours, then :func:`_parallelogram_mean`),
        projected onto the input: ``(proposals, len(idx), 3)`` positions and
        ``(proposals, len(idx))`` input triangles."""
        here = self.out[idx]
        steps = np.asarray(STEPS)[:, None, None]
        tries = np.concatenate([here + steps * (t[idx] @ self.out - here) for t in self.targets])
        count = tries.shape[0]
        projected, _, landed = closest_on_input(
            self.halo,
            tries.reshape(-1, 3),
            self.source,
            self.triangles,
            self.tree,
            start=np.tile(self.feet[idx], count),
        )
        return projected.reshape(count, idx.size, 3), landed.reshape(count, idx.size)

    def _sound(self, new_flip: np.ndarray, star: np.ndarray, seg: np.ndarray) -> np.ndarray:
        """Per star, whether a move makes none of its sound quads unsound."""
        sound = ~self.cell_flip[star].astype(bool)
        return np.add.reduceat((new_flip & sound).astype(np.int64), seg) == 0


def polish_quad_angles(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    *,
    tree: cKDTree | None = None,
    max_rounds: int = 100,
    limit: float | np.ndarray | None = None,
    halo: Halo | None = None,
) -> tuple[np.ndarray, int]:
    """Raise the smallest corner angles of a quad mesh by local, accept-if-better moves.

    Args:
        image: ``(n, 3)`` positions on the input surface (a remeshing result).
        source: ``(n, 3)`` input positions: the surface moves are projected onto.
        cells: ``(m, 4)`` quads, corners in cyclic order.
        movable: ``(n,)`` bool, the vertices that may move (interior ones).
        tree: The input's :func:`qcfem.geometry.projection.centroid_tree` of
            ``triangulate(cells)``.
        max_rounds: Limit on the rounds of independent moves.
        limit: The deviation limit (a distance): a move is taken only if it
            keeps the input position of every vertex of the star within
            ``limit`` of the star's quads around it, or no farther than before
            (:class:`qcfem.remeshing.polish._StarFidelity`); ``None``: no check.
        halo: The arrays are this rank's part (:mod:`qcfem.remeshing.halo`;
            collective): each rank tries the moves of its own vertices.

    Returns:
        The polished positions and the number of vertices moved.  No quad
        becomes folded, non-convex or reversed that was not before, and no
        vertex's star gets a smaller smallest corner angle or more corner
        angles below 30 degrees.
    """
    tree = centroid_tree(source, triangulate(cells)) if tree is None else tree
    return rounds(_QuadPolish(image, source, cells, movable, tree, halo, limit), max_rounds)


def finish_quads(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    limit: float | np.ndarray,
    *,
    tree: cKDTree | None = None,
    smooth: bool = True,
    halo: Halo | None = None,
) -> tuple[np.ndarray, int, int]:
    """The finishing passes of a quad mesh: :func:`best_quad_smoothing` (if
    ``smooth``) then :func:`polish_quad_angles`, kept only if never worse.

    Args:
        image: ``(n, 3)`` positions on the input surface (a repaired remeshing result).
        source: ``(n, 3)`` input positions.
        cells: ``(m, 4)`` quads.
        movable: ``(n,)`` bool, the vertices that may move.
        limit: The deviation limit (a distance): of every input vertex from
            the smoothed surface, and of the polishing moves (``limit`` of
            :func:`polish_quad_angles`, which bounds each vertex's distance to
            its star's quads only: a caller that needs the bound exactly runs
            :func:`qcfem.remeshing.passes.restore_fidelity` afterwards).
        tree: The input's :func:`qcfem.geometry.projection.centroid_tree` of
            ``triangulate(cells)``.
        smooth: Whether to smooth before polishing.
        halo: The arrays are this rank's part (:mod:`qcfem.remeshing.halo`; collective).

    Returns:
        The positions, the sweep count and the number of vertices polished:
        ``(image, 0, 0)`` unless the result folds nothing, makes no quad
        unsound that was sound, and has neither a smaller smallest corner
        angle nor a larger share of corner angles below 30 degrees than ``image``.
    """
    tree = centroid_tree(source, triangulate(cells)) if tree is None else tree
    low0, share0 = _key(image, cells, halo)
    out, sweeps = image, 0
    if smooth:
        out, sweeps = best_quad_smoothing(
            image, source, cells, movable, limit, tree=tree, halo=halo
        )
    out, polished = polish_quad_angles(
        out, source, cells, movable, tree=tree, limit=limit, halo=halo
    )
    low, share = _key(out, cells, halo)
    if low < low0 or share > share0:
        return image, 0, 0
    if fold_count(halo, source, out, cells) or _new_unsound(source, image, out, cells, halo):
        return image, 0, 0
    return out, sweeps, polished
