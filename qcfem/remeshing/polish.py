"""Finishing passes of a remeshed surface: tangential smoothing and local polishing.

The QC Iteration spreads the distortion of a remeshing map evenly over the
surface (Section 6.2).  It minimises a mean, so the few worst cells of the
result, which decide its smallest angle, are not what it looks at.  Two
finishing passes, both keeping every vertex on the input surface, take
care of them (:func:`qcfem.remeshing.driver.remesh` runs them after the map):

* :func:`tangential_smoothing`: the smoother users would otherwise run.
  Each interior vertex moves half-way to the centroid of its neighbours
  within its tangent plane, then onto the input.  :func:`best_smoothing`
  runs it from the map's result for 0, 1, 2, 4, ... sweeps (until three counts
  in a row do not better the best) and keeps the sweep count with the
  largest smallest angle among those that fold nothing, keep the input
  within the deviation limit and do not raise the share of angles below 30
  degrees above the map's.
* :func:`polish_angles`: "smart" (accept-if-better) moves of single
  vertices.  A vertex whose star holds a worse angle than the stars of its
  neighbours tries a few positions towards the centroid of its neighbours,
  each projected onto the input, and takes the best only if it raises the
  smallest angle of its star, adds no angle below 30 degrees to it and
  folds none of its cells.  The vertices that move in one round share no
  cell, so each move is judged on its own star; a vertex that found no
  better position waits until a neighbour moves.  A move must also keep the
  input positions of its star within the deviation limit (:class:`_StarFidelity`),
  only vertices at or next to the worst stars try, and, while angles below
  30 degrees are left, the rounds stop when five in a row changed neither
  figure (with none left, when twenty in a row did not raise the smallest
  angle).

Nothing here needs dolfinx.  Under MPI each rank passes its part of the arrays
(``halo``, :mod:`qcfem.remeshing.halo`) and moves its own vertices: a round's
movers are chosen by the same local rule (the lower input index wins a tie),
their ghosts follow, and each owned row is that of one process.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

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
from qcfem.remeshing.halo import (
    Halo,
    angle_statistics,
    anywhere,
    closest_on_input,
    count_owned,
    distances_to_image,
    fold_count,
    update,
)

if TYPE_CHECKING:  # pragma: no cover
    from qcfem.remeshing.sliding import BoundaryCurves, PartCurves

__all__ = [
    "Slides",
    "best_smoothing",
    "polish_angles",
    "tangential_smoothing",
    "vertex_normals",
]

#: Steps towards the neighbours' centroid that :func:`polish_angles` tries.
STEPS = (1.0, 0.5, 0.25)

#: A move must raise the smallest angle of its star by this much (degrees).
MIN_GAIN = 0.01

#: Vertices whose star's smallest angle is below ``max(30, smallest + MARGIN)`` degrees
#: try to move (:func:`polish_angles`); the others cannot change either figure.
MARGIN = 10.0

#: :func:`polish_angles` stops when 5 rounds raised the smallest angle by less than
#: :data:`MIN_GAIN` and removed at most this share of the angles below 30 degrees.
SETTLED = 0.005

#: A polishing move may leave an input position this share of the deviation limit
#: farther than allowed (:class:`_StarFidelity`): more than round-off, so that the
#: same moves are taken in serial and under MPI.
FIDELITY_SLACK = 1e-6

#: With no angle below 30 degrees left, :func:`polish_angles` stops when this many
#: rounds raised the smallest angle by less than :data:`MIN_GAIN`: it moves by jumps
#: then, after up to 10 rounds without (a quadrilateral grid around a cylinder cut
#: from a box: 30.5 -> 33.1 degrees in 5 rounds, 33.4 after 20, nothing from round 25
#: to the limit of 100, which took 4 of its 8 s).
JUMPS = 20

#: Passes of :meth:`_Polish.movers` that fill each round's set of moving vertices.
FILL = 4

#: Smallest angles (degrees) closer than this are a tie in choosing which vertices
#: move (the lower index wins), so that round-off (e.g. of a map solved on another
#: number of processes) does not change the choice on a regular grid.
TIE = 1e-6

#: Sweep counts :func:`best_smoothing` compares (each continues the previous).
SWEEPS = (1, 2, 4, 8, 16, 32, 64, 128)

#: :func:`best_smoothing` stops after this many sweep counts in a row that did not
#: better the best while no count has been taken (each doubles the sweeps: 8x as many
#: did not help; on the ``gpp-eight`` meshes the smallest angle falls for 1 and 2
#: sweeps and rises above the map's at 4) ...
PATIENCE = 3

#: ... and after this many once a count has been taken (4x its sweeps did not help).
#: On the 18 shared meshes no count was taken later than two doublings after the last
#: one taken; the doubling that :data:`PATIENCE` would add cost 7/8 of the sweeps
#: (``gpp-torus``: 16 taken, 128 run before; 25 Dec 2026).
PATIENCE_TAKEN = 2


def _edges(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both directions of every cell edge (an edge of two cells appears twice)."""
    a = cells.ravel()
    b = np.roll(cells, -1, axis=1).ravel()
    return np.concatenate([a, b]), np.concatenate([b, a])


class _VertexOperators:
    """A mesh's sparse neighbour mean and vertex-cell incidence, built once.

    Args:
        cells: ``(m, k)`` cells.
        n: Number of vertices.
        rows: The vertices whose rows the operators keep (default all): their
            methods then give those vertices' values only.
    """

    def __init__(self, cells: np.ndarray, n: int, rows: np.ndarray | None = None) -> None:
        edges, cols = _edges(cells)
        count = np.bincount(edges, minlength=n)
        self.cells = cells
        self.rows = rows
        self.mean = scipy.sparse.csr_matrix((1.0 / count[edges], (edges, cols)), shape=(n, n))
        self.lonely = count == 0  # vertices of no cell
        m = cells.shape[0]
        corners = (cells.ravel(), np.repeat(np.arange(m), cells.shape[1]))
        self.incidence = scipy.sparse.csr_matrix((np.ones(cells.size), corners), shape=(n, m))
        if rows is not None:
            self.mean, self.incidence = self.mean[rows], self.incidence[rows]
            self.lonely = self.lonely[rows]

    def neighbour_mean(self, points: np.ndarray) -> np.ndarray:
        """:func:`neighbour_mean` of ``points``."""
        out = self.mean @ points
        if self.lonely.any():
            own = points if self.rows is None else points[self.rows]
            out[self.lonely] = own[self.lonely]
        return out

    def vertex_normals(self, points: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
        """:func:`vertex_normals` of ``points`` (from their ``cell_normals`` if given)."""
        normals = cell_normals(points, self.cells) if normals is None else normals
        return _unit(self.incidence @ normals)


def _unit(vectors: np.ndarray) -> np.ndarray:
    """``vectors`` scaled to unit length, row by row (zero rows stay zero)."""
    norm = np.linalg.norm(vectors, axis=1, keepdims=True)
    return np.divide(vectors, norm, out=np.zeros_like(vectors), where=norm > 0)


def neighbour_mean(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Mean position of each vertex's edge neighbours (each edge counted per cell;
    a vertex of no cell stays where it is)."""
    return _VertexOperators(cells, points.shape[0]).neighbour_mean(points)


def vertex_normals(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals."""
    return _VertexOperators(cells, points.shape[0]).vertex_normals(points)


def tangential_smoothing(
    points: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    sweeps: int,
    reference: np.ndarray | None = None,
    tree: cKDTree | None = None,
    feet: np.ndarray | None = None,
    halo: Halo | None = None,
    slides: Slides | None = None,
) -> np.ndarray:
    """``sweeps`` tangential Laplacian sweeps (half-way), projected onto the input.

    The vertices move half-way to the mean of their edge neighbours (the cells'
    sides), within the plane of their area-weighted normal, then onto the input
    surface (quadrilaterals split into triangles along 0-2).  The sliding vertices of
    ``slides`` move half-way to the mean of their two neighbours along their curve,
    then back onto it: the one-dimensional sweep of a curve.

    Args:
        points: ``(n, 3)`` start positions.
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals.
        movable: ``(n,)`` bool, the vertices that move.
        sweeps: Number of sweeps.
        reference: Positions of the input surface (default ``points``).
        tree: The input's :func:`qcfem.geometry.projection.centroid_tree` (of
            ``triangulate(cells)``).
        feet: ``(n,)`` int, the input triangle (of ``triangulate(cells)``) of
            each vertex's last closest
            point (-1: not known), where the next projection starts
            (:func:`qcfem.geometry.projection.closest_points`); updated in place, so
            that passing the same array again continues the sweeps.
        halo: The arrays are this rank's part (:mod:`qcfem.remeshing.halo`;
            collective): each rank moves its own vertices.
        slides: Curves whose sliding vertices move along them (a sliding boundary).
    """
    reference = points if reference is None else reference
    triangles = triangulate(cells)  # the cells themselves, or quads split along 0-2
    tree = centroid_tree(reference, triangles) if tree is None else tree
    feet = np.full(points.shape[0], -1, dtype=np.int64) if feet is None else feet
    rows = np.flatnonzero(movable if halo is None else movable & halo.owned)
    operators = _VertexOperators(cells, points.shape[0], rows)
    x = points.copy()
    for _ in range(sweeps):
        here = x[rows]
        d = 0.5 * (operators.neighbour_mean(x) - here)
        nrm = operators.vertex_normals(x)
        d -= np.einsum("ij,ij->i", d, nrm)[:, None] * nrm
        q, _, t = closest_on_input(halo, here + d, reference, triangles, tree, start=feet[rows])
        x[rows] = q
        feet[rows] = t
        x = update(halo, x)
        if slides is not None:
            x = slides.sweep(x)
    return x


@dataclass(frozen=True)
class Slides:
    """Curves whose sliding vertices the smoothing moves along them.

    Attributes:
        curves: The curves (:class:`qcfem.remeshing.sliding.BoundaryCurves`, or
            :class:`qcfem.remeshing.sliding.PartCurves` of a rank's part).
        neighbours: ``(n, 2)`` each vertex's two neighbours along them
            (:func:`qcfem.remeshing.crease_sliding.crease_neighbours`).
    """

    curves: BoundaryCurves | PartCurves
    neighbours: np.ndarray

    def sweep(self, x: np.ndarray) -> np.ndarray:
        """One sweep of the sliding vertices: half-way to their neighbours' mean, then
        onto their curve (collective with a halo, whose curves update the ghosts)."""
        moving = np.flatnonzero(self.curves.sliding)
        trial = x.copy()
        mean = 0.5 * (x[self.neighbours[moving, 0]] + x[self.neighbours[moving, 1]])
        trial[moving] = x[moving] + 0.5 * (mean - x[moving])
        return self.curves.project(trial)


def _key(image: np.ndarray, cells: np.ndarray, halo: Halo | None = None) -> tuple[float, float]:
    """Smallest angle (degrees) and share of angles below 30 degrees."""
    figures = angle_statistics(halo, image, cells)
    return figures["min_angle_deg"], figures["share_below_30_deg"]


def best_smoothing(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    limit: float | np.ndarray,
    *,
    tree: cKDTree | None = None,
    sweeps: tuple[int, ...] = SWEEPS,
    halo: Halo | None = None,
    sound: Callable[[np.ndarray], bool] | None = None,
    slides: Slides | None = None,
) -> tuple[np.ndarray, int]:
    """:func:`tangential_smoothing` from ``image`` with the best admissible sweep count.

    Admissible: no folded cell, every input vertex within ``limit`` (a
    distance, or one per vertex) of the result, and no larger share of angles below 30
    degrees than ``image``'s.  Best: the largest smallest angle, then the
    smallest share.  Zero sweeps (``image`` itself) compete too.  The counts stop
    after :data:`PATIENCE` in a row without a better one, :data:`PATIENCE_TAKEN` once
    one has been taken.  ``halo``: the arrays are this rank's part, as in
    :func:`tangential_smoothing`.
    ``sound`` adds a test of admissibility (for quadrilaterals: none made
    non-convex or reversed, :func:`qcfem.remeshing.quads.best_quad_smoothing`;
    collective with a halo).  ``slides``: as :func:`tangential_smoothing`'s.

    Returns:
        The positions and the sweep count taken.
    """
    tree = centroid_tree(source, triangulate(cells)) if tree is None else tree
    low0, share0 = _key(image, cells, halo)
    best, best_key, taken = image, (low0, -share0), 0
    x, done = image.copy(), 0
    feet = np.full(image.shape[0], -1, dtype=np.int64)
    worse = 0  # consecutive counts that did not better the best
    for count in sweeps:
        if worse == (PATIENCE if taken == 0 else PATIENCE_TAKEN):
            break
        x = tangential_smoothing(
            x,
            cells,
            movable,
            count - done,
            reference=source,
            tree=tree,
            feet=feet,
            halo=halo,
            slides=slides,
        )
        done = count
        low, share = _key(x, cells, halo)
        worse += 1
        if share > share0 or (low, -share) <= best_key:
            continue
        if fold_count(halo, source, x, cells) or (sound is not None and not sound(x)):
            continue
        distances = distances_to_image(halo, source, x, cells, limit)
        if anywhere(halo, bool((distances > limit).any())):
            continue
        best, best_key, taken, worse = x.copy(), (low, -share), count, 0
    return best, taken


class _Stars:
    """Vertex stars of a triangle mesh: the cells around each vertex, contiguous."""

    def __init__(self, cells: np.ndarray, n: int) -> None:
        corners = cells.ravel()
        order = np.argsort(corners, kind="stable")
        self.cells = order // 3  # cell of each corner, grouped by vertex
        self.degree = np.bincount(corners, minlength=n)
        self.start = np.concatenate([[0], np.cumsum(self.degree)[:-1]])

    def members(self, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cells of the stars of ``vertices`` and the segment starts, star by star."""
        deg = self.degree[vertices]
        offsets = np.repeat(self.start[vertices] - np.cumsum(deg) + deg, deg)
        index = np.arange(deg.sum()) + offsets
        return self.cells[index], np.concatenate([[0], np.cumsum(deg)[:-1]])

    def minimum(self, values: np.ndarray, vertices: np.ndarray | None = None) -> np.ndarray:
        """Per vertex (of ``vertices``, default all), the smallest of the per-cell
        ``values`` over its star (inf for none)."""
        vertices = np.arange(self.degree.size) if vertices is None else vertices
        out = np.full(vertices.size, np.inf)
        has = self.degree[vertices] > 0
        if not has.any():  # (a rank's part may hold no cell)
            return out
        members, offsets = self.members(vertices[has])
        out[has] = np.minimum.reduceat(values[members], offsets)
        return out


def _cell_figures(
    points: np.ndarray, cells: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cell: smallest angle (degrees), angles below 30 degrees, folded."""
    return _corner_figures(np.take(points, cells, axis=0), normals)


def _corner_figures(
    corners: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_cell_figures` of cells given by their corner positions ``(m, 3, 3)``."""
    angles = np.degrees(corner_angles(corners))
    folded = (corner_normals(corners) * normals).sum(axis=1) <= 0.0
    return angles.min(axis=1), (angles < BAD_ANGLE_DEG).sum(axis=1), folded.astype(np.int64)


def _marked(indices: np.ndarray, size: int) -> np.ndarray:
    """``np.unique(indices)`` for indices below ``size``, without sorting them."""
    mask = np.zeros(size, dtype=bool)
    mask[indices.ravel()] = True
    return np.flatnonzero(mask)


def _unique_edges(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every edge of the cells once, as ``(u, v)`` with ``u < v``."""
    rows, cols = _edges(cells)
    keep = rows < cols
    n = int(cells.max(initial=0)) + 1
    key = np.unique(rows[keep].astype(np.int64) * n + cols[keep])  # sorted as (u, v)
    return key // n, key % n


class _StarFidelity:
    """Whether a move keeps the input positions of its star near the surface.

    A vertex moved off a ridge or a strongly curved spot leaves input positions
    farther than the deviation limit from the output, which
    :func:`qcfem.remeshing.passes.restore_fidelity` then undoes, angles and all
    (``fertility-femus``: polishing raised the smallest angle 10.5 -> 14.9
    degrees, restoring 85 vertices dropped it to 5.5).  A move is kept only if
    the input position of every vertex of the star stays within ``limit`` of the
    star's cells around that vertex, or no farther from them than before the
    move (the distance to some cells bounds the distance to the surface from
    above).  An input position farther than ``limit`` from those cells but
    within it of the output (:attr:`_Polish.within_limit`, at the start) is near the
    output at other cells, which the move leaves alone: it sets no bound.  (A
    remesh polishes a restored result, whose input vertices are all that near;
    before, such a position was held no farther than it was, which blocked every
    move of ``igl-fertility``'s worst cell, 13.64 degrees, through input
    positions 2.2-4.9 limits from their star's cells: now 14.74.)
    """

    def __init__(
        self,
        state: _Polish,
        star_cells: np.ndarray,
        owner: np.ndarray,
        corners: np.ndarray,
    ) -> None:
        self.limit = state.limit
        if self.limit is None:
            return
        k, vertices = star_cells.shape[1], star_cells.ravel()
        star = np.repeat(owner, k)  # the star of each corner
        self.order = np.argsort(star * state.source.shape[0] + vertices, kind="stable")
        key = (star * state.source.shape[0] + vertices)[self.order]
        self.groups = np.flatnonzero(np.diff(key, prepend=-1))  # one per (star, vertex)
        group_star = star[self.order][self.groups]
        self.stars = np.flatnonzero(np.diff(group_star, prepend=-1))
        self.k, self.p, self.corner_star = k, state.source[vertices], star
        # a distance the move leaves alone is measured again with other round-off: the
        # slack keeps the decision from depending on it (or on a map's solver round-off)
        vertex = vertices[self.order][self.groups]  # each group's vertex
        limit = self.limit[vertex]
        slack = FIDELITY_SLACK * limit
        distance = self._distance(corners)
        elsewhere = (distance > limit) & state.within_limit[vertex]
        self.allowed = np.where(elsewhere, np.inf, np.maximum(distance, limit) + slack)

    def _distance(self, corners: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
        """Per (star, vertex): the vertex's input position's distance to the star's
        cells around it (``corners``: the star cells' corner positions); only for the
        stars ``which`` (per star, bool; default all), 0 for the others."""
        rows = np.arange(self.p.shape[0])
        if which is not None:
            rows = np.flatnonzero(which[self.corner_star])
        d = np.zeros(self.p.shape[0])
        d[rows] = self._to_cells(self.p[rows], corners[rows // self.k])
        return np.minimum.reduceat(d[self.order], self.groups)

    @staticmethod
    def _to_cells(p: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """Distance of each point to the triangle ``cells`` (corner positions) of its row."""
        a, b, c = cells[:, 0], cells[:, 1], cells[:, 2]
        return np.linalg.norm(p - closest_point_on_triangles(p, a, b, c), axis=1)

    def keeps(self, corners: np.ndarray, which: np.ndarray) -> np.ndarray:
        """Per star of ``which`` (bool per star), whether the star with the moved vertex
        (``corners``) keeps it; ``which`` itself without a limit."""
        if self.limit is None:
            return which
        near = self._distance(corners, which) <= self.allowed
        return which & np.logical_and.reduceat(near, self.stars)


class _Polish:
    """The state of :func:`polish_angles`: positions, their input triangles and the
    per-cell and per-vertex figures, kept up to date as vertices move."""

    #: Per cell of given corner positions: smallest angle, angles below 30, folded.
    figures = staticmethod(_cell_figures)
    #: The same of cells given by their corners ``(m, k, 3)``.
    corner_figures = staticmethod(_corner_figures)
    #: The test of the input's positions of a moved star (:class:`_StarFidelity`).
    fidelity = _StarFidelity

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
        n = source.shape[0]
        self.source, self.cells, self.tree, self.halo = source, cells, tree, halo
        self._set_limit(image, limit)
        self.out = image.copy()
        self.normals = cell_normals(source, cells)
        self.stars = _Stars(cells, n)
        self.edge_u, self.edge_v = _unique_edges(cells)
        self.mean = _VertexOperators(cells, n).mean
        self.cell_low, self.cell_bad, self.cell_flip = self.figures(self.out, cells, self.normals)
        self.low = update(halo, self.stars.minimum(self.cell_low))  # per vertex, kept up to date
        # only a vertex with an angle below the threshold in its star can raise the
        # smallest angle or lower the share below 30 degrees (a move adds no bad angle)
        # and their neighbours, whose moves make room for theirs
        lowest = float(self.low[self._mine(movable)].min(initial=np.inf))
        threshold = max(BAD_ANGLE_DEG, self._lowest(lowest) + MARGIN)
        near = np.zeros(n, dtype=bool)
        near[cells[np.any((self.low < threshold)[cells], axis=1)].ravel()] = True
        self._start(movable & (self.stars.degree > 0) & near)

    def _set_limit(self, image: np.ndarray, limit: float | np.ndarray | None) -> None:
        """:attr:`limit` per vertex (``None``: no fidelity test) and :attr:`within_limit`, whether
        each input position is within its limit of ``image`` (collective)."""
        n = self.source.shape[0]
        self.limit = None if limit is None else np.broadcast_to(np.asarray(limit, float), (n,))
        self.within_limit = np.zeros(n, dtype=bool)
        if self.limit is not None:
            within = distances_to_image(self.halo, self.source, image, self.cells, self.limit)
            self.within_limit = within <= self.limit

    def _mine(self, mask: np.ndarray) -> np.ndarray:
        """``mask`` and this rank's own vertices."""
        return mask if self.halo is None else mask & self.halo.owned

    def _lowest(self, value: float) -> float:
        """The smallest of every rank's ``value``."""
        return value if self.halo is None else self.halo.min(value)

    def _start(self, movable: np.ndarray) -> None:
        """The vertices that may try (their owner's word), and their input triangles."""
        n = self.source.shape[0]
        self.movable = update(self.halo, movable)
        self.waiting = ~self.movable
        self.moved = np.zeros(n, dtype=bool)
        self.feet = np.full(n, -1, dtype=np.int64)
        mine = np.flatnonzero(self._mine(self.movable))
        self.feet[mine] = closest_on_input(
            self.halo, self.out[mine], self.source, triangulate(self.cells), self.tree
        )[2]

    def movers(self) -> np.ndarray | None:
        """The vertices that try to move this round (``None``: none is left); with a
        halo, this rank's own.

        A maximal set of candidates, no two in one cell, by priority: the local
        minima of (smallest star angle, index) among the candidates move (of two
        neighbouring candidates u < v, v is beaten unless u's star is worse by more
        than :data:`TIE`), then, up to :data:`FILL` times, the local minima of the
        candidates not next to a chosen one.
        """
        free = ~self.waiting
        if not self._anywhere(free):
            return None
        chosen = np.zeros_like(free)
        for _ in range(FILL):
            new = free & ~self._beaten(free)
            chosen |= new
            free &= ~new & ~self._touching(new)
            if not self._anywhere(free):
                break
        return np.flatnonzero(self._mine(chosen))

    def _anywhere(self, mask: np.ndarray) -> bool:
        """Whether ``mask`` holds for some vertex (of some rank)."""
        return anywhere(self.halo, mask.any())

    def _beaten(self, candidate: np.ndarray) -> np.ndarray:
        """The candidates with a neighbouring candidate of a worse star (or a tie and a
        lower index)."""
        low, u, v = self.low, self.edge_u, self.edge_v
        both = candidate[u] & candidate[v]
        eu, ev = u[both], v[both]
        u_beaten = low[ev] < low[eu] - TIE
        beaten = np.zeros(low.size, dtype=bool)
        beaten[eu[u_beaten]] = True
        beaten[ev[~u_beaten]] = True
        return update(self.halo, beaten)

    def _touching(self, chosen: np.ndarray) -> np.ndarray:
        """The vertices that share an edge with a ``chosen`` one."""
        u, v = self.edge_u, self.edge_v
        out = np.zeros(chosen.size, dtype=bool)
        out[u[chosen[v]]] = True
        out[v[chosen[u]]] = True
        return update(self.halo, out)

    def _proposals(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each :data:`STEPS` step of ``idx`` towards the mean of its neighbours, each
        projected onto the input (its closest point, the walk starting from the vertex's
        triangle): ``(steps, len(idx), 3)`` positions and ``(steps, len(idx))`` input
        triangles.  (Until 25 Dec 2026 a walk's point within 1e-3 of the deviation
        limit was taken, closest or not: the position then depended on the start
        triangle, and so on the partition, by up to that much, 6.5e-6 of the size on a
        graded open box on 2 ranks; a remesh's figures are the same to round-off on
        the 18 shared meshes, in about the same time.)"""
        here = self.out[idx]
        target = self.mean[idx] @ self.out  # the neighbours' mean (idx are cell vertices)
        steps = np.asarray(STEPS)[:, None, None]
        projected, _, landed = closest_on_input(
            self.halo,
            (here + steps * (target - here)).reshape(-1, 3),
            self.source,
            self.cells,
            self.tree,
            start=np.tile(self.feet[idx], len(STEPS)),
        )
        return projected.reshape(len(STEPS), idx.size, 3), landed.reshape(len(STEPS), idx.size)

    def _sound(self, new_flip: np.ndarray, star: np.ndarray, seg: np.ndarray) -> np.ndarray:
        """Per star, whether a move folds no more of its cells than were folded."""
        return np.add.reduceat(new_flip, seg) <= np.add.reduceat(self.cell_flip[star], seg)

    def moves(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Whether each vertex of ``idx`` (no two in one cell) found a better
        position, the position and its input triangle."""
        if idx.size == 0:
            if self.halo is not None:  # the projections are collective
                self._proposals(idx)
            return np.zeros(0, dtype=bool), np.empty((0, 3)), np.empty(0, dtype=np.int64)
        star, seg = self.stars.members(idx)
        base_bad = np.add.reduceat(self.cell_bad[star], seg)
        # each star's cells with its centre vertex at each proposal (stars share no cell)
        owner = np.repeat(np.arange(idx.size), np.diff(np.append(seg, star.size)))
        star_cells = self.cells[star]
        corners = np.take(self.out, star_cells, axis=0)
        centre = (star_cells == idx[owner][:, None])[..., None]
        star_normals = self.normals[star]
        best_low, best, best_feet = self.low[idx], self.out[idx], self.feet[idx]
        improved = np.zeros(idx.size, dtype=bool)
        fidelity = self.fidelity(self, star_cells, owner, corners)
        for q, t in zip(*self._proposals(idx), strict=True):
            trial = np.where(centre, q[owner][:, None, :], corners)
            new_low, new_bad, new_flip = self.corner_figures(trial, star_normals)
            low_s = np.minimum.reduceat(new_low, seg)
            gain = (
                (low_s > best_low + MIN_GAIN)
                & (np.add.reduceat(new_bad, seg) <= base_bad)
                & self._sound(new_flip, star, seg)
            )
            gain = fidelity.keeps(trial, gain)  # measured only where the angles gain
            best_low = np.where(gain, low_s, best_low)
            best[gain] = q[gain]
            best_feet[gain] = t[gain]
            improved |= gain
        return improved, best, best_feet

    def move(
        self, idx: np.ndarray, improved: np.ndarray, best: np.ndarray, best_feet: np.ndarray
    ) -> None:
        """Move the vertices of ``idx`` that found a better position (``improved``:
        to ``best`` on input triangles ``best_feet``); the others wait until a
        neighbour moves.  With a halo (collective), ``idx`` are this rank's own and
        the ghosts follow their owners' moves."""
        self.waiting[idx[~improved]] = True
        go = idx[improved]
        cells, n = self.cells, self.source.shape[0]
        self.out[go] = best[improved]
        self.feet[go] = best_feet[improved]
        if self.halo is not None:
            now = np.zeros(n, dtype=bool)
            now[go] = True
            self.out = self.halo.update(self.out)
            go = np.flatnonzero(self.halo.update(now))  # and the ghosts that moved
        if go.size:
            self.moved[go] = True
            # the cells around a moved vertex have new figures, and their vertices new stars
            touched = _marked(self.stars.members(go)[0], cells.shape[0])
            figures = self.figures(self.out, cells[touched], self.normals[touched])
            self.cell_low[touched], self.cell_bad[touched], self.cell_flip[touched] = figures
            renew = _marked(cells[touched], n)
            self.low[renew] = self.stars.minimum(self.cell_low, renew)
            # the neighbours of a moved vertex (those of its cells) have a new star: they
            # may try again
            self.waiting[renew] &= ~self.movable[renew]
        if self.halo is not None:  # collective
            self.low = self.halo.update(self.low)
            self.waiting = self.halo.update(self.waiting)

    def figures_now(self) -> tuple[float, int]:
        """Smallest angle and number of angles below 30 degrees (of every rank's cells)."""
        if self.halo is None:
            return float(self.cell_low.min(initial=np.inf)), int(self.cell_bad.sum())
        own = self.halo.owned_cells
        low = self.halo.min(float(self.cell_low[own].min(initial=np.inf)))
        return low, self.halo.sum(int(self.cell_bad[own].sum()))

    def moved_count(self) -> int:
        """The number of vertices moved (over every rank)."""
        return count_owned(self.halo, self.moved)


def polish_angles(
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
    """Raise the smallest angles of ``image`` by local, accept-if-better moves.

    Args:
        image: ``(n, 3)`` positions on the input surface (a remeshing result).
        source: ``(n, 3)`` input positions: the surface moves are projected onto.
        cells: ``(m, 3)`` triangles.
        movable: ``(n,)`` bool, the vertices that may move (interior ones).
        tree: The input's :func:`qcfem.geometry.projection.centroid_tree`.
        max_rounds: Limit on the rounds of independent moves.
        limit: The deviation limit (a distance): a move is taken only if it keeps
            the vertex's input position within ``limit`` of its star, or no
            farther than before (:class:`_StarFidelity`); ``None``: no check.
        halo: The arrays are this rank's part (:mod:`qcfem.remeshing.halo`;
            collective): each rank tries the moves of its own vertices.

    Returns:
        The polished positions and the number of vertices moved.  No cell is
        folded that was not folded before, and no vertex's star gets a
        smaller smallest angle or more angles below 30 degrees.
    """
    tree = centroid_tree(source, cells) if tree is None else tree
    return rounds(_Polish(image, source, cells, movable, tree, halo, limit), max_rounds)


def rounds(state: _Polish, max_rounds: int) -> tuple[np.ndarray, int]:
    """The rounds of accept-if-better moves of ``state`` (of :func:`polish_angles`, or of
    :func:`qcfem.remeshing.quads.polish_quad_angles`) until no vertex is left to try,
    the figures settle (:func:`_settled`) or ``max_rounds``.

    Returns:
        The polished positions and the number of vertices moved.
    """
    figures: list[tuple[float, int]] = []
    for _ in range(max_rounds):
        idx = state.movers()
        if idx is None or _settled(figures):
            break
        state.move(idx, *state.moves(idx))
        figures.append(state.figures_now())
    return state.out, state.moved_count()


def _settled(figures: list[tuple[float, int]], rounds: int = 5) -> bool:
    """Whether the last ``rounds`` rounds (of ``figures``: smallest angle, angles below
    30 degrees, after each) raised the smallest angle by less than :data:`MIN_GAIN`
    and removed fewer than :data:`SETTLED` of the angles below 30 degrees; with no
    angle below 30 degrees left, whether the last :data:`JUMPS` rounds did not raise
    the smallest angle by :data:`MIN_GAIN`."""
    if figures and figures[-1][1] == 0:
        # the smallest angle alone moves then, by jumps (its vertex waits until a
        # neighbour has moved): the rounds go on longer
        if len(figures) <= JUMPS:
            return False
        return figures[-1][0] < figures[-JUMPS - 1][0] + MIN_GAIN
    if len(figures) <= rounds:
        return False
    (low0, bad0), (low, bad) = figures[-rounds - 1], figures[-1]
    return low < low0 + MIN_GAIN and bad0 - bad <= SETTLED * bad0
